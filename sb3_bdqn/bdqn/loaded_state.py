"""
What loading restores besides the options: the step and update counters, the exploration rate, the progress,
``train_freq``, the boosting counters and early stopping's state, each checked before a loaded model trains or acts.
"""

import io
import math
import os
from typing import Any

import numpy as np
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from sb3_bdqn.bdqn.boosting import Boosting, BoostingStop
from sb3_bdqn.bdqn.options import check_boosting_stop
from sb3_bdqn.common.checks import is_int, is_number


def _at_least(low: float, integer: bool = False) -> Any:
    kind = is_int if integer else is_number
    return lambda value: kind(value) and value >= low


#: What loading restores besides the options (which :func:`~sb3_bdqn.bdqn.options.check_bdqn_options` checks): the
#: model's name, what its value must be, and the allowed values in words
LOADED_STATE: tuple[tuple[str, Any, str], ...] = (
    ("num_timesteps", _at_least(0, integer=True), "an integer >= 0"),
    ("_total_timesteps", _at_least(0, integer=True), "an integer >= 0"),
    ("_num_timesteps_at_start", _at_least(0, integer=True), "an integer >= 0"),
    ("_episode_num", _at_least(0, integer=True), "an integer >= 0"),
    ("_n_updates", _at_least(0, integer=True), "an integer >= 0"),
    ("_n_calls", _at_least(0, integer=True), "an integer >= 0 (the merge schedule's counter)"),
    ("start_time", _at_least(0), "a number >= 0 (nanoseconds)"),
    ("_stats_window_size", _at_least(1, integer=True), "an integer >= 1"),
    ("_current_progress_remaining", lambda value: is_number(value) and value <= 1.0, "a number <= 1"),
    ("exploration_rate", lambda value: is_number(value) and 0.0 <= value <= 1.0, "a number in [0, 1]"),
    (
        "train_freq",
        lambda value: (
            isinstance(value, TrainFreq)
            and is_int(value.frequency)
            and value.frequency >= 1
            and isinstance(value.unit, TrainFrequencyUnit)
        ),
        "a TrainFreq of an integer frequency >= 1 and a unit 'step' or 'episode'",
    ),
)

#: The counters of :class:`~sb3_bdqn.bdqn.boosting.Boosting` (``_boosting``), as for :data:`LOADED_STATE`
BOOSTING_STATE: tuple[tuple[str, Any, str], ...] = (
    ("updates", _at_least(0, integer=True), "an integer >= 0 (the residual's gradient steps)"),
    ("bellman_sum", _at_least(0.0), "a number >= 0 (a sum of mean absolute Bellman residuals)"),
    ("first_bellman", lambda value: value is None or (is_number(value) and value >= 0), "None or a number >= 0"),
    ("stopped_at", lambda value: value is None or (is_int(value) and value >= 0), "None or an integer >= 0"),
    ("periods", _at_least(0, integer=True), "an integer >= 0 (boosting intervals the residual waited, merge_trigger='fit')"),
    ("fit_step", lambda value: value is None or (is_int(value) and value >= 0), "None or an integer >= 0"),
    ("consolidations", _at_least(0, integer=True), "an integer >= 0 (consolidations made, consolidate_every)"),
    ("merges_consolidated", _at_least(0, integer=True), "an integer >= 0 (merges made at the last consolidation)"),
    ("kept", _at_least(0, integer=True), "an integer >= 0 (members held after the last consolidation)"),
)
#: The state of early stopping (:class:`~sb3_bdqn.bdqn.boosting.BoostingStop`), as for :data:`LOADED_STATE`
STOPPER_STATE: tuple[tuple[str, Any, str], ...] = (
    ("best", lambda value: value == math.inf or (is_number(value) and value >= 0), "inf (no merge yet) or a number >= 0"),
    ("failures", _at_least(0, integer=True), "an integer >= 0"),
    (
        "history",
        lambda value: isinstance(value, list) and all(is_number(item) and item >= 0 for item in value),
        "a list of numbers >= 0",
    ),
    ("stopped", lambda value: isinstance(value, (bool, np.bool_)), "a bool"),
)


#: The Bellman residuals that training measured: NaN or inf are accepted in a model with ``check_finite=False``
MEASURED = frozenset({"bellman_sum", "first_bellman", "best", "history"})


def _non_finite_floats(value: Any) -> bool:
    """A float (or a list of floats) with a NaN or inf among them."""
    values = value if isinstance(value, list) else [value]
    return all(isinstance(item, float) for item in values) and not all(math.isfinite(item) for item in values)


def check_loaded_state(model: Any, path: str | os.PathLike[str] | io.BufferedIOBase) -> None:
    """
    Check every number that loading restores besides the options, which ``_setup_model`` checks with the parameters
    (:func:`~sb3_bdqn.bdqn.options.check_bdqn_options`: also ``seed``, ``n_envs`` and the learning rate's schedule at
    the saved progress): :data:`LOADED_STATE` (the step and update counters, the merge schedule's counter, the
    exploration rate, the progress, ``train_freq``), the boosting counters and early stopping's state
    (:data:`BOOSTING_STATE`, :data:`STOPPER_STATE`). A corrupted or edited checkpoint (e.g. an ``exploration_rate`` of
    NaN, with which ``predict`` would never explore) is refused instead of being trained or acted on. With
    ``check_finite=False``, a NaN or inf among the Bellman residuals that training measured (:data:`MEASURED`) is
    accepted.

    :param model: The loaded model
    :param path: Where it came from (for the messages)
    :raises ValueError: Naming the first bad value and the allowed values
    """

    def check(owner: object, prefix: str, table: tuple[tuple[str, Any, str], ...]) -> None:
        for name, ok, allowed in table:
            value = getattr(owner, name, None)
            if not model.check_finite and name in MEASURED and _non_finite_floats(value):
                continue  # measured in training, which check_finite=False lets go on with NaN or inf
            if not ok(value):
                raise ValueError(
                    f"BDQN: cannot load {path!r}: {prefix}{name} must be {allowed}, got {value!r} (the checkpoint is "
                    "corrupted or was edited)"
                )

    check(model, "", LOADED_STATE)
    boosting = model._boosting
    if not isinstance(boosting, Boosting):
        raise ValueError(f"BDQN: cannot load {path!r}: _boosting must be a Boosting, got {type(boosting).__name__}")
    check(boosting, "_boosting.", BOOSTING_STATE)
    stopper = boosting.stopper
    if stopper is None:
        return
    if not isinstance(stopper, BoostingStop):
        raise ValueError(f"BDQN: cannot load {path!r}: _boosting.stopper must be a BoostingStop, got {type(stopper).__name__}")
    try:
        check_boosting_stop(
            dict(criterion="bellman", patience=stopper.patience, tol=stopper.tol, min_members=stopper.min_members)
        )
    except ValueError as error:
        raise ValueError(f"BDQN: cannot load {path!r}: its early stopping's state: {error}") from error
    check(stopper, "_boosting.stopper.", STOPPER_STATE)
