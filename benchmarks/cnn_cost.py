"""
Cost of BDQN with image observations (``CnnPolicy``: a features extractor per member) against the number of members.

For SB3's ``NatureCNN`` on Atari frames (``[4, 84, 84]``, 6 actions) and MinAtar's network (``MinAtarCNN``) on
MinAtar frames (``[4, 10, 10]``, 3 actions), each with a linear Q head (``net_arch=[]``), at 1, 10, 50, 100 members:

1. acting time per environment step (``model.predict`` of one observation, fused pass of all members), with the same
   sum computed by a Python loop over the members as a reference; ``nature_shared`` is ``NatureCNN`` with
   ``share_features_extractor=True`` (one frozen extractor, the members' Q heads fused);
2. update time per gradient step (``model.train(1, 32)``, sampling included) with cached targets (default) and without;
3. the cost that cached targets move to the merge: adding the new member's outputs to every stored transition, per
   1000 stored observations (a transition has two, s and s').

Times are this thread's CPU time (``time.thread_time``; torch with one thread). One model per extractor is grown
member by member (members with PyTorch's random initialisation: the cost is what
matters; the cache's values are not computed). SB3's DQN with the same network is the reference. Usage::

    python benchmarks/cnn_cost.py [--members 1 10 50 100] [--nets nature minatar] [--json out.json]
"""

import argparse
import json
import statistics
import time
from typing import Any

import numpy as np
import torch as th
from _common import bench as _bench
from _common import machine
from stable_baselines3 import DQN
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.torch_layers import NatureCNN

from sb3_bdqn import BDQN, MinAtarCNN

NETS: dict[str, dict[str, Any]] = {
    "nature": dict(shape=(4, 84, 84), n_actions=6, extractor=NatureCNN),
    "nature_shared": dict(shape=(4, 84, 84), n_actions=6, extractor=NatureCNN, share=True),
    "minatar": dict(shape=(4, 10, 10), n_actions=3, extractor=MinAtarCNN),
}
N_TRANSITIONS = 2000


def bench(fn: Any, repeats: int = 5) -> float:
    """Median thread CPU seconds per call (this machine is shared: wall time would count the others' processes)."""
    return _bench(fn, repeats=repeats, clock=time.thread_time)


class _ImageEnv(FakeImageEnv):
    """SB3's FakeImageEnv with a given channels-first shape and number of actions."""

    def __init__(self, shape: tuple[int, int, int], n_actions: int) -> None:
        super().__init__(
            action_dim=n_actions, screen_height=shape[1], screen_width=shape[2], n_channels=shape[0], discrete=True,
            channel_first=True,
        )  # fmt: skip


def _model(algo: type, net: dict[str, Any]) -> Any:
    model = algo(
        "CnnPolicy",
        _ImageEnv(net["shape"], net["n_actions"]),
        buffer_size=N_TRANSITIONS,
        learning_starts=N_TRANSITIONS,
        batch_size=32,
        train_freq=1,
        target_update_interval=10**9,
        policy_kwargs=dict(
            net_arch=[],
            features_extractor_class=net["extractor"],
            **({"share_features_extractor": True} if net.get("share") and algo is BDQN else {}),
        ),
        seed=0,
        device="cpu",
    )
    model.learn(N_TRANSITIONS)  # fills the buffer with random actions, no training
    return model


def _loop_sum(model: BDQN, obs: np.ndarray) -> th.Tensor:
    """The reference: ``Q^T`` as a Python loop over copies of the members."""
    features = model.q_net.features(th.as_tensor(obs))
    return sum(member(features) for member in model._loop_members)  # type: ignore[attr-defined]


def measure(name: str, net: dict[str, Any], member_counts: list[int], rounds: int) -> list[dict[str, Any]]:
    model = _model(BDQN, net)
    dqn = _model(DQN, net)
    obs = model.get_env().reset()
    cache = model.target_cache
    rows = []
    with th.no_grad():
        dqn_act = statistics.median(1e6 * bench(lambda: dqn.predict(obs, deterministic=True)) for _ in range(rounds))
    dqn_update = statistics.median(1e6 * bench(lambda: dqn.train(1, 32)) for _ in range(rounds))
    for n_members in member_counts:
        while model.n_members < n_members:
            model.policy.merge()
        cache.version = model.q_net_target.ensemble.fingerprint  # values not computed: the cost is what matters
        shared = bool(net.get("share"))
        if not shared:
            model._loop_members = [model.q_net_target.ensemble.member(i) for i in range(n_members)]  # type: ignore[attr-defined]

        def update(cached: bool) -> float:
            model.cache_targets = cached
            try:
                return 1e6 * bench(lambda: model.train(1, 32))
            finally:
                model.cache_targets = True

        with th.no_grad():
            act = [1e6 * bench(lambda: model.predict(obs, deterministic=True)) for _ in range(rounds)]
            loop = [float("nan")] if shared else [1e6 * bench(lambda: _loop_sum(model, obs)) for _ in range(rounds)]
        cached = [update(True) for _ in range(rounds)]
        uncached = [update(False) for _ in range(rounds)]
        merge_pass = 1e3 * bench(
            lambda: cache.apply(model.replay_buffer, model.q_net.residual_forward, model.device, replace=False), repeats=3
        )
        rows.append(
            dict(
                net=name,
                members=n_members,
                act_us=statistics.median(act),
                loop_us=statistics.median(loop),
                update_cached_us=statistics.median(cached),
                update_uncached_us=statistics.median(uncached),
                merge_pass_ms_per_1000_obs=merge_pass * 1000 / (2 * N_TRANSITIONS),
                dqn_act_us=dqn_act,
                dqn_update_us=dqn_update,
                member_mib=model.q_net_target.ensemble.member_nbytes / 2**20,
            )
        )
        print(rows[-1], flush=True)
        model.__dict__.pop("_loop_members", None)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, nargs="+", default=[1, 10, 50, 100])
    parser.add_argument("--nets", nargs="+", default=list(NETS), choices=list(NETS))
    parser.add_argument("--rounds", type=int, default=3, help="repeated measurements (medians are reported)")
    parser.add_argument("--json", type=str, default=None, help="also write the results as JSON")
    args = parser.parse_args()
    print(machine())
    rows = [row for name in args.nets for row in measure(name, NETS[name], args.members, args.rounds)]
    print(
        "\n| network | members | act (ms) | act, Python loop (ms) | update, cached (ms) | update, uncached (ms) "
        "| merge pass (ms / 1000 observations) | SB3 DQN act (ms) | SB3 DQN update (ms) |\n" + "|---" * 9 + "|"
    )
    for row in rows:
        print(
            f"| {row['net']} | {row['members']} | {row['act_us'] / 1e3:.2f} | {row['loop_us'] / 1e3:.2f} "
            f"| {row['update_cached_us'] / 1e3:.2f} | {row['update_uncached_us'] / 1e3:.2f} "
            f"| {row['merge_pass_ms_per_1000_obs']:.1f} | {row['dqn_act_us'] / 1e3:.2f} | {row['dqn_update_us'] / 1e3:.2f} |"
        )
    print("\nRatios to 1 member:\n\n| network | members | act | update, cached | update, uncached |\n|---|---|---|---|---|")
    for name in args.nets:
        sel = {row["members"]: row for row in rows if row["net"] == name}
        low = sel[min(sel)]
        for n_members, row in sel.items():
            ratios = [row[key] / low[key] for key in ("act_us", "update_cached_us", "update_uncached_us")]
            print(f"| {name} | {n_members} | " + " | ".join(f"{ratio:.2f}" for ratio in ratios) + " |")
    if args.json:
        with open(args.json, "w") as file:
            json.dump(dict(machine=machine(), rows=rows), file, indent=1)


if __name__ == "__main__":
    main()
