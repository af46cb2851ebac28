"""
Merge cost with 100,000 transitions in the buffer, and the size of the target at 100 members.

A merge with cached targets adds the new member's outputs for every stored transition (obs and next obs); without
the cache a merge only appends the member. The target's memory is linear in members: compared with the dense
block-diagonal matrices of a literal reading of thesis eq. 4.2.

Usage::

    python benchmarks/merge_cost.py [--transitions 100000] [--hidden 15 50 200] [--depth 1 2]
"""

import argparse
import statistics
import time

from _common import machine

from sb3_bdqn import BDQN


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, default=100_000)
    parser.add_argument("--hidden", type=int, nargs="+", default=[15, 50, 200])
    parser.add_argument("--depth", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--members", type=int, default=100)
    args = parser.parse_args()
    print(machine())
    print(
        "| hidden | depth | merge at ~100 members, cached (ms) | uncached (ms) | target params at "
        f"{args.members} members | target MiB | dense block-diagonal MiB |\n|---|---|---|---|---|---|---|"
    )
    for hidden in args.hidden:
        for depth in args.depth:
            net_arch = [hidden] * depth
            models = {}
            for cache_targets in (True, False):
                model = BDQN(
                    "MlpPolicy",
                    "CartPole-v1",
                    buffer_size=args.transitions,
                    learning_starts=args.transitions,
                    target_update_interval=10**9,
                    cache_targets=cache_targets,
                    policy_kwargs=dict(net_arch=net_arch),
                    seed=0,
                    device="cpu",
                )
                model.learn(args.transitions)  # random actions, no training
                models[cache_targets] = model
            timings = {}
            for cache_targets, model in models.items():
                # one merge at a time up to `members`, median of the last ten
                durations = []
                while model.n_members < args.members:
                    model._boosting.updates = 1
                    start = time.perf_counter()
                    model.merge()
                    durations.append(time.perf_counter() - start)
                timings[cache_targets] = statistics.median(durations[-10:])
            model = models[False]
            ensemble = model.q_net_target.ensemble
            n_params = sum(param.numel() for param in ensemble.parameters())
            n_bytes = sum(param.numel() * param.element_size() for param in ensemble.parameters())
            # eq. 4.2 taken literally: every deeper layer a dense [M*h, M*h] matrix
            dense = n_params + (depth - 1) * ((args.members * hidden) ** 2 - args.members * hidden * hidden)
            print(
                f"| {hidden} | {depth} | {1e3 * timings[True]:.1f} | {1e3 * timings[False]:.2f} | {n_params:,} "
                f"| {n_bytes / 2**20:.2f} | {dense * 4 / 2**20:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
