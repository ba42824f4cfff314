"""CLI latency: wall time of `robot-embed inspect` and of exact `robot-embed ik` on one
target, as a user runs them (a new process each), beside the floor every torch command
pays (starting Python and importing torch), in the same run.

    python benchmarks/bench_cli.py            # best of 5 runs each

The commands run in turn, round after round (a slow spell of the machine hits them all),
after one round that warms the page cache and writes the bytecode a `pip install`
compiles (so an environment's PYTHONDONTWRITEBYTECODE is dropped for them).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

COMMANDS = {
    "python -c 'import torch' (a plain import, collector on)": [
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
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env=env)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs of each command")
    args = parser.parse_args()
    times: dict[str, list[float]] = {label: [] for label in COMMANDS}
    for round in range(args.repeat + 1):
        for label, command in COMMANDS.items():
            seconds = wall(command)
            if round:  # the first round warms up
                times[label].append(seconds)
    for label, seconds in times.items():
        print(f"  {label:<62} {min(seconds):6.2f} s (best of {args.repeat})")


if __name__ == "__main__":
    main()
