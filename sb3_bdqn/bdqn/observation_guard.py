"""
The environment's observations: :class:`ObservationGuard`, the wrapper that names a change of their shape or dtype, a
``Dict`` observation without a key of its space, a discrete observation outside its space and a reward that is not a
scalar, and :func:`observation_misfit`, the clear error for what NumPy raises when an observation does not fit its
space.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def _observation_layout(obs: Any) -> Any:
    """Shape and dtype of an array observation (of each entry of a dict observation); ``None`` for other values."""
    if isinstance(obs, dict):
        return {key: _observation_layout(value) for key, value in obs.items()}
    return (obs.shape, obs.dtype) if isinstance(obs, np.ndarray) else None


def _layout_changed(reference: Any, layout: Any) -> bool:
    """Whether two layouts of :func:`_observation_layout` differ (``None`` matches anything)."""
    if reference is None or layout is None:
        return False
    if isinstance(reference, dict) or isinstance(layout, dict):
        if not (isinstance(reference, dict) and isinstance(layout, dict)) or reference.keys() != layout.keys():
            return True
        return any(_layout_changed(reference[key], layout[key]) for key in reference)
    return bool(reference != layout)


def discrete_bounds(space: spaces.Space[Any]) -> tuple[Any, Any] | None:
    """The smallest and largest valid values of a ``Discrete``, ``MultiDiscrete`` or ``MultiBinary`` space (else ``None``)."""
    if isinstance(space, spaces.Discrete):
        return int(space.start), int(space.start + space.n - 1)
    if isinstance(space, spaces.MultiDiscrete):
        return space.start, space.start + space.nvec - 1
    if isinstance(space, spaces.MultiBinary):
        return 0, 1
    return None


def outside_space(space: spaces.Space[Any], value: Any) -> bool:
    """Whether an observation of a discrete space (see :func:`discrete_bounds`) is outside it."""
    bounds = discrete_bounds(space)
    if bounds is None:
        return False
    array = np.asarray(value)
    return bool(np.any(array < bounds[0]) or np.any(array > bounds[1]))


class ObservationGuard(gym.Wrapper):
    """
    Raise a clear error when the environment changes the shape or dtype of its (array) observations during a run: the
    layout of the first observation is the reference for every later one (resets included). Without it, SB3's
    ``DummyVecEnv`` casts a different dtype silently into its buffer. BDQN puts it below the ``DummyVecEnv`` it makes
    for a ``gym.Env`` or an env id; a shape and a dtype comparison per step. Observations that are not NumPy arrays
    (e.g. Python ints of a ``Discrete`` space) are not checked for their layout. It also names, with the step, a
    ``Dict`` observation that lacks keys of its space, a value of a ``Discrete``, ``MultiDiscrete`` or ``MultiBinary``
    observation outside its space, and a reward that is not a scalar (which SB3 and PyTorch would report later, or
    without context).

    :param env: The environment to check
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._layout: Any = None
        self._steps = 0

    def _check(self, obs: Any, when: str) -> None:
        space = self.observation_space
        if isinstance(space, spaces.Dict) and isinstance(obs, dict) and set(obs) != set(space.spaces):
            missing, extra = sorted(set(space.spaces) - set(obs)), sorted(set(obs) - set(space.spaces))
            raise ValueError(
                f"BDQN: the environment's observation {when} lacks the key(s) {missing} (extra: {extra}) of its "
                f"observation space {space}"
            )
        subspaces = space.spaces.items() if isinstance(space, spaces.Dict) else [(None, space)]
        for key, subspace in subspaces:
            value = obs[key] if key is not None and isinstance(obs, dict) else obs
            if outside_space(subspace, value):
                name = "observation" if key is None else f"observation[{key!r}]"
                raise ValueError(f"BDQN: the environment's {name} {value!r} {when} is outside its space {subspace}")
        layout = _observation_layout(obs)
        if self._layout is None:
            self._layout = layout
        elif _layout_changed(self._layout, layout):
            raise ValueError(
                f"BDQN: the environment changed its observations {when}: shape and dtype {layout}, "
                f"where its first observation had {self._layout} (observation space {self.observation_space}); "
                "an environment must keep the layout of its observations"
            )

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._check(obs, "at reset")
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        if np.ndim(np.asarray(reward)) != 0:
            raise ValueError(
                f"BDQN: the environment returned the reward {reward!r} (shape {np.shape(np.asarray(reward))}) at its step "
                f"{self._steps}: a reward must be a scalar"
            )
        self._check(obs, f"at its step {self._steps}")
        return obs, reward, terminated, truncated, info


def observation_misfit(error: Exception, step: int, n_members: int, observation_space: spaces.Space[Any]) -> Exception:
    """
    The clear error for NumPy's "could not broadcast" or "setting an array element with a sequence" from a VecEnv's or
    the buffer's storage, and for the ``KeyError`` of a ``Dict`` observation without a key of its space (the error
    itself for any other one).
    """
    if isinstance(error, KeyError):
        key = error.args[0] if error.args else None
        if not (isinstance(observation_space, spaces.Dict) and key in observation_space.spaces):
            return error
        return ValueError(
            f"BDQN: at step {step} ({n_members} members) the environment returned an observation without the key "
            f"{key!r} of its observation space {observation_space}"
        )
    if "setting an array element with a sequence" in str(error):
        return ValueError(
            f"BDQN: at step {step} ({n_members} members) the environment returned a reward or an observation of the "
            f"wrong shape ({error}): a reward must be a scalar, an observation must fit its space {observation_space}"
        )
    if "could not broadcast" not in str(error):
        return error
    return ValueError(
        f"BDQN: at step {step} ({n_members} members) the environment returned an observation "
        f"that does not fit its observation space {observation_space} ({error}): an environment must keep "
        "the shape of its observations"
    )
