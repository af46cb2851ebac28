"""
The per-run data file of an experiment: :func:`tidy_rows` reduces the runner's rows (one per run and iteration,
training episode or evaluation, :data:`~research.harness.runner.ROW_COLUMNS`) to the columns a report needs, one
row per run and point, with the run's ``arm`` (its variant label) and ``seed``; :func:`write_data` writes it as CSV
(floats rounded per column, :data:`DECIMALS`, so that the published files stay small) and :func:`read_data` reads it
back. ``python -m research NAME --publish docs`` copies it to ``docs/data/NAME.csv``, from which
``python -m research report`` recomputes the results page (:mod:`~research.report.results_page`).
"""

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_bdqn.common.io import atomic_write
from research.harness.runner import ROW_COLUMNS, RunSpec

#: Columns taken from a run's overrides rather than its rows: column -> override
SPEC_COLUMNS: dict[str, str] = {"batch": "batch_size", "device": "device"}

#: Decimals kept per float column in the data files (the others are integers or text)
DECIMALS: dict[str, int] = {
    "score": 1,
    "score_std": 1,
    "score_min": 1,
    "score_max": 1,
    "episode_return": 1,
    "q_max": 3,
    "q_min": 3,
    "iteration_time_s": 4,
    "train_time_s": 2,
    "wall_time_s": 2,
    "exploration_rate": 4,
}

#: Integer columns of the data files (written without a decimal point; NaN where a run has no value)
INTEGERS = (
    "hidden",
    "C",
    "gradient_steps",
    "seed",
    "iteration",
    "steps",
    "episode",
    "episodes",
    "episode_length",
    "n_members",
    "landings",
    "batch",
)


def tidy_rows(rows: pd.DataFrame, specs: Sequence[RunSpec], columns: Sequence[str]) -> pd.DataFrame:
    """
    The rows of a data file: ``arm`` (the run's variant label) and ``columns``, one row per run and point.

    :param rows: The runner's rows of the runs (:data:`~research.harness.runner.ROW_COLUMNS`, ``run_id``
        included)
    :param specs: The runs (for the columns of :data:`SPEC_COLUMNS`)
    :param columns: Columns of :data:`~research.harness.runner.ROW_COLUMNS` or :data:`SPEC_COLUMNS`, e.g.
        ``("hidden", "C", "gradient_steps", "seed", "iteration", "score")``; ``arm`` comes first whatever the order
    :return: The table, sorted by arm, the run's columns and the point
    :raises ValueError: If a column is neither a row column nor a spec column, or a spec column is missing from a
        run's overrides
    """
    unknown = [column for column in columns if column not in ROW_COLUMNS and column not in SPEC_COLUMNS and column != "arm"]
    if unknown:
        raise ValueError(f"columns must be row columns {ROW_COLUMNS} or spec columns {tuple(SPEC_COLUMNS)}, got {unknown}")
    by_id = {spec.run_id: spec for spec in specs}
    table = pd.DataFrame({"arm": rows["variant"].to_numpy()})
    for column in columns:
        if column == "arm":
            continue
        if column in SPEC_COLUMNS:
            key = SPEC_COLUMNS[column]
            missing = sorted({run_id for run_id in rows["run_id"] if key not in by_id[run_id].overrides})
            if missing:
                raise ValueError(f"column {column!r}: runs {missing} have no override {key!r}")
            table[column] = [by_id[run_id].overrides[key] for run_id in rows["run_id"]]
        else:
            table[column] = rows[column].to_numpy()
    point = [column for column in ("iteration", "episode", "steps") if column in table][:1]
    return table.sort_values(run_keys(table) + point, kind="stable", ignore_index=True)


def _formatted(table: pd.DataFrame) -> pd.DataFrame:
    table = table.copy()
    for column in table.columns:
        if column in DECIMALS:
            table[column] = table[column].astype(float).round(DECIMALS[column])
        elif column in INTEGERS:
            table[column] = table[column].astype("Int64")
    return table


def write_data(table: pd.DataFrame, path: str | Path) -> Path:
    """
    Write a data file (floats rounded to :data:`DECIMALS`, integers without a decimal point), atomically.

    :param table: :func:`tidy_rows`
    :param path: The CSV file
    :return: The path
    """
    text = _formatted(table).to_csv(index=False)
    atomic_write(Path(path), "csv", lambda file: file.write(text.encode()))
    return Path(path)


def read_data(path: str | Path) -> pd.DataFrame:
    """
    Read a data file.

    :param path: The CSV file of :func:`write_data`
    :return: The table (``arm`` as text)
    :raises ValueError: If it has no ``arm`` or no ``seed`` column
    """
    table = pd.read_csv(path, dtype={"arm": str, "device": str})
    missing = [column for column in ("arm", "seed") if column not in table]
    if missing:
        raise ValueError(f"{path}: a data file needs the columns arm and seed, {missing} missing")
    return table


def run_keys(table: pd.DataFrame) -> list[str]:
    """The columns that name a run in a data file: ``arm``, ``seed`` and the settings that vary between runs."""
    settings = [column for column in ("hidden", "C", "batch", "device", "gradient_steps") if column in table]
    return ["arm", *settings, "seed"]


def describe(table: pd.DataFrame) -> dict[str, Any]:
    """The seeds and number of runs and rows of a data file (for the results page, which orders its arms itself)."""
    runs = table.drop_duplicates(run_keys(table))
    return dict(
        seeds=sorted(int(seed) for seed in table["seed"].unique()),
        runs=len(runs),
        rows=len(table),
    )


__all__ = ["DECIMALS", "SPEC_COLUMNS", "describe", "read_data", "run_keys", "tidy_rows", "write_data"]
