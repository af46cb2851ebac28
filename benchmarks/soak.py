"""
Long runs: BDQN with many merges (a script, not a test). Trains with boosting interval ``--interval`` for ``--steps``
environment steps and prints, every ``--report-every`` steps, the throughput, the resident memory of the process, the
member count, the bytes of the ensemble (the members' parameters, and the storages with their spare capacity) and the
time of the merges; at the end, the cost of acting (one greedy ``predict``) and of the fused pass at the final member
count. Memory should grow only by the members' parameters once the replay buffer is full.

``--overhead`` instead measures the cost of ``check_finite`` (BDQN's non-finite checks): whole runs with and without
the checks, alternating, timed on the thread's CPU time (the wall clock also counts other processes on a shared
machine), plus the checks' own time per call.

Usage::

    python benchmarks/soak.py --steps 200000 --interval 100 [--report-every 20000] [--net-arch 64]
    python benchmarks/soak.py --overhead [--overhead-steps 20000] [--rounds 5]
"""

import argparse
import statistics
import time
from typing import Any

import numpy as np
import torch as th
from _common import bench, machine
from stable_baselines3.common.callbacks import BaseCallback
from throughput import SETTINGS

from sb3_bdqn import BDQN, PrioritizedReplayBuffer
from sb3_bdqn.bdqn.non_finite import check_residual_parameters, check_stored_transition, check_training_values

MIB = 2**20


def resident_mib() -> float:
    """Resident memory of this process (``VmRSS`` on Linux; the peak from ``resource`` elsewhere)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def storage_bytes(model: BDQN) -> int:
    """Bytes held by the ensemble's parameter storages, spare capacity included."""
    ensemble = model.q_net_target.ensemble
    seen: dict[int, int] = {}
    for param in ensemble.parameters():
        storage = param.untyped_storage()
        seen[storage.data_ptr()] = storage.nbytes()
    return sum(seen.values())


class SoakReport(BaseCallback):
    """Prints one row every ``every`` steps: throughput, memory, members, ensemble bytes, merge time."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every
        self.rows: list[dict[str, float]] = []

    def _on_training_start(self) -> None:
        self.start = self.last_time = time.perf_counter()
        self.last_steps = self.model.num_timesteps
        self.merge_time = 0.0
        self.merges = 0
        merge = self.model.merge

        def timed_merge() -> bool:
            start = time.perf_counter()
            added = merge()
            if added:
                self.merge_time += time.perf_counter() - start
                self.merges += 1
            return added

        self.model.merge = timed_merge  # type: ignore[method-assign]
        print(
            "| steps | elapsed s | steps/s (window) | RSS MiB | members | ensemble MiB | storages MiB | merge ms (mean) |\n"
            "|---|---|---|---|---|---|---|---|",
            flush=True,
        )

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            now = time.perf_counter()
            model: Any = self.model
            row = dict(
                steps=self.num_timesteps,
                elapsed=now - self.start,
                steps_per_s=(self.num_timesteps - self.last_steps) / (now - self.last_time),
                rss=resident_mib(),
                members=model.n_members,
                ensemble=model.q_net_target.ensemble.nbytes / MIB,
                storages=storage_bytes(model) / MIB,
                merge_ms=1000 * self.merge_time / max(self.merges, 1),
            )
            self.rows.append(row)
            print(
                f"| {row['steps']:,.0f} | {row['elapsed']:.0f} | {row['steps_per_s']:.0f} | {row['rss']:.1f} "
                f"| {row['members']:,.0f} | {row['ensemble']:.2f} | {row['storages']:.2f} | {row['merge_ms']:.2f} |",
                flush=True,
            )
            self.last_time, self.last_steps = now, self.num_timesteps
            self.merge_time, self.merges = 0.0, 0
        return True


def soak(args: argparse.Namespace) -> None:
    model = BDQN(
        "MlpPolicy",
        args.env,
        target_update_interval=args.interval,
        buffer_size=args.buffer_size,
        learning_starts=1000,
        policy_kwargs=dict(net_arch=args.net_arch),
        seed=0,
        device="cpu",
    )
    ensemble = model.q_net_target.ensemble
    print(
        f"{args.env}, C = {args.interval}, {args.steps:,} steps, net_arch {args.net_arch} "
        f"({ensemble.member_numel} parameters = {ensemble.member_numel * 4} bytes per member), "
        f"buffer {args.buffer_size:,}, BDQN defaults otherwise (train_freq 4, batch 32, cached targets)"
    )
    report = SoakReport(args.report_every)
    start_rss = resident_mib()
    model.learn(args.steps, callback=report)
    # Acting and the fused pass at the final member count
    obs = model.get_env().reset()  # type: ignore[union-attr]
    act = bench(lambda: model.predict(obs, deterministic=True), target_s=0.05, repeats=5)
    features = th.as_tensor(obs, dtype=th.float32)
    with th.no_grad():
        fused = bench(lambda: ensemble(features), target_s=0.05, repeats=5)
        batch = th.randn(256, features.shape[1])
        fused_batch = bench(lambda: ensemble(batch), target_s=0.05, repeats=5)
    rows = report.rows
    print(f"\nmembers at the end: {model.n_members:,}; ensemble {ensemble.nbytes / MIB:.2f} MiB of parameters")
    print(f"RSS before learn {start_rss:.1f} MiB, at the end {resident_mib():.1f} MiB")
    full = [row for row in rows if row["steps"] >= args.buffer_size + args.report_every]
    if len(full) >= 2:
        rss_growth = full[-1]["rss"] - full[0]["rss"]
        storage_growth = full[-1]["storages"] - full[0]["storages"]
        ensemble_growth = full[-1]["ensemble"] - full[0]["ensemble"]
        print(
            f"once the buffer is full (steps {full[0]['steps']:,.0f} to {full[-1]['steps']:,.0f}): RSS +{rss_growth:.2f} MiB, "
            f"ensemble parameters +{ensemble_growth:.2f} MiB, their storages +{storage_growth:.2f} MiB"
        )
    print(f"acting (greedy predict of one observation): {1e3 * act:.3f} ms per step")
    print(f"fused pass Q^T: {1e3 * fused:.3f} ms for 1 observation, {1e3 * fused_batch:.3f} ms for 256")
    print(f"whole run: {args.steps / rows[-1]['elapsed']:.0f} steps/s" if rows else "")


# --- check_finite overhead

# The settings of benchmarks/throughput.py
OVERHEAD_SETTINGS: dict[str, Any] = SETTINGS


def cpu_seconds_of_run(steps: int, seed: int, **kwargs: Any) -> float:
    model = BDQN("MlpPolicy", "CartPole-v1", seed=seed, **OVERHEAD_SETTINGS, **kwargs)
    start = time.thread_time()
    model.learn(steps)
    return time.thread_time() - start


def check_costs() -> tuple[float, float, float]:
    """Seconds per call of the store check, the training check (per gradient step) and the merge check."""
    model = BDQN("MlpPolicy", "CartPole-v1", seed=0, **dict(OVERHEAD_SETTINGS, learning_starts=100))
    model.learn(600)
    buffer = model.replay_buffer
    store = bench(lambda: check_stored_transition(buffer, 5, model.action_space, 600, model.n_members))  # type: ignore[arg-type]
    stats = [(0.5, 0.3, 1.2)]
    residual_values = th.randn(128, 2)
    # the per-gradient-step part: one sum of the residual's outputs; and the per-call check of the values
    per_step = bench(lambda: residual_values.detach().sum()) + bench(
        lambda: check_training_values(stats, [residual_values.sum()], 2.0, 0, 600, model.n_members)
    )
    merge = bench(lambda: check_residual_parameters(model.policy.residual, 600, model.n_members))
    return store, per_step, merge


def overhead(args: argparse.Namespace) -> None:
    print(f"check_finite overhead: CartPole-v1, {args.overhead_steps:,} steps per run, benchmarks/throughput.py's settings")
    contenders = {
        "BDQN": {},
        "BDQN + PER": {"replay_buffer_class": PrioritizedReplayBuffer},
    }
    print("| variant | CPU s, checks on (median) | CPU s, checks off (median) | ratio on / off (median of pairs) |")
    print("|---|---|---|---|")
    for name, kwargs in contenders.items():
        on, off, ratios = [], [], []
        for round_ in range(args.rounds):
            # alternate the order so that drifts hit both alike
            order = (True, False) if round_ % 2 == 0 else (False, True)
            times = {flag: cpu_seconds_of_run(args.overhead_steps, round_, check_finite=flag, **kwargs) for flag in order}
            on.append(times[True])
            off.append(times[False])
            ratios.append(times[True] / times[False])
        print(
            f"| {name} | {statistics.median(on):.2f} | {statistics.median(off):.2f} | {statistics.median(ratios):.3f} "
            f"(all: {', '.join(f'{r:.3f}' for r in ratios)}) |",
            flush=True,
        )
    store, per_step, merge = check_costs()
    print(f"\nstore check: {1e6 * store:.1f} µs per environment step")
    print(f"training check: {1e6 * per_step:.1f} µs per gradient step (sum of the residual's outputs + reading the values)")
    print(f"merge check: {1e6 * merge:.1f} µs per merge (all residual parameters)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--interval", type=int, default=100, help="boosting interval C (target_update_interval)")
    parser.add_argument("--report-every", type=int, default=20_000)
    parser.add_argument("--net-arch", type=int, nargs="*", default=[64])
    parser.add_argument("--buffer-size", type=int, default=50_000)
    parser.add_argument("--overhead", action="store_true", help="measure check_finite instead of soaking")
    parser.add_argument("--overhead-steps", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    print(machine())
    np.set_printoptions(precision=3)
    if args.overhead:
        overhead(args)
    else:
        soak(args)


if __name__ == "__main__":
    main()
