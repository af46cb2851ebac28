"""
BDQN on Lunar Lander beyond the thesis (docs/beyond_the_thesis.md): why the thesis' BDQN failed, and a configuration
that lands.

Protocol: greedy evaluation every ``--eval-every`` environment steps over 5 episodes of at most 500 steps (thesis
section 4.2.4), each evaluation episode from its own seeded environment (``seed + 10000 + i``), unscaled return.
One process per run, ``th.set_num_threads(1)``.

Subcommands:

- ``train CONFIG --seed S --steps N``: one run of a configuration of :data:`CONFIGS`; writes
  ``<out>/<config>-s<seed>.csv`` (one row per evaluation), ``.zip`` (the final model), ``.npz`` (landing states of
  its replay buffer and the training steps at which landings happened). A finished run is not rerun.
- ``contributions CONFIG --seed S``: each merged member's contribution to ``Q`` on landing and on flying states of
  a finished BDQN run (``<out>/<config>-s<seed>-contributions.csv``).
- ``report``: learning curves and the contribution plot (``docs/images/beyond_*.png``) and a Markdown summary
  (``<out>/summary.md``) of every finished run.

Run: ``python experiments/lunar_lander.py train thesis_bdqn --seed 0 --steps 150000 --out runs/lunar``.
"""

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_bdqn import BDQN, BaselineDQN
from sb3_bdqn.envs import LUNAR_LANDER_EVAL_ID, LUNAR_LANDER_ID
from sb3_bdqn.experiments import RunSpec, resolve_hyperparams

REPO = Path(__file__).resolve().parent.parent
EVAL_EPISODES = 5
EVAL_SEED_OFFSET = 10_000
EVAL_MAX_STEPS = 500

# Algorithm 2 as the thesis ran it on Lunar Lander (section 4.2.4, Table 4.1, hyperparams/bdqn.yml's thesis block):
# a default-initialised residual of 50 neurons, a fresh Adam every merge, no clipping, C = 10000
THESIS = dict(policy_kwargs=dict(residual_init="default", reset_optimizer=True, shrinkage=1.0), max_grad_norm=None)

#: label -> (algorithm, Zoo block's environment, training environment, constructor overrides)
CONFIGS: dict[str, tuple[str, str, str, dict[str, Any]]] = {
    # The thesis' failure and its DQN (C = 600), on the thesis' environment (2000-step training episodes)
    "thesis_bdqn": ("bdqn", LUNAR_LANDER_ID, LUNAR_LANDER_ID, THESIS),
    "thesis_dqn": ("dqn_baseline", LUNAR_LANDER_ID, LUNAR_LANDER_ID, {}),
}


def _goal(algo: str, **overrides: Any) -> tuple[str, str, str, dict[str, Any]]:
    return (algo, "LunarLander-v3", "LunarLander-v3", overrides)


#: Training environments of the goal runs, stepped together (one ``predict`` per 4 environment steps: the budget of
#: this 2-core machine shared with other processes); C and the step budget count environment steps of all of them
N_ENVS = 4

# Shared by the goal runs (LunarLander-v3, 1000-step training episodes): RL Zoo's DQN values for Lunar Lander
# (lr 6.3e-4, batch 128, 50k buffer, gamma 0.99, linear exploration to 0.1 over 12%), one hidden layer of 256,
# 2 gradient steps per 4 environment steps (RL Zoo: 4)
_BASE: dict[str, Any] = dict(
    learning_rate=6.3e-4,
    batch_size=128,
    buffer_size=50_000,
    learning_starts=1000,
    gamma=0.99,
    train_freq=1,
    gradient_steps=2,
    exploration_schedule_type="linear",
    exploration_fraction=0.12,
    exploration_final_eps=0.1,
    policy_kwargs=dict(net_arch=[256]),
)


def _with(base: dict[str, Any], policy_kwargs: dict[str, Any] | None = None, **kwargs: Any) -> dict[str, Any]:
    return {**base, **kwargs, "policy_kwargs": {**base["policy_kwargs"], **(policy_kwargs or {})}}


CONFIGS.update(
    {
        # this package's DQN (SB3's DQN with the thesis' options) with RL Zoo's target update interval for Lunar Lander
        "dqn": _goal("dqn_baseline", **_with(_BASE, target_update_interval=250)),
        "bdqn_c2500": _goal("bdqn", **_with(_BASE, target_update_interval=2500)),
        # hyperparams/bdqn.yml's LunarLander-v3 block as it is (bdqn_c2500_g16 since commit 9991e2a; bdqn_c2500_g8
        # from commit 21fbc85, bdqn_c2500 before)
        "bdqn_zoo": _goal("bdqn"),
        # 3-step Bellman residuals: each merge backs values up 3 steps instead of 1
        "bdqn_c2500_n3": _goal("bdqn", **_with(_BASE, target_update_interval=2500, n_steps=3)),
        "dqn_n3": _goal("dqn_baseline", **_with(_BASE, target_update_interval=250, n_steps=3)),
        # as many merges as DQN's target updates (C = 250: 2000 merges), residuals shrinking from 256 to 16 neurons
        "bdqn_c250_geo": _goal(
            "bdqn",
            **_with(_BASE, target_update_interval=250, residual_schedule={"type": "geometric", "factor": 0.99, "min": 16}),
        ),
        # twice the merges of bdqn_c2500 (C = 1250: 400 members of 256): the horizon limit of the thesis' failure
        "bdqn_c1250": _goal("bdqn", **_with(_BASE, target_update_interval=1250)),
        # bdqn_c2500 with the learning rate decayed linearly to 0 over training: later residuals, fitting ever
        # smaller corrections, take ever smaller Adam steps (Adam's step does not shrink with the loss)
        "bdqn_c2500_lin": _goal("bdqn", **_with(_BASE, target_update_interval=2500, learning_rate="lin_6.3e-4")),
        # twice the gradient steps per residual (2500 instead of 1250: 4 per 4 environment steps, RL Zoo's value)
        "bdqn_c2500_g4": _goal("bdqn", **_with(_BASE, target_update_interval=2500, gradient_steps=4)),
        # each residual starts from the hidden layers of the one just merged (its features), output layer zero
        "bdqn_c2500_g4_warm": _goal(
            "bdqn",
            **_with(_BASE, policy_kwargs=dict(residual_init="warm_start"), target_update_interval=2500, gradient_steps=4),
        ),
        # four times the gradient steps per residual of bdqn_c2500 (5000: 8 per 4 environment steps)
        "bdqn_c2500_g8": _goal("bdqn", **_with(_BASE, target_update_interval=2500, gradient_steps=8)),
        # the underfitting finding pushed one step further (commit 9991e2a): 16 gradient steps per 4 environment steps
        # (10,000 per residual), run on the search seed and, chosen beforehand, on the reporting seeds
        "bdqn_c2500_g16": _goal("bdqn", **_with(_BASE, target_update_interval=2500, gradient_steps=16)),
        # the DQN baseline of the reporting seeds: RL Zoo's gradient steps for DQN on Lunar Lander (1 per environment
        # step), the other values as every run here
        "dqn_g4": _goal("dqn_baseline", **_with(_BASE, target_update_interval=250, gradient_steps=4)),
        # tanh members: a ReLU member extrapolates linearly away from the states it was fitted on, and 200 of them
        # add up their extrapolations where the policy goes next; a tanh member's output stays bounded there
        "bdqn_c2500_tanh": _goal(
            "bdqn", **_with(_BASE, policy_kwargs=dict(activation_fn="torch.nn.Tanh"), target_update_interval=2500)
        ),
        # more, smaller members: C = 1000 with residuals shrinking from 256 to 32 neurons (factor 0.99 per merge)
        "bdqn_c1000_geo": _goal(
            "bdqn",
            **_with(_BASE, target_update_interval=1000, residual_schedule={"type": "geometric", "factor": 0.99, "min": 32}),
        ),
    }
)


#: The seed the configurations were chosen on, the seeds they are reported on (never used to choose anything), and the
#: configurations reported on them: the chosen BDQN (the Zoo block, first), the earlier choice bdqn_c2500_g8 and this
#: package's DQN with the same values
SEARCH_SEED = 100
REPORTING_SEEDS = (0, 1, 2, 3, 4)
REPORTED = ("bdqn_c2500_g16", "bdqn_c2500_g8", "dqn_g4")


def _kwargs(config: str) -> tuple[str, str, str, dict[str, Any]]:
    algo, block_env, train_env, overrides = CONFIGS[config]
    block, kwargs, _ = resolve_hyperparams(RunSpec(algo, env_id=block_env, overrides=overrides))
    if not overrides and train_env != LUNAR_LANDER_ID and int(block.get("n_envs", 1)) != N_ENVS:
        raise ValueError(f"{config}: the Zoo block has n_envs={block.get('n_envs')}, the script steps {N_ENVS}")
    return algo, block_env, train_env, kwargs


def _landed(reward: float) -> bool:
    # LunarLander's +100 for coming to rest (the shaping terms of a step are far smaller)
    return reward > 50


class Recorder(BaseCallback):
    """Greedy evaluation every ``eval_every`` steps; the training steps of landings and crashes."""

    def __init__(self, eval_every: int, eval_env: Any, partial_path: Path | None = None, label: str = "") -> None:
        super().__init__()
        self.eval_every = eval_every
        self.eval_env = eval_env
        # the evaluations so far, rewritten after each (so that a run stopped early still shows its curve)
        self.partial_path = partial_path
        self.label = label
        self.rows: list[dict[str, Any]] = []
        self.landings: list[int] = []
        self.start = time.perf_counter()
        self.eval_time = 0.0

    def _on_step(self) -> bool:
        for reward, done in zip(self.locals["rewards"], self.locals["dones"], strict=True):
            if done and _landed(float(reward)):
                self.landings.append(self.num_timesteps)
        if self.num_timesteps // self.eval_every > len(self.rows):
            self.evaluate()
        return True

    def evaluate(self) -> None:
        start = time.perf_counter()
        returns, _ = evaluate_policy(
            self.model, self.eval_env, n_eval_episodes=EVAL_EPISODES, deterministic=True, return_episode_rewards=True
        )
        self.eval_time += time.perf_counter() - start
        scores = np.asarray(returns, dtype=float)
        self.rows.append(
            dict(
                steps=self.num_timesteps,
                score=scores.mean(),
                score_min=scores.min(),
                score_max=scores.max(),
                n_members=getattr(self.model, "n_members", np.nan),
                landings=len(self.landings),
                wall_time_s=time.perf_counter() - self.start,
                train_time_s=time.perf_counter() - self.start - self.eval_time,
            )
        )
        print(json.dumps(self.rows[-1]), flush=True)
        if self.partial_path is not None:
            config, seed = self.label.rsplit("-s", 1)
            rows = pd.DataFrame(self.rows)
            rows.insert(0, "seed", int(seed))
            rows.insert(0, "config", config)
            self.partial_path.parent.mkdir(parents=True, exist_ok=True)
            rows.to_csv(self.partial_path, index=False)


def run_path(out: Path, config: str, seed: int) -> Path:
    return out / f"{config}-s{seed}"


def train(config: str, seed: int, steps: int, eval_every: int, out: Path) -> None:
    path = run_path(out, config, seed)
    if path.with_suffix(".csv").exists():
        print(f"{path}.csv exists: not rerun")
        return
    th.set_num_threads(1)
    algo, _, train_env_id, kwargs = _kwargs(config)
    n_envs = 1 if train_env_id == LUNAR_LANDER_ID else N_ENVS
    env = make_vec_env(train_env_id, n_envs=n_envs, seed=seed)
    eval_env = make_vec_env(
        LUNAR_LANDER_EVAL_ID if train_env_id == LUNAR_LANDER_ID else "LunarLander-v3",
        n_envs=EVAL_EPISODES,
        seed=seed + EVAL_SEED_OFFSET,
        env_kwargs=None if train_env_id == LUNAR_LANDER_ID else dict(max_episode_steps=EVAL_MAX_STEPS),
    )
    model_class = BDQN if algo == "bdqn" else BaselineDQN
    model = model_class(env=env, seed=seed, verbose=0, **kwargs)
    recorder = Recorder(eval_every, eval_env, path.with_name(path.name + "-partial.csv"), path.name)
    model.learn(steps, callback=recorder)
    out.mkdir(parents=True, exist_ok=True)
    model.save(path.with_suffix(".zip"))
    buffer = model.replay_buffer
    size = buffer.size()
    obs = buffer.observations[:size].reshape(-1, buffer.observations.shape[-1])
    # both legs on the ground
    landing = obs[(obs[:, 6] > 0.5) & (obs[:, 7] > 0.5)]
    flying = obs[(obs[:, 6] < 0.5) & (obs[:, 7] < 0.5) & (obs[:, 1] > 0.3)]
    rng = np.random.default_rng(0)
    np.savez_compressed(
        path.with_suffix(".npz"),
        landing=landing[rng.permutation(len(landing))[:2000]],
        flying=flying[rng.permutation(len(flying))[:2000]],
        landings=np.asarray(recorder.landings),
    )
    rows = pd.DataFrame(recorder.rows)
    rows.insert(0, "seed", seed)
    rows.insert(0, "config", config)
    rows.to_csv(path.with_suffix(".csv"), index=False)
    path.with_name(path.name + "-partial.csv").unlink(missing_ok=True)
    final_evaluation(config, seed, out)


#: Bins of "steps before the landing" of the contribution analysis
STEP_BINS = (1, 6, 11, 21, 41, 81, 161, 321, 2001)


def heuristic_trajectories(out: Path, n_episodes: int = 30, seed: int = 0) -> dict[str, np.ndarray]:
    """
    States of landings by Gymnasium's hand-written Lunar Lander controller (``heuristic``), from the thesis'
    environment: every state of ``n_episodes`` episodes that end by coming to rest (+100), with its number of steps
    before the landing and its rewards (cached in ``<out>/heuristic.npz``).
    """
    path = out / "heuristic.npz"
    if path.exists():
        return dict(np.load(path))
    from gymnasium.envs.box2d.lunar_lander import heuristic

    env = gym.make(LUNAR_LANDER_ID)
    states, steps_before, rewards, episode = [], [], [], []
    for index in range(n_episodes):
        obs, _ = env.reset(seed=seed + index)
        trajectory, trajectory_rewards = [], []
        while True:
            trajectory.append(obs)
            obs, reward, terminated, truncated, _ = env.step(heuristic(env.unwrapped, obs))
            trajectory_rewards.append(float(reward))
            if terminated or truncated:
                break
        if terminated and _landed(trajectory_rewards[-1]):
            length = len(trajectory)
            states.append(np.asarray(trajectory, dtype=np.float32))
            steps_before.append(length - np.arange(length))
            rewards.append(np.asarray(trajectory_rewards, dtype=np.float32))
            episode.append(np.full(length, index))
    data = dict(
        states=np.concatenate(states),
        steps_before=np.concatenate(steps_before),
        rewards=np.concatenate(rewards),
        episode=np.concatenate(episode),
    )
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)
    return data


def returns_to_go(data: dict[str, np.ndarray], gamma: float, horizon: int | None = None) -> np.ndarray:
    """
    The heuristic's discounted return from every state to the end of its episode (a lower bound of V*), or over its
    next ``horizon`` rewards only (what ``horizon`` exact Bellman backups from zero would see along its path).
    """
    values = np.zeros(len(data["rewards"]), dtype=np.float64)
    for index in np.unique(data["episode"]):
        rows = np.flatnonzero(data["episode"] == index)
        rewards = data["rewards"][rows].astype(np.float64)
        if horizon is None:
            running = 0.0
            for position in range(len(rows) - 1, -1, -1):
                running = rewards[position] + gamma * running
                values[rows[position]] = running
        else:
            discounts = gamma ** np.arange(horizon)
            for position in range(len(rows)):
                window = rewards[position : position + horizon]
                values[rows[position]] = float(window @ discounts[: len(window)])
    return values


#: Episodes of the final evaluation of a trained model, from environments seeded ``seed + FINAL_SEED_OFFSET + i``
FINAL_EPISODES = 20
#: Episodes of the longer final evaluation (``final CONFIG --seed S --episodes 100``), ``-final100.json``
LONG_FINAL_EPISODES = 100
FINAL_SEED_OFFSET = 20_000


def final_evaluation(config: str, seed: int, out: Path, episodes: int = FINAL_EPISODES) -> dict[str, Any]:
    """
    Greedy score of the final model over ``episodes`` episodes of at most 500 steps, from :data:`FINAL_EPISODES`
    environments not used during training (each runs ``episodes / FINAL_EPISODES`` episodes: a longer evaluation
    extends the 20-episode one), written to ``<out>/<config>-s<seed>-final.json`` (``-final<episodes>.json`` for
    another number of episodes).
    """
    if episodes < 1 or episodes % FINAL_EPISODES:
        raise ValueError(f"episodes must be a positive multiple of {FINAL_EPISODES}, got {episodes}")
    path = run_path(out, config, seed)
    algo, _, train_env_id, _ = CONFIGS[config]
    th.set_num_threads(1)
    model = (BDQN if algo == "bdqn" else BaselineDQN).load(path.with_suffix(".zip"), device="cpu")
    thesis = train_env_id == LUNAR_LANDER_ID
    env = make_vec_env(
        LUNAR_LANDER_EVAL_ID if thesis else "LunarLander-v3",
        n_envs=FINAL_EPISODES,
        seed=seed + FINAL_SEED_OFFSET,
        env_kwargs=None if thesis else dict(max_episode_steps=EVAL_MAX_STEPS),
    )
    returns, lengths = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True)
    result = dict(
        config=config,
        seed=seed,
        mean=float(np.mean(returns)),
        std=float(np.std(returns)),
        solved_episodes=int(np.sum(np.asarray(returns) >= 200)),
        mean_length=float(np.mean(lengths)),
        returns=[float(r) for r in returns],
    )
    suffix = "-final.json" if episodes == FINAL_EPISODES else f"-final{episodes}.json"
    path.with_name(path.name + suffix).write_text(json.dumps(result, indent=1))
    return result


def member_outputs(model: Any, observations: np.ndarray) -> np.ndarray:
    """``[members + 1, batch, actions]``: each merged member's (scaled) output, then the residual's; DQN: its network."""
    with th.no_grad():
        features = th.as_tensor(observations, dtype=th.float32)
        if not isinstance(model, BDQN):
            return model.q_net(features).numpy()[None]
        members = model.q_net_target.ensemble.member_outputs(features).numpy()
        residual = model.policy.residual(features).numpy()[None]
    return np.concatenate([members, residual])


def contributions(config: str, seed: int, out: Path) -> None:
    """
    Test of the thesis' hypothesis (section 5): how much each member contributes to ``Q`` on the states of landings
    (the heuristic's), and how the value of states ``t`` steps before a landing builds up as members are added.
    Writes ``<out>/<config>-s<seed>-contributions.csv``: ``kind="member"`` rows (per member: mean ``|Q_m|`` over
    actions on states at most 10 and at least 100 steps before landing), ``kind="profile"`` rows (per number ``m``
    of members summed and bin of steps before landing: the mean ``max_a`` of the sum of the first ``m``, and the
    heuristic's discounted return there).
    """
    path = run_path(out, config, seed)
    algo = CONFIGS[config][0]
    model = (BDQN if algo == "bdqn" else BaselineDQN).load(path.with_suffix(".zip"), device="cpu")
    data = heuristic_trajectories(out)
    steps_before = data["steps_before"]
    go = returns_to_go(data, model.gamma)
    outputs = member_outputs(model, data["states"])  # [M + 1, N, A]
    near, far = steps_before <= 10, steps_before >= 100
    landings = np.load(path.with_suffix(".npz"))["landings"]
    interval = getattr(model, "target_update_interval", 0)
    rows: list[dict[str, Any]] = []
    for member in range(outputs.shape[0]):
        rows.append(
            dict(
                kind="member",
                member=member + 1,
                landings_seen=int((landings <= (member + 1) * interval).sum()) if interval else len(landings),
                near_abs=float(np.abs(outputs[member][near]).mean()),
                far_abs=float(np.abs(outputs[member][far]).mean()),
                near_max=float(outputs[member][near].max(axis=1).mean()),
                far_max=float(outputs[member][far].max(axis=1).mean()),
            )
        )
    cumulative = np.cumsum(outputs, axis=0)
    n_total = outputs.shape[0]
    counts = sorted({c for c in (1, 2, 4, 8, 16, 32, 64, 128, 256, n_total - 1, n_total) if 1 <= c <= n_total})
    for count in counts:
        values = cumulative[count - 1].max(axis=1)
        horizon_go = returns_to_go(data, model.gamma, horizon=count)
        for low, high in itertools.pairwise(STEP_BINS):
            rows_in = (steps_before >= low) & (steps_before < high)
            if rows_in.any():
                rows.append(
                    dict(
                        kind="profile",
                        member=count,
                        bin_low=low,
                        bin_high=high - 1,
                        value=float(values[rows_in].mean()),
                        return_to_go=float(go[rows_in].mean()),
                        return_over_m_steps=float(horizon_go[rows_in].mean()),
                        n_states=int(rows_in.sum()),
                    )
                )
    pd.DataFrame(rows).to_csv(path.with_name(path.name + "-contributions.csv"), index=False)


def load_runs(out: Path) -> pd.DataFrame:
    """Every run's evaluations (one row per evaluation): finished runs, and the evaluations so far of unfinished ones."""
    paths = [path for path in sorted(out.glob("*-s*.csv")) if not path.name.endswith(("-contributions.csv", "-partial.csv"))]
    paths += [
        path
        for path in sorted(out.glob("*-partial.csv"))
        if not path.with_name(path.name.removesuffix("-partial.csv") + ".csv").exists()
    ]
    frames = [pd.read_csv(path) for path in paths]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def summarize(runs: pd.DataFrame, out: Path, final_window: int = 5) -> pd.DataFrame:
    """Per configuration: seeds, final score (mean over seeds of the last evaluation), each run's mean over its last
    ``final_window`` evaluations, the peak of the mean curve, the final models' scores, wall time."""
    rows = []
    for config, frame in runs.groupby("config", sort=False):
        per_seed = []
        for seed, run in frame.groupby("seed"):
            run = run.sort_values("steps")
            per_seed.append(
                dict(
                    seed=seed,
                    steps=int(run["steps"].iloc[-1]),
                    final=run["score"].iloc[-1],
                    late=run["score"].iloc[-final_window:].mean(),
                    members=run["n_members"].iloc[-1],
                    wall=run["wall_time_s"].iloc[-1],
                )
            )
        everything = pd.DataFrame(per_seed)
        # the statistics are over the runs that reached the configuration's longest budget; the others are named
        table = everything[everything["steps"] == everything["steps"].max()].reset_index(drop=True)
        frame = frame[frame["seed"].isin(table["seed"])]
        finals = [run_path(out, str(config), int(seed)).with_name(f"{config}-s{seed}-final.json") for seed in table["seed"]]
        table["final20"] = [json.loads(f.read_text())["mean"] if f.exists() else np.nan for f in finals]
        longer = [f.with_name(f.name.replace("-final.json", f"-final{LONG_FINAL_EPISODES}.json")) for f in finals]
        table["final_long"] = [json.loads(f.read_text())["mean"] if f.exists() else np.nan for f in longer]
        rows.append(
            dict(
                config=config,
                # a run stopped early: its seed with the steps it reached
                seeds=" ".join(
                    str(seed) if steps == table["steps"].max() else f"(stopped: {seed} at {steps // 1000}k)"
                    for seed, steps in zip(everything["seed"], everything["steps"], strict=True)
                ),
                steps=int(table["steps"].max()),
                final_mean=table["final"].mean(),
                final_min=table["final"].min(),
                final_max=table["final"].max(),
                late_mean=table["late"].mean(),
                late_min=table["late"].min(),
                final20_mean=table["final20"].mean(),
                final20_min=table["final20"].min(),
                final_long_mean=table["final_long"].mean(),
                final_long_min=table["final_long"].min(),
                curve_peak=frame.groupby("steps")["score"].mean().max(),
                curve_peak_steps=int(frame.groupby("steps")["score"].mean().idxmax()),
                members=table["members"].mean(),
                wall_s=table["wall"].mean(),
            )
        )
    return pd.DataFrame(rows)


def plot_curves(runs: pd.DataFrame, configs: list[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    styles = ("-", "--", ":", "-.")
    for index, config in enumerate(configs):
        frame = runs[runs["config"] == config]
        color = f"C{index}"
        # every run: few seeds per configuration, and some runs were stopped early
        for position, (seed, run) in enumerate(frame.groupby("seed")):
            run = run.sort_values("steps")
            style = styles[position % len(styles)]
            ax.plot(run["steps"], run["score"], style, color=color, lw=1.2, label=f"{config}, seed {seed}")
    ax.axhline(200, color="black", lw=0.8, ls="--")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy score (5 episodes, 500 steps)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_goal(runs: pd.DataFrame, configs: list[str], seeds: list[int], path: Path) -> None:
    """Learning curves on the reporting seeds: per configuration the mean over ``seeds``, the band between the lowest
    and the highest seed, and each seed thinly."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for index, config in enumerate(configs):
        frame = runs[(runs["config"] == config) & runs["seed"].isin(seeds)]
        if frame.empty:
            continue
        curves = frame.pivot_table(index="steps", columns="seed", values="score")
        color = f"C{index}"
        for seed in curves.columns:
            ax.plot(curves.index, curves[seed], color=color, lw=0.5, alpha=0.35)
        ax.fill_between(curves.index, curves.min(axis=1), curves.max(axis=1), color=color, alpha=0.12, lw=0)
        label = f"{config}: mean of seeds {' '.join(str(seed) for seed in curves.columns)}"
        ax.plot(curves.index, curves.mean(axis=1), color=color, lw=2.0, label=label)
    ax.axhline(200, color="black", lw=0.8, ls="--")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy score (5 episodes, 500 steps)")
    ax.set_title("LunarLander-v3, reporting seeds (band: lowest to highest seed)")
    ax.legend(fontsize=8, loc="lower right")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_contributions(out: Path, config: str, seed: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame = pd.read_csv(run_path(out, config, seed).with_name(f"{config}-s{seed}-contributions.csv"))
    members, profile = frame[frame["kind"] == "member"], frame[frame["kind"] == "profile"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ax = axes[0]
    for count, part in profile.groupby("member"):
        centers = np.sqrt(part["bin_low"] * part["bin_high"])
        label = "residual included" if count == members["member"].max() and len(members) > 1 else f"first {count}"
        line = ax.plot(centers, part["value"], marker=".", label=label)[0]
        if "return_over_m_steps" in part and len(members) > 1 and count < members["member"].max():
            ax.plot(centers, part["return_over_m_steps"], ls=":", color=line.get_color())
    reference = profile[profile["member"] == profile["member"].max()]
    ax.plot(
        np.sqrt(reference["bin_low"] * reference["bin_high"]),
        reference["return_to_go"],
        "k--",
        label="heuristic's discounted return (dotted: over its next m rewards)",
    )
    ax.set_xscale("log")
    ax.set_xlabel("steps before the landing (heuristic controller's episodes)")
    ax.set_ylabel("max_a of the sum of the first m members")
    ax.set_title("value along landing trajectories")
    ax.legend(fontsize=7)
    ax = axes[1]
    if len(members) > 1:
        ax.plot(members["member"], members["near_abs"], marker=".", label="<= 10 steps before landing")
        ax.plot(members["member"], members["far_abs"], marker=".", label=">= 100 steps before landing")
        first = members[members["landings_seen"] > 0]["member"].min()
        if not np.isnan(first):
            ax.axvline(first - 0.5, color="grey", lw=0.8, ls=":", label="first member trained after a landing")
        ax.set_yscale("log")
        ax.set_xlabel("member in merge order (the last: the residual)")
        ax.set_ylabel("mean |Q_m(s, a)|")
        ax.set_title("size of each member's output")
        ax.legend(fontsize=7)
    fig.suptitle(f"{config}, seed {seed}", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def summary_table(summary: pd.DataFrame) -> list[str]:
    """:return: The Markdown lines of a :func:`summarize` table"""
    header = (
        "| config | seeds | steps | last evaluation: mean [min, max] | last 5 evaluations: mean (lowest seed) | "
        "peak of the seed mean (steps) | final model, 20 episodes: mean (lowest seed) | "
        "final model, 100 episodes: mean (lowest seed) | members | wall s |"
    )
    lines = [header, "|" + "---|" * 10]

    def number(value: float) -> str:
        return "n/a" if np.isnan(value) else f"{value:.0f}"

    for r in summary.itertuples():
        lines.append(
            f"| {r.config} | {r.seeds} | {r.steps} | {r.final_mean:.0f} [{r.final_min:.0f}, {r.final_max:.0f}] | "
            f"{r.late_mean:.0f} ({r.late_min:.0f}) | {r.curve_peak:.0f} ({r.curve_peak_steps}) | "
            f"{number(r.final20_mean)} ({number(r.final20_min)}) | {number(r.final_long_mean)} ({number(r.final_long_min)}) | "
            f"{number(r.members)} | {r.wall_s:.0f} |"
        )
    return lines


def report(out: Path, publish: bool) -> None:
    runs = load_runs(out)
    # The search seed's runs and the others (the reporting seeds') in tables of their own: a configuration run on
    # both is never averaged over the seed it was chosen on
    is_search = runs["seed"] == SEARCH_SEED if not runs.empty else pd.Series(dtype=bool)
    search_runs, other_runs = runs[is_search], runs[~is_search]
    lines = []
    for title, part in ((f"## Search seed ({SEARCH_SEED})", search_runs), ("## Other seeds", other_runs)):
        if not part.empty:
            lines += [title, "", *summary_table(summarize(part, out)), ""]
    (out / "summary.md").write_text("\n".join(lines))
    print("\n".join(lines))
    images = (REPO / "docs" / "images") if publish else out
    images.mkdir(parents=True, exist_ok=True)
    present = set(runs["config"]) if not runs.empty else set()
    thesis = [c for c in ("thesis_bdqn", "thesis_dqn") if c in present]
    if thesis:
        plot_curves(runs, thesis, images / "beyond_thesis_failure.png", "thesis settings (section 4.2.4)")
    search = [c for c in CONFIGS if not c.startswith("thesis") and c in set(search_runs["config"])]
    if search:
        plot_curves(search_runs, search, images / "beyond_lunar_search.png", f"LunarLander-v3, search seed {SEARCH_SEED}")
    reporting = [c for c in REPORTED if c in present]
    if reporting:
        plot_goal(runs, reporting, list(REPORTING_SEEDS), images / "beyond_lunar_lander.png")
    for config, seed in ((c, s) for c in CONFIGS for s in range(200)):
        if run_path(out, config, seed).with_name(f"{config}-s{seed}-contributions.csv").exists():
            plot_contributions(out, config, seed, images / f"beyond_contributions_{config}_s{seed}.png")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=("train", "final", "contributions", "report"))
    parser.add_argument("config", nargs="?", choices=tuple(CONFIGS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=500_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=FINAL_EPISODES, help="episodes of the final evaluation (final)")
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "lunar")
    parser.add_argument("--publish", action="store_true", help="write the figures to docs/images/")
    args = parser.parse_args(argv)
    if args.command == "train":
        train(args.config, args.seed, args.steps, args.eval_every, args.out)
    elif args.command == "final":
        print(final_evaluation(args.config, args.seed, args.out, args.episodes))
    elif args.command == "contributions":
        contributions(args.config, args.seed, args.out)
    else:
        report(args.out, args.publish)


if __name__ == "__main__":
    main(sys.argv[1:])
