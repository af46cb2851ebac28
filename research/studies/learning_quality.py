"""
The learning-quality study on the thesis' Swing-Up Pendulum (``python -m research learning-quality``, reported on
the documentation's learning-quality page): which design of BDQN's residual makes it at least as good as DQN with
fewer hidden neurons (thesis section 4.2.1).

Protocol (thesis sections 4.1-4.2.1): ``sb3_bdqn/PendulumSwingUp-v0``, Table 4.1 settings from the Zoo files
(``hyperparams/bdqn.yml``, ``hyperparams/dqn_baseline.yml``), C = 200, 30 iterations; after every iteration the
greedy policy is scored over 5 episodes of 200 steps from random states (unscaled rewards summed, averaged over the
episodes: the runner's protocol). 10 seeds; means over seeds with bootstrap 95% confidence intervals.

Parts:

1. ablation: BDQN variants (:data:`BDQN_VARIANTS`: how a new residual starts, Adam state across merges, gradient
   clipping, loss, gradient steps per environment step, shrinkage) at 10 and 20 hidden neurons, with the DQN baseline
   at 5, 10 and 20 neurons and DQN with 2 gradient steps per environment step (the compute of the 2-step BDQN
   variants);
2. grid (the follow-up, thesis Fig. 4.3): hidden 2-20 x iterations 1-30 for the best BDQN variant (by the criterion
   of :func:`choose_best`), DQN, and DQN with the best variant's gradient steps if they differ.

The grid reports the best variant on the seeds that chose it (0-9, :data:`PENDULUM_DEFAULTS`); the thesis' figures
(:mod:`~research.studies.thesis`) report the chosen defaults on seeds 10-19.

The settings (the variants and their overrides, the seeds and what the study chose on them, the profiles) are the
study file ``research/studies/learning_quality.yml`` (:data:`STUDY`); this module holds the code that builds the
runs, chooses the best variant and reports.

Runs that two parts share run once; finished runs under ``--out`` are not rerun. The experiment's folder gets
``results.csv``, ``per_run.csv``, ``summary.csv`` (per variant and hidden size), ``curves.csv`` (seed means per
iteration), ``learning_quality_grid.csv`` (the grid's curves), the two Markdown tables, the figures and
``summary.json`` (the best variant, the criterion, the targets: :func:`target_checks`).
"""

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from research.report.plots import plot_heatmaps, plot_learning_curves, pyplot
from research.report.verdicts import MINUS, difference, interval, number, side, table_markdown
from research.harness.data import read_data
from research.harness.runner import Choice, Context, RunSpec
from research.harness.statistics import aggregate, bootstrap_ci, bootstrap_difference_ci, run_metrics
from research.harness.study_file import read_study, study_experiment, study_path

#: The study's settings (``research/studies/learning_quality.yml``, :mod:`~research.harness.study_file`)
STUDY_FILE = study_path("learning-quality")
#: The study file's contents, checked (:func:`~research.harness.study_file.read_study`)
STUDY: dict[str, Any] = read_study(STUDY_FILE)

#: BDQN variants (label -> constructor overrides of ``hyperparams/bdqn.yml``): every variant states all studied options
BDQN_VARIANTS: dict[str, dict[str, Any]] = {
    label: dict(arm.get("overrides", {})) for label, arm in STUDY["arms"].items() if arm["algo"] == "bdqn"
}
#: DQN baselines (label -> overrides of ``hyperparams/dqn_baseline.yml``)
DQN_VARIANTS: dict[str, dict[str, Any]] = {
    label: dict(arm.get("overrides", {})) for label, arm in STUDY["arms"].items() if arm["algo"] == "dqn_baseline"
}
#: Algorithm 2 as written: a default-initialised residual, a fresh Adam, SB3's clipping at norm 10, Huber, 1 step
LITERAL: dict[str, Any] = BDQN_VARIANTS["literal"]

#: What the study chose, on which seeds (its study file's ``seeds.chosen``): the defaults of BDQN and of the Pendulum
#: block of ``hyperparams/bdqn.yml`` (the best variant of the ablation, ``zero_output_noclip_gs2``); every figure that
#: reports them reports them on other seeds
PENDULUM_DEFAULTS = Choice(
    STUDY["seeds"]["chosen"][0]["chose"],
    STUDY["seeds"]["chosen"][0]["study"],
    STUDY["seeds"]["chosen"][0]["env_id"],
    tuple(STUDY["seeds"]["chosen"][0]["seeds"]),
)


def _spec(variant: str, hidden: int, seed: int, settings: dict[str, Any]) -> RunSpec:
    algo, overrides = ("bdqn", BDQN_VARIANTS[variant]) if variant in BDQN_VARIANTS else ("dqn_baseline", DQN_VARIANTS[variant])
    return RunSpec(algo, seed=seed, hidden=hidden, overrides=overrides, variant=variant, n_iterations=settings["iterations"])


def dqn_label(gradient_steps: int) -> str:
    """The DQN baseline with as many gradient steps per environment step."""
    return "dqn" if gradient_steps == 1 else f"dqn_gs{gradient_steps}"


def _grid_dqn_labels(best: str) -> list[str]:
    return sorted({"dqn", dqn_label(BDQN_VARIANTS[best]["gradient_steps"])})


def ablation_specs(settings: dict[str, Any], seeds: Sequence[int], smoke: bool = False) -> list[RunSpec]:
    """
    Part 1: the BDQN variants at the ablation's hidden sizes, DQN at its sizes and 2-step DQN at the ablation's.

    :param settings: The profile's settings
    :param seeds: Seeds
    :param smoke: Smoke profile (the same settings, fewer of them)
    :return: The runs
    """
    hidden_sizes = settings["ablation_hidden"]
    specs = [_spec(v, h, s, settings) for v in settings["variants"] for h in hidden_sizes for s in seeds]
    specs += [_spec("dqn", h, s, settings) for h in settings["dqn_hidden"] for s in seeds]
    specs += [_spec("dqn_gs2", h, s, settings) for h in hidden_sizes for s in seeds]
    return specs


def grid_specs(settings: dict[str, Any], seeds: Sequence[int], best: str) -> list[RunSpec]:
    """
    Part 2: the grid of hidden sizes for the best variant, DQN and DQN with the best variant's gradient steps.

    :param settings: The profile's settings
    :param seeds: Seeds
    :param best: The best variant (:func:`choose_best`)
    :return: The runs
    """
    specs = [_spec(best, h, s, settings) for h in settings["grid_hidden"] for s in seeds]
    specs += [_spec(label, h, s, settings) for label in _grid_dqn_labels(best) for h in settings["grid_hidden"] for s in seeds]
    return specs


def choose_best(summary: pd.DataFrame, variants: Sequence[str], hidden_sizes: Sequence[int]) -> tuple[str | None, pd.Series]:
    """
    The study's criterion: the highest mean, over the ablation's hidden sizes, of the mean score over the late window
    (the seed mean of each run's mean over iterations 20-30). It was committed together with the study's results, so
    the history does not show whether it was fixed before them.

    :param summary: :func:`~research.harness.statistics.aggregate` of the per-run metrics by variant and hidden
        size (``late_mean_mean``)
    :param variants: The BDQN variants to choose from
    :param hidden_sizes: The ablation's hidden sizes
    :return: The best variant (``None`` if none ran) and the criterion of every variant, best first
    """
    bdqn = summary[summary["variant"].isin(variants) & summary["hidden"].isin(hidden_sizes)]
    criterion = bdqn.groupby("variant")["late_mean_mean"].mean().sort_values(ascending=False)
    return (str(criterion.index[0]) if len(criterion) else None), criterion


def _grid_after_ablation(rows: pd.DataFrame, settings: dict[str, Any], seeds: Sequence[int], smoke: bool) -> list[RunSpec]:
    """The follow-up: the grid of the variant that the ablation's rows choose."""
    summary = aggregate(run_metrics(rows, late=tuple(settings["late"])), ["variant", "hidden"], ["late_mean"])
    best, _ = choose_best(summary, settings["variants"], settings["ablation_hidden"])
    return grid_specs(settings, seeds, best) if best is not None else []


def _fmt(mean: float, low: float, high: float) -> str:
    if np.isnan(mean):
        return "n/a"
    if np.isnan(low):
        return f"{mean:.0f}"
    return f"{mean:.0f} [{low:.0f}, {high:.0f}]"


def markdown_table(summary: pd.DataFrame, labels: list[str], hidden_sizes: Sequence[int], late: Sequence[int]) -> str:
    """Variants as rows; per hidden size the score after the last iteration and the mean over the late window."""
    header = ["variant"]
    for hidden in hidden_sizes:
        header += [f"h={hidden} final", f"h={hidden} it {late[0]}-{late[1]}"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label in labels:
        cells = [label]
        for hidden in hidden_sizes:
            row = summary[(summary["variant"] == label) & (summary["hidden"] == hidden)]
            if row.empty:
                cells += ["", ""]
                continue
            r = row.iloc[0]
            cells += [
                _fmt(r["final_mean"], r["final_low"], r["final_high"]),
                _fmt(r["late_mean_mean"], r["late_mean_low"], r["late_mean_high"]),
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def grid_markdown(summary: pd.DataFrame, curves: pd.DataFrame, labels: list[str], hidden_sizes: Sequence[int]) -> str:
    """Hidden sizes as rows; per label the mean late-window score, the final score and the seed-mean curve's peak."""
    header = ["hidden"]
    for label in labels:
        header += [f"{label} it 20-30", f"{label} final", f"{label} peak (k)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for hidden in hidden_sizes:
        cells = [str(hidden)]
        for label in labels:
            row = summary[(summary["variant"] == label) & (summary["hidden"] == hidden)]
            curve = curves[(curves["variant"] == label) & (curves["hidden"] == hidden)]
            if row.empty or curve.empty:
                cells += ["", "", ""]
                continue
            r = row.iloc[0]
            peak = curve.loc[curve["score_mean"].idxmax()]
            cells += [
                _fmt(r["late_mean_mean"], r["late_mean_low"], r["late_mean_high"]),
                _fmt(r["final_mean"], r["final_low"], r["final_high"]),
                f"{peak['score_mean']:.0f} ({int(peak['iteration'])})",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_final_vs_hidden(summary: pd.DataFrame, labels: list[str], path: Path, late: Sequence[int]) -> None:
    """Thesis Fig. 4.5 style: score after the last iteration and mean over the late window vs hidden size, 95% CI."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=110)
    for ax, metric, name in (
        (axes[0], "final", "score after the last iteration"),
        (axes[1], "late_mean", f"mean over {late[0]}-{late[1]}"),
    ):
        for index, label in enumerate(labels):
            rows = summary[summary["variant"] == label].sort_values("hidden")
            if rows.empty:
                continue
            offset = (index - (len(labels) - 1) / 2) * 0.15
            yerr = np.vstack([rows[f"{metric}_mean"] - rows[f"{metric}_low"], rows[f"{metric}_high"] - rows[f"{metric}_mean"]])
            ax.errorbar(rows["hidden"] + offset, rows[f"{metric}_mean"], yerr=yerr, marker="o", capsize=3, label=label)
        ax.axhline(-200, color="grey", linestyle=":", linewidth=1)
        ax.set_xlabel("hidden neurons")
        ax.set_ylabel("greedy score (mean over seeds, 95% CI)")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def target_met(low: float, bound: float) -> bool:
    """
    Whether a target is met: only where the interval says so, its lower bound at ``bound`` or above (a mean above the
    bound whose interval reaches below it is not met); never without an interval.

    :param low: The lower bound of the 95% interval (NaN without one)
    :param bound: The target: 0 for a difference that must be at least 0, the score to reach otherwise
    :return: Whether the target is met
    """
    return bool(np.isfinite(low) and low >= bound)


def target_checks(per_run: pd.DataFrame, best: str, late: Sequence[int]) -> dict[str, Any]:
    """
    The study's targets for the best variant: its mean late-window score at 8 and 10 hidden neurons at least DQN's (DQN
    with 1 gradient step, and with the best variant's gradient steps), and a mean score of -200 or better after the
    last iteration at 20 neurons. Differences come with bootstrap 95% intervals over the seeds; a target is ``met``
    only where its interval says so (:func:`target_met`).

    :param per_run: :func:`~research.harness.statistics.run_metrics` of the study's runs
    :param best: The best variant
    :param late: The late window
    :return: One entry per target, with ``met``
    """
    checks: dict[str, Any] = {}

    def sample(label: str, hidden: int, metric: str) -> np.ndarray:
        return per_run[(per_run["variant"] == label) & (per_run["hidden"] == hidden)][metric].to_numpy()

    for hidden in (8, 10):
        for dqn in _grid_dqn_labels(best):
            bdqn_values, dqn_values = sample(best, hidden, "late_mean"), sample(dqn, hidden, "late_mean")
            difference, low, high = bootstrap_difference_ci(bdqn_values, dqn_values)
            checks[f"h{hidden}_late_{best}_minus_{dqn}"] = dict(
                window=list(late),
                bdqn=float(np.mean(bdqn_values)) if len(bdqn_values) else None,
                dqn=float(np.mean(dqn_values)) if len(dqn_values) else None,
                difference=difference,
                difference_ci95=[low, high],
                met=target_met(low, 0.0),
            )
    mean, low, high = bootstrap_ci(sample(best, 20, "final"))
    checks[f"h20_final_{best}"] = dict(mean=mean, ci95=[low, high], threshold=-200.0, met=target_met(low, -200.0))
    finals = {
        label: float(np.mean(sample(label, 20, "final")))
        for label in per_run["variant"].unique()
        if label in BDQN_VARIANTS and len(sample(label, 20, "final"))
    }
    if finals:
        best_final = max(finals, key=finals.__getitem__)
        mean, low, high = bootstrap_ci(sample(best_final, 20, "final"))
        checks["h20_final_best_of_all_variants"] = dict(
            variant=best_final, mean=mean, ci95=[low, high], threshold=-200.0, met=target_met(low, -200.0)
        )
    return checks


def _report(rows: pd.DataFrame, context: Context) -> tuple[pd.DataFrame, dict[str, Any]]:
    settings, out = context.settings, context.out
    late = tuple(settings["late"])
    variants = [v for v in settings["variants"] if v in set(rows["variant"])]
    per_run = run_metrics(rows, late=late)
    per_run.to_csv(out / "per_run.csv", index=False)
    summary = aggregate(per_run, ["variant", "hidden"], ["final", "late_mean", "best", "wall_time_s"])
    curves = aggregate(rows, ["variant", "hidden", "iteration"], ["score"], n_resamples=2000)
    curves.to_csv(out / "curves.csv", index=False)
    best, criterion = choose_best(summary, variants, settings["ablation_hidden"])
    hidden_sizes = tuple(sorted({*settings["dqn_hidden"], *settings["ablation_hidden"]}))
    (out / "ablation_table.md").write_text(markdown_table(summary, [*variants, "dqn", "dqn_gs2"], hidden_sizes, late))

    # the no-clip twins of 1-step variants are left out of the plot: clipping hardly ever acts (see the table)
    single = [v for v in variants if BDQN_VARIANTS[v]["gradient_steps"] == 1 and "noclip" not in v] + ["dqn"]
    double = [v for v in variants if BDQN_VARIANTS[v]["gradient_steps"] == 2] + ["dqn_gs2", "dqn"]
    title = f"Pendulum, C = 200, {rows['seed'].nunique()} seeds"
    hidden = settings["ablation_hidden"]
    plot_learning_curves(rows, out / "learning_quality_curves_gs1.png", single, hidden, f"{title}, 1 gradient step")
    plot_learning_curves(rows, out / "learning_quality_curves_gs2.png", double, hidden, f"{title}, 2 gradient steps")
    headline: dict[str, Any] = dict(best_variant=best, criterion={key: float(value) for key, value in criterion.items()})
    if best is not None:
        dqn_labels = _grid_dqn_labels(best)
        (out / "grid_table.md").write_text(grid_markdown(summary, curves, [best, *dqn_labels], settings["grid_hidden"]))
        curves[curves["variant"].isin([best, *dqn_labels])].to_csv(out / "learning_quality_grid.csv", index=False)
        plot_final_vs_hidden(summary, [best, *dqn_labels], out / "learning_quality_vs_hidden.png", late)
        for label in dqn_labels:
            plot_heatmaps(
                rows[rows["variant"] == best],
                rows[rows["variant"] == label],
                out / f"learning_quality_heatmaps_{label}.png",
                (f"BDQN {best}", label.replace("_", " ")),
                list(settings["grid_hidden"]),
                settings["iterations"],
                f"{title}: mean greedy score per hidden size and iteration (thesis Fig. 4.3)",
            )
        headline["targets"] = target_checks(per_run, best, late) if context.profile == "full" else {}
    runs = per_run.drop_duplicates("run_id")["wall_time_s"]
    # what the runs took together, whether this invocation ran them or found them finished
    headline.update(mean_run_wall_time_s=float(runs.mean()), total_run_wall_time_s=float(runs.sum()))
    return summary, headline


#: The study, built from its study file
LEARNING_QUALITY = study_experiment(STUDY, STUDY_FILE, globals())

#: The sections of the page that ``python -m research report`` writes from the data file ``learning-quality.csv``
#: (:func:`page_section`), each named ``learning-quality-NAME`` there
SECTION_NAMES = ("ablation", "comparisons", "grid", "targets", "compute")


def data_runs(table: pd.DataFrame, late: tuple[int, int]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """
    The data file's rows in the runner's columns and their per-run metrics (:func:`~research.harness.statistics.run_metrics`).

    :param table: The data file (a row per run and iteration: ``arm``, ``hidden``, ``seed``, ``iteration``, ...)
    :param late: The late window
    :return: The rows and the per-run metrics
    """
    rows = table.rename(columns={"arm": "variant"})
    rows["algo"] = ["bdqn" if variant in BDQN_VARIANTS else "dqn_baseline" for variant in rows["variant"]]
    rows["env_id"] = STUDY["blocks"]["bdqn"]["keys"][0]
    rows["run_id"] = rows["variant"] + "-h" + rows["hidden"].astype(str) + "-s" + rows["seed"].astype(str)
    return rows, run_metrics(rows, late=late)


def comparisons_markdown(
    rows: pd.DataFrame, per_run: pd.DataFrame, comparisons: Sequence[dict[str, str]], hidden_sizes: Sequence[int]
) -> str:
    """
    The study file's comparisons of two arms: per hidden size the difference of the late-window scores (``a - b``,
    seeds resampled per arm, :func:`~research.report.verdicts.difference`) and its side; and how many of ``a``'s runs
    scored exactly as ``b``'s run of the same hidden size and seed after every iteration.

    :param rows: The runs' rows (:func:`data_runs`)
    :param per_run: :func:`~research.harness.statistics.run_metrics` of the runs
    :param comparisons: ``a``, ``b`` and ``tests`` (what the pair tests) of each
    :param hidden_sizes: The hidden sizes (a column each)
    :return: The Markdown table
    """

    def values(label: str, hidden: int) -> np.ndarray:
        group = per_run[(per_run["variant"] == label) & (per_run["hidden"] == hidden)]
        return group.sort_values("seed")["late_mean"].to_numpy()

    def curves(label: str) -> dict[tuple[int, int], tuple[float, ...]]:
        group = rows[(rows["variant"] == label) & rows["hidden"].isin(hidden_sizes)].sort_values("iteration")
        return {key: tuple(run["score"]) for key, run in group.groupby(["hidden", "seed"])}

    lines = []
    for pair in comparisons:
        cells = [f"`{pair['a']}` {MINUS} `{pair['b']}`", pair["tests"]]
        for hidden in hidden_sizes:
            result = difference(values(pair["a"], hidden), values(pair["b"], hidden))
            cells.append(f"{result.text()}: {result.side}" if result.n_a and result.n_b else "not run")
        a, b = curves(pair["a"]), curves(pair["b"])
        cells.append(f"{sum(a[key] == b.get(key) for key in a)} of {len(a)}")
        lines.append(cells)
    header = ["difference", "what it tests", *(f"h={hidden}" for hidden in hidden_sizes), "runs with the same scores"]
    return table_markdown(header, lines)


def region_markdown(curves: pd.DataFrame, labels: Sequence[str]) -> str:
    """
    The first label's seed-mean curves against each other label's over the thesis' region of Fig. 4.3 where it saw
    BDQN ahead (the study file's ``protocol.thesis_region``): the mean over its cells of the difference of seed means.

    :param curves: Seed means per variant, hidden size and iteration (``score_mean``)
    :param labels: The best variant, then the DQN arms
    :return: One sentence
    """
    region = STUDY["protocol"]["thesis_region"]
    (low_h, high_h), (low_k, high_k) = region["hidden"], region["iterations"]
    cells = curves[curves["hidden"].between(low_h, high_h) & curves["iteration"].between(low_k, high_k)]
    means = cells.pivot_table(index=["hidden", "iteration"], columns="variant", values="score_mean")
    best, *others = labels
    parts = [f"{number(float((means[best] - means[other]).mean()), sign=True)} against `{other}`" for other in others]
    return (
        f"Over the thesis' region of Fig. 4.3 where it saw BDQN ahead ({low_h}-{high_h} neurons, iterations "
        f"{low_k}-{high_k}), `{best}`'s seed means differ by {' and '.join(parts)} (the mean over the region's cells of "
        "the difference of seed means; no interval)."
    )


def targets_markdown(targets: dict[str, Any], best: str) -> str:
    """The targets of :func:`target_checks` as a table: what, the numbers, and whether the interval says it is met."""
    rows = []
    for hidden in (8, 10):
        for dqn in _grid_dqn_labels(best):
            check = targets[f"h{hidden}_late_{best}_minus_{dqn}"]
            low, high = check["difference_ci95"]
            rows.append(
                [
                    f"`{best}`'s late-window mean ≥ `{dqn}`'s at {hidden} neurons",
                    f"{number(check['bdqn'])} vs {number(check['dqn'])}: difference "
                    f"{interval(check['difference'], low, high, sign=True)}",
                    "yes" if check["met"] else "not shown" if side(low, high) == "not distinguishable" else "no",
                ]
            )
    for key, who in ((f"h20_final_{best}", f"`{best}`"), ("h20_final_best_of_all_variants", "the best variant")):
        check = targets[key]
        name = f" (`{check['variant']}`)" if "variant" in check else ""
        rows.append(
            [
                f"{who}'s score after the last iteration at 20 neurons ≥ {check['threshold']:.0f}",
                f"{interval(check['mean'], *check['ci95'])}{name}",
                "yes" if check["met"] else "not shown" if check["ci95"][1] >= check["threshold"] else "no",
            ]
        )
    return table_markdown(["target (every seed of the data)", "result", "met?"], rows)


def compute_markdown(per_run: pd.DataFrame) -> str:
    """Per arm: gradient steps per environment step, runs, and the median and total wall time of a run."""
    lines = []
    for label, group in per_run.groupby("variant", sort=False):
        lines.append(
            [
                f"`{label}`",
                f"{int(group['gradient_steps'].iloc[0])}",
                f"{len(group)}",
                f"{group['wall_time_s'].median():.1f} s",
                f"{group['wall_time_s'].sum():.0f} s",
            ]
        )
    total = per_run["wall_time_s"].sum()
    table = table_markdown(["arm", "gradient steps per env step", "runs", "median wall time of a run", "all its runs"], lines)
    return f"{table}\n\n{len(per_run)} runs, {total:.0f} s of run wall time in all ({total / len(per_run):.1f} s a run)."


def page_sections(table: pd.DataFrame) -> dict[str, str]:
    """
    The page's generated sections from the data file alone: the ablation table, the comparisons of the study file,
    the grid of the best variant (by :func:`choose_best` on these data) against DQN, the targets, the compute.

    :param table: The data file (``docs/data/learning-quality.csv``)
    :return: Section name (:data:`SECTION_NAMES`) -> its Markdown
    :raises ValueError: If the data hold no run of a BDQN variant of the ablation
    """
    settings = LEARNING_QUALITY.settings("full")
    late = (int(settings["late"][0]), int(settings["late"][1]))
    rows, per_run = data_runs(table, late)
    summary = aggregate(per_run, ["variant", "hidden"], ["final", "late_mean", "best", "wall_time_s"])
    curves = aggregate(rows, ["variant", "hidden", "iteration"], ["score"], n_resamples=2000)
    variants = [v for v in settings["variants"] if v in set(rows["variant"])]
    best, _ = choose_best(summary, variants, settings["ablation_hidden"])
    if best is None:
        raise ValueError(f"the data hold no run of the ablation's BDQN variants {list(settings['variants'])}")
    hidden_sizes = tuple(sorted({*settings["dqn_hidden"], *settings["ablation_hidden"]}))
    labels = [best, *_grid_dqn_labels(best)]
    return dict(
        ablation=markdown_table(summary, [*variants, "dqn", "dqn_gs2"], hidden_sizes, late).rstrip("\n"),
        comparisons=comparisons_markdown(rows, per_run, STUDY["protocol"]["comparisons"], settings["ablation_hidden"]),
        grid=grid_markdown(summary, curves, labels, settings["grid_hidden"]) + "\n" + region_markdown(curves, labels),
        targets=targets_markdown(target_checks(per_run, best, late), best),
        compute=compute_markdown(per_run),
    )


@functools.lru_cache(maxsize=1)
def _sections(data_file: str, modified: float) -> dict[str, str]:
    """:func:`page_sections` of a data file, computed once per file and modification time."""
    return page_sections(read_data(data_file))


def page_section(name: str, data: Path) -> str:
    """
    One of the page's generated sections (:data:`SECTION_NAMES`) from the data folder's ``learning-quality.csv``.

    :param name: The section
    :param data: The data folder (``docs/data``)
    :return: Its Markdown; a line saying that the data file is missing where it is
    """
    path = Path(data) / "learning-quality.csv"
    if not path.is_file():
        return f"No per-run data file `{path.name}` in {data}: run the study and publish it (`--publish docs`)."
    return _sections(str(path), path.stat().st_mtime)[name]


__all__ = [
    "BDQN_VARIANTS",
    "DQN_VARIANTS",
    "LEARNING_QUALITY",
    "LITERAL",
    "PENDULUM_DEFAULTS",
    "SECTION_NAMES",
    "STUDY",
    "ablation_specs",
    "choose_best",
    "comparisons_markdown",
    "data_runs",
    "dqn_label",
    "grid_specs",
    "page_section",
    "page_sections",
    "target_checks",
    "target_met",
]
