"""
Checks of the options and spaces that BDQN and the DQN baseline share with SB3's ``DQN``: a clear error naming the
parameter and the allowed values for anything SB3 would accept silently or fail on later (nothing is clamped).
"""

import math
import warnings
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_bdqn.common.exploration import EXPLORATION_SCHEDULES

__all__ = ["UnsupportedSpaceError", "check_discrete_actions", "check_dqn_options", "is_int", "is_number"]


def is_number(value: Any) -> bool:
    """A finite real number (NumPy scalars included, bools not)."""
    return isinstance(value, (int, float, np.number)) and not isinstance(value, bool) and math.isfinite(value)


def is_int(value: Any) -> bool:
    """An integer (NumPy integers included, bools not)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


class UnsupportedSpaceError(ValueError, AssertionError):
    """
    An observation or action space the algorithm cannot handle. A ``ValueError`` with a message that says why, and also
    an ``AssertionError``, which is what SB3's algorithms raise for an unsupported space: code written for SB3's DQN
    that catches ``AssertionError`` catches it too.
    """


def check_discrete_actions(action_space: spaces.Space, owner: str) -> None:
    """
    :param action_space: The model's action space
    :param owner: The algorithm's name, which starts the message
    :raises UnsupportedSpaceError: Unless it is a ``Discrete`` space starting at 0 (the index of a Q-value is the
        action)
    """
    if not isinstance(action_space, spaces.Discrete):
        raise UnsupportedSpaceError(f"{owner} supports only Discrete action spaces, got {action_space}")
    if int(action_space.start) != 0:
        raise UnsupportedSpaceError(
            f"{owner} supports only Discrete action spaces starting at 0, got {action_space} "
            f"(start={int(action_space.start)}); wrap the environment to shift its actions"
        )


def check_dqn_options(model: Any, owner: str, interval: str = "environment steps between target network updates") -> None:
    """
    Check the options a model shares with SB3's ``DQN`` (its attributes, so also after ``load``).

    :param model: The model
    :param owner: The algorithm's name, which starts each message (``"BDQN: gamma must be in [0, 1], got 1.5"``)
    :param interval: What ``target_update_interval`` counts, for the message
    :raises ValueError: Naming the first bad option and its allowed values
    """

    def check(ok: bool, name: str, allowed: str) -> None:
        if not ok:
            raise ValueError(f"{owner}: {name} must be {allowed}, got {getattr(model, name)!r}")

    check(is_int(model.buffer_size) and model.buffer_size > 0, "buffer_size", "a positive integer")
    check(is_int(model.batch_size) and model.batch_size > 0, "batch_size", "a positive integer")
    check(is_int(model.learning_starts) and model.learning_starts >= 0, "learning_starts", "an integer >= 0")
    check(
        is_int(model.target_update_interval) and model.target_update_interval > 0,
        "target_update_interval",
        f"a positive integer ({interval})",
    )
    check(
        is_int(model.gradient_steps) and model.gradient_steps >= -1,
        "gradient_steps",
        "an integer >= 0 (0: collect transitions only, as in SB3), or -1 (as many gradient steps as environment steps)",
    )
    check(is_int(model.n_steps) and model.n_steps >= 1, "n_steps", "an integer >= 1 (1: one-step returns)")
    check(is_number(model.gamma) and 0.0 <= model.gamma <= 1.0, "gamma", "in [0, 1]")
    if not callable(model.learning_rate):
        # 0 is allowed: a frozen model (RL Zoo's enjoy loads models with learning_rate=0)
        check(is_number(model.learning_rate) and model.learning_rate >= 0, "learning_rate", "a number >= 0 or a schedule")
    else:
        # the value the optimizer starts from (1 for a new model, the saved progress for a loaded one)
        progress = getattr(model, "_current_progress_remaining", 1.0)
        value = model.learning_rate(progress)
        if not (is_number(value) and value >= 0):
            raise ValueError(
                f"{owner}: learning_rate must be a number >= 0 or a schedule of them, got a schedule whose value at "
                f"progress_remaining={progress!r} is {value!r}"
            )
    check(
        model.exploration_schedule_type in EXPLORATION_SCHEDULES,
        "exploration_schedule_type",
        f"one of {EXPLORATION_SCHEDULES}",
    )
    for name in ("exploration_initial_eps", "exploration_final_eps", "exploration_fraction"):
        check(is_number(getattr(model, name)) and 0.0 <= getattr(model, name) <= 1.0, name, "in [0, 1]")
    check(is_number(model.exploration_decay) and model.exploration_decay >= 0, "exploration_decay", "a number >= 0")
    if model.exploration_schedule_type == "exponential" and model.exploration_decay == 0 and model.exploration_initial_eps:
        warnings.warn(
            f"{owner}: exploration_schedule_type='exponential' with exploration_decay=0 keeps exploration_initial_eps"
        )
    check(isinstance(model.double_q, (bool, np.bool_)), "double_q", "a bool")
