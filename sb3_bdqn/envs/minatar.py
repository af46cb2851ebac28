"""
MinAtar (K. Young and T. Tian, 2019, https://arxiv.org/abs/1903.03176): miniature Atari games on a 10 x 10 grid, a
small and fast stand-in for Atari. Needs the ``minatar`` package (``pip install sb3-bdqn[atari]``).

MinAtar's own Gymnasium environments (``MinAtar/Breakout-v1``, ...) observe ``bool`` arrays ``[10, 10, channels]``,
which SB3 does not recognise as images. The ids registered here (``sb3_bdqn/MinAtar-Breakout-v1``, ...) wrap them in
:class:`MinAtarImage`: ``uint8`` images ``[channels, 10, 10]`` with values 0 and 255, so that SB3's image handling
(``CnnPolicy``, normalisation to ``[0, 1]``) applies and no channel order has to be guessed. They use the minimal
action set (MinAtar's ``-v1``) and MinAtar's defaults (sticky actions with probability 0.1, difficulty ramping).
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["MINATAR_GAMES", "MinAtarImage", "make_minatar", "minatar_id"]

#: MinAtar's games, as its ``Environment`` names them
MINATAR_GAMES = ("asterix", "breakout", "freeway", "seaquest", "space_invaders")


def minatar_id(game: str) -> str:
    """
    :param game: A MinAtar game, e.g. ``"space_invaders"``
    :return: Its id registered by this package, e.g. ``"sb3_bdqn/MinAtar-SpaceInvaders-v1"``
    """
    return f"sb3_bdqn/MinAtar-{game.title().replace('_', '')}-v1"


class MinAtarImage(gym.ObservationWrapper):
    """
    MinAtar's ``bool`` observations ``[height, width, channels]`` as ``uint8`` images ``[channels, height, width]``
    with values 0 and 255.

    :param env: A MinAtar environment (``minatar.gym.BaseEnv``)
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        height, width, channels = env.observation_space.shape  # type: ignore[misc]
        self.observation_space = spaces.Box(0, 255, (channels, height, width), np.uint8)

    def observation(self, observation: Any) -> np.ndarray:
        return np.ascontiguousarray(np.moveaxis(np.asarray(observation, dtype=np.uint8), -1, 0)) * np.uint8(255)


def make_minatar(game: str, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """
    A MinAtar game with image observations (:class:`MinAtarImage`) and its minimal action set.

    :param game: One of :data:`MINATAR_GAMES`
    :param render_mode: MinAtar's render mode (``"rgb_array"``, ``"human"`` or ``None``)
    :param kwargs: Passed to MinAtar's ``Environment`` (``sticky_action_prob``, ``difficulty_ramping``)
    :return: The environment
    """
    if game not in MINATAR_GAMES:
        raise ValueError(f"game must be one of {MINATAR_GAMES}, got {game!r}")
    try:
        from minatar.gym import BaseEnv
    except ImportError as error:
        raise ImportError("MinAtar environments need the minatar package: pip install 'sb3-bdqn[atari]'") from error
    return MinAtarImage(BaseEnv(game, render_mode=render_mode, use_minimal_action_set=True, **kwargs))
