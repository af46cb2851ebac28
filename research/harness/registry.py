"""
The experiments of ``python -m research NAME`` (:data:`EXPERIMENTS`) and how one runs (:func:`run_experiment`): the
thesis' figures of chapter 4 (:mod:`~research.studies.thesis`) and the studies beyond the thesis that the
documentation reports: the learning-quality study on the Pendulum (:mod:`~research.studies.learning_quality`) and
the Lunar Lander search (:mod:`~research.studies.lunar_lander_search`). Every experiment's settings are one study
file, ``research/studies/<name>.yml`` (:mod:`~research.harness.study_file`); those modules hold the code that
builds and reports its runs.
Every experiment runs through the one runner (:func:`~research.harness.backends.run_specs`): resumable, runs
shared between experiments run once when they share an output directory, tidy results.
"""

import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_bdqn.common.io import atomic_copy, atomic_write
from research.harness.backends import code_commit, machine, run_specs
from research.harness.data import tidy_rows, write_data
from research.studies.learning_quality import LEARNING_QUALITY
from research.studies.lunar_lander_search import LUNAR_LANDER_SEARCH
from research.harness.parts import PART_FILE, load_parts, part_table, parts_summary, reused_rows, run_wall_times
from research.harness.runner import Context, Experiment, RunSpec
from research.harness.statistics import wall_times_per_arm
from research.studies.thesis import THESIS_EXPERIMENTS

# Every experiment by name: the thesis' figures in the thesis' order, then the studies beyond the thesis
EXPERIMENTS: dict[str, Experiment] = {
    **THESIS_EXPERIMENTS,
    LEARNING_QUALITY.name: LEARNING_QUALITY,
    LUNAR_LANDER_SEARCH.name: LUNAR_LANDER_SEARCH,
}


def default_out(name: str, profile: str) -> Path:
    """The default output directory of an experiment: ``runs/<its out>-<profile>`` (e.g. ``runs/thesis-full``)."""
    return Path("runs") / f"{EXPERIMENTS[name].out}-{profile}"


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return str(value)


def spec_value(spec: RunSpec, key: str) -> Any:
    """A field of a run for :func:`select_specs`: ``C`` is ``target_update_interval``, other names are RunSpec fields or
    overrides."""
    if key == "C":
        return spec.overrides.get("target_update_interval")
    if key in ("hidden", "seed", "algo", "variant"):
        return getattr(spec, key)
    return spec.overrides.get(key)


def select_specs(specs: Sequence[RunSpec], only: dict[str, str]) -> list[RunSpec]:
    """
    The runs whose fields match ``only`` (values compared as text), e.g. ``{"hidden": "50", "C": "500"}``.

    :param specs: Runs of an experiment
    :param only: ``hidden``, ``C``, ``seed``, ``algo``, ``variant`` or the name of an override, and its value
    :return: The matching runs
    """
    return [spec for spec in specs if all(str(spec_value(spec, key)) == value for key, value in only.items())]


def publish(name: str, directory: str | Path, docs: str | Path, subset: bool = False) -> list[Path]:
    """
    Copy the files of an experiment's folder that the documentation shows (the ``publish`` and ``publish_runs`` of its
    :class:`~research.harness.runner.Experiment`) into the documentation folder.

    :param name: One of :data:`EXPERIMENTS`
    :param directory: The experiment's folder (``<out>/<name>``)
    :param docs: The documentation folder (``docs`` of a source checkout)
    :param subset: The folder holds a subset of the experiment's runs (``--only``): copy the files of single runs
        (``publish_runs``) only, never the data file, tables or figures of the whole experiment
    :return: The files written
    :raises FileNotFoundError: If a pattern matches no file, or a renamed one several
    :raises ValueError: For a subset of an experiment that keeps no files of single runs
    """
    experiment = EXPERIMENTS[name]
    if subset and not experiment.publish_runs:
        raise ValueError(
            f"{name}: a subset of its runs (--only) is not published: its data file and figures are of all its runs; "
            "run it whole to publish"
        )
    patterns = experiment.publish_runs if subset else {**experiment.publish, **experiment.publish_runs}
    directory, docs = Path(directory), Path(docs)
    written = []
    for pattern, target in patterns.items():
        matches = sorted(directory.glob(pattern))
        if not matches or (len(matches) > 1 and not target.endswith("/")):
            raise FileNotFoundError(f"{name}: {len(matches)} files match {pattern!r} in {directory}, expected one or more")
        for source in matches:
            destination = docs / target / source.name if target.endswith("/") else docs / target
            destination.parent.mkdir(parents=True, exist_ok=True)
            atomic_copy(source, destination)
            written.append(destination)
    return written


#: The profiles whose runs are published (``--publish``, ``--publish-rerun``): the documentation reports the full
#: protocol; a smoke run checks the pipeline in seconds and never replaces what the pages read
PUBLISHED_PROFILES = ("full",)


def published_meta(name: str, docs: str | Path) -> dict[str, Any] | None:
    """The ``summary.json`` that an experiment published into ``docs`` (``None`` where none is there)."""
    target = EXPERIMENTS[name].publish.get("summary.json")
    path = Path(docs) / target if target is not None else None
    if path is None or not path.exists():
        return None
    return json.loads(path.read_text())


def check_replacing(name: str, docs: str | Path, profile: str, n_runs: int | None) -> None:
    """
    Refuse to publish over an experiment's published data of another profile, or of more runs (e.g. ``--seeds 1``
    over the reported seeds): what the results pages read is replaced only on request (``--force``).

    :param name: One of :data:`EXPERIMENTS`
    :param docs: The documentation folder
    :param profile: The profile of the runs to publish
    :param n_runs: Their number of runs (``None``: not known yet, only the profile is compared)
    :raises ValueError: Naming the published file, its profile and runs, and ``--force``
    """
    meta = published_meta(name, docs)
    if meta is None:
        return
    where = Path(docs) / EXPERIMENTS[name].publish["summary.json"]
    old_profile, old_runs = meta.get("profile"), meta.get("n_runs")
    problem = None
    if old_profile is not None and old_profile != profile:
        problem = f"profile {old_profile!r}, these runs are of profile {profile!r}"
    elif isinstance(old_runs, int) and n_runs is not None and n_runs < old_runs:
        problem = f"{old_runs} runs, these are {n_runs}"
    if problem is not None:
        raise ValueError(
            f"{name}: {where} (commit {meta.get('commit', 'unknown')}, {meta.get('date', 'no date')}) holds published "
            f"data of {problem}: publishing would replace it. Publish into another folder, or pass --force to replace it"
        )


def publish_rerun(name: str, directory: str | Path, docs: str | Path) -> list[Path]:
    """
    Copy an experiment's per-run data file and summary into ``docs/data/reruns/<name>-<commit>.csv`` (and ``.json``):
    a rerun of the runs published in ``docs/data/<name>.csv``, which the results page compares with them
    (:func:`~research.report.results_page.rerun_text`). The published files are left as they are.

    :param name: One of :data:`EXPERIMENTS`
    :param directory: The experiment's folder (``<out>/<name>``) after a run of all its runs
    :param docs: The documentation folder
    :return: The files written
    :raises FileNotFoundError: Without ``data.csv`` or ``summary.json`` in ``directory``
    :raises ValueError: Where the runs' code was not a clean commit (the rerun is named by it)
    """
    directory, docs = Path(directory), Path(docs)
    missing = [file for file in ("data.csv", "summary.json") if not (directory / file).exists()]
    if missing:
        raise FileNotFoundError(f"{name}: {', '.join(missing)} not in {directory}: run the whole experiment first")
    commit = str(json.loads((directory / "summary.json").read_text()).get("commit", "unknown"))
    if not all(char in "0123456789abcdef" for char in commit) or len(commit) < 7:
        raise ValueError(f"{name}: a rerun is named by the commit of its code, and {commit!r} is not a clean commit")
    target = docs / "data" / "reruns"
    target.mkdir(parents=True, exist_ok=True)
    written = []
    for source, suffix in (("data.csv", ".csv"), ("summary.json", ".json")):
        destination = target / f"{name}-{commit}{suffix}"
        atomic_copy(directory / source, destination)
        written.append(destination)
    return written


def retire(name: str, docs: str | Path) -> list[Path]:
    """
    Remove the files under the documentation folder that an experiment's published data replace
    (:attr:`Experiment.replaces <research.harness.runner.Experiment>`, e.g. a table of seed means).

    :param name: One of :data:`EXPERIMENTS`
    :param docs: The documentation folder
    :return: The files removed
    """
    removed = []
    for relative in EXPERIMENTS[name].replaces:
        path = Path(docs) / relative
        if path.exists():
            path.unlink()
            removed.append(path)
    return removed


#: Options of ``python -m research`` that say where files go or how progress shows, not which runs are made: the
#: command kept in ``summary.json`` leaves them out (with their values), so that no published file names a folder of
#: the machine the runs ran on
LOCATION_OPTIONS = {"--out": True, "--publish": True, "--publish-rerun": True, "--address": True, "--no-progress": False}


def reproducing_command(command: str, whole: bool = False) -> str:
    """
    The command of a run's summary without :data:`LOCATION_OPTIONS`.

    :param command: ``python -m research NAME ...`` as it was typed
    :param whole: The summary is of all the experiment's runs (e.g. written when its last part landed, by a call
        with ``--only``): leave ``--only`` and its values out too
    :return: The command with the options that choose the runs only
    """
    kept: list[str] = []
    skip = in_only = False
    for word in command.split():
        if skip:
            skip = False
            continue
        if in_only and not word.startswith("-"):
            continue  # a KEY=VALUE of --only
        name = word.partition("=")[0]
        in_only = whole and name == "--only"
        if in_only:
            continue
        if name in LOCATION_OPTIONS:
            skip = LOCATION_OPTIONS[name] and "=" not in word
            continue
        kept.append(word)
    return " ".join(kept)


def run_experiment(
    name: str,
    profile: str = "full",
    seeds: int | None = None,
    jobs: int = 1,
    out: str | Path | None = None,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    only: dict[str, str] | None = None,
    first_seed: int | None = None,
    parts_from: str | Path | None = None,
) -> dict[str, Any]:
    """
    Run an experiment's runs (finished runs are reused), then those its follow-up chooses from their results, and
    write its results and figures.

    Under ``out``: ``runs/`` (one CSV per run, shared by all experiments written there), and ``<name>/`` with
    ``results.csv`` (tidy rows, one per run and evaluation point), ``data.csv`` (the experiment's per-run data file,
    :attr:`Experiment.data_columns <research.harness.runner.Experiment>`), ``summary.csv`` (the figure's numbers),
    ``summary.json`` (headline numbers, settings, the seeds that chose its settings and those that report them, wall
    time, compute time, each arm's wall time, machine, commit) and the PNG figures.

    :param name: One of :data:`EXPERIMENTS`
    :param profile: ``"full"`` (the protocol its results are reported with) or ``"smoke"`` (seconds)
    :param seeds: Number of seeds; ``None``: the profile's (10; 2 for Lunar Lander; 5 for timing and the reporting
        seeds of the Lunar Lander search)
    :param first_seed: The first seed; ``None``: the profile's (10 for the Pendulum figures, whose settings a study
        chose on seeds 0-9; else 0)
    :param jobs: Local worker processes
    :param out: Output directory; ``None``: :func:`default_out` (``runs/thesis-<profile>`` for the thesis' figures)
    :param backend: ``"local"`` or ``"ray"``
    :param address: Ray cluster address
    :param progress: Progress bar over runs
    :param only: Run and report a subset of the runs (:func:`select_specs`), e.g. ``{"hidden": "50"}``; the
        figure's panels over ``hidden`` or ``C`` shrink to the selected value; for an experiment that lands in parts
        (:attr:`Experiment.in_parts <research.harness.runner.Experiment>`) also its ``part.csv``
    :param parts_from: A documentation folder whose parts of this experiment (:mod:`~research.harness.parts`)
        hold runs it does not run again, taking their rows from the parts; ``None`` (and for a subset): none
    :return: The contents of ``summary.json``
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; one of {', '.join(EXPERIMENTS)}")
    experiment = EXPERIMENTS[name]
    start = time.perf_counter()
    root = Path(out) if out is not None else default_out(name, profile)
    directory = root / name
    directory.mkdir(parents=True, exist_ok=True)
    specs = experiment.specs(profile, seeds, first_seed)
    settings = experiment.settings(profile)
    if only:
        specs = select_specs(specs, only)
        if not specs:
            raise ValueError(f"no run of {name!r} matches {only}")
        for key, value in only.items():
            if isinstance(settings.get(key), tuple):
                settings[key] = tuple(v for v in settings[key] if str(v) == value)
    options: dict[str, Any] = dict(jobs=jobs, progress=progress, backend=backend, address=address, runs_dir=root / "runs")
    if experiment.follow_up is not None:
        first = run_specs(specs, directory, combined_csv=None, zoo_logs=None, **options)
        more = experiment.follow_up(first, settings, experiment.seeds(profile, seeds, first_seed), profile == "smoke")
        specs = specs + (select_specs(more, only) if only else more)
    parts = load_parts(name, parts_from) if parts_from is not None and experiment.in_parts and not only else []
    reused = reused_rows(parts, specs)
    held = set(reused["run_id"])
    ran = [spec for spec in specs if spec.run_id not in held]
    rows = run_specs(ran, directory, **options)
    if held:
        rows = pd.concat([frame for frame in (rows, reused) if len(frame)], ignore_index=True)
        atomic_write(directory / "results.csv", "csv", lambda file: file.write(rows.to_csv(index=False).encode()))
    context = Context(out=directory, profile=profile, specs=specs, settings=settings)
    table, headline = experiment.report(rows, context)
    if experiment.data_columns:
        write_data(tidy_rows(rows, specs, experiment.data_columns), directory / "data.csv")
    if only and experiment.in_parts:
        write_data(part_table(rows, specs, experiment), directory / PART_FILE)
    atomic_write(directory / "summary.csv", "csv", lambda file: file.write(table.to_csv(index=False).encode()))
    used_parts = parts_summary(parts, held)
    compute = sum(part["compute_time_s"] for part in used_parts)
    walls = run_wall_times(parts, held)
    for spec in {spec.run_id: spec for spec in ran}.values():
        meta = json.loads((root / "runs" / f"{spec.run_id}.json").read_text())
        walls[spec.run_id] = float(meta.get("total_wall_time_s", math.nan))
        compute += walls[spec.run_id]
    arms = {(spec.variant, spec.run_id) for spec in specs}
    summary = dict(
        experiment=name,
        figure=experiment.figure,
        title=experiment.title,
        profile=profile,
        only=only or None,
        seeds=len({spec.seed for spec in specs}),
        **experiment.seed_plan(specs),
        n_runs=len({spec.run_id for spec in specs}),
        settings=settings,
        headline=headline,
        wall_time_s=time.perf_counter() - start,
        compute_time_s=compute,
        arm_wall_time_s=wall_times_per_arm([(arm, walls[run_id]) for arm, run_id in sorted(arms)]),
        jobs=jobs,
        backend=backend,
        machine=machine(),
        commit=code_commit(),
        date=time.strftime("%Y-%m-%d", time.gmtime()),
        command=reproducing_command(" ".join(["python -m research", *sys.argv[1:]]), whole=not only)
        if Path(sys.argv[0]).name == "__main__.py"
        else None,
        figures=sorted(path.name for path in directory.glob("*.png")),
    )
    if used_parts:
        summary["parts"] = used_parts
    text = json.dumps(summary, indent=2, default=_json_default)
    atomic_write(directory / "summary.json", "json", lambda file: file.write(text.encode()))
    return summary


__all__ = [
    "EXPERIMENTS",
    "LOCATION_OPTIONS",
    "default_out",
    "publish",
    "publish_rerun",
    "reproducing_command",
    "retire",
    "run_experiment",
    "select_specs",
    "spec_value",
]
