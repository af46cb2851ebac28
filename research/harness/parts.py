"""
Experiments that land in parts. An experiment too long for one sitting (e.g. ``update-rate``, 1,200 runs) publishes a
subset of its runs at a time: ``python -m research NAME --only C=50 --publish docs`` writes the part
``docs/data/parts/NAME/C=50.csv`` (the data file's columns and ``run_id``, the subset's rows) and ``C=50.json`` (its runs'
ids and settings digests, their wall times, the commit, date and command). The whole experiment published into the same
folder takes the runs of its parts from them instead of running them again, and publishing it removes the parts; the
subset that completes the parts assembles the whole at once. Until then the results page names the part's runs and
gives no verdict (:func:`~research.report.published.incomplete`).

A part's runs are reused only while their settings are the ones they resolve to now
(:func:`~research.harness.runner.settings_digest`), as the run cache reuses its runs.
"""

import json
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_bdqn.common.io import atomic_copy, atomic_write
from research.harness.data import read_data, tidy_rows
from research.harness.runner import ROW_COLUMNS, Experiment, RunSpec, settings_digest

#: Where the parts of experiment ``NAME`` live under the documentation folder: ``<docs>/data/parts/NAME/``
PARTS = Path("data") / "parts"

#: The name of the subset's part file in the experiment's folder (written by a run with ``--only``)
PART_FILE = "part.csv"


@dataclass(frozen=True)
class Part:
    """
    One published subset of an experiment's runs.

    :param label: Its name, from the ``--only`` it ran with (:func:`part_label`)
    :param table: Its rows: ``arm``, ``run_id`` and the experiment's data columns
    :param meta: Its ``.json``: ``only``, ``runs`` (run id -> ``variant``, ``settings_digest``, ``wall_time_s``,
        ``commit`` of the code that made the run), ``commit`` (of the call that published it), ``date``, ``command``,
        ``compute_time_s``, ``machine``
    """

    label: str
    table: pd.DataFrame
    meta: dict[str, Any]

    @property
    def run_ids(self) -> set[str]:
        return set(self.meta["runs"])


def part_label(only: Mapping[str, str]) -> str:
    """
    The label of a subset, e.g. ``{"C": "50"}`` -> ``"C=50"``, ``{"seed": "3", "C": "50"}`` -> ``"C=50,seed=3"``.

    :param only: The ``--only`` pairs
    :return: The pairs sorted by key, joined by commas
    :raises ValueError: If a key or value has a character other than letters, digits, ``.``, ``_`` and ``-`` (the
        label names a file)
    """
    if not only:
        raise ValueError("only: a part is a subset of the runs, got no KEY=VALUE pair")
    for text in [*only, *only.values()]:
        if not re.fullmatch(r"[A-Za-z0-9._-]+", str(text)):
            raise ValueError(f"only: {text!r} cannot name a part (letters, digits, '.', '_' and '-' only)")
    return ",".join(f"{key}={only[key]}" for key in sorted(only))


def parts_folder(name: str, docs: str | Path) -> Path:
    """The folder of an experiment's parts under a documentation folder."""
    return Path(docs) / PARTS / name


def _natural(path: Path) -> list[tuple[int, int, str]]:
    """A sort key of a part's file: its label's runs of digits by value (``C=50`` before ``C=200``)."""
    return [(1, int(text), "") if text.isdigit() else (0, 0, text) for text in re.split(r"(\d+)", path.stem)]


def load_parts(name: str, docs: str | Path) -> list[Part]:
    """
    The published parts of an experiment, in label order, numbers by value (none where the folder does not exist).

    :param name: The experiment
    :param docs: The documentation folder
    :return: The parts
    """
    folder = parts_folder(name, docs)
    parts = []
    paths = sorted(folder.glob("*.json"), key=_natural) if folder.is_dir() else []
    for path in paths:
        meta = json.loads(path.read_text())
        parts.append(Part(path.stem, read_data(path.with_suffix(".csv")), meta))
    return parts


def part_table(rows: pd.DataFrame, specs: Sequence[RunSpec], experiment: Experiment) -> pd.DataFrame:
    """The rows of a part: the data file's (:func:`~research.harness.data.tidy_rows`) with each row's ``run_id``."""
    return tidy_rows(rows, specs, ("run_id", *experiment.data_columns))


def check_part(experiment: Experiment, only: Mapping[str, str], specs: Sequence[RunSpec], docs: str | Path) -> str:
    """
    Check, before its runs, that a subset can be published as a part: the experiment lands in parts, the subset has a
    label, and none of its runs is in another part.

    :param experiment: The experiment
    :param only: The ``--only`` pairs
    :param specs: The subset's runs
    :param docs: The documentation folder
    :return: The part's label
    :raises ValueError: If the experiment does not land in parts, or a run is in another part already (whose label is
        named: delete that part, or publish the same subset again, which replaces it)
    """
    name = experiment.name
    if not experiment.in_parts:
        raise ValueError(f"{name}: its report needs more than its data file, so it does not land in parts")
    label = part_label(only)
    run_ids = {spec.run_id for spec in specs}
    for other in load_parts(name, docs):
        shared = sorted(other.run_ids & run_ids)
        if other.label != label and shared:
            raise ValueError(
                f"{name}: {len(shared)} run(s) of {label} are in the part {other.label} already (e.g. {shared[0]}); "
                f"delete {parts_folder(name, docs) / other.label}.csv and .json, or publish {other.label} again"
            )
    return label


def write_part(
    experiment: Experiment,
    only: Mapping[str, str],
    specs: Sequence[RunSpec],
    directory: str | Path,
    runs_dir: str | Path,
    docs: str | Path,
) -> list[Path]:
    """
    Publish a subset's runs as a part of the experiment: its ``part.csv`` and what the run cache says of its runs.

    :param experiment: The experiment (one whose ``in_parts`` is true, :class:`~research.harness.runner.Experiment`)
    :param only: The ``--only`` the subset ran with
    :param specs: The subset's runs
    :param directory: The experiment's folder (``<out>/<name>``, with ``part.csv`` and ``summary.json``)
    :param runs_dir: The run cache
    :param docs: The documentation folder
    :return: The two files written
    :raises ValueError: As :func:`check_part`
    """
    label = check_part(experiment, only, specs, docs)
    directory, runs_dir = Path(directory), Path(runs_dir)
    unique = {spec.run_id: spec for spec in specs}
    summary = json.loads((directory / "summary.json").read_text())
    runs = {}
    for run_id, spec in unique.items():
        meta = json.loads((runs_dir / f"{run_id}.json").read_text())
        runs[run_id] = dict(
            variant=spec.variant,
            settings_digest=meta["settings_digest"],
            wall_time_s=meta.get("total_wall_time_s"),
            commit=meta.get("commit"),  # None for runs made before the run files kept their commit
        )
    keep = ("profile", "commit", "date", "command", "compute_time_s", "machine", "settings")
    meta = dict(experiment=experiment.name, label=label, only=dict(only), **{k: summary.get(k) for k in keep}, runs=runs)
    folder = parts_folder(experiment.name, docs)
    folder.mkdir(parents=True, exist_ok=True)
    table = atomic_copy(directory / PART_FILE, folder / f"{label}.csv")  # written by write_data
    text = json.dumps(meta, indent=1, sort_keys=True)
    atomic_write(folder / f"{label}.json", "json", lambda file: file.write(text.encode()))
    return [table, folder / f"{label}.json"]


def reused_rows(parts: Sequence[Part], specs: Sequence[RunSpec]) -> pd.DataFrame:
    """
    The runner's rows (:data:`~research.harness.runner.ROW_COLUMNS`) of the runs of ``specs`` that the parts hold:
    the data columns from the parts, ``algo`` and ``env_id`` from the specs, the other columns empty.

    :param parts: The experiment's parts (:func:`load_parts`)
    :param specs: The experiment's runs
    :return: One row per run and point, each labelled with the variants of the specs that name its run (a run in two
        parts from the first)
    :raises ValueError: If a part's run ran with other settings than the ones it resolves to now
    """
    by_id: dict[str, list[RunSpec]] = {}
    for spec in specs:
        by_id.setdefault(spec.run_id, []).append(spec)
    frames: list[pd.DataFrame] = []
    seen: set[str] = set()
    for part in parts:
        for run_id, run in part.meta["runs"].items():
            if run_id in by_id and run["settings_digest"] != settings_digest(by_id[run_id][0]):
                raise ValueError(
                    f"part {part.label}: run {run_id} ran with other settings than it resolves to now (Zoo file "
                    "edited?); delete the part to run it again"
                )
        table = part.table[part.table["run_id"].isin(set(by_id) - seen)]
        seen |= set(table["run_id"])
        for run_id, group in table.groupby("run_id", sort=False):
            first = group[group["arm"] == group["arm"].iloc[0]].drop(columns="arm")
            for spec in by_id[str(run_id)]:
                frames.append(first.assign(variant=spec.variant, algo=spec.algo, env_id=spec.env_id))
    if not frames:
        return pd.DataFrame(columns=list(ROW_COLUMNS))
    return pd.concat(frames, ignore_index=True).reindex(columns=list(ROW_COLUMNS))


def parts_summary(parts: Sequence[Part], used: set[str]) -> list[dict[str, Any]]:
    """For ``summary.json``: each part whose runs were used, with its commit, date, runs and their wall times."""
    summary = []
    for part in parts:
        runs = part.run_ids & used
        if runs:
            wall = sum(float(part.meta["runs"][run_id].get("wall_time_s") or 0.0) for run_id in runs)
            found = dict(label=part.label, commit=part.meta.get("commit"), date=part.meta.get("date"), n_runs=len(runs))
            summary.append(dict(found, compute_time_s=wall))
    return summary


def run_wall_times(parts: Sequence[Part], used: set[str]) -> dict[str, float]:
    """
    The wall time of each run of ``used`` that the parts hold, as the first part that holds it says.

    :return: run id -> seconds (NaN where the part has none)
    """
    walls: dict[str, float] = {}
    for part in parts:
        for run_id in sorted((part.run_ids & used) - set(walls)):
            wall = part.meta["runs"][run_id].get("wall_time_s")
            walls[run_id] = float(wall) if wall is not None else float("nan")
    return walls


def held_runs(parts: Sequence[Part]) -> set[str]:
    """The ids of the runs that the parts hold."""
    return set().union(*(part.run_ids for part in parts))


def is_complete(parts: Sequence[Part], specs: Sequence[RunSpec]) -> bool:
    """Whether the parts hold every run of ``specs``."""
    return {spec.run_id for spec in specs} <= held_runs(parts)


def remove_parts(name: str, docs: str | Path) -> list[Path]:
    """
    Remove an experiment's parts (its whole data file replaces them).

    :return: The files removed
    """
    folder = parts_folder(name, docs)
    if not folder.is_dir():
        return []
    removed = sorted(folder.iterdir())
    shutil.rmtree(folder)
    return removed


__all__ = [
    "PARTS",
    "Part",
    "check_part",
    "held_runs",
    "is_complete",
    "load_parts",
    "part_label",
    "part_table",
    "parts_folder",
    "parts_summary",
    "remove_parts",
    "reused_rows",
    "run_wall_times",
    "write_part",
]
