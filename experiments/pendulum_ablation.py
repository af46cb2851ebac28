"""
Learning-quality study on the thesis' Swing-Up Pendulum (thesis section 4.2.1, docs/learning_quality.md): which design
of BDQN's residual makes it at least as good as DQN with fewer hidden neurons.

Protocol (thesis sections 4.1-4.2.1): ``sb3_bdqn/PendulumSwingUp-v0``, Table 4.1 settings from the Zoo files
(``hyperparams/bdqn.yml``, ``hyperparams/dqn_baseline.yml``), C = 200, 30 iterations; after every iteration the
greedy policy is scored over 5 episodes of 200 steps from random states (unscaled rewards summed, averaged over the
episodes). 10 seeds; means over seeds with bootstrap 95% confidence intervals.

Parts:

1. ablation: BDQN variants (how a new residual starts, Adam state across merges, gradient clipping, loss, gradient
   steps per environment step, shrinkage) at 10 and 20 hidden neurons, with the DQN baseline at 5, 10 and 20 neurons
   and DQN with 2 gradient steps per environment step (the compute of the 2-step BDQN variants);
2. grid (thesis Fig. 4.3): hidden 2-20 x iterations 1-30 for the best BDQN variant (highest mean over hidden 10 and 20
   of the mean score over iterations 20-30), DQN, and DQN with the best variant's gradient steps if they differ.

Runs that two parts share run once; finished runs under ``--out`` are not rerun.

Run: ``python experiments/pendulum_ablation.py --profile full --out runs/ablation`` (``--profile smoke`` for a
seconds-long check, ``--publish`` to copy the figures and summary tables to ``docs/``).
"""

import argparse
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_bdqn import __version__
from sb3_bdqn.experiments import (
    RunSpec,
    aggregate,
    bootstrap_ci,
    bootstrap_difference_ci,
    plot_heatmaps,
    plot_learning_curves,
    run_metrics,
    run_specs,
)

REPO = Path(__file__).resolve().parent.parent

# Algorithm 2 as written: a default-initialised residual, a fresh Adam, SB3's clipping at norm 10, Huber, 1 step
LITERAL: dict[str, Any] = dict(
    policy_kwargs=dict(residual_init="default", reset_optimizer=True, shrinkage=1.0),
    max_grad_norm=10,
    loss="huber",
    gradient_steps=1,
)


def _variant(policy_kwargs: dict[str, Any] | None = None, **kwargs: Any) -> dict[str, Any]:
    """LITERAL with some options changed: every variant states all studied options, whatever the defaults."""
    return {**LITERAL, **kwargs, "policy_kwargs": {**LITERAL["policy_kwargs"], **(policy_kwargs or {})}}


#: BDQN variants (label -> constructor overrides)
BDQN_VARIANTS: dict[str, dict[str, Any]] = {
    "literal": _variant(),
    "literal_gs2": _variant(gradient_steps=2),
    "zero_output": _variant(dict(residual_init="zero_output")),
    "zero_output_noclip": _variant(dict(residual_init="zero_output"), max_grad_norm=None),
    "zero_output_keep_adam": _variant(dict(residual_init="zero_output", reset_optimizer=False)),
    "warm_start": _variant(dict(residual_init="warm_start")),
    "zero_output_shrink0.5": _variant(dict(residual_init="zero_output", shrinkage=0.5)),
    "zero_output_mse": _variant(dict(residual_init="zero_output"), loss="mse"),
    "zero_output_noclip_gs2": _variant(dict(residual_init="zero_output"), max_grad_norm=None, gradient_steps=2),
    "zero_output_keep_adam_noclip_gs2": _variant(
        dict(residual_init="zero_output", reset_optimizer=False), max_grad_norm=None, gradient_steps=2
    ),
    # Round 2, added after round 1 (the variants above) showed the squared loss helping at 20 neurons:
    # is clipping active with the squared loss, and does it add to 2 gradient steps?
    "zero_output_mse_noclip": _variant(dict(residual_init="zero_output"), loss="mse", max_grad_norm=None),
    "zero_output_mse_noclip_gs2": _variant(
        dict(residual_init="zero_output"), loss="mse", max_grad_norm=None, gradient_steps=2
    ),
}

#: DQN baselines (label -> overrides of hyperparams/dqn_baseline.yml)
DQN_VARIANTS: dict[str, dict[str, Any]] = {"dqn": dict(gradient_steps=1), "dqn_gs2": dict(gradient_steps=2)}


@dataclass(frozen=True)
class Profile:
    """Sizes of the study."""

    seeds: tuple[int, ...]
    n_iterations: int
    late: tuple[int, int]
    ablation_hidden: tuple[int, ...]
    dqn_hidden: tuple[int, ...]
    grid_hidden: tuple[int, ...]
    variants: tuple[str, ...]


PROFILES = {
    "full": Profile(
        seeds=tuple(range(10)),
        n_iterations=30,
        late=(20, 30),
        ablation_hidden=(10, 20),
        dqn_hidden=(5, 10, 20),
        grid_hidden=(2, 4, 6, 8, 10, 12, 15, 20),
        variants=tuple(BDQN_VARIANTS),
    ),
    "smoke": Profile(
        seeds=(0,),
        n_iterations=3,
        late=(2, 3),
        ablation_hidden=(10,),
        dqn_hidden=(10,),
        grid_hidden=(4, 10),
        variants=("literal", "zero_output", "zero_output_noclip_gs2"),
    ),
}


def bdqn_spec(variant: str, hidden: int, seed: int, profile: Profile) -> RunSpec:
    return RunSpec(
        "bdqn", seed=seed, hidden=hidden, overrides=BDQN_VARIANTS[variant], variant=variant, n_iterations=profile.n_iterations
    )


def dqn_spec(variant: str, hidden: int, seed: int, profile: Profile) -> RunSpec:
    return RunSpec(
        "dqn_baseline",
        seed=seed,
        hidden=hidden,
        overrides=DQN_VARIANTS[variant],
        variant=variant,
        n_iterations=profile.n_iterations,
    )


def dqn_label(gradient_steps: int) -> str:
    return "dqn" if gradient_steps == 1 else f"dqn_gs{gradient_steps}"


def ablation_specs(profile: Profile) -> list[RunSpec]:
    specs = [bdqn_spec(v, h, s, profile) for v in profile.variants for h in profile.ablation_hidden for s in profile.seeds]
    specs += [dqn_spec("dqn", h, s, profile) for h in profile.dqn_hidden for s in profile.seeds]
    specs += [dqn_spec("dqn_gs2", h, s, profile) for h in profile.ablation_hidden for s in profile.seeds]
    return specs


def grid_specs(profile: Profile, best: str) -> list[RunSpec]:
    gradient_steps = BDQN_VARIANTS[best]["gradient_steps"]
    dqn_labels = sorted({"dqn", dqn_label(gradient_steps)})
    specs = [bdqn_spec(best, h, s, profile) for h in profile.grid_hidden for s in profile.seeds]
    specs += [dqn_spec(label, h, s, profile) for label in dqn_labels for h in profile.grid_hidden for s in profile.seeds]
    return specs


def _fmt(mean: float, low: float, high: float) -> str:
    if np.isnan(mean):
        return "n/a"
    if np.isnan(low):
        return f"{mean:.0f}"
    return f"{mean:.0f} [{low:.0f}, {high:.0f}]"


def markdown_table(summary: pd.DataFrame, labels: list[str], hidden_sizes: tuple[int, ...], late: tuple[int, int]) -> str:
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


def choose_best(summary: pd.DataFrame, variants: tuple[str, ...], hidden_sizes: tuple[int, ...]) -> tuple[str, pd.Series]:
    """The pre-declared criterion: highest mean, over the ablation's hidden sizes, of the mean late-window score."""
    bdqn = summary[summary["variant"].isin(variants) & summary["hidden"].isin(hidden_sizes)]
    criterion = bdqn.groupby("variant")["late_mean_mean"].mean().sort_values(ascending=False)
    return str(criterion.index[0]), criterion


def plot_final_vs_hidden(summary: pd.DataFrame, labels: list[str], path: Path, late: tuple[int, int]) -> None:
    """Thesis Fig. 4.5 style: score after the last iteration and mean over the late window vs hidden size, 95% CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


def target_checks(per_run: pd.DataFrame, best: str, late: tuple[int, int]) -> dict[str, Any]:
    """
    The study's targets for the best variant (docs/learning_quality.md): its mean late-window score at 8 and 10 hidden
    neurons at least DQN's (DQN with 1 gradient step, and with the best variant's gradient steps), and a mean score of
    -200 or better after the last iteration at 20 neurons. Differences come with bootstrap 95% intervals over the seeds.
    """
    gradient_steps = BDQN_VARIANTS[best]["gradient_steps"]
    checks: dict[str, Any] = {}

    def sample(label: str, hidden: int, metric: str) -> np.ndarray:
        return per_run[(per_run["variant"] == label) & (per_run["hidden"] == hidden)][metric].to_numpy()

    for hidden in (8, 10):
        for dqn in sorted({"dqn", dqn_label(gradient_steps)}):
            bdqn_values, dqn_values = sample(best, hidden, "late_mean"), sample(dqn, hidden, "late_mean")
            difference, low, high = bootstrap_difference_ci(bdqn_values, dqn_values)
            checks[f"h{hidden}_late_{best}_minus_{dqn}"] = dict(
                window=list(late),
                bdqn=float(np.mean(bdqn_values)) if len(bdqn_values) else None,
                dqn=float(np.mean(dqn_values)) if len(dqn_values) else None,
                difference=difference,
                difference_ci95=[low, high],
                met=bool(difference >= 0),
            )
    mean, low, high = bootstrap_ci(sample(best, 20, "final"))
    checks[f"h20_final_{best}"] = dict(mean=mean, ci95=[low, high], threshold=-200.0, met=bool(mean >= -200))
    finals = {
        label: float(np.mean(sample(label, 20, "final")))
        for label in per_run["variant"].unique()
        if label in BDQN_VARIANTS and len(sample(label, 20, "final"))
    }
    best_final = max(finals, key=finals.__getitem__)
    checks["h20_final_best_of_all_variants"] = dict(
        variant=best_final, mean=finals[best_final], threshold=-200.0, met=bool(finals[best_final] >= -200)
    )
    return checks


def grid_markdown(summary: pd.DataFrame, curves: pd.DataFrame, labels: list[str], hidden_sizes: tuple[int, ...]) -> str:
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


def machine_info() -> dict[str, Any]:
    import torch as th

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import subprocess

        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "sb3_bdqn"], cwd=REPO, capture_output=True, text=True).stdout
    except OSError:
        commit, dirty = "unknown", ""
    return dict(
        git_commit=commit,
        package_modified_since_commit=bool(dirty.strip()),
        cpu=cpu,
        cores=os.cpu_count(),
        python=platform.python_version(),
        torch=th.__version__,
        sb3_bdqn=__version__,
        platform=platform.platform(),
    )


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", choices=sorted(PROFILES), default="smoke", help="study size (default: smoke)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default runs/ablation-<profile>)")
    parser.add_argument("--no-progress-bar", action="store_true", help="do not show the progress bars")
    parser.add_argument(
        "--publish", action="store_true", help="copy the figures to docs/images/ and the summary tables to docs/data/"
    )
    args = parser.parse_args(argv)
    profile = PROFILES[args.profile]
    out: Path = args.out or Path("runs") / f"ablation-{args.profile}"
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress_bar
    start = time.perf_counter()

    # Part 1: ablation
    print(f"[1/2] ablation: {len(set(ablation_specs(profile)))} runs", flush=True)
    rows = run_specs(ablation_specs(profile), out, jobs=args.jobs, progress=progress, combined_csv=None)
    per_run = run_metrics(rows, late=profile.late)
    summary = aggregate(per_run, ["variant", "hidden"], ["final", "late_mean", "best", "wall_time_s"])
    best, criterion = choose_best(summary, profile.variants, profile.ablation_hidden)
    print(f"best variant (mean over hidden {profile.ablation_hidden} of the mean over iterations {profile.late}): {best}")
    print(criterion.to_string())

    # Part 2: grid for the best variant and DQN (shared runs are reused)
    all_specs = ablation_specs(profile) + grid_specs(profile, best)
    print(f"[2/2] grid: {len(set(grid_specs(profile, best)))} runs, some shared with part 1", flush=True)
    rows = run_specs(all_specs, out, jobs=args.jobs, progress=progress)
    wall_time = time.perf_counter() - start

    per_run = run_metrics(rows, late=profile.late)
    per_run.to_csv(out / "per_run.csv", index=False)
    summary = aggregate(per_run, ["variant", "hidden"], ["final", "late_mean", "best", "wall_time_s"])
    summary.to_csv(out / "summary.csv", index=False)
    curves = aggregate(rows, ["variant", "hidden", "iteration"], ["score"], n_resamples=2000)
    curves.to_csv(out / "curves.csv", index=False)

    gradient_steps = BDQN_VARIANTS[best]["gradient_steps"]
    dqn_labels = sorted({"dqn", dqn_label(gradient_steps)})
    ablation_labels = [*profile.variants, "dqn", "dqn_gs2"]
    table = markdown_table(
        summary, ablation_labels, tuple(sorted({*profile.dqn_hidden, *profile.ablation_hidden})), profile.late
    )
    grid_table = grid_markdown(summary, curves, [best, *dqn_labels], profile.grid_hidden)
    (out / "ablation_table.md").write_text(table)
    (out / "grid_table.md").write_text(grid_table)
    print(table)
    print(grid_table)

    # Figures
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    # the no-clip twins of 1-step variants are left out of the plot: clipping hardly ever acts (see the table)
    single = [v for v in profile.variants if BDQN_VARIANTS[v]["gradient_steps"] == 1 and "noclip" not in v] + ["dqn"]
    double = [v for v in profile.variants if BDQN_VARIANTS[v]["gradient_steps"] == 2] + ["dqn_gs2", "dqn"]
    title = f"Pendulum, C = 200, {len(profile.seeds)} seeds"
    plot_learning_curves(
        rows, figures / "learning_quality_curves_gs1.png", single, profile.ablation_hidden, f"{title}, 1 gradient step"
    )
    plot_learning_curves(
        rows, figures / "learning_quality_curves_gs2.png", double, profile.ablation_hidden, f"{title}, 2 gradient steps"
    )
    plot_final_vs_hidden(summary, [best, *dqn_labels], figures / "learning_quality_vs_hidden.png", profile.late)
    differences = {}
    for label in dqn_labels:
        differences[label] = plot_heatmaps(
            rows[rows["variant"] == best],
            rows[rows["variant"] == label],
            figures / f"learning_quality_heatmaps_{label}.png",
            (f"BDQN {best}", label.replace("_", " ")),
            profile.grid_hidden,
            profile.n_iterations,
            f"{title}: mean greedy score per hidden size and iteration (thesis Fig. 4.3)",
        )
    checks = target_checks(per_run, best, profile.late) if args.profile == "full" else {}
    result = dict(
        profile=args.profile,
        command=" ".join(["python", "experiments/pendulum_ablation.py", *(argv if argv is not None else sys.argv[1:])]),
        n_runs=int(per_run["run_id"].nunique()),
        wall_time_s=wall_time,
        jobs=args.jobs,
        best_variant=best,
        criterion={key: float(value) for key, value in criterion.items()},
        targets=checks,
        machine=machine_info(),
        mean_run_wall_time_s=float(per_run.drop_duplicates("run_id")["wall_time_s"].mean()),
        # what the runs took together, whether this invocation ran them or found them finished
        total_run_wall_time_s=float(per_run.drop_duplicates("run_id")["wall_time_s"].sum()),
    )
    (out / "study.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({key: result[key] for key in ("best_variant", "targets", "wall_time_s", "n_runs")}, indent=2))

    if args.publish:
        images, data = REPO / "docs" / "images", REPO / "docs" / "data"
        images.mkdir(parents=True, exist_ok=True)
        data.mkdir(parents=True, exist_ok=True)
        for figure in figures.glob("*.png"):
            shutil.copy(figure, images / figure.name)
        shutil.copy(out / "summary.csv", data / "learning_quality_summary.csv")
        grid_curves = curves[curves["variant"].isin([best, *dqn_labels])]
        grid_curves.to_csv(data / "learning_quality_grid.csv", index=False)
        shutil.copy(out / "study.json", data / "learning_quality_study.json")
        print(f"published figures to {images} and tables to {data}")
    return result


if __name__ == "__main__":
    main()
