"""
How the results pages write numbers and verdicts: a number, an interval, the side of a difference of two arms, the mean
of per-run values, and a claim of the thesis with its outcome (**reproduced**, **not contradicted**, **not shown** or
**contradicted**) and the evidence for it. The outcome follows the interval: a claim that a difference is there is
reproduced where the interval excludes 0 on its side; a null claim ("no difference", "rather similar", "did not
improve") whose interval includes 0 is only not contradicted, never reproduced (an interval that includes 0 does not
show that there is no difference); a claim on fewer seeds than an interval needs (:data:`MIN_INTERVAL_SEEDS`) is not
shown (:func:`on_seeds`). Intervals: 95% percentile bootstrap over the seeds
(:func:`~research.harness.statistics.bootstrap_ci`); a difference resamples each arm's seeds on its own
(:func:`~research.harness.statistics.bootstrap_difference_ci`).
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci

#: Outcomes of a claim, in the order the page lists them
OUTCOMES = ("contradicted", "not shown", "not contradicted", "reproduced")

#: The outcomes that leave a claim standing: reproduced (the interval supports it), not contradicted (a null claim
#: whose interval includes 0)
STANDING = ("not contradicted", "reproduced")

#: The fewest seeds that give a claim a verdict: with two, a percentile bootstrap over the seeds has three distinct
#: resampled means, too few for an interval
MIN_INTERVAL_SEEDS = 3

MINUS = "\u2212"


def number(value: float, digits: int = 0, sign: bool = False) -> str:
    """A number as the page writes it: thousands separated, a true minus sign, ``n/a`` for NaN."""
    if value is None or not np.isfinite(value):
        return "n/a"
    text = f"{value:+,.{digits}f}" if sign else f"{value:,.{digits}f}"
    if float(text.replace(",", "")) == 0:
        text = text.replace("-", "").replace("+", "")
        text = f"+{text}" if sign else text
    return text.replace("-", MINUS)


def _bound(value: float, digits: int, sign: bool) -> str:
    """An interval's bound; one that would read 0 but is not (it decides a side) gets its first significant digit."""
    text = number(value, digits, sign)
    if not np.isfinite(value) or value == 0 or any(char in "123456789" for char in text):
        return text
    return (MINUS if value < 0 else "+" if sign else "") + f"{abs(value):.1g}"


def interval(mean: float, low: float, high: float, digits: int = 0, sign: bool = False) -> str:
    """
    ``"-191 [-215, -169]"``; the mean alone where there is no interval. A bound that is not 0 never reads 0: it gets
    its first significant digit (``"+72 [+0.02, +177]"``), as whether it is above or below 0 is what the page reads
    from it.
    """
    if not np.isfinite(low) or not np.isfinite(high):
        return number(mean, digits, sign)
    return f"{number(mean, digits, sign)} [{_bound(low, digits, sign)}, {_bound(high, digits, sign)}]"


def side(low: float, high: float) -> str:
    """``"ahead"`` if the interval of a difference is above 0, ``"behind"`` below, else ``"not distinguishable"``."""
    if np.isfinite(low) and low > 0:
        return "ahead"
    if np.isfinite(high) and high < 0:
        return "behind"
    return "not distinguishable"


#: The side of a difference (:func:`side`) as the words between two arms' names: "BDQN is ahead of DQN"
AGAINST = {"ahead": "ahead of", "behind": "behind", "not distinguishable": "not distinguishable from"}


@dataclass(frozen=True)
class Difference:
    """``mean(a) - mean(b)`` over seeds with its interval, and the two means."""

    a: float
    b: float
    difference: float
    low: float
    high: float
    n_a: int
    n_b: int

    @property
    def side(self) -> str:
        return side(self.low, self.high)

    def text(self, digits: int = 0) -> str:
        return interval(self.difference, self.low, self.high, digits, sign=True)


def difference(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> Difference:
    """:class:`Difference` of two samples (e.g. two arms' per-run values)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    value, low, high = bootstrap_difference_ci(a, b)
    return Difference(
        float(np.nanmean(a)) if a.size else math.nan,
        float(np.nanmean(b)) if b.size else math.nan,
        value,
        low,
        high,
        int(np.isfinite(a).sum()),
        int(np.isfinite(b).sum()),
    )


def mean_text(values: Sequence[float] | np.ndarray, digits: int = 0, min_seeds: int = 2) -> str:
    """The mean of per-run values with its bootstrap interval, the mean alone with fewer than ``min_seeds`` values."""
    values = np.asarray(values, dtype=float)
    if np.isfinite(values).sum() < min_seeds:
        return number(float(np.nanmean(values)), digits)
    return interval(*bootstrap_ci(values), digits=digits)


@dataclass(frozen=True)
class Claim:
    """A claim of the thesis (or a question of the page) and what the data say."""

    text: str
    outcome: str
    evidence: str


def claim_outcome(low: float, high: float, expected: str = "ahead") -> str:
    """
    The outcome of a claim that a difference is ``expected`` (``"ahead"``: above 0, ``"behind"``: below 0,
    ``"level"``: a null claim, no difference) from its interval; ``"not shown"`` without an interval. A null claim is
    never reproduced: ``"not contradicted"`` where the interval includes 0, ``"contradicted"`` where it excludes 0.
    """
    if not (np.isfinite(low) and np.isfinite(high)):
        return "not shown"
    found = side(low, high)
    if expected == "level":
        return "not contradicted" if found == "not distinguishable" else "contradicted"
    if found == expected:
        return "reproduced"
    return "not shown" if found == "not distinguishable" else "contradicted"


def combine(outcomes: Sequence[str]) -> str:
    """
    The outcome of a claim made of several: contradicted if one is, reproduced if all are, not contradicted if all
    are reproduced or not contradicted (and one is not contradicted), else not shown.
    """
    if "contradicted" in outcomes:
        return "contradicted"
    if not outcomes or any(outcome not in STANDING for outcome in outcomes):
        return "not shown"
    return "reproduced" if all(outcome == "reproduced" for outcome in outcomes) else "not contradicted"


def on_seeds(claim: Claim, seeds: int) -> Claim:
    """
    A claim whose data hold ``seeds`` seeds: as it is from :data:`MIN_INTERVAL_SEEDS` seeds on, else ``"not shown"``
    whatever its numbers say, with its evidence saying why.

    :param claim: The claim with the outcome its numbers give
    :param seeds: The seeds of the runs behind it
    :return: The claim with the outcome the seeds allow
    """
    if seeds >= MIN_INTERVAL_SEEDS:
        return claim
    evidence = f"{claim.evidence} {plural(seeds, 'seed')}: too few for an interval (at least {MIN_INTERVAL_SEEDS}), so no "
    evidence += "verdict."
    return Claim(claim.text, "not shown", evidence)


def within(value: float, low: float, high: float) -> str:
    """``"reproduced"`` if ``low <= value <= high``, ``"contradicted"`` if not, ``"not shown"`` where one is NaN."""
    if not (np.isfinite(value) and np.isfinite(low) and np.isfinite(high)):
        return "not shown"
    return "reproduced" if low <= value <= high else "contradicted"


def inside(low: float, high: float, bottom: float, top: float) -> str:
    """
    Whether an interval lies in a range: ``"reproduced"`` if ``bottom <= low`` and ``high <= top``, ``"contradicted"``
    if the two do not meet, ``"not shown"`` if they overlap in part or a bound is NaN.
    """
    if not (np.isfinite(low) and np.isfinite(high)):
        return "not shown"
    if bottom <= low and high <= top:
        return "reproduced"
    return "contradicted" if high < bottom or low > top else "not shown"


def threshold(value: float, holds: bool) -> str:
    """``"reproduced"`` if ``holds``, else ``"contradicted"``; ``"not shown"`` where ``value`` is NaN."""
    if not np.isfinite(value):
        return "not shown"
    return "reproduced" if holds else "contradicted"


def plural(count: int, word: str) -> str:
    """``"1 seed"``, ``"2 seeds"``."""
    return f"{count} {word}" if count == 1 else f"{count} {word}s"


def claims_markdown(claims: Sequence[Claim]) -> str:
    """The claims as a list, contradicted first, then not shown, then not contradicted, then reproduced."""
    ordered = sorted(claims, key=lambda claim: OUTCOMES.index(claim.outcome))
    return "\n".join(f"- **{claim.outcome.capitalize()}**: {claim.text}. {claim.evidence}" for claim in ordered)


def table_markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


__all__ = [
    "AGAINST",
    "MINUS",
    "MIN_INTERVAL_SEEDS",
    "OUTCOMES",
    "STANDING",
    "Claim",
    "Difference",
    "claim_outcome",
    "claims_markdown",
    "combine",
    "difference",
    "inside",
    "interval",
    "mean_text",
    "number",
    "on_seeds",
    "plural",
    "side",
    "table_markdown",
    "threshold",
    "within",
]
