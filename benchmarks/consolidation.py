"""
Consolidation (``BDQN(consolidate_every=N)``): its cost in time and memory, and its diagnostics on Acrobot-v1.

``cost``: one process learns the same model with and without consolidation, one after the other, and prints a row
each: the wall time of ``learn``, the members held and the ensemble's bytes (sampled every ``--every-steps`` steps:
their largest and last values), the time of one greedy ``predict`` on one observation at the end (median of 500),
and the number and mean time of the consolidations::

    python benchmarks/consolidation.py cost [--env CartPole-v1] [--steps 2000] [--net-arch 64] [--interval 100]
        [--consolidate-every 5] [--consolidation-steps 1000]

``acrobot``: Acrobot-v1 with RL Zoo's DQN block (lr 6.3e-4, batch 128, buffer 50,000, learning_starts 0, gamma
0.99, C = 250, train_freq 4, gradient_steps -1, exploration 0.12 to 0.1), ``net_arch=[64]`` and 30,000 steps. It
prints one JSON line: the greedy score over 10 episodes, the members held, the distillation errors, and at every
merge the relative fit error of the merged residual on 1,024 fresh replay transitions (RMS of
``Q^R(s, a) - y`` over RMS of ``y``, ``y = r + gamma^n (1 - d) max_a' Q^T(s', a') - Q^T(s, a)``: 0 is a perfect fit,
1 no better than a zero member) and the mean ``|y|``, averaged over the first and the last third of the merges::

    python benchmarks/consolidation.py acrobot --seed 100 [--consolidate-every 10] [--consolidation-steps 1000]
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
import torch as th
from _common import machine
from stable_baselines3.common.evaluation import evaluate_policy

import sb3_bdqn.bdqn.bdqn as bdqn_module
from sb3_bdqn import BDQN
from sb3_bdqn.zoo_config import model_kwargs

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the research harness lives in the repository
from research.harness.classic_suite import arm_settings


def _watch_consolidations(seconds: list[float], errors: list[float]) -> None:
    original = bdqn_module.consolidate

    def timed(*args: Any) -> float:
        start = time.perf_counter()
        error = original(*args)
        seconds.append(time.perf_counter() - start)
        errors.append(error)
        return error

    bdqn_module.consolidate = timed  # type: ignore[assignment]


def cost(args: argparse.Namespace) -> None:
    print(machine())
    print(
        "| consolidate_every | learn (s) | learn CPU (s) | members held, max / last | ensemble KiB, max / last | "
        "predict (ms) | consolidations | s each |\n|---|---|---|---|---|---|---|---|"
    )
    for every in (None, args.consolidate_every):
        seconds: list[float] = []
        errors: list[float] = []
        _watch_consolidations(seconds, errors)
        model = BDQN(
            "MlpPolicy",
            args.env,
            target_update_interval=args.interval,
            learning_starts=100,
            consolidate_every=every,
            consolidation_steps=args.consolidation_steps,
            policy_kwargs=dict(net_arch=args.net_arch),
            seed=0,
            device="cpu",
        )
        held, sizes = [], []
        start, cpu_start = time.perf_counter(), time.process_time()
        for _ in range(args.steps // args.every_steps):
            model.learn(args.every_steps, reset_num_timesteps=False)
            held.append(model.n_members)
            sizes.append(model.q_net_target.ensemble.nbytes)
        learn_seconds, learn_cpu = time.perf_counter() - start, time.process_time() - cpu_start
        obs = model.observation_space.sample()
        durations = []
        for _ in range(500):
            begin = time.perf_counter()
            model.predict(obs, deterministic=True)
            durations.append(time.perf_counter() - begin)
        each = f"{statistics.mean(seconds):.2f}" if seconds else "-"
        kib = f"{max(sizes) / 1024:.0f} / {sizes[-1] / 1024:.0f}"
        print(
            f"| {every} | {learn_seconds:.1f} | {learn_cpu:.1f} | {max(held)} / {held[-1]} | {kib} "
            f"| {1000 * statistics.median(durations):.3f} | {len(seconds)} | {each} |"
        )
        if errors:
            print("distillation errors: " + ", ".join(f"{error:.2e}" for error in errors))


def acrobot(args: argparse.Namespace) -> None:
    th.set_num_threads(1)
    errors: list[float] = []
    _watch_consolidations([], errors)
    # RL Zoo's DQN block for Acrobot-v1 with one hidden layer of 64, as the classic suite loads it (n_timesteps: below)
    kwargs = model_kwargs(arm_settings("bdqn_zoo", "Acrobot-v1", {"policy_kwargs": "dict(net_arch=[64])"})[1])
    model = BDQN(
        kwargs.pop("policy"),
        "Acrobot-v1",
        **kwargs,
        consolidate_every=args.consolidate_every,
        consolidation_steps=args.consolidation_steps,
        seed=args.seed,
    )
    fits: list[tuple[float, float]] = []
    merge = model.merge

    def measured_merge() -> bool:
        if model._boosting.updates and model.replay_buffer.size() > 0:
            data = model.replay_buffer.sample(1024)
            with th.no_grad():
                discounts = data.discounts if data.discounts is not None else model.gamma
                next_values = model.q_net_target(data.next_observations).max(dim=1, keepdim=True).values
                current = model.q_net_target(data.observations).gather(1, data.actions.long())
                target = data.rewards + discounts * (1 - data.dones) * next_values - current
                fitted = model.q_net.residual_forward(data.observations).gather(1, data.actions.long())
                rms = float(target.pow(2).mean().sqrt())
                fits.append((float((fitted - target).pow(2).mean().sqrt()) / max(rms, 1e-12), float(target.abs().mean())))
        return merge()

    model.merge = measured_merge  # type: ignore[method-assign]
    start = time.perf_counter()
    model.learn(30_000)
    seconds = time.perf_counter() - start
    scores, _ = evaluate_policy(
        model, gym.make("Acrobot-v1"), n_eval_episodes=10, deterministic=True, return_episode_rewards=True
    )
    third = max(1, len(fits) // 3)
    first, last = np.array(fits[:third]), np.array(fits[-third:])
    print(
        json.dumps(
            dict(
                seed=args.seed,
                consolidate_every=args.consolidate_every,
                consolidation_steps=args.consolidation_steps,
                score=float(np.mean(scores)),
                scores=[float(score) for score in scores],
                learn_seconds=round(seconds, 1),
                n_merges=model.n_merges,
                n_members=model.n_members,
                n_consolidations=model.n_consolidations,
                distillation_errors=[round(error, 5) for error in errors],
                relative_fit_error_first_third=round(float(first[:, 0].mean()), 4),
                relative_fit_error_last_third=round(float(last[:, 0].mean()), 4),
                bellman_residual_first_third=round(float(first[:, 1].mean()), 4),
                bellman_residual_last_third=round(float(last[:, 1].mean()), 4),
            )
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    cost_parser = commands.add_parser("cost")
    cost_parser.add_argument("--env", default="CartPole-v1")
    cost_parser.add_argument("--steps", type=int, default=2000)
    cost_parser.add_argument("--every-steps", type=int, default=100)
    cost_parser.add_argument("--net-arch", type=int, nargs="+", default=[64])
    cost_parser.add_argument("--interval", type=int, default=100)
    cost_parser.add_argument("--consolidate-every", type=int, default=5)
    cost_parser.add_argument("--consolidation-steps", type=int, default=1000)
    acrobot_parser = commands.add_parser("acrobot")
    acrobot_parser.add_argument("--seed", type=int, default=100)
    acrobot_parser.add_argument("--consolidate-every", type=int, default=None)
    acrobot_parser.add_argument("--consolidation-steps", type=int, default=1000)
    args = parser.parse_args()
    cost(args) if args.command == "cost" else acrobot(args)


if __name__ == "__main__":
    main()
