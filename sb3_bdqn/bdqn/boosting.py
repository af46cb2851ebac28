"""
Options of the boosting itself, beyond the thesis' Algorithm 2 (thesis section 5.1, issue 9): residuals whose size
shrinks over the iterations (:func:`scheduled_arch`) and early stopping of boosting (:class:`BoostingStop`).

Both are plain data (dicts of numbers and strings), so that a model saves and loads them with its other settings.
"""

import math
from collections.abc import Mapping
from typing import Any

from sb3_bdqn.bdqn.options import check_boosting_stop


def scheduled_arch(
    schedule: Mapping[str, Any] | None,
    net_arch: list[int],
    n_members: int,
    bellman_ratio: float | None = None,
) -> list[int]:
    """
    The hidden sizes of the residual that starts after ``n_members`` merges (the first residual has ``n_members = 0``).

    - ``None``: ``net_arch`` (every member alike, the thesis);
    - ``{"type": "geometric", "factor": f, "min": m}``: each size ``h`` of ``net_arch`` becomes
      ``max(m, round(h * f ** n_members))``, a geometric decay to the floor ``m`` (default 1);
    - ``{"type": "bellman", "power": p, "min": m}``: ``max(m, round(h * min(1, ratio) ** p))`` where ``ratio`` is the
      mean absolute Bellman residual that the last merged residual was fitted to, relative to the first residual's:
      the residual shrinks as the Bellman residual does (thesis section 5.1); never larger than ``net_arch``.

    :param schedule: The schedule (see :func:`~sb3_bdqn.bdqn.options.check_residual_schedule`)
    :param net_arch: Hidden sizes of the first residual
    :param n_members: Number of merges so far
    :param bellman_ratio: The ratio of the ``"bellman"`` schedule (``None``: 1, no measurement yet)
    :return: The hidden sizes
    """
    if schedule is None:
        return list(net_arch)
    floor = int(schedule.get("min", 1))
    if schedule["type"] == "geometric":
        factor = float(schedule["factor"]) ** n_members
    else:
        ratio = 1.0 if bellman_ratio is None or not math.isfinite(bellman_ratio) else max(bellman_ratio, 0.0)
        factor = min(1.0, ratio) ** float(schedule.get("power", 1.0))
    return [max(min(floor, size), round(size * factor)) for size in net_arch]


class BoostingStop:
    """
    Early stopping of boosting on the Bellman residual.

    At every scheduled merge, the residual about to be merged reports ``b``, the mean absolute Bellman residual over
    its gradient steps: how far the current target ``Q^T`` is from its own Bellman backup on the replayed data. Once
    ``min_members`` members are merged, a merge whose ``b`` is not below ``(1 - tol)`` times the lowest ``b`` of the
    earlier merges counts as a failure; ``patience`` failures in a row stop boosting (the merge that fails the
    ``patience``-th time is not made). Afterwards no member is added: the residual keeps training against the final
    target, as after ``max_members``.

    :param patience: Failures in a row that stop boosting (default 3)
    :param tol: Relative decrease that counts as progress (default 0)
    :param min_members: Merges before the criterion is applied (default 1)
    """

    def __init__(self, patience: int = 3, tol: float = 0.0, min_members: int = 1, criterion: str = "bellman") -> None:
        check_boosting_stop(dict(criterion=criterion, patience=patience, tol=tol, min_members=min_members))
        self.patience = patience
        self.tol = tol
        self.min_members = min_members
        self.best = math.inf
        self.failures = 0
        self.history: list[float] = []
        self.stopped = False

    @classmethod
    def from_spec(cls, stop: Mapping[str, Any]) -> "BoostingStop":
        return cls(**dict(stop))

    def update(self, bellman_residual: float, n_members: int) -> bool:
        """
        Record the residual's mean absolute Bellman residual at a scheduled merge.

        :param bellman_residual: Its mean absolute Bellman residual
        :param n_members: Members merged so far
        :return: Whether boosting goes on (``False``: stop, do not merge)
        """
        if self.stopped:
            return False
        self.history.append(float(bellman_residual))
        if n_members >= self.min_members and math.isfinite(self.best):
            if bellman_residual < (1.0 - self.tol) * self.best:
                self.failures = 0
            else:
                self.failures += 1
                if self.failures >= self.patience:
                    self.stopped = True
                    return False
        self.best = min(self.best, float(bellman_residual))
        return True
