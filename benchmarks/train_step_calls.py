"""
How many functions one gradient step of ``train`` calls, BDQN against SB3's DQN (a profiler hook on one
``model.train(1, batch_size)`` call after 300 steps of CartPole-v1; generator expressions count as functions)::

    python benchmarks/train_step_calls.py            # counts per package
    python benchmarks/train_step_calls.py --names    # and BDQN's functions by name
"""

import argparse
import sys
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3 import DQN

from sb3_bdqn import BDQN

SETTINGS: dict[str, Any] = dict(learning_starts=100, buffer_size=1000, batch_size=32, seed=0)


def called(model: Any, folders: tuple[str, ...]) -> set[tuple[str, str]]:
    """``(file, qualified name)`` of each function in ``folders`` that one gradient step of ``model.train`` calls."""
    model.learn(300)
    seen: set[tuple[str, str]] = set()

    def profile(frame: Any, event: str, arg: Any) -> None:
        filename = frame.f_code.co_filename
        if event == "call" and any(f"{folder}/" in Path(filename).as_posix() for folder in folders):
            seen.add((filename, frame.f_code.co_qualname))

    sys.setprofile(profile)
    try:
        model.train(1, model.batch_size)
    finally:
        sys.setprofile(None)
    return seen


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--names", action="store_true", help="list BDQN's functions")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    cases = (
        ("BDQN, sb3_bdqn's functions", BDQN, ("sb3_bdqn",)),
        ("BDQN, sb3_bdqn's and SB3's", BDQN, ("sb3_bdqn", "stable_baselines3")),
        ("SB3's DQN, SB3's functions", DQN, ("stable_baselines3",)),
    )
    for label, cls, folders in cases:
        seen = called(cls("MlpPolicy", "CartPole-v1", **SETTINGS), folders)
        print(f"{label}: {len(seen)} functions in {len({file for file, _ in seen})} files")
        if args.names and folders == ("sb3_bdqn",):
            for file, name in sorted(seen):
                print(f"    {Path(file).name}: {name}")


if __name__ == "__main__":
    main()
