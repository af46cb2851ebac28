"""
Cached targets (thesis section 5.1): the frozen target's outputs ``Q^T(s, .)`` and ``Q^T(s', .)`` of every stored
transition, kept exact, so that a gradient step evaluates only the residual (and a corrective window's members:
with ``trainable_members > 1`` the values are the frozen members'); with ``residual_target="target_difference"``
also the previous target's ``Q^T_{k-1}(s', .)``.
"""

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.type_aliases import GymEnv, PyTorchObs
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecNormalize

from sb3_bdqn.common.indexed_buffers import IndexedReplayBufferSamples, IndexedSamplingMixin

from sb3_bdqn.bdqn.networks import BoostedTargetNetwork
from sb3_bdqn.bdqn.policies import BoostedQPolicy

#: Bytes of preprocessed (float32) observations per pass over stored observations: bounds the memory of those passes
#: for image observations
OBSERVATION_CHUNK_BYTES = 64 * 2**20


def observation_chunk_rows(observation_space: spaces.Space[Any]) -> int:
    """Observations per pass over stored observations: at most 8192, and :data:`OBSERVATION_CHUNK_BYTES` of them."""
    obs_spaces = observation_space.spaces.values() if isinstance(observation_space, spaces.Dict) else [observation_space]
    row_bytes = 4 * sum(get_flattened_obs_dim(subspace) for subspace in obs_spaces)
    return max(1, min(8192, OBSERVATION_CHUNK_BYTES // max(row_bytes, 1)))


def _stored_observation_chunks(
    buffer: IndexedSamplingMixin, next_obs: bool, device: th.device
) -> Iterator[tuple[slice, PyTorchObs]]:
    """Yield ``(rows, tensor)`` over all stored (next) observations, flattened over ``[position, env]``."""
    chunk_size = observation_chunk_rows(buffer.observation_space)
    stored = buffer.stored_observations(next_obs)
    flat: np.ndarray | dict[str, np.ndarray]
    if isinstance(stored, dict):
        n_rows = next(iter(stored.values())).shape[0] * buffer.n_envs
        flat = {key: value.reshape(n_rows, *value.shape[2:]) for key, value in stored.items()}
    else:
        n_rows = stored.shape[0] * buffer.n_envs
        flat = stored.reshape(n_rows, *stored.shape[2:])
    for start in range(0, n_rows, chunk_size):
        rows = slice(start, min(start + chunk_size, n_rows))
        chunk = {key: value[rows] for key, value in flat.items()} if isinstance(flat, dict) else flat[rows]
        yield rows, obs_as_tensor(chunk, device)


def target_cache_inexact(buffer: object, vec_normalize_env: VecNormalize | None) -> str | None:
    """
    Why cached targets could not be exact with this replay buffer and environment.

    :param buffer: The model's replay buffer
    :param vec_normalize_env: The model's ``VecNormalize`` wrapper, if any
    :return: The reason, ``None`` if they can be exact
    """
    if not isinstance(buffer, IndexedSamplingMixin):
        return (
            f"the replay buffer {type(buffer).__name__} gives samples without their indices "
            "(cached targets need sb3_bdqn's IndexedReplayBuffer, IndexedDictReplayBuffer or PrioritizedReplayBuffer)"
        )
    if vec_normalize_env is not None and vec_normalize_env.norm_obs:
        return "VecNormalize(norm_obs=True) changes the normalization of the stored observations over time"
    return None


class TargetCache:
    """
    Per-transition cache of the frozen target's outputs, ``Q^T(s, .)`` and ``Q^T(s', .)``, aligned with a replay
    buffer's storage ``[position, env]``. The buffer holds it (``buffer.target_cache``, the
    :class:`~sb3_bdqn.common.indexed_buffers.CachedTargets` that its ``sample`` reads) and pickles it, so
    ``save_replay_buffer`` keeps it.

    It serves one replay buffer, target network ``Q^T`` (whose ``ensemble.fingerprint`` names its state) and device,
    given once (:meth:`bind`, done by :meth:`setup`); they are not pickled with it. It is kept exact: a merge adds the
    new member's outputs to all stored transitions (:meth:`merge`), and positions written since the last refresh
    (``n_stale`` positions from ``stale_start``, all environments) get the whole target's outputs in one batched pass
    before any of them is used (:meth:`refresh`, :meth:`fresh_batch`). ``version`` names the state of the ensemble the
    values belong to, so a cache that no longer matches (e.g. after loading other parameters) is recomputed
    (:meth:`sync`).

    With a corrective window (BDQN's ``trainable_members > 1``) the values are those of the frozen members alone,
    ``Q^T`` without the window's members: those keep training, so the gradient step evaluates them on every batch
    (a handful of networks, where ``Q^T`` has all the members), and a merge adds the outputs of the members that leave
    the window.

    With :meth:`track_previous` it also keeps ``previous_next_values``, ``Q^T_{k-1}(s', .)`` of the ensemble before the
    last merge (the target differences of ``residual_target="target_difference"``): at a merge it is a copy of
    ``next_values``; new transitions get ``Q^T_k(s', .)`` minus the last member's output
    (:meth:`~sb3_bdqn.bdqn.networks.BoostedTargetNetwork.previous_values`).

    :param buffer_size: Number of positions of the buffer (per environment)
    :param n_envs: Number of parallel environments
    :param n_actions: Number of actions
    """

    #: ``Q^T_{k-1}(s', .)`` of every stored transition (:meth:`track_previous`; ``None``: not kept)
    previous_next_values: np.ndarray | None = None
    # What it serves (bind; class defaults for a cache just unpickled)
    _buffer: IndexedSamplingMixin | None = None
    _target: BoostedTargetNetwork | None = None
    _device: th.device = th.device("cpu")

    def __init__(self, buffer_size: int, n_envs: int, n_actions: int) -> None:
        self.values = np.zeros((buffer_size, n_envs, n_actions), dtype=np.float32)
        self.next_values = np.zeros((buffer_size, n_envs, n_actions), dtype=np.float32)
        self.previous_next_values = None
        self.version: str | None = None
        self.stale_start = 0
        self.n_stale = 0

    def __getstate__(self) -> dict[str, Any]:
        # The buffer, the target network and the device are the model's: not pickled with the buffer
        state = self.__dict__.copy()
        for name in ("_buffer", "_target", "_device"):
            state.pop(name, None)
        return state

    def bind(self, buffer: IndexedSamplingMixin, target: BoostedTargetNetwork, device: th.device) -> "TargetCache":
        """
        Serve ``buffer`` (whose storage it is aligned with), the target network ``Q^T`` and the device they run on.

        :return: This cache
        """
        self._buffer, self._target, self._device = buffer, target, device
        return self

    @property
    def buffer(self) -> IndexedSamplingMixin:
        assert self._buffer is not None, "the target cache serves no buffer yet (bind)"
        return self._buffer

    @property
    def target(self) -> BoostedTargetNetwork:
        assert self._target is not None, "the target cache serves no target network yet (bind)"
        return self._target

    def track_previous(self, enabled: bool) -> None:
        """
        Keep ``previous_next_values`` (``Q^T_{k-1}(s', .)``) or drop them; newly kept ones are computed at the next
        :meth:`sync`.
        """
        if not enabled:
            self.previous_next_values = None
        elif self.previous_next_values is None:
            self.previous_next_values = np.zeros_like(self.next_values)
            self.version = None

    @classmethod
    def setup(
        cls,
        cache_targets: bool | str,
        buffer: object,
        vec_normalize_env: VecNormalize | None,
        target: BoostedTargetNetwork,
        device: th.device,
        verbose: int = 0,
        previous: bool = False,
    ) -> "TargetCache | None":
        """
        Decide whether targets are cached (BDQN's ``cache_targets``) with this buffer and environment; if so, bind the
        buffer's cache (a new one if it has none) and bring it up to date with ``target``, otherwise detach any cache
        from an indexed buffer (values kept while off would miss the transitions stored meanwhile).

        :param cache_targets: ``"auto"`` (cached where exact, see :func:`target_cache_inexact`), ``True`` or ``False``
        :param buffer: The model's replay buffer (of the model's action space)
        :param vec_normalize_env: The model's ``VecNormalize`` wrapper, if any
        :param target: The target network ``Q^T``
        :param device: The device the networks run on
        :param verbose: The model's verbosity (``>= 1``: say in one line why ``"auto"`` does not cache)
        :param previous: Whether to keep ``Q^T_{k-1}(s', .)`` too (:meth:`track_previous`)
        :return: The buffer's cache, ``None`` where targets are not cached
        :raises ValueError: For ``cache_targets=True`` where cached targets cannot be exact
        """
        reason = target_cache_inexact(buffer, vec_normalize_env) if cache_targets else None
        if reason is not None and not isinstance(cache_targets, str):
            raise ValueError(
                f"BDQN: cache_targets=True needs cached targets that are exact, but {reason}; pass cache_targets='auto' "
                "(cached where exact) or False"
            )
        if not cache_targets or reason is not None:
            if reason is not None and verbose >= 1:
                print(f"BDQN: cached targets off (cache_targets='auto'): {reason}; Q^T is evaluated on every batch")
            if isinstance(buffer, IndexedSamplingMixin):
                buffer.target_cache = None
            return None
        assert isinstance(buffer, IndexedSamplingMixin)  # target_cache_inexact refuses other buffers
        cache = buffer.target_cache
        if not isinstance(cache, cls):
            n_actions = int(buffer.action_space.n)  # type: ignore[attr-defined]
            cache = buffer.target_cache = cls(buffer.buffer_size, buffer.n_envs, n_actions)
        cache.bind(buffer, target, device)
        cache.track_previous(previous)
        cache.sync()
        return cache

    def stale_positions(self) -> np.ndarray:
        """Buffer positions written since the last refresh, oldest first ``[n_stale]`` (all of them when it wrapped)."""
        n_positions = self.values.shape[0]
        return (self.stale_start + np.arange(min(self.n_stale, n_positions))) % n_positions

    def is_stale(self, indices: np.ndarray) -> np.ndarray:
        """
        :param indices: Flat storage indices ``position * n_envs + env`` ``[batch]``
        :return: Whether each one's values still wait for a refresh ``[batch]``
        """
        n_positions, n_envs = self.values.shape[:2]
        if self.n_stale >= n_positions:
            return np.ones(len(indices), dtype=bool)
        stale: np.ndarray = (indices // n_envs - self.stale_start) % n_positions < self.n_stale
        return stale

    @property
    def n_actions(self) -> int:
        return int(self.values.shape[-1])

    def stored(self) -> None:
        """A transition was stored at the buffer's next position: its values are computed before they are used."""
        self.n_stale += 1

    @th.no_grad()
    def _apply(self, network: Callable[[PyTorchObs], th.Tensor], replace: bool) -> None:
        """Set (``replace``) or add ``network``'s outputs for all stored transitions."""
        for target, next_obs in ((self.values, False), (self.next_values, True)):
            flat = target.reshape(-1, self.n_actions)
            for rows, obs in _stored_observation_chunks(self.buffer, next_obs, self._device):
                values = network(obs).cpu().numpy()
                if replace:
                    flat[rows] = values
                else:
                    flat[rows] += values

    @th.no_grad()
    def _apply_previous(self) -> None:
        """``previous_next_values`` of all stored transitions from their ``next_values``."""
        previous, target, device = self.previous_next_values, self.target, self._device
        assert previous is not None
        flat_previous, flat_next = previous.reshape(-1, self.n_actions), self.next_values.reshape(-1, self.n_actions)
        for rows, obs in _stored_observation_chunks(self.buffer, True, device):
            values = th.as_tensor(flat_next[rows], device=device)
            flat_previous[rows] = target.previous_values(target.features_of(obs), values).cpu().numpy()

    def _frozen_sum(self, obs: PyTorchObs) -> th.Tensor:
        """The frozen members' sum, ``Q^T`` without the window's members (all of ``Q^T`` without a window)."""
        target = self.target
        return target.ensemble(target.features_of(obs))  # type: ignore[no-any-return]

    def sync(self) -> None:
        """Recompute all values if they do not belong to the target's current ensemble (e.g. after loading)."""
        target = self.target
        if self.version != target.ensemble.fingerprint:
            self._apply(self._frozen_sum, replace=True)
            if self.previous_next_values is not None:
                self._apply_previous()
            self.version = target.ensemble.fingerprint
            self.stale_start, self.n_stale = self.buffer.pos, 0

    @th.no_grad()
    def refresh(self) -> None:
        """Compute the values of the transitions stored since the last refresh, in one batched pass."""
        if self.n_stale == 0:
            return
        self.sync()
        buffer, target = self.buffer, self.target
        positions = self.stale_positions()
        if len(positions) > 0 and target.n_members > 0:
            chunk_size = max(1, observation_chunk_rows(buffer.observation_space) // buffer.n_envs)
            for values_of, next_obs in ((self.values, False), (self.next_values, True)):
                for chunk in np.split(positions, range(chunk_size, len(positions), chunk_size)):
                    stored = buffer.stored_observations(next_obs, chunk)
                    obs: np.ndarray | dict[str, np.ndarray]
                    if isinstance(stored, dict):
                        obs = {key: value.reshape(-1, *value.shape[2:]) for key, value in stored.items()}
                    else:
                        obs = stored.reshape(-1, *stored.shape[2:])
                    features = target.features_of(obs_as_tensor(obs, self._device))
                    values = target.ensemble(features)
                    values_of[chunk] = values.cpu().numpy().reshape(len(chunk), buffer.n_envs, -1)
                    if next_obs and self.previous_next_values is not None:
                        previous = target.previous_values(features, values).cpu().numpy()
                        self.previous_next_values[chunk] = previous.reshape(len(chunk), buffer.n_envs, -1)
        elif len(positions) > 0:
            # The empty ensemble: Q^T = 0
            self.values[positions] = 0.0
            self.next_values[positions] = 0.0
            if self.previous_next_values is not None:
                self.previous_next_values[positions] = 0.0
        self.stale_start, self.n_stale = buffer.pos, 0

    def merge(
        self, member: Callable[[PyTorchObs], th.Tensor] | None, shrinkage: float, merge_target: Callable[[], None]
    ) -> None:
        """
        A merge, ``Q^T <- Q^T + nu * Q^R``, with the cache following it: bring the values up to date, add the outputs
        of what joins the frozen ensemble (``nu * Q^R``; with a corrective window, the members that leave it) to every
        stored transition (only those are evaluated), let ``merge_target`` merge into the target network, and mark
        the values as the merged ensemble's. ``previous_next_values``, if kept, become the ``next_values`` before the
        merge.

        :param member: What joins the frozen ensemble, unscaled (observations to ``[batch, n_actions]``; ``None``:
            nothing, while a corrective window fills; see
            :meth:`~sb3_bdqn.bdqn.networks.BoostedQNetwork.merged_outputs`)
        :param shrinkage: ``nu``, the factor of its outputs
        :param merge_target: Merges the member into the target network (e.g. ``BoostedQPolicy.merge``)
        """
        self.sync()
        self.refresh()
        if self.previous_next_values is not None:
            np.copyto(self.previous_next_values, self.next_values)
        if member is not None:
            joining = member
            self._apply(joining if shrinkage == 1.0 else lambda obs: shrinkage * joining(obs), replace=False)
        merge_target()
        self.version = self.target.ensemble.fingerprint

    def fresh_batch(self, replay_data: IndexedReplayBufferSamples) -> IndexedReplayBufferSamples:
        """A batch, with its cached values recomputed if any of them waited for a refresh."""
        indices, next_indices = replay_data.indices, replay_data.next_indices
        assert indices is not None and next_indices is not None
        if self.n_stale == 0 or not (self.is_stale(indices).any() or self.is_stale(next_indices).any()):
            return replay_data
        self.refresh()
        device = self._device
        flat_values = self.values.reshape(-1, self.n_actions)
        flat_next_values = self.next_values.reshape(-1, self.n_actions)
        previous = None
        if self.previous_next_values is not None:
            flat_previous = self.previous_next_values.reshape(-1, self.n_actions)
            previous = th.as_tensor(flat_previous[next_indices], device=device)
        return replay_data._replace(
            target_q=th.as_tensor(flat_values[indices], device=device),
            next_target_q=th.as_tensor(flat_next_values[next_indices], device=device),
            previous_next_target_q=previous,
        )


class TargetCaching(OffPolicyAlgorithm):
    """
    The model's side of cached targets (a base of :class:`~sb3_bdqn.BDQN`): whether targets are cached
    (``cache_targets``, decided for the buffer and the environment, again after ``set_env`` and
    ``load_replay_buffer``), the buffer's :class:`TargetCache` (:attr:`target_cache`) and the transitions it is told of.
    """

    policy: BoostedQPolicy
    q_net_target: BoostedTargetNetwork
    cache_targets: bool | str
    residual_target: str
    trainable_members: int
    #: Whether targets are cached: ``cache_targets``, decided for the buffer and the environment
    _use_target_cache: bool

    def _setup_target_cache(self) -> None:
        """Decide whether targets are cached (see ``cache_targets``) and bind the buffer's cache (``TargetCache.setup``)."""
        self._use_target_cache = False
        previous = self.residual_target == "target_difference"
        buffer, vec_normalize_env, target = self.replay_buffer, self._vec_normalize_env, self.q_net_target
        cache = TargetCache.setup(self.cache_targets, buffer, vec_normalize_env, target, self.device, self.verbose, previous)
        self._use_target_cache = cache is not None

    @property
    def _trains_window(self) -> bool:
        """Whether merged members train too (``trainable_members > 1``, or a loaded window not yet frozen)."""
        return self.trainable_members > 1 or len(self.policy.window) > 0

    @property
    def target_cache(self) -> TargetCache | None:
        """The cached target values of the replay buffer (``None`` where targets are not cached, see ``cache_targets``)."""
        cache = getattr(self.replay_buffer, "target_cache", None)
        return cache if self.cache_targets and self._use_target_cache and isinstance(cache, TargetCache) else None

    def refresh_target_cache(self) -> None:
        """
        Compute the cached target values of the transitions stored since the last refresh, in one batched pass.
        Training does this by itself before a batch uses any of them; call it before reading the cache directly.
        """
        cache = self.target_cache
        if cache is not None:
            cache.refresh()

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        Set the environment (see SB3's ``BaseAlgorithm.set_env``); whether targets are cached is decided again for it
        (``cache_targets``: e.g. a ``VecNormalize`` that normalizes observations).

        :param env: The environment for learning a policy
        :param force_reset: Force call to ``reset()`` before training to avoid unexpected behavior
        """
        super().set_env(env, force_reset)
        if self.replay_buffer is not None:
            self._setup_target_cache()

    def _store_transition(self, replay_buffer: ReplayBuffer, *args: Any, **kwargs: Any) -> None:
        super()._store_transition(replay_buffer, *args, **kwargs)
        cache = self.target_cache
        if cache is not None:
            # The new position's values are computed in a batch with the others before they are used
            cache.stored()
