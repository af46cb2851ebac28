"""The ε-greedy exploration rate shared by BDQN and BaselineDQN: SB3's linear schedule or the thesis' exponential one."""

import math

from stable_baselines3.common.type_aliases import Schedule

#: The kinds of ``exploration_schedule``
EXPLORATION_SCHEDULES = ("linear", "exponential")


def exploration_rate(
    schedule: str,
    linear_schedule: Schedule,
    initial_eps: float,
    final_eps: float,
    decay: float,
    num_timesteps: int,
    progress_remaining: float,
) -> float:
    """
    The exploration rate of the current step.

    :param schedule: ``"linear"`` (``linear_schedule`` of the remaining progress, SB3's ``LinearSchedule``) or
        ``"exponential"`` (the thesis': ``final_eps + (initial_eps - final_eps) * exp(-decay * num_timesteps)``)
    :param linear_schedule: The linear schedule (a function of the remaining progress)
    :param initial_eps: Initial exploration rate
    :param final_eps: Final exploration rate
    :param decay: Decay rate per environment step of the exponential schedule
    :param num_timesteps: Environment steps so far
    :param progress_remaining: Remaining progress, from 1 to 0
    :return: The probability of a random action
    """
    if schedule == "exponential":
        return final_eps + (initial_eps - final_eps) * math.exp(-decay * num_timesteps)
    return linear_schedule(progress_remaining)
