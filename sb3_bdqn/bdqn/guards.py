"""
BDQN's guards: the non-finite checks (``check_finite``), the observation guard, the ensemble's memory budget and the
clear errors that replace NumPy's, PyTorch's and zipfile's messages for bad environments, buffers and checkpoints.
"""

import contextlib
import inspect
import math
import os
import pickle
import warnings
import zipfile
import zlib
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_bdqn.common.buffers import PrioritizedReplayBuffer


class NonFiniteError(ValueError):
    """A NaN or inf in an observation, a reward, the loss or the residual's outputs or parameters (``check_finite``)."""


class EnsembleMemoryWarning(UserWarning):
    """``learn`` will grow the ensemble beyond ``ensemble_memory_budget``."""


class NoMergeWarning(UserWarning):
    """``learn`` cannot merge any residual within its steps (:func:`warn_no_merge`)."""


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


def _discrete_bounds(space: spaces.Space) -> tuple[Any, Any] | None:
    """The smallest and largest valid values of a ``Discrete``, ``MultiDiscrete`` or ``MultiBinary`` space (else ``None``)."""
    if isinstance(space, spaces.Discrete):
        return int(space.start), int(space.start + space.n - 1)
    if isinstance(space, spaces.MultiDiscrete):
        return space.start, space.start + space.nvec - 1
    if isinstance(space, spaces.MultiBinary):
        return 0, 1
    return None


def _outside(space: spaces.Space, value: Any) -> bool:
    """Whether an observation of a discrete space (see :func:`_discrete_bounds`) is outside it."""
    bounds = _discrete_bounds(space)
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
            if _outside(subspace, value):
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


def check_stored_transition(
    replay_buffer: ReplayBuffer, position: int, action_space: spaces.Discrete, step: int, n_members: int
) -> None:
    """
    Check the transition just stored (``n_envs`` rows): finite observations, next observations and rewards, and
    actions in ``[0, n_actions)``; observations of a ``Discrete``, ``MultiDiscrete`` or ``MultiBinary`` space inside
    it. The fast path is one sum per array.

    :param replay_buffer: The buffer
    :param position: Its position that was written
    :param action_space: The model's action space
    :param step: The environment step (for the messages)
    :param n_members: The number of merged members (for the messages)
    """
    stored: Any = replay_buffer.observations
    if replay_buffer.optimize_memory_usage:
        # no next_observations: the next observation is stored at the next position
        next_stored, next_position = stored, (position + 1) % replay_buffer.buffer_size
    else:
        next_stored, next_position = replay_buffer.next_observations, position
    arrays = [("reward", replay_buffer.rewards[position])]
    if isinstance(stored, dict):
        arrays += [(f"observation[{key!r}]", stored[key][position]) for key in stored]
        arrays += [(f"next observation[{key!r}]", next_stored[key][next_position]) for key in next_stored]
    else:
        arrays += [("observation", stored[position]), ("next observation", next_stored[next_position])]
    total = 0.0
    for _, array in arrays:
        if array.dtype.kind == "f":
            total += float(np.add.reduce(array, axis=None))
    if not math.isfinite(total):
        # Rare path (or an overflow of the sum): find the culprit
        for name, array in arrays:
            finite = np.isfinite(array) if array.dtype.kind == "f" else True
            if not np.all(finite):
                envs = np.flatnonzero(~np.reshape(finite, (replay_buffer.n_envs, -1)).all(axis=1)).tolist()
                raise NonFiniteError(
                    f"BDQN: non-finite {name} (NaN or inf) from the environment at step {step} "
                    f"(env index {envs}), with {n_members} members merged: training stopped before it reached "
                    "a gradient step. Check the environment (check_finite=False turns this check off)"
                )
    space = replay_buffer.observation_space
    subspaces = space.spaces.items() if isinstance(space, spaces.Dict) else [(None, space)]
    for key, subspace in subspaces:
        if _discrete_bounds(subspace) is None:
            continue
        for name, values, row in (("observation", stored, position), ("next observation", next_stored, next_position)):
            value = values[row] if key is None else values[key][row]
            if _outside(subspace, value):
                label = name if key is None else f"{name}[{key!r}]"
                raise ValueError(
                    f"BDQN: the environment's {label} {value.reshape(-1).tolist()} at step {step} is outside its "
                    f"space {subspace}"
                )
    actions = replay_buffer.actions[position]
    n_actions = int(action_space.n)
    if np.minimum.reduce(actions, axis=None) < 0 or np.maximum.reduce(actions, axis=None) >= n_actions:
        raise ValueError(
            f"BDQN: action {actions.reshape(-1).tolist()} stored at step {step} is outside the action "
            f"space {action_space} (valid: 0 to {n_actions - 1}); did a wrapper or a custom predict change it?"
        )


def check_finite_observation(observation: Any) -> None:
    """
    :param observation: An observation given to ``predict`` (an array, or a dict of arrays)
    :raises NonFiniteError: If a float entry is NaN or inf (one ``np.isfinite`` pass per array)
    """
    items = observation.items() if isinstance(observation, dict) else [(None, observation)]
    for key, value in items:
        array = np.asarray(value)
        if array.dtype.kind != "f":
            continue
        finite = np.isfinite(array)
        if not finite.all():
            name = "observation" if key is None else f"observation[{key!r}]"
            positions = np.argwhere(~finite)[:5].tolist()
            raise NonFiniteError(
                f"BDQN: predict got a non-finite {name} (NaN or inf, at index {positions}): its Q-values are not "
                "numbers and the greedy action would be arbitrary. Check the observation (check_finite=False turns "
                "this check off)"
            )


def check_residual_parameters(residual: th.nn.Module, step: int, n_members: int) -> None:
    """:raises NonFiniteError: If a parameter of the residual is NaN or inf (one pass over the residual)."""
    parameters = list(residual.parameters())
    if not bool(th.isfinite(th.cat([param.detach().reshape(-1) for param in parameters])).all()):
        names = [name for name, param in residual.named_parameters() if not th.isfinite(param).all()]
        raise NonFiniteError(
            f"BDQN: the residual has non-finite parameters ({', '.join(names)}) at step {step}, with "
            f"{n_members} members merged: it is not merged (a merged member would corrupt Q^T for good). "
            "Resume from the last checkpoint, e.g. with a lower learning_rate or max_grad_norm"
        )


def non_finite_training_error(what: str, update: int, step: int, n_members: int, hint: str = "") -> NonFiniteError:
    """
    :param what: The value that is not finite
    :param update: Number of gradient steps before the one that failed (counted over the whole run)
    :param step: The environment step
    :param n_members: The number of merged members
    :param hint: What else is known of the cause (see :func:`huge_reward_hint`)
    """
    return NonFiniteError(
        f"BDQN: non-finite {what} (NaN or inf) at step {step}, gradient step {update + 1}, with "
        f"{n_members} members merged{hint}: training stopped before the residual was merged. Resume from the last "
        "checkpoint, e.g. with a lower learning_rate or max_grad_norm (check_finite=False turns the training checks off)"
    )


#: Reward magnitude from which the loss' float32 arithmetic can overflow (a square above float32's largest value, about 3.4e38)
HUGE_REWARD = 1e15


def huge_reward_hint(replay_buffer: Any, step: int, n_envs: int) -> str:
    """
    The part of a non-finite training error that names a huge (finite) reward in the replay buffer, its likely cause.

    :param replay_buffer: The model's buffer
    :param step: The environment step (the last stored transition's)
    :param n_envs: The number of environments
    :return: ``""`` if the buffer holds no reward of magnitude above :data:`HUGE_REWARD`
    """
    size = replay_buffer.size() if replay_buffer is not None else 0
    if not size:
        return ""
    rewards = replay_buffer.rewards[:size]
    position, env = np.unravel_index(int(np.argmax(np.abs(rewards))), rewards.shape)
    value = float(rewards[position, env])
    if not abs(value) > HUGE_REWARD:
        return ""
    stored_at = step - ((replay_buffer.pos - 1 - int(position)) % replay_buffer.buffer_size) * n_envs
    return (
        f"; the replay buffer holds a reward of {value:.3g} (env index {int(env)}, stored at about step {stored_at}): "
        "rewards of this magnitude overflow float32 arithmetic in the loss, scale them (e.g. gymnasium's TransformReward)"
    )


def check_training_values(
    stats: list[Any],
    residual_sums: list[th.Tensor | float],
    stats_sum: float,
    first_update: int,
    step: int,
    n_members: int,
    hint: Any = None,
) -> None:
    """
    :param stats: ``(loss, mean |Bellman residual|, mean Q~(s, a))`` of each gradient step of this ``train`` call
    :param residual_sums: Sum of the residual's outputs on each batch
    :param stats_sum: Sum of the means of ``stats`` (already computed for the logs)
    :param first_update: Number of gradient steps before the first of ``stats`` (counted over the whole run)
    :param step: The environment step
    :param n_members: The number of merged members
    :param hint: ``() -> str``, what else is known of the cause (called only for the error)
    :raises NonFiniteError: Naming the first gradient step with a non-finite value
    """
    sums = [float(value) for value in residual_sums]
    if math.isfinite(stats_sum) and math.isfinite(math.fsum(sums)):
        return
    names = ("loss", "Bellman residual (reward or target values)", "Q-value", "residual output")
    for index, (values, residual_sum) in enumerate(zip(stats, sums, strict=True)):
        for name, value in zip(names, [*(float(v) for v in values), residual_sum], strict=True):
            if not math.isfinite(value):
                raise non_finite_training_error(name, first_update + index, step, n_members, hint() if hint else "")


def check_loaded_parameters(policy: th.nn.Module) -> None:
    """:raises NonFiniteError: If a loaded parameter of the policy is NaN or inf."""
    bad = [name for name, param in policy.named_parameters() if not bool(th.isfinite(param).all())]
    if bad:
        raise NonFiniteError(
            f"BDQN: the loaded parameters {', '.join(bad)} hold non-finite values (NaN or inf): the checkpoint is "
            "corrupted (check_finite=False loads it anyway)"
        )


def check_replay_buffer(
    buffer: Any,
    path: Any,
    observation_space: spaces.Space,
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
        buffer.target_cache = None  # recomputed with the model's target cache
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
    buffer: Any, path: Any, buffer_class: type[Any], buffer_kwargs: dict[str, Any], buffer_size: int, n_envs: int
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
    parameters = inspect.signature(buffer_class).parameters
    for name in BUFFER_SETTINGS:
        if not hasattr(buffer, name):
            continue
        if name in buffer_kwargs:
            expected = buffer_kwargs[name]
        elif name in parameters and parameters[name].default is not inspect.Parameter.empty:
            expected = parameters[name].default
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


def unreadable_replay_buffer(path: Any, error: Exception) -> ValueError:
    """The error for a replay buffer file that cannot be unpickled."""
    return ValueError(
        f"BDQN: cannot read the replay buffer {path!r}: the file is truncated or corrupted, or holds no replay "
        f"buffer ({type(error).__name__}: {error})"
    )


@contextlib.contextmanager
def readable_replay_buffer(path: Any) -> Iterator[None]:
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


def check_loaded_replay_buffer(buffer: Any, path: Any, model: Any) -> None:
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


#: What loading a truncated or corrupted checkpoint raises (besides a ``ValueError`` caused by ``BadZipFile``)
CORRUPT_CHECKPOINT_ERRORS = (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, RuntimeError)


def check_checkpoint_archive(path: Any) -> None:
    """
    Check that a checkpoint is a complete zip archive holding SB3's ``data`` (every member's CRC is read), before SB3's
    ``load`` opens it: a file cut inside its last members or its central directory can otherwise look like the archive
    of an inner member and fail with an assertion (or, under ``python -O``, a ``TypeError``).

    :param path: The checkpoint: a path (``.zip`` added as SB3 does when the path itself does not exist) or a seekable
        file object (read, then put back where it was); anything else is left to SB3
    :raises ValueError: Saying that the checkpoint is truncated or corrupted
    """
    if isinstance(path, (str, os.PathLike)):
        file_path = os.fspath(path)
        if not os.path.exists(file_path) and os.path.exists(f"{file_path}.zip"):
            file_path = f"{file_path}.zip"
        if not os.path.isfile(file_path):
            return  # SB3's error for a missing file
        source: Any = open(file_path, "rb")  # closed below
        position = None
    elif hasattr(path, "seekable") and path.seekable():
        source, position = path, path.tell()
    else:
        return
    try:
        with zipfile.ZipFile(source) as archive:
            names = archive.namelist()
            bad = archive.testzip()
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as error:
        raise ValueError(f"BDQN: cannot load {path!r}: not a complete zip file (truncated or corrupted: {error})") from error
    finally:
        if position is None:
            source.close()
        else:
            source.seek(position)
    if "data" not in names or bad is not None:
        problem = f"bad CRC in {bad}" if bad is not None else f"no 'data' among {sorted(names)[:5]}"
        raise ValueError(f"BDQN: cannot load {path!r}: the checkpoint is truncated or corrupted ({problem})")


def unreadable_checkpoint(path: Any, error: Exception) -> Exception:
    """
    The clear error for a checkpoint that SB3's ``load`` cannot read (the error itself if it is another one).

    :param path: The checkpoint
    :param error: What ``load`` raised: a ``ValueError`` or one of :data:`CORRUPT_CHECKPOINT_ERRORS`
    """
    if isinstance(error, ValueError) and not isinstance(error, CORRUPT_CHECKPOINT_ERRORS):
        if isinstance(error.__cause__, zipfile.BadZipFile):
            return ValueError(
                f"BDQN: cannot load {path!r}: not a complete zip file (truncated or corrupted: {error.__cause__})"
            )
        return error
    return ValueError(
        f"BDQN: cannot load {path!r}: the checkpoint is truncated or corrupted ({type(error).__name__}: {error})"
    )


@contextlib.contextmanager
def readable_checkpoint(path: Any) -> Iterator[None]:
    """
    Around SB3's ``load`` of a checkpoint: :func:`check_checkpoint_archive` first, then what loading a file that is
    not a complete checkpoint raises becomes the clear error of :func:`unreadable_checkpoint`.

    :param path: The checkpoint
    """
    check_checkpoint_archive(path)
    try:
        yield
    except (ValueError, *CORRUPT_CHECKPOINT_ERRORS) as error:
        clear = unreadable_checkpoint(path, error)
        if clear is error:
            raise
        raise clear from error


def observation_misfit(error: Exception, step: int, n_members: int, observation_space: spaces.Space) -> Exception:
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


def default_memory_budget(device: th.device) -> int | None:
    """Half of the device's memory: the GPU's for CUDA, the physical memory otherwise (``None`` if unknown)."""
    if device.type == "cuda":
        return th.cuda.get_device_properties(device).total_memory // 2
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (AttributeError, ValueError, OSError):
        return None


def warn_memory_budget(
    total_timesteps: int,
    n_members: int,
    member_bytes: int,
    target_update_interval: int,
    max_members: int | None,
    budget: int | float | None,
    max_held: int | None = None,
) -> None:
    """
    Warn (:class:`EnsembleMemoryWarning`, at the caller of ``learn``) when the ensemble that ``learn(total_timesteps)``
    grows would exceed ``budget`` bytes.

    :param total_timesteps: ``learn``'s steps
    :param n_members: Members merged so far
    :param member_bytes: Bytes of one member's parameters
    :param target_update_interval: The boosting interval
    :param max_members: Largest number of members (``None``: no limit)
    :param budget: ``ensemble_memory_budget``, or the default one (``None``: unknown, no warning)
    :param max_held: Most members held at once (``consolidate_every + 1``; ``None``: no bound but ``max_members``)
    """
    projected = n_members + max(int(total_timesteps), 0) // target_update_interval
    if max_members is not None:
        projected = min(projected, max(max_members, n_members))
    if max_held is not None:
        projected = min(projected, max(max_held, n_members))
    if budget is not None and projected * member_bytes > budget:
        mib = 2**20
        warnings.warn(
            f"BDQN: learn({total_timesteps}) will grow the ensemble to about {projected} members "
            f"({projected * member_bytes / mib:.0f} MiB of parameters, {member_bytes} bytes each), more than "
            f"ensemble_memory_budget ({budget / mib:.0f} MiB); acting and merging cost grow with it. "
            "Set max_members, a larger target_update_interval or a smaller net_arch (or raise ensemble_memory_budget)",
            EnsembleMemoryWarning,
            stacklevel=3,
        )


def _no_merge_reason(model: Any, steps: int, start: int) -> str | None:
    """What keeps ``learn`` (``steps`` environment steps from step ``start``) from any merge; ``None`` if one can happen."""
    n_envs, interval_steps = int(model.n_envs), int(model.target_update_interval)
    boosting = model._boosting
    if model.gradient_steps == 0 and boosting.updates == 0:
        return (
            "gradient_steps=0 collects transitions only: the residual gets no gradient step, and an untrained residual "
            "is not merged. Set gradient_steps >= 1 (or -1: as many as environment steps)"
        )
    frequency, unit = model.train_freq.frequency, model.train_freq.unit.value
    if unit != "step":
        return None  # rollouts of whole episodes: their lengths are not known in advance
    # env.step calls of this learn: whole rollouts of train_freq calls until the steps are done
    step_calls = -(-steps // n_envs)
    calls = -(-step_calls // frequency) * frequency
    interval = max(interval_steps // n_envs, 1)
    first = interval - model._n_calls % interval  # calls until the next scheduled merge
    if first > calls:
        return (
            f"target_update_interval={interval_steps} schedules the next merge at step {start + first * n_envs}, beyond "
            f"the {calls * n_envs} steps of this learn (to step {start + calls * n_envs}). Set target_update_interval <= "
            f"{steps}, or learn for more steps"
        )
    if boosting.updates > 0:
        return None  # the residual already trained merges at the next scheduled merge
    last = first + (calls - first) // interval * interval  # the call of the last scheduled merge
    # the first gradient step follows the first rollout that ends after step learning_starts (and after step 0)
    rollouts = max(1, (int(model.learning_starts) - start) // (frequency * n_envs) + 1)
    if rollouts * frequency < last:
        return None
    trained_by = (last - 1) // frequency * frequency  # the last rollout end before the last merge
    fix = (
        f"Set learning_starts < {start + trained_by * n_envs}"
        if trained_by > 0
        else f"Set train_freq < {last} (a gradient step before the merge)"
    )
    cause = f"learning_starts={model.learning_starts}" if rollouts > 1 else f"train_freq={frequency}"
    return (
        f"{cause} puts the first gradient step after step "
        f"{start + rollouts * frequency * n_envs}, not before the last merge this learn schedules (at step "
        f"{start + last * n_envs}), and an untrained residual is not merged. {fix}, a smaller target_update_interval, "
        "or learn for more steps"
    )


def warn_no_merge(model: Any, total_timesteps: int, reset_num_timesteps: bool) -> None:
    """
    Warn (:class:`NoMergeWarning`, at the caller of ``learn``) when ``learn(total_timesteps)`` cannot merge any residual,
    and say what to change: ``gradient_steps=0`` (nothing trains), a ``target_update_interval`` beyond the steps of
    ``learn`` (no merge is scheduled, e.g. DQN's default of 10,000 on a 3,000-step run), or a ``learning_starts`` that
    puts the first gradient step after the last scheduled merge (an untrained residual is not merged). No warning where
    merging has ended by design (``max_members`` reached, ``boosting_stop``), nor for ``learn(0)``; with
    ``train_freq`` in episodes only ``gradient_steps=0`` is known in advance.

    :param model: The BDQN model (its options, ``num_timesteps``, the merge counter ``_n_calls``, ``_boosting``)
    :param total_timesteps: ``learn``'s steps
    :param reset_num_timesteps: ``learn``'s ``reset_num_timesteps`` (whether the steps start from 0)
    """
    steps = int(total_timesteps)
    if steps <= 0 or model._boosting.stopped_at is not None:
        return
    if model.max_members is not None and model.n_members >= model.max_members:
        return
    start = 0 if reset_num_timesteps else int(model.num_timesteps)
    reason = _no_merge_reason(model, steps, start)
    if reason is not None:
        warnings.warn(
            f"BDQN: learn({total_timesteps}) cannot merge any residual, so no member is added: {reason}",
            NoMergeWarning,
            stacklevel=3,
        )
