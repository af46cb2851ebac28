"""Swing-Up Pendulum with a discrete torque action space (thesis §4.1.2)."""

from numbers import Integral
from typing import Any, SupportsFloat

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from sb3_bdqn.envs.wrappers import check_scale

__all__ = ["PendulumSwingUpEnv", "discrete_torques"]


def discrete_torques(n_actions: int, max_torque: float = 2.0) -> np.ndarray:
    """
    Torques of the discrete Pendulum actions: ``n_actions`` evenly spaced values in ``[-max_torque, max_torque]``.

    :param n_actions: Number of discrete actions, at least 2 (2 = lowest and highest torque only).
    :param max_torque: Largest absolute torque.
    :return: A read-only ``float32`` array of shape ``(n_actions,)``, sorted from lowest to highest torque.
    :raises ValueError: If ``n_actions`` is not an integer >= 2.
    """
    if isinstance(n_actions, bool) or not isinstance(n_actions, Integral) or n_actions < 2:
        raise ValueError(
            "n_actions must be an integer >= 2 (2 = lowest and highest torque, "
            f"n > 2 = n evenly spaced torques in [{-max_torque}, {max_torque}]), got {n_actions!r}"
        )
    torques = np.linspace(-max_torque, max_torque, int(n_actions), dtype=np.float32)
    torques.setflags(write=False)
    return torques


class PendulumSwingUpEnv(PendulumEnv):
    """
    Gymnasium's Pendulum with the continuous torque replaced by ``n_actions`` discrete torques.

    Dynamics, random initial state, observation ``[cos(theta), sin(theta), theta_dot]`` and reward
    ``-(theta^2 + 0.1 * theta_dot^2 + 0.001 * a^2)`` are those of gymnasium's ``PendulumEnv``;
    the reward is multiplied by ``reward_scale``. The thesis trains on ``reward_scale=0.1``
    (``r = 10`` in Eq. 4.3) and evaluates with the unscaled reward.
    Registered as ``sb3_bdqn/PendulumSwingUp-v0`` with 200-step episodes (truncation, never termination).

    :param n_actions: Number of discrete torques, evenly spaced in ``[-2, 2]``;
        2 (default) = lowest and highest torque as in the thesis, 3 = ``-2, 0, 2``, ...
    :param reward_scale: Factor applied to every reward (finite, > 0). Keep 1.0 for evaluation envs.
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
    :param g: Gravitational acceleration (gymnasium's default 10.0).
    """

    def __init__(
        self,
        n_actions: int = 2,
        reward_scale: float = 1.0,
        render_mode: str | None = None,
        g: float = 10.0,
    ) -> None:
        self.reward_scale = check_scale(reward_scale, "reward_scale")
        super().__init__(render_mode=render_mode, g=g)
        self.torques = discrete_torques(n_actions, self.max_torque)
        self.n_actions = len(self.torques)
        self.action_space = spaces.Discrete(self.n_actions)

    def step(self, action: int) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:  # type: ignore[override]
        """
        Apply the torque of discrete ``action`` for one time step.

        :param action: Index into :attr:`torques`.
        :return: ``(observation, reward * reward_scale, terminated=False, truncated=False, info)``.
        """
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in [0, {self.n_actions - 1}], got {action!r}")
        torque = self.torques[int(action)]
        obs, reward, terminated, truncated, info = super().step(np.array([torque], dtype=np.float32))
        return obs, float(reward) * self.reward_scale, terminated, truncated, info
