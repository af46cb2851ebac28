"""
Whole runs: environment steps per second of BDQN against SB3's DQN with identical settings
(train_freq 1, gradient_steps 1, batch 128, one hidden layer of 50, buffer 100,000, learning from step 1,000,
target / boosting interval 500, 20,000 steps), alternating the two so machine noise hits both alike.

Steps per second of the process's CPU time by default (one thread: robust to other processes on a shared
machine), of the wall clock with ``--wall``. Usage::

    python benchmarks/throughput.py [--envs CartPole-v1 LunarLander-v3] [--steps 20000] [--rounds 3] [--wall]
"""

import argparse
import statistics
import time

from _common import machine
from stable_baselines3 import DQN

from sb3_bdqn import BDQN

SETTINGS = dict(
    learning_rate=1e-3,
    buffer_size=100_000,
    learning_starts=1000,
    batch_size=128,
    train_freq=1,
    gradient_steps=1,
    target_update_interval=500,
    policy_kwargs=dict(net_arch=[50]),
    device="cpu",
)


CLOCK = time.process_time


def steps_per_second(algo: type, env_id: str, steps: int, seed: int, **kwargs: object) -> float:
    model = algo("MlpPolicy", env_id, seed=seed, **SETTINGS, **kwargs)
    start = CLOCK()
    model.learn(steps)
    return steps / (CLOCK() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "LunarLander-v3"])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--wall", action="store_true", help="time with the wall clock instead of the CPU time")
    args = parser.parse_args()
    global CLOCK
    if args.wall:
        CLOCK = time.perf_counter
    print(f"clock: {'wall' if args.wall else 'process CPU time'}")
    print(machine())
    contenders = {
        "SB3 DQN": (DQN, {}),
        "BDQN (cached targets)": (BDQN, {}),
        "BDQN (cached targets, autograd step)": (BDQN, {"numpy_update": False}),
        "BDQN (uncached, thesis)": (BDQN, {"cache_targets": False}),
    }
    print("| env | algorithm | steps/s (median of rounds) | all rounds | ratio to SB3 DQN |\n|---|---|---|---|---|")
    for env_id in args.envs:
        results: dict[str, list[float]] = {name: [] for name in contenders}
        for round_ in range(args.rounds):
            for name, (algo, kwargs) in contenders.items():
                results[name].append(steps_per_second(algo, env_id, args.steps, seed=round_, **kwargs))
        baseline = statistics.median(results["SB3 DQN"])
        for name, values in results.items():
            median = statistics.median(values)
            print(
                f"| {env_id} | {name} | {median:.0f} | {', '.join(f'{v:.0f}' for v in values)} | {median / baseline:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
