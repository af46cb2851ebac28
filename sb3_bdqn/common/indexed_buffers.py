"""
Replay buffers whose samples carry their storage indices, optional n-step returns and cached target values.

SB3's buffers draw the environment index of each sample inside ``_get_samples``, so a caller cannot tell which
stored transitions it got. These buffers draw ``(position, env)`` pairs first (in the same order and with the same
NumPy calls as SB3's ``ReplayBuffer`` / ``NStepReplayBuffer``, so a seed gives the same batches) and gather every
field, including per-transition extras, at those indices:

- ``indices``: flat storage index ``position * n_envs + env`` of each sampled transition;
- ``next_indices``: flat index of the transition whose ``next_observation`` is used (differs for n-step returns);
- ``target_q`` / ``next_target_q``: cached ``Q^T(s, .)`` and ``Q^T(s', .)``, when the buffer holds
  :class:`CachedTargets` (the algorithm that caches them implements it);
- ``previous_next_target_q``: cached ``Q^T_{k-1}(s', .)``, when those keep it (target differences);
- ``weights``: importance-sampling weights (prioritized replay; ``None`` here).
"""

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any, NamedTuple, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


#: SB3's warning that a custom ``replay_buffer_class`` ignores ``n_steps``: not so for buffers that get
#: :func:`with_n_step_returns`
N_STEPS_IGNORED_WARNING = r"`n_steps=.*` is ignored because a custom `replay_buffer_class`"


@contextlib.contextmanager
def without_n_steps_warning(buffer_takes_n_steps: bool) -> Iterator[None]:
    """
    Around SB3's ``_setup_model``: SB3's note that a custom buffer ignores ``n_steps`` is left out where ``n_steps``
    goes to one of this package's buffers (:func:`select_replay_buffer`'s third value).
    """
    with warnings.catch_warnings():
        if buffer_takes_n_steps:
            warnings.filterwarnings("ignore", message=N_STEPS_IGNORED_WARNING)
        yield


def with_n_step_returns(replay_buffer_kwargs: dict[str, Any], n_steps: int, gamma: float) -> dict[str, Any]:
    """
    The keyword arguments of one of this package's buffers with the algorithm's ``n_steps`` and ``gamma`` unless they
    set them (SB3 sets up n-step returns for its own buffer only).

    :param replay_buffer_kwargs: The algorithm's ``replay_buffer_kwargs``
    :param n_steps: The algorithm's ``n_steps``
    :param gamma: The algorithm's ``gamma``
    :return: A new dict
    """
    return {"n_steps": n_steps, "gamma": gamma, **replay_buffer_kwargs}


class CachedTargets(Protocol):
    """
    Target values kept beside a buffer's storage, each ``[buffer_size, n_envs, n_actions]`` and aligned with it, that
    the buffer's samples carry (``target_q``, ``next_target_q``, ``previous_next_target_q``). The algorithm that
    caches them implements it and keeps them up to date; the buffer only reads them (and pickles them with itself).
    """

    #: ``Q^T(s, .)`` of every stored transition
    values: np.ndarray
    #: ``Q^T(s', .)`` of every stored transition
    next_values: np.ndarray
    #: ``Q^T_{k-1}(s', .)`` of every stored transition, or ``None`` where they are not kept
    previous_next_values: np.ndarray | None


class IndexedReplayBufferSamples(NamedTuple):
    """A batch of transitions with the storage indices and per-transition extras it was gathered from."""

    observations: Any  # th.Tensor, or a dict of tensors for Dict observations
    actions: th.Tensor
    next_observations: Any
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    indices: np.ndarray | None = None
    next_indices: np.ndarray | None = None
    target_q: th.Tensor | None = None
    next_target_q: th.Tensor | None = None
    weights: th.Tensor | None = None
    previous_next_target_q: th.Tensor | None = None


def _check_indexing(n_steps: int, gamma: float, optimize_memory_usage: bool) -> None:
    """
    Check an indexed buffer's n-step settings.

    :raises ValueError: Naming the setting and its allowed values
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.number)) or not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
    if n_steps > 1 and optimize_memory_usage:
        raise ValueError("n_steps > 1 is not supported with optimize_memory_usage=True")


class IndexedSamplingMixin:
    """
    Sampling by flat storage indices ``position * n_envs + env``, with optional n-step returns, for SB3 replay
    buffers. Subclasses provide ``_observations_at``; prioritized replay overrides ``sample`` only.
    """

    # provided by SB3's ReplayBuffer
    buffer_size: int
    n_envs: int
    pos: int
    full: bool
    optimize_memory_usage: bool
    handle_timeout_termination: bool
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    timeouts: np.ndarray
    device: th.device

    observation_space: spaces.Space[Any]

    n_steps: int
    gamma: float
    #: Cached target values that the samples carry (:class:`CachedTargets`), or ``None``
    target_cache: CachedTargets | None
    _row_views: dict[int, tuple[np.ndarray, np.ndarray, tuple[int, ...]]]

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        _check_indexing(n_steps, gamma, optimize_memory_usage)
        # SB3's ReplayBuffer or DictReplayBuffer: the base after this mixin in each subclass, unknown to the checker here
        super().__init__(  # type: ignore[call-arg]
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        self._init_indexing(n_steps, gamma)

    def _init_indexing(self, n_steps: int, gamma: float) -> None:
        self.n_steps = int(n_steps)
        self.gamma = float(gamma)
        self.target_cache = None
        # Raw-row views of the storage arrays for _gather_rows, by id(array): (array, rows view, row shape)
        self._row_views = {}

    def __getstate__(self) -> dict[str, Any]:
        # Views are not pickled (a pickled view is a copy of the data)
        state = self.__dict__.copy()
        state["_row_views"] = {}
        return state

    def truncate_last_transitions(self) -> None:
        """
        Mark the last stored transition of each environment whose episode was still running as a truncation, so that
        n-step returns do not run on into the first transitions after a reset of the environments (a truncation
        bootstraps from its own next observation). One-step buffers are unchanged, and so are buffers with
        ``optimize_memory_usage`` (SB3 marks that case itself).
        """
        if self.n_steps > 1 and not self.optimize_memory_usage and (self.full or self.pos > 0):
            last = (self.pos - 1) % self.buffer_size
            running = self.dones[last] == 0
            self.timeouts[last][running] = 1.0

    def _observations_at(self, indices: np.ndarray, next_obs: bool, env: VecNormalize | None) -> Any:  # pragma: no cover
        raise NotImplementedError

    def stored_observations(
        self, next_obs: bool, positions: np.ndarray | None = None
    ) -> np.ndarray | dict[str, np.ndarray]:  # pragma: no cover
        """
        Stored (next) observations, ``[n_positions, n_envs, *obs_shape]`` (a dict of them for ``Dict`` spaces).

        :param next_obs: Next observations instead of observations
        :param positions: Buffer positions to read (default: all stored, in storage order)
        """
        raise NotImplementedError

    def _gather_rows(self, array: np.ndarray, indices: np.ndarray) -> np.ndarray:
        """
        ``array.reshape(buffer_size * n_envs, ...)[indices]`` as a 1-D gather of raw rows (faster than NumPy's
        multi-dimensional fancy indexing).

        :param array: A storage array of shape ``[buffer_size, n_envs, *shape]``
        :param indices: Flat indices ``[batch]``
        :return: ``[batch, *shape]``, a new array
        """
        cached = self._row_views.get(id(array))
        if cached is None or cached[0] is not array:
            shape = array.shape[2:]
            row_bytes = array.itemsize * int(np.prod(shape, dtype=np.int64))
            if row_bytes == 0 or not array.flags.c_contiguous:
                return array.reshape(-1, *shape)[indices]
            cached = self._row_views[id(array)] = (array, array.reshape(-1).view(np.dtype((np.void, row_bytes))), shape)
        _, rows, shape = cached
        return rows[indices].view(array.dtype).reshape(len(indices), *shape)

    def _tensor(self, array: np.ndarray) -> th.Tensor:
        # Only for arrays made fresh by a gather: no second copy on the CPU
        if self.device.type == "cpu":
            return th.from_numpy(array)
        return th.as_tensor(array, device=self.device)

    def _sample_positions(self, batch_size: int) -> np.ndarray:
        """Positions to sample, exactly as SB3's ``ReplayBuffer.sample`` draws them."""
        if self.optimize_memory_usage:
            # Do not sample the element with index `self.pos`: its next observation has been overwritten
            if self.full:
                return (np.random.randint(1, self.buffer_size, size=batch_size) + self.pos) % self.buffer_size
            return np.random.randint(0, self.pos, size=batch_size)
        upper_bound = self.buffer_size if self.full else self.pos
        return np.random.randint(0, upper_bound, size=batch_size)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> IndexedReplayBufferSamples:
        """
        Sample a batch uniformly (the same draws as SB3's ``ReplayBuffer.sample``).

        :param batch_size: Number of transitions to sample
        :param env: associated VecEnv to normalize the observations/rewards when sampling
        :return: The batch with its indices
        """
        positions = self._sample_positions(batch_size)
        env_indices = np.random.randint(0, high=self.n_envs, size=(batch_size,))
        return self._get_samples_at(positions * self.n_envs + env_indices, env)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> IndexedReplayBufferSamples:  # type: ignore[override]
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return self._get_samples_at(batch_inds * self.n_envs + env_indices, env)

    def _get_samples_at(
        self,
        indices: np.ndarray,
        env: VecNormalize | None = None,
        weights: np.ndarray | None = None,
    ) -> IndexedReplayBufferSamples:
        """
        Gather the transitions at flat storage indices.

        :param indices: Flat indices ``position * n_envs + env`` ``[batch]``
        :param env: associated VecEnv to normalize the observations/rewards when sampling
        :param weights: Importance-sampling weights to attach, float32 ``[batch]`` or ``[batch, 1]``
        :return: The batch
        """
        discounts = None
        if self.n_steps == 1:
            next_indices = indices
            rewards = self._normalize_reward(self.rewards.reshape(-1)[indices].reshape(-1, 1), env)  # type: ignore[attr-defined]
            # Only use dones that are not due to timeouts
            dones = self.dones.reshape(-1)[indices] * (1 - self.timeouts.reshape(-1)[indices])
            dones = dones.reshape(-1, 1)  # [batch, 1]
        else:
            next_indices, rewards, dones, discounts = self._n_step_returns(indices, env)

        target_q = next_target_q = previous_next_target_q = None
        cached = self.target_cache
        if cached is not None:
            target_q = self._tensor(self._gather_rows(cached.values, indices))
            next_target_q = self._tensor(self._gather_rows(cached.next_values, next_indices))
            previous = cached.previous_next_values
            if previous is not None:
                previous_next_target_q = self._tensor(self._gather_rows(previous, next_indices))
        return IndexedReplayBufferSamples(
            observations=self._observations_at(indices, False, env),
            actions=self._tensor(self._gather_rows(self.actions, indices)),
            next_observations=self._observations_at(next_indices, True, env),
            dones=self._tensor(dones if dones.dtype == np.float32 else dones.astype(np.float32)),
            rewards=self._tensor(rewards if rewards.dtype == np.float32 else rewards.astype(np.float32)),
            discounts=None if discounts is None else self._tensor(discounts),
            indices=indices,
            next_indices=next_indices,
            target_q=target_q,
            next_target_q=next_target_q,
            weights=None if weights is None else self._tensor(weights.reshape(-1, 1)),
            previous_next_target_q=previous_next_target_q,
        )

    def _n_step_returns(
        self, indices: np.ndarray, env: VecNormalize | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        n-step returns with SB3's ``NStepReplayBuffer`` semantics: rewards are summed up to the first done or
        truncation (inclusive), the bootstrap discount is ``gamma ** steps`` and a truncation bootstraps.

        :param indices: Flat indices of the first transitions ``[batch]``
        :param env: associated VecEnv to normalize the rewards
        :return: flat indices of the last transitions ``[batch]``, returns ``[batch, 1]``, dones ``[batch, 1]``,
            discounts ``[batch, 1]``
        """
        positions, env_indices = np.divmod(indices, self.n_envs)  # [batch] each
        steps = np.arange(self.n_steps).reshape(1, -1)  # [1, n_steps]
        sequence = (positions[:, None] + steps) % self.buffer_size  # [batch, n_steps]
        flat = sequence * self.n_envs + env_indices[:, None]  # [batch, n_steps]
        rewards_seq = self._normalize_reward(self.rewards.reshape(-1)[flat], env)  # type: ignore[attr-defined]
        dones_seq = self.dones.reshape(-1)[flat]
        truncated_seq = self.timeouts.reshape(-1)[flat]
        # The last written step runs into the oldest transition once the buffer is full: treat it as truncated
        last_written = (self.pos - 1) % self.buffer_size
        truncated_seq = np.logical_or(truncated_seq, (sequence == last_written) & np.logical_not(dones_seq))
        done_or_truncated = np.logical_or(dones_seq, truncated_seq)
        end = np.where(done_or_truncated.any(axis=1), done_or_truncated.argmax(axis=1), self.n_steps - 1)  # [batch]
        mask = steps <= end[:, None]  # [batch, n_steps]
        # float32 arithmetic, as SB3's NStepReplayBuffer (bit-identical batches)
        discounts = self.gamma ** mask.sum(axis=1, keepdims=True).astype(np.float32)  # [batch, 1]
        step_discounts = self.gamma ** np.arange(self.n_steps, dtype=np.float32).reshape(1, -1)  # [1, n_steps]
        returns = (rewards_seq * step_discounts * mask).sum(axis=1, keepdims=True)  # [batch, 1]
        last = ((positions + end) % self.buffer_size) * self.n_envs + env_indices  # [batch]
        next_dones = self.dones.reshape(-1)[last][:, None]
        next_timeouts = self.timeouts.reshape(-1)[last][:, None]
        return last, returns, next_dones * (1.0 - next_timeouts), discounts


class IndexedReplayBuffer(IndexedSamplingMixin, ReplayBuffer):  # type: ignore[misc]
    """
    SB3's ``ReplayBuffer`` whose samples carry their storage indices (and cached target values when the buffer
    holds :class:`~sb3_bdqn.common.indexed_buffers.CachedTargets`), with optional n-step returns (SB3's
    ``NStepReplayBuffer`` semantics).
    BDQN's default buffer.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Enable a memory efficient variant (not with ``n_steps > 1``)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
    :param n_steps: Number of steps to accumulate rewards for n-step returns (1: one-step transitions)
    :param gamma: Discount factor of the n-step returns
    """

    def _observations_at(self, indices: np.ndarray, next_obs: bool, env: VecNormalize | None) -> th.Tensor:
        if not next_obs:
            obs = self._gather_rows(self.observations, indices)
        elif self.optimize_memory_usage:
            positions, env_indices = np.divmod(indices, self.n_envs)
            obs = self.observations[(positions + 1) % self.buffer_size, env_indices]
        else:
            obs = self._gather_rows(self.next_observations, indices)
        return self._tensor(self._normalize_obs(obs, env))  # type: ignore[arg-type]

    def stored_observations(self, next_obs: bool, positions: np.ndarray | None = None) -> np.ndarray:
        """
        Stored (next) observations, ``[n_positions, n_envs, *obs_shape]``.

        :param next_obs: Next observations instead of observations
        :param positions: Buffer positions to read (default: all stored, in storage order)
        """
        if positions is None:
            positions = np.arange(self.buffer_size if self.full else self.pos)
            if not (next_obs and self.optimize_memory_usage):
                return (self.next_observations if next_obs else self.observations)[: len(positions)]
        if not next_obs:
            return self.observations[positions]
        if self.optimize_memory_usage:
            return self.observations[(positions + 1) % self.buffer_size]
        return self.next_observations[positions]


class IndexedNStepReplayBuffer(IndexedReplayBuffer, NStepReplayBuffer):  # type: ignore[misc]
    """
    SB3's ``NStepReplayBuffer`` whose samples carry their storage indices and cached target values: BDQN's default
    buffer for ``n_steps > 1`` with non-Dict observations. The n-step returns, discounts and batches are those of
    :class:`IndexedReplayBuffer` with the same ``n_steps`` (and, for a seed, of SB3's ``NStepReplayBuffer``), bit for bit.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as SB3's ``NStepReplayBuffer``)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
    :param n_steps: Number of steps to accumulate rewards for n-step returns (SB3's default: 3)
    :param gamma: Discount factor of the n-step returns
    """

    def __init__(self, *args: Any, n_steps: int = 3, gamma: float = 0.99, **kwargs: Any) -> None:
        # SB3's NStepReplayBuffer signature; optimize_memory_usage=True is refused before SB3's NotImplementedError,
        # with the message of the other indexed buffers (_check_indexing). args hold at most the 7 settings before
        # n_steps, which the checker cannot know
        super().__init__(*args, n_steps=n_steps, gamma=gamma, **kwargs)  # type: ignore[misc]


class IndexedDictReplayBuffer(IndexedSamplingMixin, DictReplayBuffer):  # type: ignore[misc]
    """
    SB3's ``DictReplayBuffer`` whose samples carry their storage indices and cached target values,
    with optional n-step returns. See :class:`IndexedReplayBuffer`.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported for Dict observations
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
    :param n_steps: Number of steps to accumulate rewards for n-step returns
    :param gamma: Discount factor of the n-step returns
    """

    def _observations_at(self, indices: np.ndarray, next_obs: bool, env: VecNormalize | None) -> dict[str, th.Tensor]:
        store: dict[str, np.ndarray] = self.next_observations if next_obs else self.observations  # type: ignore[assignment]
        obs: dict[str, np.ndarray] = self._normalize_obs(  # type: ignore[assignment]
            {key: self._gather_rows(value, indices) for key, value in store.items()}, env
        )
        return {key: self._tensor(value) for key, value in obs.items()}

    def stored_observations(self, next_obs: bool, positions: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """
        Stored (next) observations, each ``[n_positions, n_envs, *shape]``.

        :param next_obs: Next observations instead of observations
        :param positions: Buffer positions to read (default: all stored, in storage order)
        """
        store = self.next_observations if next_obs else self.observations
        if positions is None:
            size = self.buffer_size if self.full else self.pos
            return {key: value[:size] for key, value in store.items()}
        return {key: value[positions] for key, value in store.items()}


def end_stored_episodes(buffer: ReplayBuffer | None, environments_reset: bool) -> None:
    """
    At the start of a ``learn``: if it resets the environments, the stored episodes do not go on, so an indexed
    buffer marks their last transitions as truncations (:meth:`IndexedSamplingMixin.truncate_last_transitions`: its
    n-step returns stop there). Other buffers are left as they are.

    :param buffer: The algorithm's replay buffer (``None`` before its first ``_setup_model``)
    :param environments_reset: Whether this ``learn`` resets the environments (``reset_num_timesteps`` or no last
        observation)
    """
    if environments_reset and isinstance(buffer, IndexedSamplingMixin):
        buffer.truncate_last_transitions()


def select_replay_buffer(
    replay_buffer_class: type[ReplayBuffer] | None,
    replay_buffer_kwargs: dict[str, Any],
    observation_space: spaces.Space,
    n_steps: int,
    gamma: float,
) -> tuple[type[ReplayBuffer], dict[str, Any], bool]:
    """
    BDQN's replay buffer: the indexed buffers by default (their samples carry indices, needed for cached targets, and
    they compute n-step returns also for Dict observations; for ``n_steps > 1`` and other observations,
    :class:`IndexedNStepReplayBuffer`, a subclass of SB3's ``NStepReplayBuffer``), and ``n_steps`` and ``gamma``
    handed to any indexed buffer class (e.g. ``PrioritizedReplayBuffer``) unless its kwargs set them.

    :param replay_buffer_class: The algorithm's ``replay_buffer_class`` (``None``: the default)
    :param replay_buffer_kwargs: The algorithm's ``replay_buffer_kwargs``
    :param observation_space: The algorithm's observation space
    :param n_steps: The algorithm's ``n_steps``
    :param gamma: The algorithm's ``gamma``
    :return: The buffer class, its keyword arguments, and whether the buffer handles ``n_steps`` (SB3's warning
        about custom buffers, ``N_STEPS_IGNORED_WARNING``, does not apply then)
    """
    if replay_buffer_class is None:
        if isinstance(observation_space, spaces.Dict):
            replay_buffer_class = IndexedDictReplayBuffer
        else:
            # n-step returns: a subclass of SB3's NStepReplayBuffer (the same batches as IndexedReplayBuffer's)
            replay_buffer_class = IndexedNStepReplayBuffer if n_steps > 1 else IndexedReplayBuffer
    if issubclass(replay_buffer_class, IndexedSamplingMixin):
        return replay_buffer_class, with_n_step_returns(replay_buffer_kwargs, n_steps, gamma), True
    return replay_buffer_class, replay_buffer_kwargs, False
