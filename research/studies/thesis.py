"""
The thesis' experiments (chapter 4), one per figure: which runs each needs, and the figures and summary tables made
from their tidy rows.

======================  ==============  ==========================================================================
name                    thesis figure   what
======================  ==============  ==========================================================================
``model-complexity``    4.3             Pendulum, score over hidden neurons x iterations per arm, differences
``update-rate``         4.4, 4.5        Pendulum, score over C x iterations (10 neurons); score after 30
                                        iterations vs hidden neurons per C
``sparse-rewards``      4.6             Mountain Car, steps per training episode over 50 episodes
``lunar-lander``        4.7             Lunar Lander, greedy score after each of 250 episodes (5-episode average)
``double``              4.8             Pendulum, BDQN vs Double BDQN over C and hidden neurons
``value-function``      4.9             Pendulum, ``max_a Q`` over (angle, velocity), DQN / BDQN / Double BDQN
``per``                 4.10            Pendulum, BDQN with prioritized vs uniform replay, batch 16 and 32
``timing``              4.11            Pendulum, time between target updates, 200 neurons, C = 1000
======================  ==============  ==========================================================================

The settings of each figure are its study file, ``research/studies/<name>.yml`` (``model_complexity.yml`` ...
``timing.yml``, read by :mod:`~research.harness.study_file`): the Zoo blocks its runs start from
(``hyperparams/bdqn.yml``, ``hyperparams/dqn_baseline.yml``), its arms and their overrides (``double_q``, prioritized
replay, ...), its seeds, its protocol, the grids of its ``full`` profile (the thesis' protocol) and ``smoke`` profile
(seconds, for the tests), and what ``--publish`` copies. This module holds the code only: the functions that build
each figure's runs (:class:`~research.harness.runner.RunSpec`) and report them, which the files name. The figures
that compare BDQN with DQN (4.3-4.7) run the arms their files state, Algorithm 2 as written (``bdqn_alg2``), BDQN
with the project's defaults (``bdqn``) and DQN as the thesis ran it (``dqn``), and the DQN at BDQN's gradient steps
per environment step where they differ from DQN's (``dqn_gs2`` on the Pendulum) that
:func:`~research.harness.arms.comparison_arms` adds; the arm is the runs' variant. The Pendulum figures report on
seeds 10-19 (their files' ``seeds.report``): the project's defaults were chosen on seeds 0-9
(:data:`~research.studies.learning_quality.PENDULUM_DEFAULTS`, stated in ``learning_quality.yml``); ``--first-seed 0``
runs the seeds of the earlier figures, with their run ids. Each experiment writes its per-run data file
(``data.csv``, :mod:`~research.harness.data`), and ``--publish docs`` copies it, its ``summary.json`` and its
figures where the results page takes them from (:mod:`~research.report.results_page`). Pendulum runs record the
value grid (``value_grid`` of the files' protocol), so that runs that two experiments share (e.g. BDQN with 15
neurons and C = 400 in ``double`` and ``value-function``) run once when the experiments share an output directory.

Run with ``python -m research NAME`` (:mod:`research.harness.cli`) or
:func:`~research.harness.registry.run_experiment`.
"""

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_bdqn.envs import LUNAR_LANDER_ID, MOUNTAIN_CAR_ID, PENDULUM_SWING_UP_ID
from research.harness.arms import Arm, arm_label, comparison_arms, comparisons
from research.harness.backends import machine
from research.harness.execution import load_values, value_grid_states
from research.report.plots import plot_heatmaps, pyplot
from research.harness.runner import Context, Experiment, RunSpec
from research.harness.statistics import aggregate, bootstrap_difference_ci, run_metrics
from research.harness.study_file import read_study, study_experiment, study_path

#: The thesis' figures by name, in the order of the thesis (``python -m research all`` runs them in this order)
THESIS_NAMES = (
    "model-complexity",
    "update-rate",
    "sparse-rewards",
    "lunar-lander",
    "double",
    "value-function",
    "per",
    "timing",
)
#: Their study files (``research/studies/<name>.yml``, :mod:`~research.harness.study_file`): the settings
STUDY_FILES: dict[str, dict[str, Any]] = {name: read_study(study_path(name)) for name in THESIS_NAMES}
_PENDULUM_NAMES = ("model-complexity", "update-rate", "double", "value-function", "per")


def _shared_protocol(key: str, names: Sequence[str] = _PENDULUM_NAMES) -> Any:
    """A protocol value that the study files of ``names`` state alike (their runs are shared)."""
    values = {name: STUDY_FILES[name]["protocol"][key] for name in names}
    if any(value != values[names[0]] for value in values.values()):
        raise ValueError(f"the study files of {', '.join(names)} must state protocol.{key} alike, got {values}")
    return values[names[0]]


def _arms(name: str) -> dict[str, tuple[str, dict[str, Any]]]:
    """The arms of an experiment's study file: label -> algorithm and overrides of its block."""
    return {label: (arm["algo"], dict(arm.get("overrides", {}))) for label, arm in STUDY_FILES[name]["arms"].items()}


def _comparison(name: str, env_id: str) -> tuple[Arm, ...]:
    """The arms of a comparison figure: those its study file states, and DQN at their gradient steps."""
    return comparison_arms(env_id, _arms(name))


#: Points per axis of the value grid that every Pendulum run records
VALUE_GRID: int = _shared_protocol("value_grid")
#: Greedy episodes of every Pendulum evaluation, and the offset of their seeds
_EVAL_EPISODES: int = _shared_protocol("eval_episodes")
_EVAL_SEED_OFFSET: int = _shared_protocol("eval_seed_offset")

#: Prioritized replay of thesis section 4.2.7 (eps = 0.01, alpha = 0.3), as JSON-able overrides
PER_OVERRIDES: dict[str, Any] = _arms("per")["prioritized"][1]

# Smoke profiles: learning starts after one small batch
_SMOKE_PENDULUM: dict[str, Any] = dict(_shared_protocol("smoke_overrides", (*_PENDULUM_NAMES, "timing")))


def pendulum_spec(
    algo: str, hidden: int, C: int, seed: int, n_iterations: int, variant: str, smoke: bool, **overrides: Any
) -> RunSpec:
    """
    A Pendulum run of the thesis protocol (section 4.2): greedy score after every iteration, value grid recorded.

    :param algo: ``"bdqn"`` or ``"dqn_baseline"``
    :param hidden: Hidden neurons
    :param C: Target update interval
    :param seed: Seed
    :param n_iterations: Iterations
    :param variant: Label
    :param smoke: Smoke profile (a small first batch)
    :param overrides: Further overrides of the Zoo block
    :return: The run
    """
    settings = {**(_SMOKE_PENDULUM if smoke else {}), "target_update_interval": C, **overrides}
    return RunSpec(
        algo,
        seed=seed,
        hidden=hidden,
        overrides=settings,
        variant=variant,
        n_iterations=n_iterations,
        n_eval_episodes=_EVAL_EPISODES,
        eval_seed_offset=_EVAL_SEED_OFFSET,
        value_grid=VALUE_GRID,
    )


# ----------------------------------------------------------------------------------------------------------- plots


def _smoothed(rows: pd.DataFrame, x: str, y: str, window: int) -> pd.DataFrame:
    """``y`` replaced by its trailing moving average over ``window`` points of each run."""
    if window <= 1:
        return rows
    rows = rows.sort_values(["run_id", "variant", x])
    smooth = rows.groupby(["run_id", "variant"], sort=False)[y].transform(lambda s: s.rolling(window, min_periods=1).mean())
    return rows.assign(**{y: smooth})


def curves(rows: pd.DataFrame, x: str, y: str, hue: str = "variant", window: int = 1) -> pd.DataFrame:
    """
    Mean of ``y`` over seeds at each ``x`` per ``hue``, with bootstrap 95% intervals.

    :param rows: Tidy rows (or per-run metrics)
    :param x: Column along the curve (``iteration``, ``episode``, ``hidden``)
    :param y: Column to average
    :param hue: Column naming the curves
    :param window: Trailing moving average over this many points of each run first (thesis Fig. 4.7: 5)
    :return: Columns ``hue, x, n, {y}_mean, {y}_low, {y}_high``
    """
    if "run_id" in rows and "variant" in rows:
        rows = _smoothed(rows, x, y, window)
    return aggregate(rows, [hue, x], [y], n_resamples=2000)


def plot_panels(
    rows: pd.DataFrame,
    path: Path,
    panels: Sequence[tuple[str, dict[str, Any]]],
    x: str,
    y: str,
    hues: Sequence[str],
    xlabel: str,
    ylabel: str,
    title: str = "",
    hue: str = "variant",
    window: int = 1,
    log_y: bool = False,
    reference: float | None = None,
    ncols: int | None = None,
    labels: Mapping[str, str] | None = None,
) -> pd.DataFrame:
    """
    Curves of ``y`` over ``x``, mean over seeds with a bootstrap 95% band, one panel per filter.

    :param rows: Tidy rows or per-run metrics
    :param path: PNG file
    :param panels: ``(panel title, {column: value})`` per panel
    :param x: Horizontal column
    :param y: Vertical column
    :param hues: Values of ``hue`` to draw, in this order
    :param xlabel: Horizontal label
    :param ylabel: Vertical label
    :param title: Figure title
    :param hue: Column naming the curves
    :param window: Moving average per run (see :func:`curves`)
    :param log_y: Logarithmic vertical axis
    :param reference: A value to mark with a dotted line
    :param ncols: Panels per row (default: all in one row)
    :param labels: Legend names of the ``hue`` values (default: the values)
    :return: The curves of all panels (a ``panel`` column added)
    """
    plt = pyplot()
    ncols = ncols or len(panels)
    nrows = math.ceil(len(panels) / ncols)
    # at least 8 inches wide, so that the title fits over a single panel
    fig, axes = plt.subplots(nrows, ncols, figsize=(max(5.2 * ncols, 8.0), 3.9 * nrows), dpi=110, squeeze=False)
    colors = plt.get_cmap("tab10")
    tables = []
    for index, (panel, selection) in enumerate(panels):
        ax = axes[index // ncols][index % ncols]
        subset = rows
        for column, value in selection.items():
            subset = subset[subset[column] == value]
        for color, name in enumerate(hues):
            data = subset[subset[hue] == name]
            if data.empty:
                continue
            table = curves(data, x, y, hue, window)
            tables.append(table.assign(panel=panel))
            label = (labels or {}).get(name, name)
            ax.plot(table[x], table[f"{y}_mean"], color=colors(color % 10), label=label, linewidth=1.4)
            ax.fill_between(table[x], table[f"{y}_low"], table[f"{y}_high"], color=colors(color % 10), alpha=0.15)
        if reference is not None:
            ax.axhline(reference, color="grey", linestyle=":", linewidth=1)
        if log_y:
            ax.set_yscale("log")
        ax.set_title(panel, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:  # a panel whose cells the data hold no runs of
            ax.text(0.5, 0.5, "no runs", transform=ax.transAxes, ha="center", va="center", color="grey")
    for index in range(len(panels), nrows * ncols):
        axes[index // ncols][index % ncols].set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()


def _final_table(rows: pd.DataFrame, by: Sequence[str]) -> pd.DataFrame:
    """Score after the last iteration: mean over seeds with a bootstrap 95% interval per group."""
    return aggregate(run_metrics(rows), by, ["final"])


# ------------------------------------------------------------------------------------------------ model-complexity


def _arm_order(rows: pd.DataFrame, arms: Sequence[Arm]) -> list[str]:
    """The arm keys of ``arms`` that have rows, in the arms' order."""
    present = set(rows["variant"])
    return [arm.key for arm in arms if arm.key in present]


def _build_model_complexity(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    return [
        pendulum_spec(arm.algo, hidden, settings["C"], seed, settings["iterations"], arm.key, smoke, **arm.overrides)
        for arm in _comparison("model-complexity", PENDULUM_SWING_UP_ID)
        for hidden in settings["hidden"]
        for seed in seeds
    ]


def _window_difference(
    rows: pd.DataFrame, column: str, values: Sequence[int], iterations: tuple[int, int], pair: tuple[str, str]
) -> dict:
    """BDQN - DQN of the mean score over a window of the heat-map (per seed), with a bootstrap 95% interval."""
    window = rows[rows[column].isin(values) & rows["iteration"].between(*iterations)]
    per_run = window.groupby(["variant", "run_id"])["score"].mean()
    bdqn = per_run.get(pair[0], pd.Series(dtype=float)).to_numpy()
    dqn = per_run.get(pair[1], pd.Series(dtype=float)).to_numpy()
    difference, low, high = bootstrap_difference_ci(bdqn, dqn)
    return dict(
        bdqn_arm=pair[0],
        dqn_arm=pair[1],
        window={column: list(values), "iterations": list(iterations)},
        bdqn=float(np.mean(bdqn)) if bdqn.size else math.nan,
        dqn=float(np.mean(dqn)) if dqn.size else math.nan,
        difference=difference,
        difference_ci95=[low, high],
    )


def _heatmap_report(
    rows: pd.DataFrame, context: Context, row: str, row_values: Sequence[int], name: str, arms: Sequence[Arm]
) -> dict:
    """
    The heat-maps of each compute-matched comparison (BDQN arm, DQN arm of the same gradient steps), one figure each
    (``{name}_{bdqn}_{dqn}.png``), the peak of each arm and, per comparison, the largest difference and the share of
    cells where BDQN is ahead.
    """
    settings = context.settings
    iterations = int(rows["iteration"].max())
    label = "hidden neurons" if row == "hidden" else "C"
    means = rows.groupby(["variant", row, "iteration"])["score"].mean()
    peaks = {}
    for variant in _arm_order(rows, arms):
        cell = means.loc[variant].idxmax()
        peaks[variant] = dict(score=float(means.loc[variant].max()), **{row: int(cell[0]), "iteration": int(cell[1])})
    matched: dict[str, Any] = {}
    for bdqn, dqn, same_steps in comparisons(list(arms)):
        if not same_steps or not {bdqn, dqn} <= set(rows["variant"]):
            continue
        difference = plot_heatmaps(
            rows[rows["variant"] == bdqn],
            rows[rows["variant"] == dqn],
            context.out / f"{name}_{bdqn}_{dqn}.png",
            (arm_label(bdqn), arm_label(dqn)),
            list(row_values),
            iterations,
            title=f"Pendulum, greedy score (mean over {rows['seed'].nunique()} seeds); {settings['caption']}",
            row=row,
            row_label=label,
        )
        finite = np.isfinite(difference).any()
        best = np.unravel_index(np.nanargmax(difference), difference.shape) if finite else None
        matched[f"{bdqn}-{dqn}"] = dict(
            largest_difference=None
            if best is None
            else dict(
                difference=float(difference[best]), **{row: int(row_values[int(best[0])]), "iteration": int(best[1]) + 1}
            ),
            share_of_cells_bdqn_better=float(np.nanmean(difference > 0)) if finite else math.nan,
        )
    return dict(peaks=peaks, heatmaps=matched)


def _report_model_complexity(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    arms = _comparison("model-complexity", PENDULUM_SWING_UP_ID)
    headline = _heatmap_report(rows, context, "hidden", settings["hidden"], "results_model_complexity", arms)
    window_hidden = [h for h in settings["hidden"] if settings["window"][0] <= h <= settings["window"][1]]
    headline["thesis_window"] = [
        _window_difference(rows, "hidden", window_hidden, settings["window_iterations"], (bdqn, dqn))
        for bdqn, dqn, _ in comparisons(list(arms))
    ]
    return _final_table(rows, ["variant", "hidden"]), headline


# ------------------------------------------------------------------------------------------------------ update-rate


def _build_update_rate(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    specs = []
    for arm in _comparison("update-rate", PENDULUM_SWING_UP_ID):
        for C in settings["C"]:
            for hidden in sorted({settings["heatmap_hidden"], *settings["hidden"]}):
                specs += [
                    pendulum_spec(arm.algo, hidden, C, seed, settings["iterations"], arm.key, smoke, **arm.overrides)
                    for seed in seeds
                ]
    return specs


def _report_update_rate(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    arms = _comparison("update-rate", PENDULUM_SWING_UP_ID)
    at_hidden = rows[rows["hidden"] == settings["heatmap_hidden"]]
    # a subset (``--only hidden=...``) without the heat-maps' size has no heat-maps, only Fig. 4.5's panels
    headline = (
        _heatmap_report(at_hidden, context, "C", settings["C"], "results_update_rate_heatmaps", arms)
        if len(at_hidden)
        else dict(peaks={}, heatmaps={})
    )
    metrics = run_metrics(rows)
    table = plot_panels(
        metrics,
        context.out / "results_update_rate_final.png",
        [(f"C = {C}", {"C": C}) for C in settings["C"]],
        x="hidden",
        y="final",
        hues=_arm_order(rows, arms),
        xlabel="hidden neurons",
        ylabel=f"score after {settings['iterations']} iterations (95% CI)",
        title="Pendulum, score after the last iteration (thesis Fig. 4.5)",
        ncols=min(3, len(settings["C"])),
        labels={arm.key: arm.label for arm in arms},
    )
    return table, headline


# --------------------------------------------------------------------------------------------------- sparse-rewards


def _build_sparse_rewards(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    protocol = STUDY_FILES["sparse-rewards"]["protocol"]
    overrides = dict(protocol["smoke_overrides"]) if smoke else {}
    return [
        RunSpec(
            arm.algo,
            seed=seed,
            hidden=hidden,
            env_id=MOUNTAIN_CAR_ID,
            overrides={**overrides, "target_update_interval": C, **arm.overrides},
            variant=arm.key,
            n_episodes=settings["episodes"],
            max_steps=settings.get("max_steps"),
            env_kwargs=settings.get("env_kwargs", {}),
            n_eval_episodes=protocol["eval_episodes"],  # thesis: "without any evaluation policy"
        )
        for arm in _comparison("sparse-rewards", MOUNTAIN_CAR_ID)
        for hidden in settings["hidden"]
        for C in settings["C"]
        for seed in seeds
    ]


def _report_sparse_rewards(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    arms = _comparison("sparse-rewards", MOUNTAIN_CAR_ID)
    panels = [(f"{h} hidden, C = {C}", {"hidden": h, "C": C}) for h in settings["hidden"] for C in settings["C"]]
    table = plot_panels(
        rows,
        context.out / "results_sparse_rewards.png",
        panels,
        x="episode",
        y="episode_length",
        hues=_arm_order(rows, arms),
        xlabel="finished training episode",
        ylabel="steps in the episode (95% CI)",
        title="Mountain Car, steps per training episode (thesis Fig. 4.6)",
        log_y=True,
        ncols=len(settings["C"]),
        labels={arm.key: arm.label for arm in arms},
    )
    late = rows[rows["episode"] > settings["late_after"]]
    per_run = late.groupby(["variant", "hidden", "C", "run_id"])["episode_length"].median().reset_index()
    headline = dict(
        median_steps_after_episode=settings["late_after"],
        table=aggregate(per_run, ["variant", "hidden", "C"], ["episode_length"]).to_dict("records"),
        first_episode=aggregate(rows[rows["episode"] == 1], ["variant", "hidden", "C"], ["episode_length"]).to_dict("records"),
    )
    return table, headline


# ----------------------------------------------------------------------------------------------------- lunar-lander


def _build_lunar_lander(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    # C from the Zoo blocks: 600 for DQN (dqn_baseline.yml), 10,000 for BDQN (bdqn.yml), thesis section 4.2.4
    overrides = settings.get("overrides", {})
    return [
        RunSpec(
            arm.algo,
            seed=seed,
            hidden=hidden,
            env_id=LUNAR_LANDER_ID,
            eval_env_id=STUDY_FILES["lunar-lander"]["protocol"]["eval_env_id"],
            overrides={**overrides, **arm.overrides},
            variant=arm.key,
            n_episodes=settings["episodes"],
            max_steps=settings.get("max_steps"),
            env_kwargs=settings.get("env_kwargs", {}),
            n_eval_episodes=settings["eval_episodes"],
        )
        for arm in _comparison("lunar-lander", LUNAR_LANDER_ID)
        for hidden in settings["hidden"]
        for seed in seeds
    ]


def _report_lunar_lander(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    arms = _comparison("lunar-lander", LUNAR_LANDER_ID)
    n_seeds = rows["seed"].nunique()
    # a bootstrap band over two seeds is the range of the two
    band = "the range of the 2" if n_seeds == 2 else "bootstrap 95% CI"
    table = plot_panels(
        rows,
        context.out / "results_lunar_lander.png",
        [(f"{h} hidden", {"hidden": h}) for h in settings["hidden"]],
        x="episode",
        y="score",
        hues=_arm_order(rows, arms),
        xlabel="training episode",
        ylabel=f"greedy score, 5-episode moving average\n(mean of {n_seeds} seeds; band: {band})",
        title="Lunar Lander (thesis Fig. 4.7): DQN C = 600, BDQN C = 10,000",
        window=5,
        reference=200.0,
        labels={arm.key: arm.label for arm in arms},
    )
    smooth = _smoothed(rows, "episode", "score", 5)
    best = smooth.groupby(["variant", "hidden", "run_id"])["score"].max().reset_index()
    last = smooth.sort_values("episode").groupby(["variant", "hidden", "run_id"])["score"].last().reset_index()
    headline = dict(
        best_moving_average=aggregate(best, ["variant", "hidden"], ["score"]).to_dict("records"),
        last_moving_average=aggregate(last, ["variant", "hidden"], ["score"]).to_dict("records"),
    )
    return table, headline


# ----------------------------------------------------------------------------------------------------------- double


def _build_double(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    specs = []
    for hidden in settings["hidden"]:
        for C in settings["C"]:
            for seed in seeds:
                specs += [
                    pendulum_spec(algo, hidden, C, seed, settings["iterations"], label, smoke, **overrides)
                    for label, (algo, overrides) in _arms("double").items()
                ]
    return specs


def _report_double(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    panels = [(f"{h} hidden, C = {C}", {"hidden": h, "C": C}) for h in settings["hidden"] for C in settings["C"]]
    plot_panels(
        rows,
        context.out / "results_double.png",
        panels,
        x="iteration",
        y="score",
        hues=tuple(_arms("double")),
        xlabel="iteration",
        ylabel="greedy score (95% CI)",
        title="Pendulum, BDQN vs Double BDQN (thesis Fig. 4.8)",
        ncols=len(settings["C"]),
    )
    metrics = run_metrics(rows, late=settings["late"])
    single_label, double_label = _arms("double")
    differences = []
    for (hidden, C), group in metrics.groupby(["hidden", "C"]):
        double = group[group["variant"] == double_label]["late_mean"]
        single = group[group["variant"] == single_label]["late_mean"]
        difference, low, high = bootstrap_difference_ci(double.to_numpy(), single.to_numpy())
        differences.append(dict(hidden=hidden, C=C, double_minus_bdqn=difference, low=low, high=high))
    headline = dict(late_window=list(settings["late"]), late_mean_difference=differences)
    return aggregate(metrics, ["variant", "hidden", "C"], ["final", "late_mean"]), headline


# --------------------------------------------------------------------------------------------------- value-function


def _build_value_function(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    hidden, C, n = settings["hidden"], settings["C"], settings["iterations"]
    return [
        pendulum_spec(algo, hidden, C, seed, n, label, smoke, **overrides)
        for seed in seeds
        for label, (algo, overrides) in _arms("value-function").items()
    ]


def _report_value_function(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    from matplotlib.colors import TwoSlopeNorm

    settings = context.settings
    plt = pyplot()
    shown = [k for k in settings["shown_iterations"] if k <= rows["iteration"].max()]
    by_variant = {spec.variant: spec for spec in context.specs if spec.seed == min(s.seed for s in context.specs)}
    order = [v for v in _arms("value-function") if v in by_variant]
    grids = {v: load_values(context.out.parent, by_variant[v]) for v in order}
    low = min(float(grids[v][[k - 1 for k in shown]].min()) for v in order)
    high = max(float(grids[v][[k - 1 for k in shown]].max()) for v in order)
    norm = TwoSlopeNorm(vmin=min(low, -1e-6), vcenter=0.0, vmax=max(high, 1e-6))
    theta, velocity, _ = value_grid_states(VALUE_GRID)
    size = (3.0 * len(shown) + 1.2, 2.6 * len(order) + 0.6)
    fig, axes = plt.subplots(len(order), len(shown), figsize=size, dpi=110, squeeze=False, layout="constrained")
    image = None
    for i, variant in enumerate(order):
        for j, k in enumerate(shown):
            ax = axes[i][j]
            extent = (theta[0], theta[-1], velocity[0], velocity[-1])
            image = ax.imshow(grids[variant][k - 1], origin="lower", aspect="auto", extent=extent, cmap="RdBu_r", norm=norm)
            ax.set_title(f"{variant}, iteration {k}", fontsize=9)
            if i == len(order) - 1:
                ax.set_xlabel("angle θ")
            if j == 0:
                ax.set_ylabel("velocity θ̇")
    fig.colorbar(image, ax=axes, label="max_a Q(s, a) (training reward scale; true values ≤ 0)", shrink=0.8)
    seed = by_variant[order[0]].seed
    fig.suptitle(f"Pendulum value function, {settings['hidden']} hidden, C = {settings['C']}, seed {seed} (thesis Fig. 4.9)")
    fig.savefig(context.out / "results_value_function.png")
    plt.close(fig)

    last = rows[rows["iteration"] == rows["iteration"].max()]
    summary = aggregate(last, ["variant"], ["q_max", "q_min", "score"])
    positive = last.groupby("variant")["q_max"].apply(lambda s: float((s > 0).mean()))
    summary["share_of_runs_with_positive_values"] = summary["variant"].map(positive)
    overall = rows.groupby(["variant", "run_id"])["q_max"].max().reset_index()
    headline = dict(
        iteration=int(rows["iteration"].max()),
        colour_range=[low, high],
        max_over_all_iterations=aggregate(overall, ["variant"], ["q_max"]).to_dict("records"),
    )
    return summary, headline


# -------------------------------------------------------------------------------------------------------------- per


def _build_per(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    specs = []
    for batch in settings["batch"]:
        for C in settings["C"]:
            for seed in seeds:
                for variant, (algo, per) in _arms("per").items():
                    # learning starts once one batch is collected (thesis section 4.2)
                    specs.append(
                        pendulum_spec(
                            algo,
                            settings["hidden"],
                            C,
                            seed,
                            settings["iterations"],
                            variant,
                            smoke,
                            batch_size=batch,
                            learning_starts=batch,
                            **per,
                        )
                    )
    return specs


def _report_per(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    rows = rows.assign(batch=rows["run_id"].map({s.run_id: s.overrides["batch_size"] for s in context.specs}))
    panels = [(f"batch {b}, C = {C}", {"batch": b, "C": C}) for b in settings["batch"] for C in settings["C"]]
    plot_panels(
        rows,
        context.out / "results_per.png",
        panels,
        x="iteration",
        y="score",
        hues=tuple(_arms("per")),
        xlabel="iteration",
        ylabel="greedy score (95% CI)",
        title=f"Pendulum, BDQN, prioritized replay (alpha 0.3, eps 0.01), {settings['hidden']} hidden (thesis Fig. 4.10)",
        ncols=len(settings["C"]),
    )
    metrics = run_metrics(rows, late=settings["late"])
    metrics["batch"] = metrics["run_id"].map({s.run_id: s.overrides["batch_size"] for s in context.specs})
    differences = []
    for (batch, C), group in metrics.groupby(["batch", "C"]):
        per = group[group["variant"] == "prioritized"]["late_mean"].to_numpy()
        uniform = group[group["variant"] == "uniform"]["late_mean"].to_numpy()
        difference, low, high = bootstrap_difference_ci(per, uniform)
        differences.append(dict(batch=batch, C=C, per_minus_uniform=difference, low=low, high=high))
    headline = dict(late_window=list(settings["late"]), late_mean_difference=differences)
    return aggregate(metrics, ["variant", "batch", "C"], ["final", "late_mean"]), headline


# ----------------------------------------------------------------------------------------------------------- timing

#: Variants of the timing experiment (label -> algorithm and overrides), thesis Fig. 4.11 (``timing.yml``'s arms)
TIMING_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = _arms("timing")


def timing_devices() -> list[str]:
    """``["cpu"]``, plus ``"cuda"`` when a GPU is available."""
    import torch as th

    return ["cpu", "cuda"] if th.cuda.is_available() else ["cpu"]


def _build_timing(settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    protocol = STUDY_FILES["timing"]["protocol"]
    specs = []
    for device in settings.get("devices") or timing_devices():
        for label, (algo, overrides) in TIMING_VARIANTS.items():
            # One gradient step per environment step, as in the thesis' Algorithms 1 and 2 (the Pendulum block of
            # bdqn.yml takes two): equal update counts for all variants
            settings_ = {
                **(dict(protocol["smoke_overrides"]) if smoke else {}),
                "target_update_interval": settings["C"],
                **protocol["overrides"],
                "device": device,
                **overrides,
            }
            specs += [
                RunSpec(
                    algo,
                    seed=seed,
                    hidden=settings["hidden"],
                    overrides=settings_,
                    variant=label,
                    n_iterations=settings["iterations"],
                    n_eval_episodes=protocol["eval_episodes"],  # thesis: "No evaluation took place during training"
                )
                for seed in seeds
            ]
    return specs


def _report_timing(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings = context.settings
    device_of = {s.run_id: s.overrides["device"] for s in context.specs}
    rows = rows.assign(device=rows["run_id"].map(device_of))
    devices = [d for d in ("cpu", "cuda") if d in set(rows["device"])]
    plot_panels(
        rows,
        context.out / "results_timing.png",
        [(device.upper(), {"device": device}) for device in devices],
        x="iteration",
        y="iteration_time_s",
        hues=tuple(TIMING_VARIANTS),
        xlabel=f"iteration (C = {settings['C']} steps)",
        ylabel="seconds between target updates",
        title=f"Pendulum, {settings['hidden']} hidden, time between target updates (thesis Fig. 4.11)",
    )
    first = rows[rows["iteration"] == 2].assign(point="iteration 2")
    last = rows[rows["iteration"] == rows["iteration"].max()].assign(point=f"iteration {rows['iteration'].max()}")
    total = rows.groupby(["variant", "device", "run_id"])["iteration_time_s"].sum().reset_index().assign(point="total")
    table = aggregate(pd.concat([first, last, total]), ["device", "variant", "point"], ["iteration_time_s"])
    headline = dict(machine=machine())
    return table, headline


# ------------------------------------------------------------------------------------------------------- registry

# The thesis' figures by name, in the order of the thesis, each built from its study file
THESIS_EXPERIMENTS: dict[str, Experiment] = {
    name: study_experiment(STUDY_FILES[name], study_path(name), globals()) for name in THESIS_NAMES
}


def ci_text(mean: float, low: float, high: float, digits: int = 0) -> str:
    """``"-150 [-170, -130]"``: a mean and its interval for tables."""
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


__all__ = [
    "PER_OVERRIDES",
    "STUDY_FILES",
    "THESIS_EXPERIMENTS",
    "THESIS_NAMES",
    "TIMING_VARIANTS",
    "VALUE_GRID",
    "ci_text",
    "curves",
    "pendulum_spec",
    "plot_panels",
    "timing_devices",
]
