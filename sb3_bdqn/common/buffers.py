"""Prioritized experience replay for Stable-Baselines3 off-policy algorithms."""

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecNormalize

from sb3_bdqn.common.indexed_buffers import IndexedReplayBuffer, IndexedReplayBufferSamples
from sb3_bdqn.common.sum_tree import SumTree


#: Samples of :class:`PrioritizedReplayBuffer`: SB3's ``ReplayBufferSamples`` fields (same order), plus ``indices``
#: (flat ``pos * n_envs + env``, to pass back to :meth:`PrioritizedReplayBuffer.update_priorities`), ``next_indices``,
#: cached target values when the buffer holds a target cache, and the importance-sampling ``weights`` ``[batch, 1]``.
PrioritizedReplayBufferSamples = IndexedReplayBufferSamples


def _check_unit_interval(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


class PrioritizedReplayBuffer(IndexedReplayBuffer):
    """
    Prioritized Experience Replay (proportional variant), a drop-in ``replay_buffer_class`` for SB3 off-policy
    algorithms, with optional n-step returns.

    Paper: https://arxiv.org/abs/1511.05952

    A transition with TD error ``delta`` gets priority ``p = (|delta| + eps) ** alpha`` and is sampled with
    probability ``P_i = p_i / sum_k p_k``; new transitions get the maximum priority seen so far (1 at first).
    Each batch is drawn stratified: ``[0, sum_k p_k)`` is cut into ``batch_size`` equal segments, one sample in each.
    Samples carry importance-sampling weights ``w_i = (N * P_i) ** -beta / max_k (N * P_k) ** -beta``
    (``N`` = number of stored transitions) and their ``indices``; after computing the new TD errors, call
    :meth:`update_priorities`. ``beta`` is annealed to ``final_beta`` by :meth:`update_beta`.

    With ``n_envs > 1`` every (position, env) pair is its own transition with its own priority, at flat index
    ``pos * n_envs + env``. Timeouts are handled as in SB3 (``handle_timeout_termination``). With ``n_steps > 1``
    samples hold n-step returns exactly as SB3's ``NStepReplayBuffer`` computes them (the priority belongs to the
    first transition), and ``discounts`` holds ``gamma ** k`` for the ``k`` rewards summed.

    Usage::

        model = DQN("MlpPolicy", env, replay_buffer_class=PrioritizedReplayBuffer,
                    replay_buffer_kwargs=dict(alpha=0.6, beta=0.4, n_steps=3, gamma=0.99))

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space (``spaces.Dict`` is not supported)
    :param action_space: Action space
    :param optimize_memory_usage: Not supported (must be ``False``): the memory-efficient layout makes the
        transition at the write position invalid, which a priority cannot express
    :param alpha: Prioritization exponent in ``[0, 1]`` (0 = uniform sampling)
    :param beta: Initial importance-sampling exponent in ``[0, 1]`` (1 = full correction)
    :param final_beta: Value of ``beta`` at the end of training, in ``[0, 1]``, reached through :meth:`update_beta`
    :param eps: Positive constant added to ``|delta|`` so that no transition has zero priority
    :param args: SB3's ``ReplayBuffer`` parameters after ``action_space``, in its order (``device``, ``n_envs``)
    :param kwargs: SB3's ``ReplayBuffer`` parameters (``device``, ``n_envs``, ``handle_timeout_termination``) and the
        n-step ones, ``n_steps`` (number of rewards summed, 1 by default: one-step transitions) and ``gamma`` (their
        discount, 0.99 by default; only used when ``n_steps > 1``)
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *args: Any,
        optimize_memory_usage: bool = False,
        alpha: float = 0.6,
        beta: float = 0.4,
        final_beta: float = 1.0,
        eps: float = 1e-6,
        **kwargs: Any,
    ):
        if optimize_memory_usage:
            raise ValueError(
                "PrioritizedReplayBuffer does not support optimize_memory_usage=True: the memory-efficient layout "
                "leaves the transition at the write position invalid. Use optimize_memory_usage=False."
            )
        if isinstance(observation_space, spaces.Dict):
            raise ValueError("PrioritizedReplayBuffer does not support Dict observation spaces")
        self.alpha = _check_unit_interval("alpha", alpha)
        self.initial_beta = _check_unit_interval("beta", beta)
        self.final_beta = _check_unit_interval("final_beta", final_beta)
        if isinstance(eps, bool) or not isinstance(eps, (int, float, np.integer, np.floating)) or not 0.0 < eps < math.inf:
            raise ValueError(f"eps must be a finite number > 0, got {eps!r}")
        self.eps = float(eps)
        self.beta = self.initial_beta

        # positional arguments in SB3's order (device, n_envs), never as far as optimize_memory_usage (mypy cannot know)
        super().__init__(buffer_size, observation_space, action_space, *args, optimize_memory_usage=False, **kwargs)  # type: ignore[misc]
        # One leaf per (position, env) pair, flat index pos * n_envs + env (the C order of the storage arrays)
        self._tree = SumTree(self.buffer_size * self.n_envs)
        self._env_offsets = np.arange(self.n_envs, dtype=np.int64)

    # ------------------------------------------------------------------ priorities

    @property
    def max_priority(self) -> float:
        """Priority given to new transitions: the maximum ``(|delta| + eps) ** alpha`` seen so far, at least 1."""
        return max(1.0, self._tree.max_value)

    @property
    def priorities(self) -> np.ndarray:
        """Read-only view of the stored priorities ``p = (|delta| + eps) ** alpha``, shape ``[buffer_size, n_envs]``
        (0 for empty slots)."""
        return self._tree.leaves.reshape(self.buffer_size, self.n_envs)

    @property
    def sum_tree(self) -> SumTree:
        """The sum tree over the flat (position, env) indices."""
        return self._tree

    def update_beta(self, progress_remaining: float) -> None:
        """
        Anneal ``beta`` linearly from its initial value to ``final_beta`` over training:
        ``beta = beta_initial + (final_beta - beta_initial) * (1 - progress_remaining)``.

        :param progress_remaining: Remaining progress of training, from 1 (start) to 0 (end), clipped to ``[0, 1]``
        """
        progress = min(max(float(progress_remaining), 0.0), 1.0)
        self.beta = self.initial_beta + (self.final_beta - self.initial_beta) * (1.0 - progress)

    def update_priorities(self, indices: Any, td_errors: Any) -> None:
        """
        Set the priorities of sampled transitions from their new TD errors: ``p = (|delta| + eps) ** alpha``.

        :param indices: The ``indices`` field of the samples (flat ``pos * n_envs + env`` indices), shape ``[batch]``
        :param td_errors: The new TD errors, any array-like of ``batch`` numbers (NumPy array, list, torch tensor on
            any device, with or without grad), shape ``[batch]`` or ``[batch, 1]``
        """
        if isinstance(td_errors, th.Tensor):
            td_errors = td_errors.detach()
            if td_errors.device.type != "cpu":
                td_errors = td_errors.cpu()
            td_errors = td_errors.numpy()
        abs_errors = np.abs(np.asarray(td_errors), dtype=np.float64).reshape(-1)  # [batch]
        indices = np.asarray(indices)
        if indices.dtype != np.int64:
            if indices.dtype.kind not in "iu":
                raise ValueError(f"indices must be integers, got dtype {indices.dtype}")
            indices = indices.astype(np.int64)
        if indices.ndim != 1:
            indices = indices.reshape(-1)
        if len(indices) != len(abs_errors):
            raise ValueError(f"got {len(indices)} indices but {len(abs_errors)} TD errors")
        if len(indices) == 0:
            return
        # Indices straight from the last sample() are valid; otherwise check both ends at once
        # (negative indices become huge as uint64)
        if indices is not self._tree._last_sample:
            n_stored = self.size() * self.n_envs
            if np.maximum.reduce(indices.view(np.uint64)) >= n_stored:
                bad = indices[(indices < 0) | (indices >= n_stored)][0]
                raise ValueError(f"index {bad} is not a stored transition (valid: [0, {n_stored}))")
        priorities = abs_errors + self.eps
        if self.alpha != 1.0:
            np.power(priorities, self.alpha, out=priorities)
        max_priority = np.maximum.reduce(priorities)
        if not max_priority < math.inf:
            raise ValueError("td_errors must be finite")
        self._tree._set(indices, priorities, max_priority, positive=True)

    # ------------------------------------------------------------------ storage

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        pos = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        priority = self.max_priority
        self._tree._set(
            self._env_offsets + pos * self.n_envs,
            np.full(self.n_envs, priority),
            priority,
            unique=True,
            positive=True,
        )

    def reset(self) -> None:
        super().reset()
        self._tree.clear()

    # ------------------------------------------------------------------ sampling

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> PrioritizedReplayBufferSamples:  # type: ignore[override]
        """
        Sample ``batch_size`` transitions with probability proportional to their priority (stratified).

        :param batch_size: Number of element to sample
        :param env: associated gym VecEnv
            to normalize the observations/rewards when sampling
        :return: The samples, with importance-sampling ``weights`` and ``indices``
        """
        if self.size() == 0:
            raise ValueError("cannot sample from an empty PrioritizedReplayBuffer")
        indices, priorities = self._tree.sample(batch_size)
        # (N P_i)^-beta / max_k (N P_k)^-beta = (p_i / min_k p_k)^-beta, the min taken over the stored p (= p**alpha)
        weights = np.power(priorities / self._tree.min(), -self.beta, dtype=np.float32).reshape(-1, 1)  # [batch, 1]
        return self._get_samples_at(indices, env, weights)
