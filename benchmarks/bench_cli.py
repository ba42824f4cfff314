"""CLI latency: wall time of `robot-embed inspect` and of exact `robot-embed ik` on one
target, as a user runs them (a new process each), beside the floor every torch command
pays (starting Python and importing torch), in the same run.

    python benchmarks/bench_cli.py            # best of 5 runs each
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

COMMANDS = {
    "python -c 'import torch' (the floor of a torch command)": [
        sys.executable,
        "-c",
        "import torch",
    ],
    "robot-embed inspect kuka_iiwa/model.urdf": ["inspect", "kuka_iiwa/model.urdf"],
    "robot-embed inspect mjcf/humanoid.xml (MJCF)": ["inspect", "mjcf/humanoid.xml"],
    "robot-embed ik kuka_iiwa/model.urdf --target (one full pose)": [
        "ik",
        "kuka_iiwa/model.urdf",
        "--target",
        "0.4 0.1 0.5 0 1 0 0",
    ],
}


def wall(command: list[str]) -> float:
    if command[0] != sys.executable:
        command = [sys.executable, "-m", "robot_embed", *command]
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command")
    args = parser.parse_args()
    for label, command in COMMANDS.items():
        times = [wall(command) for _ in range(args.repeat)]
        print(f"  {label:<62} {min(times):6.2f} s (best of {args.repeat})")


if __name__ == "__main__":
    main()
