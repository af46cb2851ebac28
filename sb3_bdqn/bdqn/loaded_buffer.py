"""
The checks of a loaded replay buffer (``load_replay_buffer``): the clear error for a file that holds no complete
replay buffer (:func:`readable_replay_buffer`), and :func:`check_loaded_replay_buffer`, the buffer against the model
that loads it (its spaces, contents and the settings it was built with).
"""

import contextlib
import inspect
import io
import os
from collections.abc import Iterator
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_bdqn.bdqn.non_finite import NonFiniteError
from sb3_bdqn.common.buffers import PrioritizedReplayBuffer
from sb3_bdqn.common.indexed_buffers import IndexedSamplingMixin


def check_replay_buffer(
    buffer: ReplayBuffer,
    path: str | os.PathLike[str] | io.BufferedIOBase,
    observation_space: spaces.Space[Any],
    action_space: spaces.Discrete,
    n_envs: int,
    check_finite: bool,
) -> None:
    """
    Check a loaded replay buffer against the model: spaces, number of environments, stored actions in range,
    the layout of the sum tree and of the cached targets (a cache of another layout is dropped, to be recomputed),
    and (``check_finite``) finite observations and rewards.

    :param buffer: The loaded buffer
    :param path: Where it came from (for the messages)
    :param observation_space: The model's observation space
    :param action_space: The model's action space
    :param n_envs: The model's number of environments
    :param check_finite: Whether to check that the stored values are finite
    :raises ValueError: If the buffer does not belong to this model
    """
    for name, expected in (("observation_space", observation_space), ("action_space", action_space)):
        if getattr(buffer, name) != expected:
            raise ValueError(
                f"BDQN: the replay buffer {path!r} was filled with {name} {getattr(buffer, name)}, but the model has "
                f"{expected}: it belongs to another environment"
            )
    if buffer.n_envs != n_envs:
        raise ValueError(
            f"BDQN: the replay buffer {path!r} was filled by {buffer.n_envs} environments, the model steps {n_envs}"
        )
    size = buffer.size()
    actions = buffer.actions[:size]
    n_actions = int(action_space.n)
    if size and (actions.min() < 0 or actions.max() >= n_actions):
        raise ValueError(f"BDQN: the replay buffer {path!r} holds actions outside the action space {action_space}")
    if isinstance(buffer, PrioritizedReplayBuffer):
        tree = buffer.sum_tree
        if tree.capacity != buffer.buffer_size * buffer.n_envs or not np.isfinite(tree.leaves).all():
            raise ValueError(f"BDQN: the sum tree of the prioritized replay buffer {path!r} is inconsistent with it")
    cache = getattr(buffer, "target_cache", None)
    if cache is not None and cache.values.shape != (buffer.buffer_size, buffer.n_envs, n_actions):
        cast(IndexedSamplingMixin, buffer).target_cache = None  # recomputed with the model's target cache
    if check_finite and size:
        stored = [("reward", buffer.rewards[:size])]
        # (optimize_memory_usage: no next_observations, the observations hold them)
        next_observations = getattr(buffer, "next_observations", None)
        for name, values in (("observation", buffer.observations), ("next observation", next_observations)):
            if isinstance(values, dict):
                stored += [(f"{name}[{key!r}]", value[:size]) for key, value in values.items()]
            elif values is not None:
                stored.append((name, values[:size]))
        for name, values in stored:
            if values.dtype.kind == "f" and not np.isfinite(values).all():
                raise NonFiniteError(f"BDQN: the replay buffer {path!r} holds a non-finite {name} (NaN or inf)")


#: Settings of a replay buffer that change what its samples are (compared by :func:`check_replay_buffer_settings`)
BUFFER_SETTINGS = ("n_steps", "gamma", "alpha")


def check_replay_buffer_settings(
    buffer: ReplayBuffer,
    path: str | os.PathLike[str] | io.BufferedIOBase,
    buffer_class: type[ReplayBuffer],
    buffer_kwargs: dict[str, Any],
    buffer_size: int,
    n_envs: int,
) -> None:
    """
    Check that a loaded replay buffer was built with the model's settings: the class (prioritized or not, ...), the
    capacity and the settings that change its samples (n-step returns and their discount, the priorities' exponent).
    Training on a buffer of other settings would silently follow the buffer's, not the model's.

    :param buffer: The loaded buffer
    :param path: Where it came from (for the messages)
    :param buffer_class: The model's ``replay_buffer_class``
    :param buffer_kwargs: The model's ``replay_buffer_kwargs``
    :param buffer_size: The model's ``buffer_size`` (over all environments)
    :param n_envs: The model's number of environments
    :raises ValueError: Naming the first setting that differs, and both values
    """
    start = f"BDQN: the replay buffer {path!r} "
    if buffer.buffer_size != max(buffer_size // n_envs, 1):
        raise ValueError(
            f"{start}holds {buffer.buffer_size * n_envs} transitions (buffer_size), the model has buffer_size={buffer_size}: "
            "the buffer would keep its own capacity; load it into a model with that buffer_size, or start a new buffer"
        )
    defaults = _constructor_defaults(buffer_class)
    for name in BUFFER_SETTINGS:
        if not hasattr(buffer, name):
            continue
        if name in buffer_kwargs:
            expected = buffer_kwargs[name]
        elif name in defaults:
            expected = defaults[name]
        else:
            continue
        if name == "gamma" and getattr(buffer, "n_steps", 1) == 1:
            continue  # one-step samples do not depend on it
        if getattr(buffer, name) != expected:
            raise ValueError(
                f"{start}was built with {name}={getattr(buffer, name)!r}, the model has {name}={expected!r}: training "
                f"would follow the buffer's setting; load it into a model with {name}={getattr(buffer, name)!r}, or "
                "start a new buffer"
            )
    # after the settings: n_steps > 1 and 1 are also two classes (IndexedNStepReplayBuffer, IndexedReplayBuffer)
    if type(buffer) is not buffer_class:
        raise ValueError(
            f"{start}is a {type(buffer).__name__}, the model uses {buffer_class.__name__} (replay_buffer_class): "
            f"training would follow the buffer's class; load it into a model built with "
            f"replay_buffer_class={type(buffer).__name__}, or start a new buffer"
        )


def unreadable_replay_buffer(path: str | os.PathLike[str] | io.BufferedIOBase, error: Exception) -> ValueError:
    """The error for a replay buffer file that cannot be unpickled."""
    return ValueError(
        f"BDQN: cannot read the replay buffer {path!r}: the file is truncated or corrupted, or holds no replay "
        f"buffer ({type(error).__name__}: {error})"
    )


@contextlib.contextmanager
def readable_replay_buffer(path: str | os.PathLike[str] | io.BufferedIOBase) -> Iterator[None]:
    """
    Around the unpickling of a replay buffer: what a file that holds no complete replay buffer raises becomes the
    clear error of :func:`unreadable_replay_buffer` (an ``OSError``, e.g. a missing file, is raised as it is).

    :param path: The file being read (for the message)
    """
    try:
        yield
    except OSError:
        raise
    except Exception as error:
        raise unreadable_replay_buffer(path, error) from error


def check_loaded_replay_buffer(buffer: ReplayBuffer, path: str | os.PathLike[str] | io.BufferedIOBase, model: Any) -> None:
    """
    Check a loaded replay buffer against the model that loads it: :func:`check_replay_buffer` (its environment and
    contents) and :func:`check_replay_buffer_settings` (the settings it was built with).

    :param buffer: The loaded buffer
    :param path: Where it came from (for the messages)
    :param model: The BDQN model (its spaces, ``n_envs``, ``check_finite``, ``replay_buffer_class``,
        ``replay_buffer_kwargs`` and ``buffer_size``)
    :raises ValueError: If the buffer does not belong to this model
    """
    check_replay_buffer(buffer, path, model.observation_space, model.action_space, model.n_envs, model.check_finite)
    check_replay_buffer_settings(
        buffer, path, model.replay_buffer_class, model.replay_buffer_kwargs, model.buffer_size, model.n_envs
    )


def _constructor_defaults(buffer_class: type[ReplayBuffer]) -> dict[str, Any]:
    """The default of each ``__init__`` parameter along the class' MRO, the nearest class' winning (``**kwargs``
    pass the rest on)."""
    defaults: dict[str, Any] = {}
    for cls in reversed(buffer_class.__mro__):
        if "__init__" in vars(cls):
            for name, parameter in inspect.signature(vars(cls)["__init__"]).parameters.items():
                if parameter.default is not inspect.Parameter.empty:
                    defaults[name] = parameter.default
    return defaults
