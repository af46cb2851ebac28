"""
The boosting itself: when to merge (:class:`Boosting`, with the counters of the current residual) and, beyond the
thesis' Algorithm 2 (thesis section 5.1), residuals whose size shrinks over the iterations (:func:`scheduled_arch`),
early stopping of boosting (:class:`BoostingStop`) and merges made once the residual fits its target
(``merge_trigger="fit"``, :meth:`Boosting.refusal`).

The options are plain data (dicts of numbers and strings), so that a model saves and loads them with its other
settings; their checks are in :mod:`sb3_bdqn.bdqn.options`.
"""

import math
import warnings
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from stable_baselines3.common.logger import Logger

from sb3_bdqn.bdqn.options import check_boosting_stop
from sb3_bdqn.bdqn.residual_step import MemberFit


def warn_merge_every_step(n_envs: int, target_update_interval: int) -> None:
    """Warn where more environments step at once than the boosting interval: every ``env.step()`` then merges."""
    if n_envs > 1 and n_envs > target_update_interval:
        warnings.warn(
            "The number of environments used is greater than the boosting interval "
            f"({n_envs} > {target_update_interval}), "
            "therefore the residual will be merged after each call to env.step() "
            f"which corresponds to {n_envs} steps."
        )


class FitTrigger(NamedTuple):
    """``merge_trigger="fit"``: merge once the residual's relative fit error is below ``threshold``, or at the latest
    after ``max_periods`` boosting intervals (BDQN's ``merge_fit_threshold``, ``merge_max_periods``)."""

    threshold: float
    max_periods: int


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


class Boosting:
    """
    When to merge and the size of the next residual: the counters of the current residual (gradient steps, the sum of
    its batches' mean absolute Bellman residuals), the first merged residual's mean, ``max_members``, early stopping
    (:class:`BoostingStop`) and ``residual_schedule`` (:func:`scheduled_arch`). Saved with the model.

    With ``consolidate_every``, it also counts the consolidations and the merges that the distilled member sums up
    (:meth:`n_merges`, :meth:`consolidation_due`, :meth:`consolidated`).

    :param boosting_stop: ``boosting_stop`` (``None``: no early stopping)
    """

    #: Boosting intervals the current residual has trained through without being merged (``merge_trigger="fit"``)
    periods = 0
    #: The last measured fit of a residual (:class:`~sb3_bdqn.bdqn.residual_step.MemberFit`; ``None`` before any)
    fit: MemberFit | None = None
    #: The step at which ``fit`` was measured for the current residual (``None``: not yet)
    fit_step: int | None = None
    #: Consolidations made (class attributes: the defaults of a model saved before consolidation existed)
    consolidations: int = 0
    #: Merges made when the last consolidation was (0 before the first)
    merges_consolidated: int = 0
    #: Members held right after the last consolidation (0 before the first): the distilled one, and with
    #: ``residual_target="target_difference"`` the last merged member kept beside it
    kept: int = 0

    def __init__(self, boosting_stop: Mapping[str, Any] | None = None) -> None:
        #: Gradient steps of the current residual (a merge needs at least one)
        self.updates = 0
        #: Sum over the current residual's gradient steps of the batch's mean absolute Bellman residual
        self.bellman_sum = 0.0
        #: The first merged residual's mean absolute Bellman residual
        self.first_bellman: float | None = None
        #: Early stopping's state
        self.stopper = None if boosting_stop is None else BoostingStop.from_spec(boosting_stop)
        #: Step at which early stopping stopped boosting (``None`` while it goes on)
        self.stopped_at: int | None = None
        #: Whether the warning about ``max_members`` was given (again after loading: the model resets it)
        self.max_members_warned = False
        self.consolidations = 0
        self.merges_consolidated = 0
        self.kept = 0

    def n_merges(self, n_members: int) -> int:
        """
        Merges made so far (boosting iterations): ``n_members`` without consolidation, otherwise the merges made at
        the last consolidation plus the members merged since.

        :param n_members: Members held now
        """
        return n_members - self.kept + self.merges_consolidated

    def consolidation_due(self, consolidate_every: int | None, n_members: int, keep_last: bool = False) -> bool:
        """
        Whether ``consolidate_every`` merges were made since the last consolidation (or the start), with at least
        one member to distil.

        :param consolidate_every: ``consolidate_every`` (``None``: never)
        :param n_members: Members held now
        :param keep_last: Whether the last merged member is kept beside the distilled one
        """
        if consolidate_every is None:
            return False
        return n_members - self.kept >= consolidate_every and n_members > int(keep_last)

    def consolidated(self, n_members: int, kept: int) -> None:
        """
        A consolidation replaced the members by one distilled member (and the last merged one, if kept).

        :param n_members: Members held before it
        :param kept: Members held after it
        """
        self.merges_consolidated = self.n_merges(n_members)
        self.kept = kept
        self.consolidations += 1

    def set_boosting_stop(self, boosting_stop: Mapping[str, Any] | None) -> None:
        """Follow ``boosting_stop``: none without it, a new early stopping if it had none (a loaded one is kept)."""
        if boosting_stop is None:
            self.stopper = None
        elif self.stopper is None:
            self.stopper = BoostingStop.from_spec(boosting_stop)

    def trained(self, gradient_steps: int, bellman_sum: float) -> None:
        """
        :param gradient_steps: Gradient steps the residual took
        :param bellman_sum: The sum of their batches' mean absolute Bellman residuals
        """
        self.updates += gradient_steps
        self.bellman_sum += bellman_sum

    def measure_fit(self, measure: Callable[[], MemberFit], step: int) -> MemberFit:
        """
        The current residual's fit at this step, measured once (kept in :attr:`fit`).

        :param measure: Measures it (on a fresh replay batch)
        :param step: The environment step
        """
        if self.fit is None or self.fit_step != step:
            self.fit = measure()
            self.fit_step = step
        return self.fit

    def refusal(
        self,
        n_members: int,
        max_members: int | None,
        step: int,
        boosting_stop: Mapping[str, Any] | None,
        fit_trigger: FitTrigger | None = None,
        measure: Callable[[], MemberFit] | None = None,
    ) -> str | None:
        """
        Whether a merge is made now (``None``), or why not: ``"untrained"`` (no gradient step since the residual
        started), ``"boosting_stopped"`` (early stopping stopped boosting, now or before; warns when it stops),
        ``"max_members_reached"`` (warns once) or ``"merge_skipped"`` (``merge_trigger="fit"``: the residual's relative
        fit error is not below the threshold yet, and fewer than ``max_periods`` intervals have passed since it
        started). Called once per boosting interval.

        :param n_members: Members merged so far
        :param max_members: ``max_members``
        :param step: The environment step (for the warnings)
        :param boosting_stop: ``boosting_stop`` (for the warning)
        :param fit_trigger: The fit trigger (``None``: ``merge_trigger="steps"``, every interval)
        :param measure: Measures the residual's fit (needed with ``fit_trigger``)
        """
        if self.updates == 0:
            return "untrained"
        if self.stopped_at is not None:
            return "boosting_stopped"
        if max_members is not None and n_members >= max_members:
            if not self.max_members_warned:
                warnings.warn(
                    f"BDQN: max_members={max_members} reached at step {step}: no more merges; the "
                    "residual keeps training against the final target"
                )
                self.max_members_warned = True
            return "max_members_reached"
        if fit_trigger is not None:
            assert measure is not None, "the fit trigger needs a measure"
            self.periods += 1
            fit = self.measure_fit(measure, step)
            if not fit.relative_fit_error < fit_trigger.threshold and self.periods < fit_trigger.max_periods:
                return "merge_skipped"
        bellman_residual = self.bellman_residual
        stopper = self.stopper
        if stopper is not None and not stopper.update(bellman_residual, n_members):
            self.stopped_at = step
            warnings.warn(
                f"BDQN: boosting stopped at step {step} with {n_members} members (boosting_stop="
                f"{boosting_stop}: mean |Bellman residual| {bellman_residual:.4g}, lowest {stopper.best:.4g}); the "
                "residual keeps training against the final target"
            )
            return "boosting_stopped"
        return None

    def decide(
        self,
        n_members: int,
        max_members: int | None,
        step: int,
        boosting_stop: Mapping[str, Any] | None,
        fit_trigger: FitTrigger | None,
        measure: Callable[[], MemberFit],
        logger: Logger,
    ) -> bool:
        """
        Whether a merge is made now (:meth:`refusal`); a refusal other than ``"untrained"`` is logged as
        ``train/<refusal>`` (and, for ``"merge_skipped"``, the fit that skipped it as ``train/relative_fit_error``).

        :param n_members: Members merged so far
        :param max_members: ``max_members``
        :param step: The environment step
        :param boosting_stop: ``boosting_stop``
        :param fit_trigger: The fit trigger (``None``: ``merge_trigger="steps"``, every interval)
        :param measure: Measures the residual's fit (on a fresh replay batch)
        :param logger: The model's logger
        """
        refusal = self.refusal(n_members, max_members, step, boosting_stop, fit_trigger, measure)
        if refusal is None:
            return True
        if refusal != "untrained":
            logger.record(f"train/{refusal}", 1)
        if refusal == "merge_skipped" and self.fit is not None:
            logger.record("train/relative_fit_error", self.fit.relative_fit_error)
        return False

    def record_fit(self, measure: Callable[[], MemberFit], step: int, logger: Logger) -> None:
        """
        The merged residual's fit (:meth:`measure_fit`), logged as ``train/relative_fit_error`` and
        ``train/residual_rms`` where it could be measured.
        """
        fit = self.measure_fit(measure, step)
        if not math.isnan(fit.residual_rms):
            logger.record("train/relative_fit_error", fit.relative_fit_error)
            logger.record("train/residual_rms", fit.residual_rms)

    @property
    def bellman_residual(self) -> float:
        """The current residual's mean absolute Bellman residual over its gradient steps."""
        return self.bellman_sum / self.updates

    def merged(self, schedule: Mapping[str, Any] | None, net_arch: list[int], n_members: int) -> list[int] | None:
        """
        A merge was made: start the counters of the next residual.

        :param schedule: ``residual_schedule``
        :param net_arch: Hidden sizes of the first residual
        :param n_members: Members merged, the new one included
        :return: The hidden sizes of the next residual (``None`` without ``residual_schedule``)
        """
        bellman_residual = self.bellman_residual
        if self.first_bellman is None:
            self.first_bellman = bellman_residual
        arch = None
        if schedule is not None:
            ratio = bellman_residual / self.first_bellman if self.first_bellman > 0 else 1.0
            arch = scheduled_arch(schedule, net_arch, n_members, ratio)
        self.updates = 0
        self.bellman_sum = 0.0
        self.periods = 0
        self.fit_step = None
        return arch


class BoostingCounts:
    """
    What a model shows of its boosting (a base of :class:`~sb3_bdqn.BDQN`): the counts that its :class:`Boosting`
    (``_boosting``) keeps, read beside the number of members it holds (``n_members``, given by the model).
    """

    _boosting: Boosting

    @property
    def n_members(self) -> int:
        """Number of members held in the target ``Q^T`` (after a consolidation: 1 plus the members merged since)."""
        raise NotImplementedError  # pragma: no cover

    @property
    def boosting_stopped_at(self) -> int | None:
        """Step at which ``boosting_stop`` stopped boosting (``None`` while it goes on)."""
        return self._boosting.stopped_at

    @property
    def n_merges(self) -> int:
        """Number of merges made (boosting iterations): ``n_members`` unless ``consolidate_every`` consolidated them."""
        return self._boosting.n_merges(self.n_members)

    @property
    def n_consolidations(self) -> int:
        """Number of consolidations made (``consolidate_every``)."""
        return self._boosting.consolidations

    @property
    def last_fit(self) -> MemberFit | None:
        """
        The last measured fit of a residual to its regression target (``relative_fit_error``, ``residual_rms``; logged
        as ``train/relative_fit_error`` and ``train/residual_rms`` at every merge); ``None`` before the first.
        """
        return self._boosting.fit
