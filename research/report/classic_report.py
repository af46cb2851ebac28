"""
The tables, intervals, verdicts and figures of ``docs/benchmark.md``, recomputed from the per-run data in
``docs/data/`` (written by ``python -m research.harness.classic_suite collect``)::

    python -m research report --page docs/benchmark.md  # rewrites its generated sections (SECTIONS) and its PNGs
    python -m research.report.classic_report            # the same for this page alone

Intervals: the harness's percentile bootstrap over seeds (:mod:`research.harness.statistics`: 10,000 resamples,
seed 0 for each interval) of the mean of
the per-seed scores (each the mean greedy return of the final model over 100 episodes); the aggregate is rliable's
interquartile mean (IQM) of the normalised scores with rliable's stratified bootstrap, and its performance profile.
"""

import argparse
import functools
from pathlib import Path

import numpy as np
import pandas as pd

from research.harness.classic_suite import ENVS, GOAL, PREVIOUS, RANDOM_SCORE, REPORT_SEEDS, ZOO_DQN_SCORE, sittings
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci
from research.report.pages import rewrite_page
from research.report.verdicts import AGAINST, side

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "docs" / "data"
PAGE = REPO / "docs" / "benchmark.md"
RESAMPLES = 10_000
#: A BDQN block may take more gradient steps than DQN's only if its wall time of learn stays within this factor of DQN's
WALL_ALLOWANCE = 1.5

#: Reporting arms in the page's order -> label
ARM_LABELS = {
    "dqn": "DQN (RL Zoo's dqn.yml)",
    "bdqn": "BDQN (hyperparams/bdqn.yml)",
    "dqn_gs": "DQN at BDQN's gradient steps",
    "bdqn_zoo": "BDQN with RL Zoo's DQN block",
    # the rows of a block that a study's choice replaced (research.harness.classic_suite.promote)
    PREVIOUS: "BDQN, the block before the corrective study's choice",
}
#: The same, short, for the legends of the learning curves (one per panel: each its own seed counts)
SHORT_LABELS = {
    "dqn": "DQN",
    "bdqn": "BDQN",
    "dqn_gs": "DQN at BDQN's grad. steps",
    "bdqn_zoo": "BDQN, Zoo's DQN block",
    PREVIOUS: "BDQN, previous block",
}


def normalised(env_id: str, score: np.ndarray) -> np.ndarray:
    """0: a random policy, 1: RL Zoo's published DQN score."""
    return (score - RANDOM_SCORE[env_id]) / (ZOO_DQN_SCORE[env_id] - RANDOM_SCORE[env_id])


def score_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per arm and environment, in RL Zoo's benchmark format plus compute."""
    rows = []
    for env_id in ENVS:
        for arm in ARM_LABELS:
            group = runs[(runs.env_id == env_id) & (runs.arm == arm)].sort_values("seed")
            if group.empty:
                continue
            scores = group.final_mean.to_numpy()
            _, low, high = bootstrap_ci(scores)
            rows.append(
                dict(
                    algo=arm,
                    env_id=env_id,
                    mean=scores.mean(),
                    std=scores.std(ddof=1) if len(scores) > 1 else float("nan"),
                    ci_low=low,
                    ci_high=high,
                    n_seeds=len(scores),
                    env_steps=int(group.env_steps.mean()),
                    gradient_steps=int(group.gradient_steps.mean()),
                    gradient_steps_per_env_step=group.gradient_steps.mean() / group.env_steps.mean(),
                    wall_s=group.train_wall_s.mean(),
                    cpu_s=group.train_cpu_s.mean(),
                    members=int(group.n_members.mean()),
                    value_error=(group.start_value_predicted - group.start_value_returned).mean(),
                )
            )
    return pd.DataFrame(rows)


def _fmt(value: float, digits: int = 1) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(table: pd.DataFrame) -> str:
    lines = [
        "| algo | env | mean | std | 95% CI | n seeds | env steps | gradient steps (per env step) | wall time of learn (s) "
        "| members | value error at s0 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in table.itertuples():
        lines.append(
            f"| {row.algo} | {row.env_id} | {_fmt(row.mean)} | {_fmt(row.std)} | [{_fmt(row.ci_low)}, {_fmt(row.ci_high)}] "
            f"| {row.n_seeds} | {row.env_steps:,} | {row.gradient_steps:,} ({row.gradient_steps_per_env_step:.2f}) "
            f"| {_fmt(row.wall_s, 0)} | {row.members} | {_fmt(row.value_error)} |"
        )
    return "\n".join(lines)


def verdicts(
    runs: pd.DataFrame,
    table: pd.DataFrame,
    wall_ratios: dict[str, float] | None = None,
    previous_ratios: dict[str, float] | None = None,
) -> str:
    """
    One line per environment: the goal, DQN on the same seeds and the difference, DQN at BDQN's gradient steps, and
    the cost: the wall time of the timing sitting where ``wall_ratios`` has the environment, else the CPU time of the
    reporting runs (made in other sittings, beside other processes), with the timing sitting's ratio of the block
    before where ``previous_ratios`` has it (:data:`~research.harness.classic_suite.PREVIOUS`).
    """
    wall_ratios, previous_ratios = wall_ratios or {}, previous_ratios or {}
    lines = []
    for env_id in ENVS:
        bdqn = table[(table.env_id == env_id) & (table.algo == "bdqn")]
        dqn = table[(table.env_id == env_id) & (table.algo == "dqn")]
        if bdqn.empty:
            lines.append(f"- **{env_id}: not run.**")
            continue
        row = bdqn.iloc[0]
        reached = row["mean"] >= GOAL[env_id]
        text = (
            f"- **{env_id}: goal {'reached' if reached else 'not reached'}** — BDQN {row['mean']:.1f} "
            f"[{_fmt(row.ci_low)}, {_fmt(row.ci_high)}] over {row.n_seeds} seeds against the goal {GOAL[env_id]:g}"
        )
        if not dqn.empty:
            bdqn_runs = runs[(runs.env_id == env_id) & (runs.arm == "bdqn")].set_index("seed").final_mean
            dqn_runs = runs[(runs.env_id == env_id) & (runs.arm == "dqn")].set_index("seed").final_mean
            seeds = sorted(set(bdqn_runs.index) & set(dqn_runs.index))
            a, b = bdqn_runs.loc[seeds].to_numpy(), dqn_runs.loc[seeds].to_numpy()
            _, b_low, b_high = bootstrap_ci(b)
            _, low, high = bootstrap_difference_ci(a, b)
            against = AGAINST[side(low, high)]
            text += f"; DQN {b.mean():.1f} [{_fmt(b_low)}, {_fmt(b_high)}] on the same {len(seeds)} seeds; "
            if np.isnan(low):
                text += f"difference {a.mean() - b.mean():+.1f}, too few seeds for an interval"
            else:
                text += f"difference {a.mean() - b.mean():+.1f} [{low:+.1f}, {high:+.1f}]: BDQN is {against} DQN"
            gs = table[(table.env_id == env_id) & (table.algo == "dqn_gs")]
            if not gs.empty:
                gs_row = gs.iloc[0]
                text += (
                    f"; DQN at BDQN's gradient steps {gs_row['mean']:.1f} [{_fmt(gs_row.ci_low)}, {_fmt(gs_row.ci_high)}] "
                    f"over {gs_row.n_seeds} seeds"
                )
            per_step = f"at {row.gradient_steps_per_env_step:.2f} gradient steps per env step"
            per_step += f" (DQN: {dqn.iloc[0].gradient_steps_per_env_step:.2f})"
            if env_id in wall_ratios:
                ratio = wall_ratios[env_id]
                within = "within" if ratio <= WALL_ALLOWANCE else "over"
                text += f"; wall time of learn {ratio:.2f}x DQN's in the timing sitting {per_step}, {within} the allowance"
                text += f" of {WALL_ALLOWANCE:g}x"
            else:
                ratio = row.cpu_s / dqn.iloc[0].cpu_s
                text += f"; not timed in the timing sitting: CPU time of learn {ratio:.2f}x DQN's over the reporting runs"
                text += f" (other sittings, a shared machine) {per_step}"
                if env_id in previous_ratios:
                    text += f"; the block before, in the timing sitting: wall time {previous_ratios[env_id]:.2f}x DQN's"
        lines.append(text + ".")
    return "\n".join(lines)


def status(table: pd.DataFrame) -> str:
    """The page's first lines: the goal reached or not on each environment, as the table says."""
    parts = []
    for env_id in ENVS:
        row = table[(table.env_id == env_id) & (table.algo == "bdqn")]
        if row.empty:
            parts.append(f"{env_id}: not run")
            continue
        row = row.iloc[0]
        seeds = f"{row.n_seeds} of {len(REPORT_SEEDS)} reporting seeds"
        verdict = "reached" if row["mean"] >= GOAL[env_id] and row.n_seeds == len(REPORT_SEEDS) else "not reached"
        parts.append(f"{env_id}: {verdict} ({row['mean']:.1f} against {GOAL[env_id]:g}, {seeds})")
    reached = sum(part.split(": ")[1].startswith("reached") for part in parts)
    head = (
        "**Goal reached on every environment.**"
        if reached == len(ENVS)
        else (f"**Goal not reached: BDQN reaches RL Zoo's DQN bar on {reached} of {len(ENVS)} environments.**")
    )
    return head + " " + "; ".join(parts) + "."


def aggregate(runs: pd.DataFrame, arms: list[str]) -> tuple[str, dict[str, np.ndarray]]:
    """rliable's IQM of the normalised scores over the environments each arm ran on all of; the score matrices."""
    from rliable import library as rly
    from rliable import metrics

    matrices: dict[str, np.ndarray] = {}
    for arm in arms:
        columns = []
        for env_id in ENVS:
            scores = runs[(runs.env_id == env_id) & (runs.arm == arm)].sort_values("seed").final_mean.to_numpy()
            if len(scores) != len(REPORT_SEEDS):
                break
            columns.append(normalised(env_id, scores))
        else:
            matrices[arm] = np.stack(columns, axis=1)  # [seeds, envs]
    if not matrices:
        return "No arm has every seed on all four environments yet.", matrices
    np.random.seed(0)  # rliable's bootstrap draws from NumPy's global generator: the same intervals on every rerun
    estimates, intervals = rly.get_interval_estimates(
        matrices, lambda scores: np.array([metrics.aggregate_iqm(scores)]), reps=RESAMPLES
    )
    lines = ["| algo | IQM of the normalised score | 95% CI (stratified bootstrap) |", "|---|---|---|"]
    for arm in matrices:
        lines.append(f"| {arm} | {estimates[arm][0]:.3f} | [{intervals[arm][0, 0]:.3f}, {intervals[arm][1, 0]:.3f}] |")
    return "\n".join(lines), matrices


def plot_profile(matrices: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import plot_utils

    thresholds = np.linspace(0.0, 1.2, 61)
    np.random.seed(0)  # as in aggregate
    distributions, intervals = rly.create_performance_profile(matrices, thresholds, reps=2000)
    figure, axis = plt.subplots(figsize=(7, 4.2))
    colors = dict(zip(matrices, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    plot_utils.plot_performance_profiles(
        distributions,
        thresholds,
        performance_profile_cis=intervals,
        colors=colors,
        xlabel=r"normalised score $\tau$ (0: random, 1: RL Zoo's DQN)",
        ax=axis,
    )
    # one line per arm in the legend (rliable draws each band as an artist of its own)
    handles = [matplotlib.lines.Line2D([], [], color=colors[arm], label=ARM_LABELS.get(arm, arm)) for arm in matrices]
    axis.legend(handles=handles, loc="lower left", fontsize=8)
    axis.set_title("Performance profile over the classic suite (reporting seeds)")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def plot_curves(curves: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    figure, axes = plt.subplots(1, len(ENVS), figsize=(4 * len(ENVS), 3.4))
    for axis, env_id in zip(axes, ENVS, strict=True):
        if curves[curves.env_id == env_id].empty:
            axis.text(0.5, 0.5, "no reporting runs yet", ha="center", va="center", transform=axis.transAxes)
            axis.set_xticks([])
            axis.set_yticks([])
            axis.set_title(env_id)
            continue
        for arm in ARM_LABELS:
            group = curves[(curves.env_id == env_id) & (curves.arm == arm)]
            if group.empty:
                continue
            per_seed = group.pivot_table(index="timestep", columns="seed", values="mean_return")
            mean = per_seed.mean(axis=1)
            axis.plot(mean.index, mean.to_numpy(), label=f"{SHORT_LABELS.get(arm, arm)} ({per_seed.shape[1]} seeds)")
            axis.fill_between(mean.index, per_seed.min(axis=1), per_seed.max(axis=1), alpha=0.15)
        axis.axhline(GOAL[env_id], color="grey", linestyle="--", linewidth=0.8)
        axis.legend(fontsize=6, loc="lower right")
        axis.set_title(env_id)
        axis.set_xlabel("environment steps")
        axis.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda value, _: f"{value / 1000:g}k"))
    axes[0].set_ylabel("greedy return (10 episodes)")
    figure.suptitle("Learning curves: mean over reporting seeds, band = min to max; dashed: goal", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def search_table(search: pd.DataFrame) -> str:
    lines = ["| configuration | env | seed | score | gradient steps | wall (s) | members |", "|---|---|---|---|---|---|---|"]
    for row in search.sort_values(["env_id", "final_mean"], ascending=[True, False]).itertuples():
        lines.append(
            f"| {row.arm} | {row.env_id} | {row.seed} | {row.final_mean:.1f} | {row.gradient_steps:,} "
            f"| {row.train_wall_s:.0f} | {row.n_members} |"
        )
    return "\n".join(lines)


def timing_table(timing: pd.DataFrame, runs: pd.DataFrame) -> tuple[str, dict[str, float], dict[str, float]]:
    """
    The timing sittings: both arms' gradient steps and wall and CPU time of learn per environment, BDQN's wall time over
    DQN's of the same sitting, and whether each timing run scored what the reporting run of the same arm and seed did;
    where the block changed since a sitting, that sitting's timing run is the block before's
    (:data:`~research.harness.classic_suite.PREVIOUS`). Each sitting (the ``sitting`` column: 1, 2, ...) ran both arms
    side by side on an otherwise idle machine; a ratio is only taken within one.

    :return: The Markdown table, and the wall-time ratio over DQN's per environment of BDQN's block and of the block
        before, where it and DQN ran in one sitting (the latest such sitting)
    """
    lines = [
        "| env | sitting | seed | arm | gradient steps (per env step) | wall of learn (s) | CPU of learn (s) | score "
        "| reporting run's score | BDQN / DQN wall |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    ratios: dict[str, dict[str, float]] = {"bdqn": {}, PREVIOUS: {}}
    reporting = runs.set_index(["arm", "env_id", "seed"]).final_mean
    timing = timing.assign(sitting=sittings(timing))
    for env_id in ENVS:
        for sitting, rows in timing[timing.env_id == env_id].groupby("sitting", sort=True):
            group = rows.set_index("arm")
            if group.index.has_duplicates:
                raise ValueError(f"timing sitting {sitting} has two runs of one arm on {env_id}: {list(group.index)}")
            sitting_ratios = {
                arm: float(group.loc[arm, "train_wall_s"] / group.loc["dqn", "train_wall_s"])
                for arm in ratios
                if {arm, "dqn"} <= set(group.index)
            }
            for arm, value in sitting_ratios.items():
                ratios[arm][env_id] = value
            for arm in ("dqn", "bdqn", PREVIOUS):
                if arm not in group.index:
                    continue
                row = group.loc[arm]
                same = reporting.get((arm, env_id, int(row.seed)), float("nan"))
                ratio = f"{sitting_ratios[arm]:.2f}x" if arm in sitting_ratios else ""
                lines.append(
                    f"| {env_id} | {sitting} | {int(row.seed)} | {arm} | {int(row.gradient_steps):,} "
                    f"({row.gradient_steps / row.env_steps:.2f}) | {row.train_wall_s:.0f} | {row.train_cpu_s:.0f} "
                    f"| {row.final_mean:.1f} | {_fmt(same)} | {ratio} |"
                )
    if {"date", "commit"} <= set(timing.columns):
        described = [
            f"sitting {sitting}: {', '.join(sorted(set(rows.date.astype(str))))} at "
            f"{', '.join(sorted(set(rows.commit.astype(str))))}"
            for sitting, rows in timing.groupby("sitting", sort=True)
        ]
        lines += ["", "The sittings (date and commit of their runs): " + "; ".join(described) + "."]
    return "\n".join(lines), ratios["bdqn"], ratios[PREVIOUS]


#: Search runs shown beside the reporting runs in the member figure: Lunar Lander with 400 members (values that run away)
MEMBER_SEARCH_RUNS = {"LunarLander-v3": ("search/ll1_zo_c250_g1", "search/ll1_ws_c250_g1", "search/ll1_ws_c250_g4")}


def _tenths(group: pd.DataFrame, column: str) -> tuple[float, float]:
    """Mean of ``column`` over the first and the last tenth of a model's members (its live residual left out)."""
    merged = group[(group.member > 0) & (group.member <= group.n_members)]
    tenth = max(1, round(int(merged.n_members.iloc[0]) / 10))
    return float(merged[merged.member <= tenth][column].mean()), float(
        merged[merged.member > merged.member.max() - tenth][column].mean()
    )


def members_table(members: pd.DataFrame, arms: list[str] | None = None) -> str:
    """
    The member diagnostics (``classic_suite_members.csv``, ``research/harness/classic_members.py``) per environment and arm:
    the Bellman error of the acting network and, for BDQN, the residual each member was fitted to, its fit and its size
    over the first and the last tenth of the members; means over the models (the reporting seeds, or one search run).

    :param members: The rows of the models
    :param arms: The arms to show, in this order, with every model of theirs; ``None``: the reporting arms on the
        reporting seeds (:data:`ARM_LABELS`) and the search runs of :data:`MEMBER_SEARCH_RUNS`
    """
    lines = [
        r"| env | arm | models | members | \|Q(s, a)\| | Bellman error of Q | \|y_k\| first / last tenth "
        r"| \|m_k\| first / last tenth | relative fit error first / last tenth |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    if arms is None:
        shown = members[~members.arm.str.startswith("search/") & members.seed.isin(REPORT_SEEDS)]
        extra = [members[members.arm.isin(runs) & (members.env_id == env)] for env, runs in MEMBER_SEARCH_RUNS.items()]
        frame = pd.concat([shown, *extra])
    else:
        frame = members[members.arm.isin(arms)]
    for env_id in ENVS:
        order = [*ARM_LABELS, *MEMBER_SEARCH_RUNS.get(env_id, ())] if arms is None else arms
        for arm in [arm for arm in order if arm in set(frame[frame.env_id == env_id].arm)]:
            group = frame[(frame.env_id == env_id) & (frame.arm == arm)]
            acting = group[group.member == 0]
            cells = [
                f"{len(acting)}",
                f"{acting.n_members.mean():.0f}",
                f"{acting.contribution.mean():.2f}",
                f"{acting.residual.mean():.3f}",
            ]
            if acting.n_members.max() > 0:
                per_model = [
                    [*_tenths(model, "residual"), *_tenths(model, "contribution"), *_tenths(model, "relative_fit_error")]
                    for _, model in group.groupby("seed")
                ]
                mean = np.mean(per_model, axis=0)
                cells += [f"{mean[0]:.3f} / {mean[1]:.3f}", f"{mean[2]:.3f} / {mean[3]:.3f}", f"{mean[4]:.2f} / {mean[5]:.2f}"]
            else:
                cells += ["", "", ""]
            lines.append(f"| {env_id} | {arm} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_members(members: pd.DataFrame, path: Path) -> None:
    """Per environment: the residual ``|y_k|`` each member was fitted to and its fit error ``|m_k - y_k|`` over ``k``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(ENVS), figsize=(4 * len(ENVS), 3.4))
    for axis, env_id in zip(axes, ENVS, strict=True):
        runs = [("bdqn", "BDQN block"), *((arm, arm.removeprefix("search/")) for arm in MEMBER_SEARCH_RUNS.get(env_id, ()))]
        for index, (arm, label) in enumerate(runs):
            group = members[(members.env_id == env_id) & (members.arm == arm) & (members.member > 0)]
            if arm == "bdqn":
                group = group[group.seed.isin(REPORT_SEEDS)]
            group = group[group.member <= group.n_members]
            if group.empty:
                continue
            mean = group.groupby("member")[["residual", "fit_error"]].mean()
            n_models = group.seed.nunique()
            color = f"C{index}"
            axis.plot(mean.index, mean.residual, color=color, label=f"{label}: |y_k| ({n_models} model{'s' * (n_models > 1)})")
            axis.plot(mean.index, mean.fit_error, color=color, linestyle=":", label=f"{label}: |m_k - y_k|")
        axis.set_title(env_id)
        if not axis.lines:
            axis.text(0.5, 0.5, "no BDQN models measured yet", ha="center", va="center", transform=axis.transAxes)
            continue
        axis.set_yscale("log")
        axis.set_xlabel("member k (merge order)")
        axis.legend(fontsize=5.5, loc="best", framealpha=0.6)
    axes[0].set_ylabel("mean over the final policy's transitions")
    figure.suptitle(
        "Bellman residual y_k each member was fitted to (solid) and its fit error (dotted), "
        "on 3 greedy episodes of the final model",
        fontsize=10,
    )
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _sections(data: Path) -> tuple[str, str, dict[str, np.ndarray]]:
    """
    The page's two generated sections (the status line, then the body) and the aggregate's score matrices (for its
    performance profile), computed once per state of the data files.
    """
    data = Path(data).resolve()
    files = tuple(
        (path.name, path.stat().st_mtime_ns, path.stat().st_size) for path in sorted(data.glob("classic_suite_*.csv"))
    )
    return _computed(data, files)


@functools.lru_cache(maxsize=4)
def _computed(data: Path, files: tuple[tuple[str, int, int], ...]) -> tuple[str, str, dict[str, np.ndarray]]:
    """:func:`_sections` for the data files in the state ``files`` describes."""
    runs = pd.read_csv(data / "classic_suite_runs.csv")
    runs = runs[runs.seed.isin(REPORT_SEEDS)]
    table = score_table(runs)
    timing_path = data / "classic_suite_timing.csv"
    timing_runs = pd.read_csv(timing_path) if timing_path.exists() else pd.DataFrame()
    timing, ratios, previous_ratios = timing_table(timing_runs, runs) if not timing_runs.empty else ("", {}, {})
    iqm, matrices = aggregate(runs, [arm for arm in ARM_LABELS if arm in set(runs.arm)])
    parts = ["### Verdicts", "", verdicts(runs, table, ratios, previous_ratios), ""]
    parts += ["### Scores and compute", "", markdown_table(table), ""]
    if timing:
        parts += ["### Timing sittings (both arms on one seed, two runs at a time, nothing else running)", "", timing, ""]
    head = status(table)
    parts += ["### Aggregate over the four environments", "", iqm, ""]
    if matrices:
        parts += ["![performance profile](images/benchmark_profile.png)", ""]
    parts += ["### Learning curves", "", "![learning curves](images/benchmark_curves.png)", ""]
    members_path = data / "classic_suite_members.csv"
    if members_path.exists():
        parts += [
            "### Members: what each one fits and how well (final models, `research/harness/classic_members.py`)",
            "",
            members_table(pd.read_csv(members_path)),
            "",
            "![member diagnostics](images/benchmark_members.png)",
            "",
        ]
    search_path = data / "classic_suite_search.csv"
    if search_path.exists():
        parts += [
            "### Search runs (search seeds; no reporting seed was used to choose)",
            "",
            search_table(pd.read_csv(search_path)),
        ]
    return head, "\n".join(parts), matrices


def status_section(data: Path) -> str:
    """The generated section ``benchmark-status``: where the goals stand, in a paragraph."""
    return _sections(data)[0]


def body_section(data: Path) -> str:
    """The generated section ``benchmark``: verdicts, tables, aggregate, members and search runs."""
    return _sections(data)[1]


def draw(data: Path, images: Path) -> list[Path]:
    """
    Draw the page's figures from the data folder into ``images``.

    :return: The figures drawn
    """
    images.mkdir(parents=True, exist_ok=True)
    curves = pd.read_csv(data / "classic_suite_curves.csv")
    drawn = [images / "benchmark_curves.png"]
    plot_curves(curves[curves.seed.isin(REPORT_SEEDS)], drawn[0])
    matrices = _sections(data)[2]  # the aggregate the body section computed, not a second rliable bootstrap
    if matrices:
        drawn.append(images / "benchmark_profile.png")
        plot_profile(matrices, drawn[-1])
    members_path = data / "classic_suite_members.csv"
    if members_path.exists():
        drawn.append(images / "benchmark_members.png")
        plot_members(pd.read_csv(members_path), drawn[-1])
    return drawn


#: The page's generated sections -> their renderer of the data folder
SECTIONS = {"benchmark-status": status_section, "benchmark": body_section}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Recompute docs/benchmark.md from docs/data/classic_suite_*.csv")
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--page", type=Path, default=PAGE)
    args = parser.parse_args(argv)
    rewrite_page(args.page, {name: render(args.data) for name, render in SECTIONS.items()})
    draw(args.data, args.page.parent / "images")
    print(f"wrote {args.page}")


if __name__ == "__main__":
    main()
