"""
What each member of a trained BDQN model contributes, and how well it fits the Bellman residual it was fitted to:
the member diagnostics of the classic suite (``docs/benchmark.md``), measured on the final models of
``research/harness/classic_suite.py``.

For a model with members ``m_1 ... m_K`` (``Q^T_k = m_1 + ... + m_k``, ``Q^T_0 = 0``) and the transitions
``(s, a, r, s')`` of 3 greedy episodes of the final model (environment seeds ``seed + 30000`` ...), member ``k``'s row
holds, averaged over those transitions:

- ``contribution``: ``|m_k(s, a)|``, the member's share of the value;
- ``residual``: ``|y_k|`` with ``y_k = r + gamma (1 - terminated) max_a' Q^T_{k-1}(s', a') - Q^T_{k-1}(s, a)``, the
  Bellman residual of the sum before it (what Algorithm 2 fits member ``k`` to, here on the final policy's states;
  the max target also for runs with ``double_q``);
- ``fit_error``: ``|m_k(s, a) / nu - y_k|``, and ``relative_fit_error`` = RMS of ``m_k / nu - y_k`` over RMS of
  ``y_k`` (0: a perfect fit, 1: no better than a zero member), where ``nu`` is the merge's ``shrinkage`` (a merged
  member is ``nu`` times the residual network fitted to ``y_k``; 1 by default).

Member ``K + 1`` is the live residual (fitted since the last merge). Every model, BDQN or DQN, also gets a row with
``member = 0`` holding the Bellman error of its acting network: ``|r + gamma (1 - terminated) max_a' Q(s', a') -
Q(s, a)|`` (``residual``), against which ``contribution`` is ``|Q(s, a)|``.

The states are those the final greedy policy visits, not the replay data each member was fitted on: a member that
fits its own data well can still fit these poorly (the measure of a member's generalisation to the final policy).

    python -m research.harness.classic_members [--out runs/classic] [--data docs/data] [--name classic_suite_members.csv]

writes ``docs/data/classic_suite_members.csv``: a row per model and member (labels as in ``classic_suite_*.csv``:
``bdqn``/``dqn``/``dqn_gs`` for the reporting runs, ``search/NAME`` for the search runs). The corrective study's
models go to ``--name corrective_members.csv`` (labels ``STAGE/ARM``).
"""

import argparse
import json
import os
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from research.harness.classic_suite import model_path

#: Greedy episodes per model, and their environment seeds' offset from the run's seed
N_EPISODES = 3
SEED_OFFSET = 30_000


def transitions(model: Any, env_id: str, seed: int) -> dict[str, np.ndarray]:
    """The transitions of :data:`N_EPISODES` greedy episodes: ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated``."""
    import gymnasium as gym

    env = gym.make(env_id)
    rows: dict[str, list[Any]] = dict(obs=[], action=[], reward=[], next_obs=[], terminated=[])
    for episode in range(N_EPISODES):
        obs, _ = env.reset(seed=seed + SEED_OFFSET + episode)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            next_obs, reward, terminated, truncated, _ = env.step(int(action))
            for key, value in zip(rows, (obs, int(action), float(reward), next_obs, float(terminated)), strict=True):
                rows[key].append(value)
            obs, done = next_obs, terminated or truncated
    env.close()
    return {key: np.asarray(value) for key, value in rows.items()}


def _stats(values: Any, targets: Any) -> dict[str, float]:
    return dict(contribution=float(values.abs().mean()), residual=float(targets.abs().mean()))


def _fit(fitted: Any, targets: Any) -> dict[str, float]:
    error = fitted - targets
    rms_target = float(targets.pow(2).mean().sqrt())
    return dict(
        fit_error=float(error.abs().mean()),
        relative_fit_error=float(error.pow(2).mean().sqrt()) / rms_target if rms_target > 0 else float("nan"),
    )


def member_rows(model: Any, env_id: str, seed: int) -> list[dict[str, Any]]:
    """The rows of one model (see the module docstring)."""
    import torch as th

    data = transitions(model, env_id, seed)
    obs = model.policy.obs_to_tensor(data["obs"])[0]
    next_obs = model.policy.obs_to_tensor(data["next_obs"])[0]
    action = th.as_tensor(data["action"]).long()
    reward = th.as_tensor(data["reward"]).float()
    not_done = 1.0 - th.as_tensor(data["terminated"]).float()
    rows: list[dict[str, Any]] = []
    with th.no_grad():
        q, q_next = model.q_net(obs), model.q_net(next_obs)
        taken = q.gather(1, action[:, None]).squeeze(1)
        bellman = reward + model.gamma * not_done * q_next.max(1).values - taken
        nan = float("nan")
        rows.append(
            dict(
                member=0,
                contribution=float(taken.abs().mean()),
                residual=float(bellman.abs().mean()),
                fit_error=nan,
                relative_fit_error=nan,
            )
        )
        net = model.q_net
        if hasattr(net, "target") and hasattr(net.target, "ensemble"):
            shrinkage = float(getattr(model.policy, "shrinkage", 1.0))
            features, next_features = net.features(obs), net.features(next_obs)
            members = net.target.ensemble.member_outputs(features)  # [K, N, A]
            next_members = net.target.ensemble.member_outputs(next_features)
            live = net.residual(features)[None]
            members = th.cat([members, live])
            total = th.zeros_like(q)
            next_total = th.zeros_like(q_next)
            for index in range(members.shape[0]):
                target = (
                    reward + model.gamma * not_done * next_total.max(1).values - total.gather(1, action[:, None]).squeeze(1)
                )
                member = members[index].gather(1, action[:, None]).squeeze(1)
                # a merged member is nu times the residual network that was fitted to y_k (the live one is not scaled)
                fitted = member / shrinkage if index < next_members.shape[0] else member
                rows.append(dict(member=index + 1, **_stats(member, target), **_fit(fitted, target)))
                total = total + members[index]
                if index < next_members.shape[0]:
                    next_total = next_total + next_members[index]
    n_members = int(getattr(model, "n_members", 0))
    for row in rows:
        row.update(env_id=env_id, seed=seed, n_members=n_members, n_transitions=len(data["reward"]))
    return rows


def collect(out: Path, data: Path, name: str = "classic_suite_members.csv") -> None:
    """
    Every model of ``out`` (folders with ``run.json`` and a model, :func:`~research.harness.classic_suite.model_path`)
    -> the file ``name`` in ``data``; models already in that file are kept as they are, not measured again.
    """
    import pandas as pd
    import torch as th
    from stable_baselines3 import DQN

    from sb3_bdqn import BDQN

    th.set_num_threads(1)
    target = data / name
    previous = pd.read_csv(target) if target.exists() else pd.DataFrame(columns=["arm", "env_id", "seed"])
    done = set(zip(previous.arm, previous.env_id, previous.seed.astype(int), strict=True))
    rows = previous.to_dict("records")
    for path in sorted(out.rglob("run.json")):
        record = json.loads(path.read_text())
        skip = record["arm"].startswith("timing/") or (record["arm"], record["env_id"], int(record["seed"])) in done
        saved = model_path(path.parent)
        if skip or saved is None:
            continue
        cls = DQN if record["algo"] == "dqn" else BDQN
        # files saved before the exploration kind was named exploration_schedule_type hold it under SB3's name of
        # the schedule callable; the greedy policy does not use it
        model = cls.load(saved, device="cpu", custom_objects={"exploration_schedule": None})
        rows.extend(dict(arm=record["arm"], **row) for row in member_rows(model, record["env_id"], int(record["seed"])))
        _write(rows, target)  # after every model: an interrupted collection keeps what it measured
        print(f"{record['arm']:28s} {record['env_id']:16s} s{record['seed']}: {int(record.get('n_members', 0))} members")


def _write(rows: list[dict[str, Any]], target: Path) -> None:
    import pandas as pd

    columns = ["arm", "env_id", "seed", "n_members", "n_transitions", "member"]
    frame = pd.DataFrame(rows)
    frame = frame[columns + [column for column in frame.columns if column not in columns]]
    target.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(target, index=False, float_format="%.4g")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--out", type=Path, default=Path("runs/classic"))
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "docs" / "data")
    parser.add_argument("--name", default="classic_suite_members.csv", help="the file in --data")
    args = parser.parse_args(argv)
    collect(args.out, args.data, args.name)


if __name__ == "__main__":
    main()
