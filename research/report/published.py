"""
A published experiment as the results pages read it: its per-run data file and the ``summary.json`` beside it
(:class:`Published`, :func:`load`), its runs' values (:func:`per_run`, :func:`select`), its arms, and the lines that open
its section: where the numbers come from (commit, date, command, wall time per arm) and which seeds chose and which
report; for an experiment landing in parts, which parts are on disk and which are still to run (:func:`incomplete`).
"""

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from research.harness.arms import Arm, arm_label
from research.harness.data import describe, read_data, run_keys
from research.harness.parts import PARTS, Part, held_runs, run_wall_times
from research.harness.registry import EXPERIMENTS, reproducing_command, spec_value
from research.harness.runner import seed_text
from research.harness.statistics import wall_times_per_arm
from research.report.verdicts import (
    MINUS,
    number,
    plural,
)


def _arm_rank(key: str) -> int:
    if key == "bdqn_alg2":
        return 0
    if key.startswith("bdqn"):
        return 1
    if key.startswith("dqn_gs"):
        return 2
    return 3 if key == "dqn" else 4


def data_arms(table: pd.DataFrame) -> list[Arm]:
    """
    The arms of a data file: BDQN arms start with ``bdqn``, DQN arms with ``dqn``; in the page's order (Algorithm 2,
    the project's BDQN, DQN at BDQN's gradient steps, DQN as the thesis ran it, then the others as they come).
    """
    arms = []
    for key in sorted(dict.fromkeys(table["arm"]), key=_arm_rank):
        rows = table[table["arm"] == key]
        steps = float(rows["gradient_steps"].iloc[0]) if "gradient_steps" in rows else 1.0
        arms.append(Arm(key, "dqn_baseline" if key.startswith("dqn") else "bdqn", {}, steps))
    return arms


def comparison_label(bdqn: Arm, dqn: Arm) -> str:
    """The comparison ``bdqn - dqn`` in words, with the gradient steps per environment step of each."""
    if bdqn.gradient_steps == dqn.gradient_steps:
        kind = f"same gradient steps, {bdqn.gradient_steps:g} per env step"
    else:
        kind = f"unequal gradient steps, {bdqn.gradient_steps:g} against {dqn.gradient_steps:g} per env step"
    return f"{arm_label(bdqn.key)} {MINUS} {arm_label(dqn.key)} ({kind})"


def per_run(table: pd.DataFrame, value: str, reduce: str, where: pd.Series | None = None) -> pd.Series:
    """One value per run (:func:`~research.harness.data.run_keys`) of ``value`` reduced by ``reduce`` (a pandas
    aggregation: ``"mean"``, ``"last"``, ...) over its rows (those of ``where``)."""
    rows = table if where is None else table[where]
    return rows.groupby(run_keys(table), sort=False)[value].agg(reduce)


def select(series: pd.Series, **levels: Any) -> np.ndarray:
    """The values of a per-run series whose index levels equal ``levels``."""
    mask = np.ones(len(series), dtype=bool)
    for level, wanted in levels.items():
        mask &= series.index.get_level_values(level).to_numpy() == wanted
    return series.to_numpy()[mask]


@dataclass(frozen=True)
class Published:
    """A published data file and what ``summary.json`` says about the runs behind it."""

    name: str
    table: pd.DataFrame
    meta: dict[str, Any]


def load(name: str, data: Path) -> Published | None:
    """The data file ``data/<name>.csv`` (and ``<name>.json``), ``None`` where it does not exist."""
    path = data / f"{name}.csv"
    if not path.exists():
        return None
    meta_path = data / f"{name}.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return Published(name, read_data(path), meta)


def seeds_line(name: str, seeds: Sequence[int]) -> str:
    """Which seeds chose the settings an experiment reports, and whether its data's seeds are held out."""
    experiment = EXPERIMENTS[name]
    env_id = experiment.specs("smoke")[0].env_id
    parts = [f"reporting seeds {seed_text(seeds)}"]
    for choice in experiment.chosen:
        on_env = choice.env_id == env_id
        overlap = sorted(set(seeds) & set(choice.seeds)) if on_env else []
        where = f"on {choice.env_id}" if not on_env else "on this environment"
        status = "held out" if not overlap else f"**not held out** (seeds {seed_text(overlap)} chose it)"
        parts.append(f"{choice.what}: chosen by `{choice.study}` on seeds {seed_text(choice.seeds)} {where}; {status}")
    if not experiment.chosen:
        parts.append("no setting it reports was chosen on seeds")
    return "Seeds: " + "; ".join(parts) + "."


def arm_times_line(
    times: dict[str, dict[str, float]] | None,
    machine: str | None,
    runs: dict[str, int] | None = None,
    so_far: bool = False,
    label: str = "Wall time per arm",
) -> str:
    """
    The wall time of each arm's runs (``arm_wall_time_s`` of a data file's ``.json``,
    :func:`~research.harness.statistics.wall_times_per_arm`), to read beside the gradient steps of a comparison.

    :param times: arm -> ``runs``, ``total_s``, ``median_s``, ``min_s``, ``max_s``; ``None``: not recorded
    :param machine: The machine that made the runs
    :param runs: arm -> its runs in the data file, to say where the times cover fewer; ``None``: the times' arms
    :param so_far: Of the runs on disk so far (an experiment landing in parts)
    :param label: What the line begins with
    """
    if not times:
        return f"{label}: not recorded with these runs (the sum over all of them is above)."
    runs = runs if runs is not None else {arm: int(time["runs"]) for arm, time in times.items()}

    def one(arm: str) -> str:
        if arm not in times:
            return f"`{arm}` not recorded"
        time, timed = times[arm], int(times[arm]["runs"])
        over = f"{timed:,} of its {runs[arm]:,} runs" if timed < runs.get(arm, timed) else plural(timed, "run")
        return (
            f"`{arm}` {number(time['total_s'])} s over {over} (median {number(time['median_s'])} s, "
            f"{number(time['min_s'])}-{number(time['max_s'])})"
        )

    each = "; ".join(one(arm) for arm in sorted(set(times) | set(runs), key=lambda arm: (_arm_rank(arm), arm)))
    return (
        f"{label}{' so far' if so_far else ''} (the sum of its runs' own wall times, each run on one thread "
        f"of {machine or 'an unrecorded machine'}; the median run and the range): {each}."
    )


def data_line(published: Published) -> str:
    """Where the section's numbers come from: the file, its runs, the runs' commit, date, command and times per arm."""
    info = describe(published.table)
    arms = ", ".join(f"`{arm.key}`" for arm in data_arms(published.table))
    text = f"Data: `docs/data/{published.name}.csv`, {info['runs']:,} runs ({arms}), {info['rows']:,} rows"
    meta = published.meta
    counts = published.table.drop_duplicates(run_keys(published.table))["arm"].value_counts()
    times = "\n\n" + arm_times_line(meta.get("arm_wall_time_s"), meta.get("machine"), counts.to_dict())
    if meta.get("parts"):
        return text + _assembled(meta, info["runs"]) + "." + times
    if meta:
        commit, date = meta.get("commit", "unknown"), meta.get("date", "no date")
        text += f"; runs of commit `{commit}` ({date}, profile {meta.get('profile')})"
        if meta.get("compute_time_s"):
            # the compute sums every run's own time; the wall time is the last call's (a resumed call finds runs made)
            text += f", its runs took {number(meta['compute_time_s'])} s in all (each run's wall time; the last call of the "
            text += f"command: {number(meta['wall_time_s'] / 60)} min with {plural(int(meta.get('jobs', 1)), 'worker')})"
        if meta.get("command"):
            text += f", `{reproducing_command(meta['command'])}`"
    return text + "." + times


def _assembled(meta: dict[str, Any], n_runs: int) -> str:
    """The part of :func:`data_line` for a data file written from the parts it landed in: each part's commit and time."""
    parts = meta["parts"]
    text = f", profile {meta.get('profile')}; written at commit `{meta.get('commit')}` ({meta.get('date')}) from the parts "
    text += "it landed in: " + "; ".join(
        f"`{part['label']}` ({part['n_runs']} runs, published at commit `{part['commit']}` on {part['date']}, "
        f"{number(part['compute_time_s'])} s)"
        for part in parts
    )
    made = n_runs - sum(int(part["n_runs"]) for part in parts)
    if made > 0:
        text += f", and {plural(made, 'run')} made at that commit"
    if meta.get("compute_time_s"):
        text += f"; its runs took {number(meta['compute_time_s'])} s in all (each run's wall time)"
    if meta.get("command"):
        text += f"; all of it again: `{reproducing_command(meta['command'], whole=True)}`"
    return text


def header(published: Published) -> str:
    return data_line(published) + "\n\n" + seeds_line(published.name, describe(published.table)["seeds"])


def _parts_profile(parts: Sequence[Part]) -> str:
    return str(parts[0].meta.get("profile") or "full")


def parts_count(name: str, parts: Sequence[Part]) -> tuple[int, int]:
    """How many of an experiment's runs (of the parts' profile) its parts hold, and how many it has."""
    total = {spec.run_id for spec in EXPERIMENTS[name].specs(_parts_profile(parts))}
    return len(held_runs(parts) & total), len(total)


def _made_at(part: Part) -> str:
    """The commits that made a part's runs, as their run files say."""
    commits = sorted({str(run.get("commit")) for run in part.meta["runs"].values() if run.get("commit")})
    unknown = sum(not run.get("commit") for run in part.meta["runs"].values())
    said = [f"made at {', '.join(f'`{commit}`' for commit in commits)}"] if commits else []
    if unknown:
        said.append(f"{'all' if not commits else unknown} made before run files kept their commit")
    return "; ".join(said)


def incomplete(name: str, parts: Sequence[Part]) -> str:
    """The notice of a section whose experiment has published some of its parts, not all (no verdict)."""
    profile = _parts_profile(parts)
    specs = EXPERIMENTS[name].specs(profile)
    held = held_runs(parts)
    total = {spec.run_id for spec in specs}
    landed = "; ".join(
        f"`{part.label}` ({len(part.run_ids & total)} runs, {_made_at(part)}, published at commit "
        f"`{part.meta.get('commit')}` on {part.meta.get('date')})"
        for part in parts
    )
    todo = [spec for spec in specs if spec.run_id not in held]
    keys = sorted({key for part in parts for key in part.meta.get("only", {})})
    values = {tuple(spec_value(spec, key) for key in keys) for spec in todo}
    ordered = sorted(values, key=lambda value: [(0, v, "") if isinstance(v, int) else (1, 0, str(v)) for v in value])
    labels = [",".join(f"{key}={v}" for key, v in zip(keys, value, strict=True)) for value in ordered]
    text = (
        f"**Landing in parts: no verdict yet.** {len(held & total):,} of its {len(total):,} runs are on disk, in "
        f"`docs/{PARTS.as_posix()}/{name}/`: {landed}. "
    )
    walls = run_wall_times(parts, held & total)
    arms = sorted({(spec.variant, spec.run_id) for spec in specs if spec.run_id in walls})
    times = wall_times_per_arm([(arm, walls[run_id]) for arm, run_id in arms])
    machines = sorted({str(part.meta.get("machine")) for part in parts if part.meta.get("machine")})
    text += arm_times_line(times, "; ".join(machines) or None, so_far=True) + " "
    if todo:
        example = f"python -m research {name} --profile {profile} --only {labels[0].replace(',', ' ')} --publish docs"
        text += (
            f"Still to run: {len(todo):,} runs, the parts {', '.join(f'`{label}`' for label in labels)} (e.g. `{example}`). "
            f"The part that completes the set writes `docs/data/{name}.csv`, the figures and the verdicts; until then no "
            "table, interval or verdict of this section is given."
        )
    return text


def missing(name: str) -> str:
    """The notice of a section without a per-run data file."""
    return (
        f"**No per-run data on disk yet.** `docs/data/{name}.csv` is written by "
        f"`python -m research {name} --profile full --publish docs`; until then no table, interval or verdict of this "
        "section can be recomputed, and none is given."
    )


__all__ = [
    "Published",
    "arm_times_line",
    "comparison_label",
    "data_arms",
    "data_line",
    "header",
    "incomplete",
    "load",
    "missing",
    "parts_count",
    "per_run",
    "seeds_line",
    "select",
]
