"""
BDQN on Lunar Lander beyond the thesis (``python -m research lunar-lander-search``, reported on the documentation's
"Beyond the thesis" page): why the thesis' BDQN failed, and a configuration that lands.

Protocol: greedy evaluation every 10,000 environment steps over 5 episodes of at most 500 steps (thesis section
4.2.4), each evaluation episode from its own seeded environment (``seed + 10000 + i``), unscaled return; the final
model scored over 20 and over 100 new episodes of at most 500 steps (20 environments seeded ``seed + 20000 + i``, so
the 100 episodes extend the 20). One torch thread per run. The configurations (:data:`CONFIGS`) run in five parts
(:data:`RUNS`): the thesis' settings on seed 0 (150,000 steps), the first search and the second search on the search
seed (:data:`SEARCH_SEED`), the reported configurations (:data:`REPORTED`) on the reporting seeds 0-4 (500,000 steps
each), and the chosen BDQN with both DQNs on the held-out seeds 5-9 (:data:`HELD_OUT_SEEDS`). ``bdqn_c2500_g16`` was
run on the reporting seeds after ``bdqn_c2500_g8`` had fallen short there (:data:`CHOSEN`), so only the held-out
seeds chose nothing. The settings are the study file ``research/studies/lunar_lander_search.yml`` (:data:`STUDY`):
the configurations with the reason for each, the parts' runs (their seeds a list or a role: ``search``,
``held_out``, ``report``), the seeds and what was chosen on them, the protocol and how the settings came about
(``history``); this module holds the code.

The report: ``summary.md`` (one table per part, so that a configuration run on the search seed and on the reporting
seeds is never averaged over both; the thesis run's evaluations and training landings; the depth of the values along
landing trajectories), ``summary.csv``, the figures (learning curves per part, each member's contribution to ``Q`` on
the states of landings for the runs of the thesis and of the searches: :func:`contributions`) and the contributions'
tables (``contributions/<run_id>.csv``); the per-run data files ``data.csv`` (one row per run and evaluation:
part, ``arm`` (the configuration), seed, steps, score, members, training landings so far, wall time) and ``final.csv``
(one row per run, final evaluation and episode); and each run's own files in ``per_run/`` (:func:`write_run_files`),
which ``--publish`` copies into the documentation's ``data/lunar_lander_search/``, also for a subset of the runs
(``--only``): the runs of the page add up there, whenever each was made.
"""

import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd

from sb3_bdqn.envs import LUNAR_LANDER_ID
from research.harness.data import write_data
from research.harness.execution import load_episodes, load_final_evaluations, load_model
from research.report.plots import pyplot
from research.harness.runner import Choice, Context, RunSpec, seed_text
from research.harness.study_file import read_study, study_experiment, study_path

#: The study's settings (``research/studies/lunar_lander_search.yml``, :mod:`~research.harness.study_file`)
STUDY_FILE = study_path("lunar-lander-search")
#: The study file's contents, checked (:func:`~research.harness.study_file.read_study`)
STUDY: dict[str, Any] = read_study(STUDY_FILE)
_PROTOCOL: dict[str, Any] = STUDY["protocol"]

#: The environment of the runs beyond the thesis' settings (1000-step training episodes, 4 stepped together)
GOAL_ENV_ID = "LunarLander-v3"
#: Steps of an evaluation episode (thesis section 4.2.4)
EVAL_MAX_STEPS: int = _PROTOCOL["eval_max_steps"]
#: Training environments of the goal runs, stepped together (the thesis run: one)
GOAL_N_ENVS: int = _PROTOCOL["n_envs"]

#: label -> (algorithm, environment of the Zoo block and of training, constructor overrides): the study file's arms,
#: each with the reason it was run (``why``)
CONFIGS: dict[str, tuple[str, str, dict[str, Any]]] = {
    label: (arm["algo"], arm["env_id"], dict(arm["overrides"])) for label, arm in STUDY["arms"].items()
}

#: The seed the configurations were chosen on
SEARCH_SEED: int = STUDY["seeds"]["search"][0]
#: Seeds that chose nothing: the chosen BDQN and both DQNs are reported on them as well
HELD_OUT_SEEDS: tuple[int, ...] = tuple(STUDY["seeds"]["held_out"])
#: The choice of bdqn_c2500_g16 and the seeds it was made on (the study file's ``seeds.chosen``)
CHOSEN = Choice(
    STUDY["seeds"]["chosen"][0]["chose"],
    STUDY["seeds"]["chosen"][0]["study"],
    STUDY["seeds"]["chosen"][0]["env_id"],
    tuple(STUDY["seeds"]["chosen"][0]["seeds"]),
)
#: The seed roles a run of a profile may name instead of a list of seeds (``report``: the profile's reporting seeds)
SEED_ROLES: dict[str, tuple[int, ...] | None] = dict(search=(SEARCH_SEED,), held_out=HELD_OUT_SEEDS, report=None)


def _settings(settings: dict[str, Any], study: dict[str, Any]) -> dict[str, Any]:
    """A profile's settings with its runs' seeds resolved: ``(part, config, seeds, steps)``, seeds ``None``: reporting."""
    runs = []
    for run in settings["runs"]:
        part, config, seeds, steps = run
        if config not in CONFIGS:
            raise ValueError(f"{STUDY_FILE}: profiles: run {list(run)}: no configuration {config!r} ({', '.join(CONFIGS)})")
        if isinstance(seeds, str):
            if seeds not in SEED_ROLES:
                raise ValueError(
                    f"{STUDY_FILE}: profiles: run {list(run)}: seeds {seeds!r} is none of {', '.join(SEED_ROLES)}"
                )
            seeds = SEED_ROLES[seeds]
        runs.append((part, config, seeds, steps))
    return {**settings, "runs": tuple(runs)}


def _configs_of(part: str) -> tuple[str, ...]:
    """The configurations of a part of the full profile, in its order."""
    return tuple(dict.fromkeys(config for name, config, _, _ in RUNS if name == part))


# The parts of the full profile: (part, config, seeds, steps); seeds None: the reporting seeds
RUNS: tuple[tuple[str, str, tuple[int, ...] | None, int], ...] = _settings(dict(STUDY["profiles"]["full"]), STUDY)["runs"]
#: The configurations reported on the reporting seeds: the chosen BDQN (first), the earlier choice bdqn_c2500_g8,
#: this package's DQN with the same values and RL Zoo's gradient steps, and the same DQN at the chosen BDQN's gradient
#: steps. bdqn_c2500_g16 was run on them after bdqn_c2500_g8 fell short there, so they served its choice too
REPORTED = _configs_of("reporting")
#: The configurations run on :data:`HELD_OUT_SEEDS`
HELD_OUT = _configs_of("held-out")
#: The second search on the search seed, one change at a time against ``bdqn_c2500``
SEARCH = _configs_of("search")
#: The parts whose runs get the contribution analysis (:func:`contributions`)
CONTRIBUTION_PARTS: tuple[str, ...] = tuple(_PROTOCOL["contribution_parts"])


def config_spec(config: str, seed: int, steps: int, settings: dict[str, Any]) -> RunSpec:
    """
    A run of a configuration: evaluations every ``settings["eval_every"]`` steps on the evaluation environment
    (the thesis' 500-step variant, or ``LunarLander-v3`` with 500-step episodes), the final evaluations, the model
    saved.

    :param config: A key of :data:`CONFIGS`
    :param seed: Seed
    :param steps: Environment steps (of all training environments together)
    :param settings: The profile's settings (``eval_every``, ``final_eval_episodes``; a smoke profile's
        ``overrides``, ``env_kwargs`` and ``eval_env_kwargs`` on top of the configuration's)
    :return: The run
    """
    algo, env_id, overrides = CONFIGS[config]
    thesis = env_id == LUNAR_LANDER_ID
    return RunSpec(
        algo,
        seed=seed,
        overrides={**overrides, **settings.get("overrides", {})},
        variant=config,
        env_id=env_id,
        eval_env_id=_PROTOCOL["thesis_eval_env_id"] if thesis else None,
        eval_env_kwargs={**({} if thesis else dict(max_episode_steps=EVAL_MAX_STEPS)), **settings.get("eval_env_kwargs", {})},
        env_kwargs=settings.get("env_kwargs", {}),
        n_eval_episodes=_PROTOCOL["eval_episodes"],
        eval_every=settings["eval_every"],
        max_steps=steps,
        final_eval_episodes=tuple(settings["final_eval_episodes"]),
        save_model=True,
        n_envs=None if thesis else GOAL_N_ENVS,
    )


def _parts(settings: dict[str, Any], seeds: Sequence[int]) -> list[tuple[str, RunSpec]]:
    return [
        (part, config_spec(config, seed, steps, settings))
        for part, config, part_seeds, steps in settings["runs"]
        for seed in (seeds if part_seeds is None else part_seeds)
    ]


def _build(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    return [spec for _, spec in _parts(settings, seeds)]


def part_of(spec: RunSpec, settings: dict[str, Any]) -> str:
    """
    The part of a run: the first part that names its configuration, steps and seed, else one that runs its
    configuration on the reporting seeds (a reporting seed equal to the search seed is the search's run).
    """
    candidates = [
        (part, seeds) for part, config, seeds, steps in settings["runs"] if (config, steps) == (spec.variant, spec.max_steps)
    ]
    for part, seeds in candidates:
        if seeds is not None and spec.seed in seeds:
            return part
    for part, seeds in candidates:
        if seeds is None:
            return part
    raise ValueError(f"{spec.variant!r} with seed {spec.seed} is not a run of the Lunar Lander search")


# ------------------------------------------------------------------------------------------------- contributions

#: Bins of "steps before the landing" of the contribution analysis
STEP_BINS = (1, 6, 11, 21, 41, 81, 161, 321, 2001)


def landed(last_reward: float) -> bool:
    """Whether an episode ended by coming to rest: LunarLander's +100 (the shaping terms of a step are far smaller)."""
    return last_reward > 50


def heuristic_trajectories(path: Path, n_episodes: int = 30, seed: int = 0) -> dict[str, np.ndarray]:
    """
    States of landings by Gymnasium's hand-written Lunar Lander controller (``heuristic``), from the thesis'
    environment: every state of the ``n_episodes`` episodes that end by coming to rest (+100), with its number of
    steps before the landing and its rewards (cached in ``path``).

    :param path: The cache (``.npz``)
    :param n_episodes: Episodes of the controller, seeded ``seed + i``
    :param seed: Seed of the first
    :return: ``states [N, 8]``, ``steps_before [N]``, ``rewards [N]``, ``episode [N]``
    """
    if path.exists():
        with np.load(path) as data:
            return dict(data)
    import gymnasium as gym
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
        if terminated and landed(trajectory_rewards[-1]):
            length = len(trajectory)
            states.append(np.asarray(trajectory, dtype=np.float32))
            steps_before.append(length - np.arange(length))
            rewards.append(np.asarray(trajectory_rewards, dtype=np.float32))
            episode.append(np.full(length, index))
    env.close()
    data = dict(
        states=np.concatenate(states),
        steps_before=np.concatenate(steps_before),
        rewards=np.concatenate(rewards),
        episode=np.concatenate(episode),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)
    return data


def returns_to_go(data: dict[str, np.ndarray], gamma: float, horizon: int | None = None) -> np.ndarray:
    """
    The heuristic's discounted return from every state to the end of its episode (a lower bound of V*), or over its
    next ``horizon`` rewards only (what ``horizon`` exact Bellman backups from zero would see along its path).

    :param data: :func:`heuristic_trajectories`
    :param gamma: Discount factor
    :param horizon: Rewards summed (``None``: all to the end of the episode)
    :return: ``[N]``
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


def member_outputs(model: Any, observations: np.ndarray) -> np.ndarray:
    """``[members + 1, batch, actions]``: each merged member's (scaled) output, then the residual's; DQN: its network."""
    import torch as th

    from sb3_bdqn import BDQN, FusedEnsemble

    with th.no_grad():
        features = th.as_tensor(observations, dtype=th.float32)
        if not isinstance(model, BDQN):
            return model.q_net(features).numpy()[None]
        members = cast(FusedEnsemble, model.q_net_target.ensemble).member_outputs(features).numpy()
        residual = model.policy.residual(features).numpy()[None]
    return np.concatenate([members, residual])


def contributions(model: Any, landings: np.ndarray, data: dict[str, np.ndarray]) -> pd.DataFrame:
    """
    Test of the thesis' hypothesis (section 5): how much each member contributes to ``Q`` on the states of landings
    (the heuristic's), and how the value of states ``t`` steps before a landing builds up as members are added.

    :param model: A trained model (:func:`~research.harness.execution.load_model`)
    :param landings: The training steps at which its training episodes landed
    :param data: :func:`heuristic_trajectories`
    :return: ``kind="member"`` rows (per member: mean ``|Q_m|`` over actions on states at most 10 and at least 100
        steps before landing, the landings seen before it was merged), ``kind="profile"`` rows (per number ``m`` of
        members summed and bin of steps before landing: the mean ``max_a`` of the sum of the first ``m``, the
        heuristic's discounted return there and its return over its next ``m`` rewards)
    """
    steps_before = data["steps_before"]
    go = returns_to_go(data, model.gamma)
    outputs = member_outputs(model, data["states"])  # [M + 1, N, A]
    near, far = steps_before <= 10, steps_before >= 100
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
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------------------- report


def summarize(runs: pd.DataFrame, finals: dict[tuple[str, int], dict[int, float]], final_window: int = 5) -> pd.DataFrame:
    """
    Per configuration: seeds, final score (mean over seeds of the last evaluation), each run's mean over its last
    ``final_window`` evaluations, the peak of the mean curve, the final models' scores, members, wall time.

    :param runs: One row per evaluation (``config``, ``seed``, ``steps``, ``score``, ``n_members``, ``wall_time_s``)
    :param finals: ``(config, seed) -> {episodes: mean return}`` of the final evaluations
    :param final_window: Evaluations of the late mean
    :return: One row per configuration
    """
    rows = []
    for config, frame in runs.groupby("config", sort=False):
        per_seed = []
        for seed, run in frame.groupby("seed"):
            run = run.sort_values("steps")
            final = finals.get((str(config), int(seed)), {})
            episodes = sorted(final)
            per_seed.append(
                dict(
                    seed=int(seed),
                    steps=int(run["steps"].iloc[-1]),
                    final=run["score"].iloc[-1],
                    late=run["score"].iloc[-final_window:].mean(),
                    members=run["n_members"].iloc[-1],
                    wall=run["wall_time_s"].iloc[-1],
                    final_short=final[episodes[0]] if episodes else math.nan,
                    final_long=final[episodes[-1]] if len(episodes) > 1 else math.nan,
                )
            )
        table = pd.DataFrame(per_seed)
        curve = frame.groupby("steps")["score"].mean()
        rows.append(
            dict(
                config=config,
                seeds=" ".join(str(seed) for seed in table["seed"]),
                steps=int(table["steps"].max()),
                final_mean=table["final"].mean(),
                final_min=table["final"].min(),
                final_max=table["final"].max(),
                late_mean=table["late"].mean(),
                late_min=table["late"].min(),
                final20_mean=table["final_short"].mean(),
                final20_min=table["final_short"].min(),
                final_long_mean=table["final_long"].mean(),
                final_long_min=table["final_long"].min(),
                curve_peak=curve.max(),
                curve_peak_steps=int(curve.idxmax()),
                members=table["members"].mean(),
                wall_s=table["wall"].mean(),
            )
        )
    return pd.DataFrame(rows)


def summary_table(summary: pd.DataFrame, episodes: Sequence[int] = (20, 100)) -> list[str]:
    """
    :param summary: :func:`summarize`
    :param episodes: The final evaluations' episodes (the short one and the long one)
    :return: The Markdown lines of a :func:`summarize` table
    """
    header = (
        "| config | seeds | steps | last evaluation: mean [min, max] | last 5 evaluations: mean (lowest seed) | "
        f"peak of the seed mean (steps) | final model, {episodes[0]} episodes: mean (lowest seed) | "
        f"final model, {episodes[-1]} episodes: mean (lowest seed) | members | wall s |"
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


def plot_curves(runs: pd.DataFrame, configs: list[str], path: Path, title: str) -> None:
    """Every run's learning curve (few seeds per configuration)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    styles = ("-", "--", ":", "-.")
    for index, config in enumerate(configs):
        frame = runs[runs["config"] == config]
        for position, (seed, run) in enumerate(frame.groupby("seed")):
            run = run.sort_values("steps")
            style = styles[position % len(styles)]
            ax.plot(run["steps"], run["score"], style, color=f"C{index}", lw=1.2, label=f"{config}, seed {seed}")
    ax.axhline(200, color="black", lw=0.8, ls="--")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy score (5 episodes, 500 steps)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_goal(
    runs: pd.DataFrame,
    configs: Sequence[str],
    path: Path,
    title: str = "LunarLander-v3, reporting seeds (band: lowest to highest seed)",
) -> None:
    """Learning curves on the reporting seeds: per configuration the mean over the seeds, the band between the lowest
    and the highest seed, and each seed thinly."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for index, config in enumerate(configs):
        frame = runs[runs["config"] == config]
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
    ax.set_title(title)
    ax.legend(fontsize=8, loc="lower right")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_contributions(frame: pd.DataFrame, title: str, path: Path) -> None:
    """The value along landing trajectories per number of members summed, and the size of each member's output."""
    plt = pyplot()
    members, profile = frame[frame["kind"] == "member"], frame[frame["kind"] == "profile"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ax = axes[0]
    for count, part in profile.groupby("member"):
        centers = np.sqrt(part["bin_low"] * part["bin_high"])
        label = "residual included" if count == members["member"].max() and len(members) > 1 else f"first {count}"
        line = ax.plot(centers, part["value"], marker=".", label=label)[0]
        if len(members) > 1 and count < members["member"].max():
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
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _evaluations(rows: pd.DataFrame, context: Context, parts: dict[str, str]) -> pd.DataFrame:
    """The rows as the report reads them: one per evaluation, with its part and the training landings so far."""
    runs_root = context.out.parent
    frames = []
    for spec in {spec.run_id: spec for spec in context.specs}.values():
        run = rows[rows["run_id"] == spec.run_id].sort_values("steps")
        episodes = load_episodes(runs_root, spec)
        landing_steps = np.sort(episodes["steps"][[landed(r) for r in episodes["last_reward"]]].to_numpy())
        frames.append(
            pd.DataFrame(
                dict(
                    part=parts[spec.run_id],
                    config=spec.variant,
                    seed=spec.seed,
                    steps=run["steps"].to_numpy(),
                    score=run["score"].to_numpy(),
                    score_min=run["score_min"].to_numpy(),
                    score_max=run["score_max"].to_numpy(),
                    n_members=run["n_members"].to_numpy(),
                    landings=np.searchsorted(landing_steps, run["steps"].to_numpy(), side="right"),
                    wall_time_s=run["wall_time_s"].to_numpy(),
                    train_time_s=run["train_time_s"].to_numpy(),
                )
            )
        )
    return pd.concat(frames, ignore_index=True)


#: The folder of the experiment's folder that holds each run's own files (:func:`write_run_files`)
RUN_FILES = "per_run"


def run_file_names(config: str, seed: int, final_eval_episodes: Sequence[int]) -> tuple[str, list[str]]:
    """
    The names of a run's own files: its evaluations, and one file per final evaluation (the first
    ``{config}-s{seed}-final.json``, the others ``{config}-s{seed}-final{n}.json``).

    :param config: The configuration
    :param seed: The seed
    :param final_eval_episodes: The episodes of its final evaluations
    :return: The evaluations' file name and the final evaluations' file names, in the order of ``final_eval_episodes``
    """
    stem = f"{config}-s{seed}"
    finals = [f"{stem}-final.json" if i == 0 else f"{stem}-final{n}.json" for i, n in enumerate(final_eval_episodes)]
    return f"{stem}.csv", finals


def write_run_files(run: pd.DataFrame, finals: dict[int, dict[str, np.ndarray]], folder: Path) -> list[Path]:
    """
    Write one run's own files: its evaluations (the report's columns but ``part``: configuration, seed,
    steps, score, lowest and highest episode, members, training landings so far, wall and training time) and, per final
    evaluation, the configuration, seed, mean, standard deviation, episodes of 200 or more, mean length, and the
    episodes' returns and lengths.

    :param run: The run's rows of the report (one per evaluation, with ``part``, ``config`` and ``seed``)
    :param finals: Its final evaluations (:func:`~research.harness.execution.load_final_evaluations`)
    :param folder: Where the files go
    :return: The files written
    """
    config, seed = str(run["config"].iloc[0]), int(run["seed"].iloc[0])
    csv_name, json_names = run_file_names(config, seed, sorted(finals))
    folder.mkdir(parents=True, exist_ok=True)
    written = [folder / csv_name]
    run.drop(columns="part").to_csv(written[0], index=False)
    for name, n in zip(json_names, sorted(finals), strict=True):
        returns, lengths = np.asarray(finals[n]["returns"], dtype=float), np.asarray(finals[n]["lengths"], dtype=int)
        record = dict(
            config=config,
            seed=seed,
            mean=float(returns.mean()),
            std=float(returns.std()),
            solved_episodes=int((returns >= 200).sum()),
            mean_length=float(lengths.mean()),
            returns=[float(r) for r in returns],
            lengths=[int(n) for n in lengths],
        )
        (folder / name).write_text(json.dumps(record, indent=1) + "\n")
        written.append(folder / name)
    return written


def _contribution_tables(context: Context, parts: dict[str, str]) -> dict[tuple[str, int], pd.DataFrame]:
    """The contributions of the runs of :data:`CONTRIBUTION_PARTS`, cached per run in ``contributions/``."""
    runs_root, n_episodes = context.out.parent, context.settings["heuristic_episodes"]
    data = heuristic_trajectories(context.out / f"heuristic{n_episodes}.npz", n_episodes=n_episodes)
    tables = {}
    for spec in {spec.run_id: spec for spec in context.specs}.values():
        if parts[spec.run_id] not in CONTRIBUTION_PARTS:
            continue
        path = context.out / "contributions" / f"{spec.run_id}.csv"
        model_path = runs_root / "runs" / f"{spec.run_id}.zip"
        if not path.exists() or path.stat().st_mtime < model_path.stat().st_mtime:
            episodes = load_episodes(runs_root, spec)
            landings = episodes["steps"][[landed(r) for r in episodes["last_reward"]]].to_numpy()
            path.parent.mkdir(parents=True, exist_ok=True)
            contributions(load_model(runs_root, spec), landings, data).to_csv(path, index=False)
        tables[spec.variant, spec.seed] = pd.read_csv(path)
    return tables


def _depth_table(tables: dict[tuple[str, int], pd.DataFrame]) -> list[str]:
    """The value of the heuristic's states 81-160 and 161-320 steps before a landing, all members summed."""
    lines = ["| model | members (and the residual) | value 81-160 steps before | 161-320 steps before |", "|---|---|---|---|"]
    for (config, seed), frame in tables.items():
        profile = frame[(frame["kind"] == "profile") & (frame["member"] == frame["member"].max())].set_index("bin_low")
        values = [f"{profile.loc[low, 'value']:.0f}" if low in profile.index else "n/a" for low in (81, 161)]
        lines.append(f"| `{config}`, seed {seed} | {int(frame['member'].max()) - 1} | {values[0]} | {values[1]} |")
    return lines


def _report(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings, out = context.settings, context.out
    parts = {spec.run_id: part_of(spec, settings) for spec in context.specs}
    runs = _evaluations(rows, context, parts)
    finals, episodes = {}, []
    for spec in {spec.run_id: spec for spec in context.specs}.values():
        evaluations = load_final_evaluations(out.parent, spec)
        finals[spec.variant, spec.seed] = {n: float(result["returns"].mean()) for n, result in evaluations.items()}
        own = runs[(runs["config"] == spec.variant) & (runs["seed"] == spec.seed)]
        write_run_files(own, evaluations, out / RUN_FILES)
        for n, result in evaluations.items():
            episodes.append(
                pd.DataFrame(
                    dict(
                        part=parts[spec.run_id],
                        arm=spec.variant,
                        seed=spec.seed,
                        episodes=n,
                        episode=np.arange(1, len(result["returns"]) + 1),
                        episode_return=result["returns"],
                        episode_length=result["lengths"],
                    )
                )
            )
    write_data(runs.drop(columns="train_time_s").rename(columns={"config": "arm"}), out / "data.csv")
    write_data(pd.concat(episodes, ignore_index=True), out / "final.csv")
    titles = {
        "thesis": "Thesis settings",
        "first search": "First search",
        "search": f"Search seed ({SEARCH_SEED})",
        "reporting": "Reporting seeds",
        "held-out": "Held-out seeds",
    }
    lines, tables = [], []
    for part, title in titles.items():
        part_runs = runs[runs["part"] == part]
        if part_runs.empty:
            continue
        table = summarize(part_runs, finals)
        tables.append(table.assign(part=part))
        lines += [f"## {title}", "", *summary_table(table, settings["final_eval_episodes"]), ""]
    thesis = runs[runs["part"] == "thesis"]
    for (config, seed), run in thesis.groupby(["config", "seed"]):
        lines += [
            f"## {config}, seed {seed}: evaluations",
            "",
            "| steps | score | training landings so far |",
            "|---|---|---|",
        ]
        lines += [f"| {r.steps} | {r.score:.0f} | {r.landings} |" for r in run.itertuples()] + [""]
    contribution_tables = _contribution_tables(context, parts)
    if contribution_tables:
        lines += ["## Values along the heuristic's landings", "", *_depth_table(contribution_tables), ""]
    (out / "summary.md").write_text("\n".join(lines))

    def configs(part: str) -> list[str]:
        # in the order of the profile's runs, each once
        ran = set(runs[runs["part"] == part]["config"])
        return list(dict.fromkeys(config for name, config, *_ in settings["runs"] if name == part and config in ran))

    if configs("thesis"):
        plot_curves(thesis, configs("thesis"), out / "beyond_thesis_failure.png", "thesis settings (section 4.2.4)")
    if configs("search"):
        search = runs[runs["part"] == "search"]
        plot_curves(search, configs("search"), out / "beyond_lunar_search.png", f"LunarLander-v3, search seed {SEARCH_SEED}")
    if configs("reporting"):
        plot_goal(runs[runs["part"] == "reporting"], configs("reporting"), out / "beyond_lunar_lander.png")
    if configs("held-out"):
        held_out = runs[runs["part"] == "held-out"]
        title = f"LunarLander-v3, held-out seeds {seed_text(held_out['seed'].unique())} (band: lowest to highest seed)"
        plot_goal(held_out, configs("held-out"), out / "beyond_lunar_lander_held_out.png", title)
    for (config, seed), frame in contribution_tables.items():
        plot_contributions(frame, f"{config}, seed {seed}", out / f"beyond_contributions_{config}_s{seed}.png")
    headline = {str(table["part"].iloc[0]): table.drop(columns="part").to_dict("records") for table in tables}
    return pd.concat(tables, ignore_index=True), headline


#: The study, built from its study file
LUNAR_LANDER_SEARCH = study_experiment(STUDY, STUDY_FILE, globals())

__all__ = [
    "CHOSEN",
    "CONFIGS",
    "CONTRIBUTION_PARTS",
    "HELD_OUT",
    "HELD_OUT_SEEDS",
    "LUNAR_LANDER_SEARCH",
    "REPORTED",
    "RUNS",
    "RUN_FILES",
    "SEARCH",
    "SEARCH_SEED",
    "STUDY",
    "config_spec",
    "contributions",
    "heuristic_trajectories",
    "landed",
    "member_outputs",
    "part_of",
    "returns_to_go",
    "run_file_names",
    "summarize",
    "summary_table",
    "write_run_files",
]
