"""
Cost of BDQN's gradient step and of acting, against the number of merged members.

1. Update time per gradient step (``model.train(1, 128)``, sampling included) at 1, 10, 50, 100 members, hidden
   15 / 50 / 200, one and two hidden layers, with cached targets (default) and without (the thesis' behaviour);
   with the NumPy step (``numpy_update=True``, the default) and, cached, with autograd's step.
2. Acting time per environment step (``model.predict`` of one observation) at the same member counts.

Ratios are measured side by side in one run, in this thread's CPU time (``--wall``: the wall clock). Usage::

    python benchmarks/update_cost.py [--members 1 10 50 100] [--hidden 15 50 200] [--depth 1 2] [--json out.json] [--wall]
"""

import argparse
import json
import statistics
import time
from collections.abc import Callable

from _common import bench, machine
from stable_baselines3 import DQN

from sb3_bdqn import BDQN


def grown_model(
    n_members: int, net_arch: list[int], cache_targets: bool, n_transitions: int = 5000, numpy_update: bool = True
) -> BDQN:
    """A BDQN on CartPole-v1 with ``n_transitions`` random transitions stored and ``n_members`` merged members."""
    model = BDQN(
        "MlpPolicy",
        "CartPole-v1",
        buffer_size=100_000,
        learning_starts=n_transitions,
        batch_size=128,
        train_freq=1,
        target_update_interval=10**9,
        cache_targets=cache_targets,
        numpy_update=numpy_update,
        policy_kwargs=dict(net_arch=net_arch),
        seed=0,
        device="cpu",
    )
    model.learn(n_transitions)  # fills the buffer with random actions, no training
    for _ in range(n_members):
        model.policy.merge()  # members with random (default-initialised) weights: the cost is what matters
    if cache_targets:
        model.target_cache.sync()  # type: ignore[union-attr]
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, nargs="+", default=[1, 10, 50, 100])
    parser.add_argument("--hidden", type=int, nargs="+", default=[15, 50, 200])
    parser.add_argument("--depth", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=3, help="interleaved measurement rounds (medians are reported)")
    parser.add_argument("--json", type=str, default=None, help="also write the results as JSON")
    parser.add_argument("--wall", action="store_true", help="time with the wall clock instead of the thread's CPU time")
    args = parser.parse_args()
    clock = time.perf_counter if args.wall else time.thread_time
    print(machine(), "| clock:", "wall" if args.wall else "thread CPU time")
    rows = []
    for hidden in args.hidden:
        for depth in args.depth:
            net_arch = [hidden] * depth
            # Everything for one architecture is built first, then timed in interleaved rounds
            contenders: dict[tuple[str, int | None], Callable[[], object]] = {}
            for n_members in args.members:
                cached = grown_model(n_members, net_arch, cache_targets=True)
                uncached = grown_model(n_members, net_arch, cache_targets=False)
                autograd = grown_model(n_members, net_arch, cache_targets=True, numpy_update=False)
                obs = cached.get_env().reset()
                contenders[("update_cached_us", n_members)] = lambda m=cached: m.train(1, 128)
                contenders[("update_uncached_us", n_members)] = lambda m=uncached: m.train(1, 128)
                contenders[("update_autograd_us", n_members)] = lambda m=autograd: m.train(1, 128)
                contenders[("act_us", n_members)] = lambda m=cached, o=obs: m.predict(o, deterministic=True)
            dqn = DQN("MlpPolicy", "CartPole-v1", learning_starts=5000, batch_size=128, train_freq=1,
                      policy_kwargs=dict(net_arch=net_arch), seed=0, device="cpu")  # fmt: skip
            dqn.learn(5000)
            dqn_obs = dqn.get_env().reset()
            contenders[("dqn_update_us", None)] = lambda m=dqn: m.train(1, 128)
            contenders[("dqn_act_us", None)] = lambda m=dqn, o=dqn_obs: m.predict(o, deterministic=True)
            timings: dict[tuple[str, int | None], list[float]] = {key: [] for key in contenders}
            for _ in range(args.rounds):
                for key, fn in contenders.items():
                    timings[key].append(1e6 * bench(fn, clock=clock))
            median = {key: statistics.median(values) for key, values in timings.items()}
            for n_members in args.members:
                rows.append(
                    dict(
                        hidden=hidden,
                        depth=depth,
                        members=n_members,
                        **{
                            name: median[(name, n_members)]
                            for name in ("update_cached_us", "update_uncached_us", "update_autograd_us", "act_us")
                        },
                        dqn_update_us=median[("dqn_update_us", None)],
                        dqn_act_us=median[("dqn_act_us", None)],
                    )
                )
    print(
        "| hidden | depth | members | update, cached (us) | update, uncached (us) | update, cached, autograd (us) "
        "| act (us) | SB3 DQN update (us) | SB3 DQN act (us) |\n|---|---|---|---|---|---|---|---|---|"
    )
    for row in rows:
        print(
            f"| {row['hidden']} | {row['depth']} | {row['members']} | {row['update_cached_us']:.0f} "
            f"| {row['update_uncached_us']:.0f} | {row['update_autograd_us']:.0f} | {row['act_us']:.0f} "
            f"| {row['dqn_update_us']:.0f} | {row['dqn_act_us']:.0f} |"
        )
    low, high = min(args.members), max(args.members)
    print(
        f"\nRatios, {high} members / {low} member(s):\n\n"
        "| hidden | depth | update, cached | update, uncached | update, cached, autograd | act |"
    )
    print("|---|---|---|---|---|---|")
    for hidden in args.hidden:
        for depth in args.depth:
            sel = {r["members"]: r for r in rows if r["hidden"] == hidden and r["depth"] == depth}

            def ratio(name: str, sel: dict = sel) -> str:
                return f"{sel[high][name] / sel[low][name]:.2f}"

            print(
                f"| {hidden} | {depth} | {ratio('update_cached_us')} | {ratio('update_uncached_us')} "
                f"| {ratio('update_autograd_us')} | {ratio('act_us')} |"
            )
    if args.json:
        with open(args.json, "w") as file:
            json.dump(dict(machine=machine(), rows=rows), file, indent=1)


if __name__ == "__main__":
    main()
