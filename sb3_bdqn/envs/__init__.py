"""
The thesis environments, registered with Gymnasium when this package is imported.

========================================  =====================================================
id                                        environment
========================================  =====================================================
``sb3_bdqn/PendulumSwingUp-v0``           :class:`PendulumSwingUpEnv`, 200-step episodes
``sb3_bdqn/MountainCarThesis-v0``         :class:`MountainCarThesisEnv`, no time limit
``sb3_bdqn/LunarLanderThesis-v0``         :class:`LunarLanderThesisEnv`, 2,000-step training episodes
``sb3_bdqn/LunarLanderThesisEval-v0``     :class:`LunarLanderThesisEnv`, 500-step evaluation episodes
``sb3_bdqn/MinAtar-Breakout-v1``, ...     MinAtar's games as ``uint8`` images (:mod:`sb3_bdqn.envs.minatar`)
========================================  =====================================================

Registration is idempotent: importing (or reloading) this module, or calling :func:`register_envs`,
again neither warns nor fails. :class:`LunarLanderThesisEnv` is imported lazily so that importing
``sb3_bdqn`` does not require Box2D.
"""

from typing import TYPE_CHECKING, Any

import gymnasium as gym

from sb3_bdqn.envs.minatar import MINATAR_GAMES, MinAtarImage, make_minatar, minatar_id
from sb3_bdqn.envs.mountain_car import MountainCarThesisEnv
from sb3_bdqn.envs.pendulum import PendulumSwingUpEnv, discrete_torques
from sb3_bdqn.envs.wrappers import ScaleReward

if TYPE_CHECKING:
    from sb3_bdqn.envs.lunar_lander import LunarLanderThesisEnv

__all__ = [
    "LUNAR_LANDER_EVAL_ID",
    "LUNAR_LANDER_EVAL_MAX_EPISODE_STEPS",
    "LUNAR_LANDER_ID",
    "LUNAR_LANDER_MAX_EPISODE_STEPS",
    "MINATAR_GAMES",
    "MOUNTAIN_CAR_ID",
    "PENDULUM_MAX_EPISODE_STEPS",
    "PENDULUM_SWING_UP_ID",
    "THESIS_ENV_IDS",
    "LunarLanderThesisEnv",
    "MinAtarImage",
    "MountainCarThesisEnv",
    "PendulumSwingUpEnv",
    "ScaleReward",
    "discrete_torques",
    "make_minatar",
    "minatar_id",
    "register_envs",
]

PENDULUM_SWING_UP_ID = "sb3_bdqn/PendulumSwingUp-v0"
MOUNTAIN_CAR_ID = "sb3_bdqn/MountainCarThesis-v0"
LUNAR_LANDER_ID = "sb3_bdqn/LunarLanderThesis-v0"
LUNAR_LANDER_EVAL_ID = "sb3_bdqn/LunarLanderThesisEval-v0"
THESIS_ENV_IDS = (PENDULUM_SWING_UP_ID, MOUNTAIN_CAR_ID, LUNAR_LANDER_ID, LUNAR_LANDER_EVAL_ID)

#: Pendulum evaluation horizon of the thesis (§4.2).
PENDULUM_MAX_EPISODE_STEPS = 200
#: Lunar Lander training episodes are cut after 2,000 steps (§4.2.4).
LUNAR_LANDER_MAX_EPISODE_STEPS = 2000
#: Lunar Lander evaluation episodes are cut after 500 steps (§4.2.4).
LUNAR_LANDER_EVAL_MAX_EPISODE_STEPS = 500

_SPECS: dict[str, dict[str, Any]] = {
    PENDULUM_SWING_UP_ID: dict(
        entry_point="sb3_bdqn.envs.pendulum:PendulumSwingUpEnv",
        max_episode_steps=PENDULUM_MAX_EPISODE_STEPS,
    ),
    MOUNTAIN_CAR_ID: dict(
        entry_point="sb3_bdqn.envs.mountain_car:MountainCarThesisEnv",
        max_episode_steps=None,
    ),
    LUNAR_LANDER_ID: dict(
        entry_point="sb3_bdqn.envs.lunar_lander:LunarLanderThesisEnv",
        max_episode_steps=LUNAR_LANDER_MAX_EPISODE_STEPS,
        reward_threshold=200.0,
    ),
    LUNAR_LANDER_EVAL_ID: dict(
        entry_point="sb3_bdqn.envs.lunar_lander:LunarLanderThesisEnv",
        max_episode_steps=LUNAR_LANDER_EVAL_MAX_EPISODE_STEPS,
        reward_threshold=200.0,
    ),
}
# MinAtar's games (the minatar package is imported when one is made)
for _game in MINATAR_GAMES:
    _SPECS[minatar_id(_game)] = dict(entry_point="sb3_bdqn.envs.minatar:make_minatar", kwargs=dict(game=_game))


def register_envs() -> None:
    """
    Register the thesis environments with Gymnasium; ids that are already registered are left alone.

    Called when :mod:`sb3_bdqn.envs` is imported, so calling it yourself is only needed
    after removing ids from ``gymnasium.registry``.
    """
    for env_id, spec_kwargs in _SPECS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, **spec_kwargs)


def __getattr__(name: str) -> Any:
    # Lazy import: Box2D is only needed once the Lunar Lander is used.
    if name == "LunarLanderThesisEnv":
        from sb3_bdqn.envs.lunar_lander import LunarLanderThesisEnv

        return LunarLanderThesisEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


register_envs()
