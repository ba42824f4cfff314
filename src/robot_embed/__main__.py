"""`python -m robot_embed` runs the command-line interface."""

from robot_embed.cli import main

if __name__ == "__main__":
    main()
