"""Generic Gymnasium wrappers used by the thesis environments."""

import math
from numbers import Real
from typing import SupportsFloat

import gymnasium as gym

__all__ = ["ScaleReward", "check_scale"]


def check_scale(value: float, name: str = "scale") -> float:
    """
    Validate a reward scale factor.

    :param value: The factor to check.
    :param name: Name of the parameter, used in the error message.
    :return: ``value`` as a Python ``float``.
    :raises ValueError: If ``value`` is not a real number, not finite or not strictly positive.
    """
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r} of type {type(value).__name__}")
    scale = float(value)
    if not math.isfinite(scale) or scale <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return scale


class ScaleReward(gym.RewardWrapper):
    """
    Multiply every reward by a constant factor.

    Meant for training-only reward scaling such as the ``r / 10`` regularisation of the
    Swing-Up Pendulum in the thesis (§4.1.2). Apply it *outside* SB3's ``Monitor`` so that
    logged episode returns and ``evaluate_policy`` scores stay unscaled, e.g.
    ``make_vec_env(env_id, wrapper_class=ScaleReward, wrapper_kwargs={"scale": 0.1})``.

    :param env: The environment to wrap.
    :param scale: Factor applied to each reward; must be finite and > 0.
    """

    def __init__(self, env: gym.Env, scale: float = 1.0) -> None:
        super().__init__(env)
        self.scale = check_scale(scale, "scale")

    def reward(self, reward: SupportsFloat) -> float:
        """
        Scale one reward.

        :param reward: The reward returned by the wrapped environment.
        :return: ``reward * scale``.
        """
        return float(reward) * self.scale
