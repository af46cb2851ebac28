"""
Prioritized replay: ``sample(128)`` + ``update_priorities(128)`` at 100,000 capacity (buffer full, random
priorities), ours side by side with tianshou's ``PrioritizedReplayBuffer`` in one run.

tianshou is not a dependency of sb3-bdqn; install it in a separate benchmark virtualenv (CPU torch first, so that
tianshou does not pull a CUDA build)::

    python3 -m venv ~/bench-venv
    ~/bench-venv/bin/pip install torch==2.13.0
    ~/bench-venv/bin/pip install tianshou stable-baselines3 gymnasium
    PYTHONPATH=. ~/bench-venv/bin/python benchmarks/per_benchmark.py

Without tianshou the script times our buffer only. Both buffers hold LunarLander-like transitions
(8 float32 observations, 4 discrete actions). Each round times every contender with the ``bench`` helper below
(median of 5 repeats of ~20 ms, timed with the thread's CPU time, or the wall clock with ``--wall``); the rounds
interleave the contenders so that machine noise hits both alike. The
script reports each contender's median over rounds, and the ratio ours / tianshou as the median over 40 pairs of
alternating ~20 ms timings (robust to the load of the machine changing during the run).
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

# Torch and NumPy single-threaded, as in the other benchmark scripts (set before importing torch)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_bdqn.common.buffers import PrioritizedReplayBuffer

# Thread CPU time by default: on a shared machine, wall time also counts the time other processes hold the core
CLOCK = time.thread_time

TIANSHOU_HINT = (
    "tianshou is not installed in this interpreter; to compare, create a separate venv:\n"
    "  python3 -m venv ~/bench-venv && ~/bench-venv/bin/pip install torch==2.13.0 && "
    "~/bench-venv/bin/pip install tianshou stable-baselines3 gymnasium\n"
    "  PYTHONPATH=. ~/bench-venv/bin/python benchmarks/per_benchmark.py"
)


def bench(fn: Callable[[], object], target_s: float = 0.02, repeats: int = 5, warmup_s: float = 0.05) -> float:
    """
    Median seconds per call of ``fn``: it is called ``n`` times per repeat, ``n`` chosen so that one repeat takes
    about ``target_s``, after ``warmup_s`` of warm-up (the approach of ``benchmarks/_common.py``'s ``bench``).
    """
    t_end = CLOCK() + warmup_s
    while True:
        fn()
        if CLOCK() >= t_end:
            break
    t0 = CLOCK()
    fn()
    one = max(CLOCK() - t0, 1e-7)
    n = int(min(100_000, max(1, target_s / one)))
    results = []
    for _ in range(repeats):
        t0 = CLOCK()
        for _ in range(n):
            fn()
        results.append((CLOCK() - t0) / n)
    return statistics.median(results)


def paired_ratios(
    fn_a: Callable[[], object], fn_b: Callable[[], object], pairs: int = 40, target_s: float = 0.02
) -> list[float]:
    """
    Time ``fn_a`` and ``fn_b`` alternately, ~``target_s`` each, ``pairs`` times: the per-pair ratios a / b (each
    pair shares the load the machine had during those ~40 ms).
    """
    counts = [max(1, int(target_s / bench(fn, target_s=0.005, repeats=3))) for fn in (fn_a, fn_b)]
    ratios = []
    for pair in range(pairs):
        elapsed = [0.0, 0.0]
        # Alternate which one goes first
        order = (0, 1) if pair % 2 == 0 else (1, 0)
        for which in order:
            fn, n = (fn_a, fn_b)[which], counts[which]
            t0 = CLOCK()
            for _ in range(n):
                fn()
            elapsed[which] = (CLOCK() - t0) / n
        ratios.append(elapsed[0] / elapsed[1])
    return ratios


def fill_ours(capacity: int, obs_dim: int, rng: np.random.Generator) -> PrioritizedReplayBuffer:
    observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    buffer = PrioritizedReplayBuffer(capacity, observation_space, spaces.Discrete(4), device="cpu")
    # Fill the storage arrays directly (what add() would leave), then give every transition a random priority
    buffer.observations[:] = rng.standard_normal(buffer.observations.shape).astype(np.float32)
    buffer.next_observations[:] = rng.standard_normal(buffer.next_observations.shape).astype(np.float32)
    buffer.actions[:] = rng.integers(0, 4, buffer.actions.shape)
    buffer.rewards[:] = rng.standard_normal(buffer.rewards.shape).astype(np.float32)
    buffer.dones[:] = rng.random(buffer.dones.shape) < 0.01
    buffer.full, buffer.pos = True, 0
    buffer.update_priorities(np.arange(capacity), rng.random(capacity) * 10)
    return buffer


def fill_uniform(capacity: int, obs_dim: int, rng: np.random.Generator) -> ReplayBuffer:
    observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    buffer = ReplayBuffer(capacity, observation_space, spaces.Discrete(4), device="cpu")
    buffer.observations[:] = rng.standard_normal(buffer.observations.shape).astype(np.float32)
    buffer.next_observations[:] = rng.standard_normal(buffer.next_observations.shape).astype(np.float32)
    buffer.full, buffer.pos = True, 0
    return buffer


def fill_tianshou(capacity: int, obs_dim: int, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    from tianshou.data import Batch
    from tianshou.data import PrioritizedReplayBuffer as TianshouPrioritizedReplayBuffer

    buffer = TianshouPrioritizedReplayBuffer(capacity, alpha=0.6, beta=0.4)
    obs = rng.standard_normal((capacity + 1, obs_dim)).astype(np.float32)
    actions = rng.integers(0, 4, capacity)
    rewards = rng.standard_normal(capacity)
    for i in range(capacity):
        buffer.add(
            Batch(
                obs=obs[i],
                act=int(actions[i]),
                rew=float(rewards[i]),
                terminated=False,
                truncated=False,
                obs_next=obs[i + 1],
                info={},
            )
        )
    buffer.update_weight(np.arange(capacity), rng.random(capacity) * 10)
    return buffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--obs-dim", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--wall", action="store_true", help="time with the wall clock instead of the thread's CPU time")
    args = parser.parse_args()
    global CLOCK
    if args.wall:
        CLOCK = time.perf_counter
    th.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    np.random.seed(args.seed)
    batch_size = args.batch_size
    td_errors = rng.random(batch_size)  # fixed new TD errors, so that no contender pays for drawing them

    ours = fill_ours(args.capacity, args.obs_dim, rng)
    uniform = fill_uniform(args.capacity, args.obs_dim, rng)
    tree = ours.sum_tree
    td_tensor = th.as_tensor(td_errors, dtype=th.float32).reshape(-1, 1)

    def ours_step() -> None:
        samples = ours.sample(batch_size)
        ours.update_priorities(samples.indices, td_errors)

    def ours_step_tensor() -> None:
        samples = ours.sample(batch_size)
        ours.update_priorities(samples.indices, td_tensor)

    fixed_indices = ours.sample(batch_size).indices
    fixed_priorities = (td_errors + ours.eps) ** ours.alpha

    def tree_step() -> None:
        indices, _ = tree.sample(batch_size)
        tree.update(indices, fixed_priorities)

    contenders: dict[str, Callable[[], object]] = {
        "ours sample+update": ours_step,
        "ours sample+update (td as torch tensor)": ours_step_tensor,
        "ours sample": lambda: ours.sample(batch_size),
        "ours update_priorities": lambda: ours.update_priorities(fixed_indices, td_errors),
        "ours SumTree sample+update only": tree_step,
        "SB3 ReplayBuffer.sample (uniform, reference)": lambda: uniform.sample(batch_size),
    }
    try:
        t0 = time.perf_counter()
        theirs = fill_tianshou(args.capacity, args.obs_dim, rng)
        print(f"tianshou buffer filled in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        fixed_theirs = theirs.sample_indices(batch_size)

        def theirs_step() -> None:
            _, indices = theirs.sample(batch_size)
            theirs.update_weight(indices, td_errors)

        contenders["tianshou sample+update"] = theirs_step
        contenders["tianshou sample"] = lambda: theirs.sample(batch_size)
        contenders["tianshou update_weight"] = lambda: theirs.update_weight(fixed_theirs, td_errors)
        import tianshou

        tianshou_version = tianshou.__version__
    except ImportError:
        print(TIANSHOU_HINT, file=sys.stderr)
        tianshou_version = None

    times: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(args.rounds):
        for name, fn in contenders.items():
            times[name].append(bench(fn))
    medians = {name: statistics.median(values) * 1e6 for name, values in times.items()}

    import stable_baselines3

    print(
        f"capacity={args.capacity} batch={batch_size} obs_dim={args.obs_dim} rounds={args.rounds} "
        f"clock={'wall' if args.wall else 'thread CPU'} | "
        f"python {platform.python_version()} numpy {np.__version__} torch {th.__version__} "
        f"sb3 {stable_baselines3.__version__} tianshou {tianshou_version}"
    )
    width = max(len(name) for name in medians)
    for name, value in medians.items():
        spread = ", ".join(f"{v * 1e6:.1f}" for v in sorted(times[name]))
        print(f"{name:<{width}}  {value:8.1f} us/call   (rounds: {spread})")
    result: dict[str, object] = {"us_per_call": {name: round(value, 2) for name, value in medians.items()}}
    if tianshou_version is not None:
        for label, ours_fn in (("", ours_step), (" (td as torch tensor)", ours_step_tensor)):
            pairs = paired_ratios(ours_fn, contenders["tianshou sample+update"])
            quartiles = statistics.quantiles(pairs, n=4)
            ratio = statistics.median(pairs)
            print(
                f"ratio ours{label}/tianshou (sample+update): {ratio:.3f}   "
                f"(median of {len(pairs)} alternating pairs; quartiles {quartiles[0]:.3f}, {quartiles[2]:.3f})"
            )
            result["ratio_ours_over_tianshou" + ("_td_tensor" if label else "")] = round(ratio, 3)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
