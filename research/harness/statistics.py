"""
Statistics of finished runs: :func:`run_metrics` and :func:`aggregate` reduce the tidy rows to per-run metrics and to
means over seeds, :func:`bootstrap_ci` and :func:`bootstrap_difference_ci` give percentile-bootstrap 95% confidence
intervals (:func:`scipy.stats.bootstrap`; of a mean, of a difference of means or of standard deviations), and
:func:`wall_times_per_arm` sums the runs' wall times per arm.
"""

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats


def _percentile_interval(
    samples: Sequence[np.ndarray],
    statistic: Callable[..., Any],
    confidence_level: float,
    n_resamples: int,
    seed: int,
) -> tuple[float, float]:
    result = stats.bootstrap(
        tuple(samples),
        statistic,
        n_resamples=n_resamples,
        vectorized=True,
        paired=False,
        axis=-1,
        confidence_level=confidence_level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def _mean(sample: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(sample, axis=axis)


def _mean_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def _std_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.std(a, axis=axis, ddof=1) - np.std(b, axis=axis, ddof=1)


#: The statistics :func:`bootstrap_difference_ci` compares: name -> (of one sample, of the difference of two)
DIFFERENCES: dict[str, tuple[Callable[[np.ndarray], Any], Callable[..., Any]]] = {
    "mean": (lambda sample: sample.mean(), _mean_difference),
    "std": (lambda sample: sample.std(ddof=1), _std_difference),
}


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    confidence_level: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """
    The mean of ``values`` and a percentile-bootstrap confidence interval for it (:func:`scipy.stats.bootstrap`;
    a fixed ``seed`` makes tables reproducible, and the result does not depend on the order of ``values``).

    :param values: Samples, e.g. one score per seed (NaNs are dropped)
    :param confidence_level: Coverage of the interval
    :param n_resamples: Number of bootstrap resamples
    :param seed: Seed of the resampling
    :return: ``(mean, low, high)``; the bounds are NaN with fewer than two values
    """
    data = np.asarray(values, dtype=float)
    # sorted: the interval does not depend on the order of the values
    data = np.sort(data[~np.isnan(data)])
    if data.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(data.mean())
    if data.size < 2:
        return mean, math.nan, math.nan
    if np.all(data == data[0]):
        return mean, mean, mean
    low, high = _percentile_interval((data,), _mean, confidence_level, n_resamples, seed)
    return mean, low, high


def bootstrap_difference_ci(
    values_a: Sequence[float] | np.ndarray,
    values_b: Sequence[float] | np.ndarray,
    confidence_level: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
    statistic: str = "mean",
) -> tuple[float, float, float]:
    """
    ``mean(a) - mean(b)`` (or ``std(a) - std(b)``) for independent samples (e.g. two algorithms' scores over their
    seeds) and a percentile-bootstrap confidence interval for it (each sample resampled on its own,
    :func:`scipy.stats.bootstrap` with ``paired=False``).

    :param values_a: First sample (NaNs are dropped)
    :param values_b: Second sample (NaNs are dropped)
    :param confidence_level: Coverage of the interval
    :param n_resamples: Number of bootstrap resamples
    :param seed: Seed of the resampling
    :param statistic: ``"mean"`` or ``"std"`` (the sample standard deviation, ``ddof=1``), :data:`DIFFERENCES`
    :return: ``(difference, low, high)``; the bounds are NaN unless both samples have two values or more (the
        difference too for ``"std"``)
    :raises ValueError: If ``statistic`` is not one of :data:`DIFFERENCES`
    """
    if statistic not in DIFFERENCES:
        raise ValueError(f"statistic must be one of {sorted(DIFFERENCES)}, got {statistic!r}")
    one, two = DIFFERENCES[statistic]
    a = np.sort(np.asarray(values_a, dtype=float))
    b = np.sort(np.asarray(values_b, dtype=float))
    a, b = a[~np.isnan(a)], b[~np.isnan(b)]
    if a.size == 0 or b.size == 0 or (statistic == "std" and (a.size < 2 or b.size < 2)):
        return math.nan, math.nan, math.nan
    difference = float(one(a) - one(b))
    if a.size < 2 or b.size < 2:
        return difference, math.nan, math.nan
    if np.all(a == a[0]) and np.all(b == b[0]):
        return difference, difference, difference
    low, high = _percentile_interval((a, b), two, confidence_level, n_resamples, seed)
    return difference, low, high


def run_metrics(rows: pd.DataFrame, late: tuple[int, int] = (20, 30)) -> pd.DataFrame:
    """
    One row per run (and variant label): the score after the last iteration (``final``), the mean over iterations
    ``late[0]..late[1]`` inclusive (``late_mean``), the best score and the run's wall time.

    :param rows: Tidy rows from :func:`~research.harness.backends.run_specs` or
        :func:`~research.harness.execution.execute_run`
    :param late: First and last iteration of the late window
    :return: Per-run metrics
    """
    keys = ["run_id", "algo", "variant", "env_id", "hidden", "C", "gradient_steps", "seed"]
    records = []
    for key, group in rows.groupby(keys, sort=False):
        group = group.sort_values("iteration")
        window = group[(group["iteration"] >= late[0]) & (group["iteration"] <= late[1])]
        records.append(
            dict(
                zip(keys, key, strict=True),
                n_iterations=int(group["iteration"].max()),
                final=float(group["score"].iloc[-1]),
                late_mean=float(window["score"].mean()) if len(window) else math.nan,
                best=float(group["score"].max()),
                wall_time_s=float(group["wall_time_s"].iloc[-1]),
            )
        )
    return pd.DataFrame(records)


def aggregate(
    table: pd.DataFrame,
    by: Sequence[str],
    metrics: Sequence[str],
    confidence_level: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> pd.DataFrame:
    """
    Means over seeds with bootstrap confidence intervals (:func:`bootstrap_ci`).

    :param table: e.g. :func:`run_metrics` (one row per run) or the tidy rows (one per run and iteration)
    :param by: Columns to group by (e.g. ``["variant", "hidden"]``)
    :param metrics: Columns to aggregate; each gives ``<metric>_mean``, ``<metric>_low`` and ``<metric>_high``
    :param confidence_level: Coverage of the intervals
    :param n_resamples: Bootstrap resamples
    :param seed: Seed of the resampling
    :return: One row per group, with ``n`` (the number of rows in the group)
    """
    records = []
    for key, group in table.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        record: dict[str, Any] = dict(zip(by, key, strict=True), n=len(group))
        for metric in metrics:
            mean, low, high = bootstrap_ci(group[metric].to_numpy(), confidence_level, n_resamples, seed)
            record.update({f"{metric}_mean": mean, f"{metric}_low": low, f"{metric}_high": high})
        records.append(record)
    return pd.DataFrame(records)


def wall_times_per_arm(runs: Sequence[tuple[str, float]]) -> dict[str, dict[str, float]]:
    """
    The wall time of each arm's runs: so that a comparison states the time of both arms beside their gradient steps.

    :param runs: One ``(arm, wall_time_s)`` per run and arm (a run that serves two arms counts for each); NaN where a
        run's time was not recorded
    :return: arm -> ``runs`` (how many have a time), ``total_s`` (the sum of their wall times), ``median_s``, ``min_s``
        and ``max_s`` (of one run); sorted by arm; an arm none of whose runs has a time is left out
    :raises ValueError: If a wall time is negative
    """
    negative = sorted({arm for arm, wall in runs if wall < 0.0})
    if negative:
        raise ValueError(f"wall times must be >= 0 seconds; arms {negative} have {[w for a, w in runs if a in negative]}")
    times: dict[str, list[float]] = {}
    for arm, wall in runs:
        if not math.isnan(wall):
            times.setdefault(arm, []).append(float(wall))
    return {
        arm: dict(
            runs=len(walls),
            total_s=float(np.sum(walls)),
            median_s=float(np.median(walls)),
            min_s=float(np.min(walls)),
            max_s=float(np.max(walls)),
        )
        for arm, walls in sorted(times.items())
    }
