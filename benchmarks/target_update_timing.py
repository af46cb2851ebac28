"""
Time between target updates over training, like thesis Fig. 4.11: the thesis Pendulum, 200 hidden neurons,
C = 1000, 50 iterations, no evaluation. BDQN with cached targets (default) and without (the thesis' behaviour),
Double BDQN, BDQN with prioritized replay (when available) and SB3's DQN with the same settings; CPU, and the GPU
too when one is available (``--device cuda``).

Writes a PNG plot (``--plot``) and prints the time per iteration at the first and last iterations.

Usage::

    python benchmarks/target_update_timing.py [--iterations 50] [--interval 1000] [--hidden 200] \\
        [--plot ../docs/images/target_update_timing.png] [--device cpu]
"""

import argparse
import time
from pathlib import Path

import numpy as np
from _common import machine
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_bdqn import BDQN
from sb3_bdqn.envs import PENDULUM_SWING_UP_ID, ScaleReward


class IterationTimer(BaseCallback):
    """Wall time of each block of ``interval`` environment steps."""

    def __init__(self, interval: int) -> None:
        super().__init__()
        self.interval = interval
        self.times: list[float] = []
        self._last = 0.0

    def _on_training_start(self) -> None:
        self._last = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.interval == 0:
            now = time.perf_counter()
            self.times.append(now - self._last)
            self._last = now
        return True


def variants() -> dict[str, tuple[type, dict]]:
    result: dict[str, tuple[type, dict]] = {
        "DQN (SB3)": (DQN, {}),
        "BDQN, cached targets": (BDQN, {}),
        "BDQN, uncached (thesis)": (BDQN, {"cache_targets": False}),
        "Double BDQN, cached": (BDQN, {"double_q": True}),
    }
    try:
        from sb3_bdqn.common.buffers import PrioritizedReplayBuffer

        result["BDQN + PER, cached"] = (BDQN, {"replay_buffer_class": PrioritizedReplayBuffer})
    except ImportError:  # pragma: no cover - PER not available
        pass
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=50)
    parser.add_argument("--interval", type=int, default=1000)
    parser.add_argument("--hidden", type=int, default=200)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--only", nargs="*", default=None, help="names of the variants to run (default: all)")
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    print(machine(), "device", args.device)
    settings = dict(
        learning_rate=0.003,
        buffer_size=100_000,
        learning_starts=128,
        batch_size=128,
        gamma=0.95,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=args.interval,
        policy_kwargs=dict(net_arch=[args.hidden]),
        device=args.device,
        seed=0,
    )
    curves = {}
    for name, (algo, kwargs) in variants().items():
        if args.only and name not in args.only:
            continue
        env = make_vec_env(PENDULUM_SWING_UP_ID, n_envs=1, seed=0, wrapper_class=ScaleReward, wrapper_kwargs={"scale": 0.1})
        model = algo("MlpPolicy", env, **settings, **kwargs)
        timer = IterationTimer(args.interval)
        model.learn(args.iterations * args.interval, callback=timer)
        curves[name] = np.array(timer.times)
        print(
            f"{name:26s} first {curves[name][1]:.2f} s, last {curves[name][-1]:.2f} s per iteration, "
            f"total {curves[name].sum():.1f} s",
            flush=True,
        )
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
        for name, times in curves.items():
            ax.plot(np.arange(1, len(times) + 1), times, label=name)
        ax.set_xlabel(f"iteration (C = {args.interval} steps)")
        ax.set_ylabel("seconds per iteration")
        ax.set_title(f"Time between target updates, Pendulum, {args.hidden} hidden, {args.device}")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
