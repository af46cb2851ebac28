"""
The corrective study's check on the thesis' Swing-Up Pendulum: the settings chosen on the classic suite
(``layer_norm=True`` on the blocks; with ``n_steps=3`` for the drop-in check) against DQN at equal gradient steps, at
10 and 20 hidden neurons, on seeds no choice was made on, with the thesis' protocol (section 4.2: after every
iteration of ``C`` steps the greedy policy over 5 episodes).
The settings are the study file ``research/studies/corrective_pendulum.yml`` (:data:`STUDY`)::

    python -m research.studies.corrective_pendulum run --jobs 2 --out runs/corrective-pendulum
    python -m research.studies.corrective_pendulum collect runs/corrective-pendulum   # -> docs/data/corrective_pendulum.csv
    python -m research.studies.corrective_pendulum report                             # -> docs/modules/bdqn.md

``run`` goes through the harness's runner (:func:`~research.harness.backends.run_specs`: resumable, one torch thread
per process); ``collect`` writes a row per run and iteration; ``report`` rewrites the page's generated section from
that file alone: per hidden size and arm the mean over seeds of each run's late-window score (its mean greedy score
over the study's ``late`` iterations) and of its final score, with 95% bootstrap intervals, and the verdict of
each of the study's comparisons (a setting against DQN at its gradient steps) from the interval of the difference.
"""

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from research.harness.arms import Arm, comparison_arms
from research.harness.data import read_data, tidy_rows, write_data
from research.harness.runner import RunSpec
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci
from research.report import corrective_search
from research.report.pages import rewrite_page
from research.report.verdicts import side
from research.studies.thesis import pendulum_spec

ROOT = Path(__file__).resolve().parents[2]
STUDY_FILE = ROOT / "research" / "studies" / "corrective_pendulum.yml"
DATA = ROOT / "docs" / "data" / "corrective_pendulum.csv"
#: The BDQN page, whose corrective study section this check's section is part of
PAGE = corrective_search.PAGE
#: The page's generated section (:mod:`research.report.pages`), rewritten by ``python -m research report`` too
SECTION = "corrective-pendulum"
#: The columns of the data file (a row per run and iteration; ``arm`` first, ``commit`` last)
COLUMNS = ("hidden", "C", "gradient_steps", "seed", "iteration", "steps", "score", "train_time_s")
_KEYS = {"name", "env_id", "blocks", "arms", "hidden", "seeds", "protocol", "compare"}


def read_study(path: Path = STUDY_FILE) -> dict[str, Any]:
    """
    Read the study file.

    :raises ValueError: Naming the file and the key, for a missing or unknown key or a comparison of arms it lacks
    """
    study = yaml.safe_load(path.read_text())
    if set(study) != _KEYS:
        raise ValueError(f"{path}: the keys must be {sorted(_KEYS)}, got {sorted(study)}")
    known = {arm.key for arm in arms(study)}
    pairs = study["compare"]
    if (
        not (isinstance(pairs, list) and pairs and all(isinstance(pair, list) and len(pair) == 2 for pair in pairs))
        or not {arm for pair in pairs for arm in pair} <= known
    ):
        raise ValueError(f"{path}: compare must be a list of pairs of the arms {sorted(known)}, got {pairs!r}")
    return study


def arms(study: dict[str, Any]) -> tuple[Arm, ...]:
    """The stated arms and DQN at the BDQN arms' gradient steps per environment step (:func:`comparison_arms`)."""
    stated = {key: (arm["algo"], dict(arm.get("overrides", {}))) for key, arm in study["arms"].items()}
    return comparison_arms(study["env_id"], stated)


def specs(study: dict[str, Any]) -> list[RunSpec]:
    """Every arm at every hidden size on every seed of the study, with the thesis' Pendulum protocol."""
    protocol = study["protocol"]
    return [
        pendulum_spec(arm.algo, hidden, protocol["C"], seed, protocol["iterations"], arm.key, False, **arm.overrides)
        for arm in arms(study)
        for hidden in study["hidden"]
        for seed in study["seeds"]["held_out"]
    ]


def run(out: Path, jobs: int, study: dict[str, Any]) -> pd.DataFrame:
    """Run (or read back) every run of the study under ``out``."""
    from research.harness.backends import run_specs

    return run_specs(specs(study), out, jobs=jobs)


def collect(out: Path, data: Path, study: dict[str, Any]) -> pd.DataFrame:
    """
    The finished runs under ``out`` as the data file ``data``: a row per run and iteration, with the run's commit.

    :raises SystemExit: If a run of the study has not finished under ``out`` (``collect`` reads, it does not run)
    """
    from research.harness.backends import is_finished, run_specs

    todo = specs(study)
    missing = [spec.run_id for spec in todo if not is_finished(spec, out / "runs")]
    if missing:
        raise SystemExit(f"{out}: {len(missing)} of {len(todo)} runs not finished (run first): {missing[:3]} ...")
    rows = run_specs(todo, out, jobs=1, progress=False, combined_csv=None, zoo_logs=None)
    table = tidy_rows(rows, todo, COLUMNS)
    commits = {spec.run_id: json.loads((out / "runs" / f"{spec.run_id}.json").read_text())["commit"] for spec in todo}
    table["commit"] = [commits[run_id] for run_id in rows["run_id"]]
    write_data(table, data)
    print(f"{len(todo)} runs -> {data}")
    return table


def per_run(table: pd.DataFrame, late: Sequence[int]) -> pd.DataFrame:
    """One row per arm, hidden size and seed: the late-window mean score, the final score and the gradient steps."""
    rows = []
    for (arm, hidden, seed), group in table.groupby(["arm", "hidden", "seed"]):
        group = group.sort_values("iteration")
        window = group[group.iteration.between(late[0], late[1])]
        rows.append(
            dict(
                arm=arm,
                hidden=hidden,
                seed=seed,
                late_mean=float(window.score.mean()),
                final=float(group.score.iloc[-1]),
                gradient_steps=float(group.gradient_steps.iloc[-1]),
                train_time_s=float(group.train_time_s.iloc[-1]),
            )
        )
    return pd.DataFrame(rows)


def section(table: pd.DataFrame, study: dict[str, Any]) -> str:
    """The page's generated section: the table per hidden size and arm, then the comparison's verdict per hidden size."""
    late = study["protocol"]["late"]
    runs = per_run(table, late)
    order = [arm.key for arm in arms(study) if arm.key in set(runs.arm)]
    lines = [
        f"| hidden | arm | late-window score (iterations {late[0]}-{late[1]}) | final score | seeds "
        "| gradient steps per env step | train time per run |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for hidden in study["hidden"]:
        for arm in order:
            group = runs[(runs.arm == arm) & (runs.hidden == hidden)]
            if group.empty:
                continue
            late_ci, final_ci = bootstrap_ci(group.late_mean.to_numpy()), bootstrap_ci(group.final.to_numpy())
            lines.append(
                f"| {hidden} | `{arm}` | {late_ci[0]:.1f} [{late_ci[1]:.1f}, {late_ci[2]:.1f}] "
                f"| {final_ci[0]:.1f} [{final_ci[1]:.1f}, {final_ci[2]:.1f}] | {len(group)} "
                f"| {group.gradient_steps.iloc[0]:g} | {group.train_time_s.mean():.1f} s |"
            )
    steps = {arm.key: arm.gradient_steps for arm in arms(study)}
    sentences = [_comparison(runs, study["hidden"], steps, first, second) for first, second in study["compare"]]
    seeds = sorted(set(runs.seed))
    commits = ", ".join(sorted(set(table.commit.astype(str))))
    lines += [line for sentence in sentences for line in ("", sentence)] + [
        "",
        f"{len(runs)} runs on seeds {seeds[0]}-{seeds[-1]}, made at {commits} (`docs/data/corrective_pendulum.csv`).",
    ]
    return "\n".join(lines)


def _comparison(runs: pd.DataFrame, hidden_sizes: Sequence[int], steps: dict[str, float], first: str, second: str) -> str:
    """The sentence of one comparison: per hidden size the difference of the late-window scores and its side."""
    verdicts = []
    for hidden in hidden_sizes:
        a = runs[(runs.arm == first) & (runs.hidden == hidden)].sort_values("seed").late_mean.to_numpy()
        b = runs[(runs.arm == second) & (runs.hidden == hidden)].sort_values("seed").late_mean.to_numpy()
        if not (a.size and b.size):
            verdicts.append(f"at {hidden} hidden: not run")
            continue
        difference, low, high = bootstrap_difference_ci(a, b)
        verdicts.append(f"at {hidden} hidden {difference:+.1f} [{low:+.1f}, {high:+.1f}]: `{first}` {side(low, high)}")
    # the compute of the two arms, as the study file states them (gradient steps per environment step)
    compute = (
        "equal gradient steps" if steps[first] == steps[second] else f"{steps[first]:g} and {steps[second]:g} gradient steps"
    )
    return (
        f"`{first}` against `{second}` ({compute}), the difference of the late-window scores with its 95% "
        f"bootstrap interval over the seeds: {'; '.join(verdicts)}."
    )


def page_section(data: Path) -> str:
    """The generated section from the data folder ``data`` (its ``corrective_pendulum.csv``) and the study file."""
    return section(read_data(Path(data) / DATA.name), read_study())


def report(data: Path, page: Path, study: dict[str, Any]) -> None:
    """Rewrite the generated section of ``page`` from ``data``."""
    rewrite_page(page, {SECTION: section(read_data(data), study)})
    print(f"{page}: corrective pendulum section rewritten")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run")
    run_parser.add_argument("--jobs", type=int, default=2)
    collect_parser = commands.add_parser("collect")
    collect_parser.add_argument("out", type=Path)
    report_parser = commands.add_parser("report")
    report_parser.add_argument("--page", type=Path, default=PAGE)
    run_parser.add_argument("--out", type=Path, default=Path("runs/corrective-pendulum"))
    for each in (collect_parser, report_parser):
        each.add_argument("--data", type=Path, default=DATA)
    args = parser.parse_args(argv)
    study = read_study()
    if args.command == "run":
        run(args.out, args.jobs, study)
    elif args.command == "collect":
        collect(args.out, args.data, study)
    else:
        report(args.data, args.page, study)


if __name__ == "__main__":
    main()


__all__ = [
    "COLUMNS",
    "SECTION",
    "STUDY_FILE",
    "arms",
    "collect",
    "page_section",
    "per_run",
    "read_study",
    "report",
    "run",
    "section",
    "specs",
]
