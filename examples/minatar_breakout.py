"""
BDQN against DQN on MinAtar Breakout with the package's Zoo blocks (docs/results_images.md).

Each run trains ``BDQN`` or ``BaselineDQN`` with its ``sb3_bdqn/MinAtar-Breakout-v1`` block (``hyperparams/bdqn.yml``,
``hyperparams/dqn_baseline.yml``); at step 0 and every ``--eval-every`` steps the greedy policy plays
``--eval-episodes`` episodes, one after the other, on an environment seeded ``10000 + seed`` (MinAtar's sticky
actions stay on), and the score is their mean return. Runs go one after another in this process, each written to
``--out`` as soon as it finishes (a finished run is skipped).

    python examples/minatar_breakout.py --steps 100000 --seeds 0 1 2 --out runs/minatar
    python examples/minatar_breakout.py --plot --out runs/minatar   # minatar_breakout.png and .json in --out
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_bdqn import BDQN, BaselineDQN, __version__
from sb3_bdqn.zoo_config import load_hyperparams, model_kwargs

ENV_ID = "sb3_bdqn/MinAtar-Breakout-v1"
#: label -> (Zoo key, algorithm)
ALGOS: dict[str, tuple[str, Any]] = {"bdqn": ("bdqn", BDQN), "dqn": ("dqn_baseline", BaselineDQN)}


class GreedyEvaluation(BaseCallback):
    """Score the greedy policy at step 0 and every ``every`` steps over ``n_episodes`` episodes."""

    def __init__(self, every: int, n_episodes: int, seed: int) -> None:
        super().__init__()
        self.every, self.n_episodes = every, n_episodes
        self.eval_env = Monitor(gym.make(ENV_ID))
        self.eval_env.reset(seed=seed)
        self.steps: list[int] = []
        self.scores: list[float] = []
        self.members: list[int] = []

    def _evaluate(self) -> None:
        returns, _ = evaluate_policy(self.model, self.eval_env, n_eval_episodes=self.n_episodes, return_episode_rewards=True)
        self.steps.append(int(self.num_timesteps))
        self.scores.append(float(np.mean(returns)))
        self.members.append(int(getattr(self.model, "n_members", 0)))

    def _on_training_start(self) -> None:
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            self._evaluate()
        return True


def run(algo: str, seed: int, steps: int, eval_every: int, eval_episodes: int, out: Path) -> dict[str, Any]:
    """Train one run and write its scores to ``out/{algo}_{seed}.json``."""
    zoo_key, algo_class = ALGOS[algo]
    model = algo_class(env=ENV_ID, seed=seed, **model_kwargs(load_hyperparams(zoo_key, ENV_ID)))
    evaluation = GreedyEvaluation(eval_every, eval_episodes, seed=10_000 + seed)
    start = time.perf_counter()
    model.learn(steps, callback=evaluation)
    result = dict(
        algo=algo,
        seed=seed,
        steps=evaluation.steps,
        scores=evaluation.scores,
        members=evaluation.members,
        wall_s=time.perf_counter() - start,
        torch_threads=th.get_num_threads(),
        version=__version__,
    )
    (out / f"{algo}_{seed}.json").write_text(json.dumps(result))
    return result


def plot(out: Path) -> None:
    """The finished runs' curves (mean over seeds, each seed thin) and their data, in ``out/minatar_breakout.*``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [json.loads(path.read_text()) for algo in ALGOS for path in sorted(out.glob(f"{algo}_*.json"))]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for algo, color in (("bdqn", "C0"), ("dqn", "C1")):
        mine = [result for result in runs if result["algo"] == algo]
        if not mine:
            continue
        steps, scores = np.array(mine[0]["steps"]), np.array([result["scores"] for result in mine])
        for row in scores:
            ax.plot(steps, row, color=color, alpha=0.25, linewidth=0.8)
        ax.plot(steps, scores.mean(axis=0), color=color, label=f"{algo.upper()} (mean of {len(mine)} seeds)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy return")
    ax.set_title("MinAtar Breakout")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "minatar_breakout.png", dpi=120)
    plt.close(fig)
    (out / "minatar_breakout.json").write_text(json.dumps(runs, indent=1))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: one core)")
    parser.add_argument("--out", type=Path, default=Path("runs/minatar"))
    parser.add_argument("--plot", action="store_true", help="plot the finished runs in --out and stop")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.plot:
        plot(args.out)
        return
    th.set_num_threads(args.threads)
    for seed in args.seeds:
        for algo in args.algos:
            if not (args.out / f"{algo}_{seed}.json").exists():
                result = run(algo, seed, args.steps, args.eval_every, args.eval_episodes, args.out)
                print(f"{algo} seed {seed}: final {result['scores'][-1]:.2f}, {result['wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
