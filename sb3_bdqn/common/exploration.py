"""
The ε-greedy exploration schedules shared by BDQN and BaselineDQN, as SB3 calls them (``exploration_schedule``, a
function of the remaining progress): SB3's linear schedule or the thesis' exponential one (``exploration_schedule_type``).
"""

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import LinearSchedule

#: The kinds of schedule (``exploration_schedule_type``)
EXPLORATION_SCHEDULES = ("linear", "exponential")


class ExponentialSchedule:
    """
    The thesis' exploration schedule, ``final + (initial - final) * exp(-decay * steps)`` after ``steps``
    environment steps, called as SB3 calls its schedules: with the remaining progress ``1 - steps / total_timesteps``
    (the step count is recovered exactly, rounded to an integer). ``total_timesteps`` is set by ``learn``.

    :param initial: Initial exploration rate
    :param final: Final exploration rate
    :param decay: Decay rate per environment step
    :param total_timesteps: The environment steps at the end of the current ``learn`` (``progress_remaining = 0``)
    """

    def __init__(self, initial: float, final: float, decay: float, total_timesteps: int = 0) -> None:
        self.initial = initial
        self.final = final
        self.decay = decay
        self.total_timesteps = total_timesteps

    def __call__(self, progress_remaining: float) -> float:
        steps = round((1.0 - progress_remaining) * self.total_timesteps)
        return self.final + (self.initial - self.final) * math.exp(-self.decay * steps)

    def __repr__(self) -> str:
        return (
            f"ExponentialSchedule(initial={self.initial}, final={self.final}, decay={self.decay}, "
            f"total_timesteps={self.total_timesteps})"
        )


def make_exploration_schedule(
    schedule_type: str, initial_eps: float, final_eps: float, fraction: float, decay: float, total_timesteps: int = 0
) -> Schedule:
    """
    :param schedule_type: ``"linear"`` (SB3's ``LinearSchedule`` over ``fraction`` of training) or ``"exponential"``
        (:class:`ExponentialSchedule` with ``decay``)
    :param initial_eps: Initial exploration rate
    :param final_eps: Final exploration rate
    :param fraction: Fraction of training over which the linear schedule decreases
    :param decay: Decay rate per environment step of the exponential schedule
    :param total_timesteps: The environment steps at the end of the current ``learn`` (exponential schedule)
    :return: The schedule, a function of the remaining progress
    """
    if schedule_type == "exponential":
        return ExponentialSchedule(initial_eps, final_eps, decay, total_timesteps)
    return LinearSchedule(initial_eps, final_eps, fraction)


def set_schedule_total_timesteps(schedule: Any, total_timesteps: int) -> None:
    """Tell an exploration schedule the step count at the end of ``learn`` (the exponential one needs it)."""
    if isinstance(schedule, ExponentialSchedule):
        schedule.total_timesteps = total_timesteps


def refuse_schedule_keyword(algorithm: str, value: Any) -> None:
    """
    :raises ValueError: If the old keyword ``exploration_schedule`` is given (it is SB3's name of the schedule callable)
    """
    if value is not None:
        raise ValueError(
            f"{algorithm}: exploration_schedule is the schedule callable that the model builds (SB3's "
            f"model.exploration_schedule(progress_remaining)), not an option: choose the kind with "
            f"exploration_schedule_type, one of {EXPLORATION_SCHEDULES} (got exploration_schedule={value!r})"
        )


def random_actions(
    action_space: spaces.Space[Any], observation: np.ndarray | dict[str, np.ndarray], vectorized: bool
) -> np.ndarray:
    """
    The random actions of ε-greedy exploration, drawn as SB3's DQN draws them: one per observation of a vectorized
    batch, or one action.

    :param action_space: The action space
    :param observation: The observation (a dict of them for ``Dict`` spaces)
    :param vectorized: Whether the observation is a batch (``policy.is_vectorized_observation``)
    """
    if not vectorized:
        return np.array(action_space.sample())
    n_batch = observation[next(iter(observation.keys()))].shape[0] if isinstance(observation, dict) else observation.shape[0]
    return np.array([action_space.sample() for _ in range(n_batch)])
