"""
The checks a BDQN model makes while it learns, around SB3's hooks (a base of :class:`~sb3_bdqn.BDQN`): the
environment's observations (:class:`~sb3_bdqn.bdqn.observation_guard.ObservationGuard`, and a clear error for one that does not
fit the buffer's storage), every stored transition and the TD errors given to a prioritized buffer (``check_finite``,
:doc:`/reliability`).
"""

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, RolloutReturn, TrainFreq
from stable_baselines3.common.vec_env import VecEnv

from sb3_bdqn.bdqn.non_finite import check_stored_transition, huge_reward_hint, non_finite_training_error
from sb3_bdqn.bdqn.observation_guard import ObservationGuard, observation_misfit
from sb3_bdqn.bdqn.policies import BoostedQPolicy


class CheckedLearning(OffPolicyAlgorithm):
    """
    SB3's collection of transitions and the prioritized buffer's update, with the checks that this module's docstring
    lists; the errors name the step and the number of members.
    """

    policy: BoostedQPolicy
    #: ``check_finite``: the stored transitions and the TD errors are checked
    check_finite: bool
    #: ``num_timesteps`` at the end of the last completed environment step
    _completed_timesteps: int

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        # A gym.Env gets the ObservationGuard below the DummyVecEnv that SB3 makes for it
        if isinstance(env, gym.Env) and not is_wrapped(env, ObservationGuard):
            env = ObservationGuard(env)
        return OffPolicyAlgorithm._wrap_env(env, verbose, monitor_wrapper)

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        try:
            return super().collect_rollouts(
                env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval
            )
        except (ValueError, KeyError) as error:
            # NumPy's message (or a Dict's KeyError) from a VecEnv's or the buffer's storage: say what it means
            step, n_members = self._completed_timesteps + self.n_envs, self.policy.n_members
            clear = observation_misfit(error, step, n_members, self.observation_space)
            if clear is error:
                raise
            raise clear from error

    def _store_transition(self, replay_buffer: ReplayBuffer, *args: Any, **kwargs: Any) -> None:
        super()._store_transition(replay_buffer, *args, **kwargs)
        if self.check_finite:
            position = (replay_buffer.pos - 1) % replay_buffer.buffer_size
            check_stored_transition(replay_buffer, position, self.action_space, self.num_timesteps, self.policy.n_members)  # type: ignore[arg-type]

    def _update_priorities(self, indices: np.ndarray | None, td_errors: th.Tensor | np.ndarray, gradient_step: int) -> None:
        """``update_priorities`` of the prioritized buffer; a non-finite TD error raises :class:`NonFiniteError`."""
        try:
            self.replay_buffer.update_priorities(indices, td_errors)  # type: ignore[union-attr]
        except ValueError as error:
            if not self.check_finite:
                raise
            update, n_members = self._n_updates + gradient_step, self.policy.n_members
            hint = self._huge_reward_hint()
            raise non_finite_training_error("TD error", update, self.num_timesteps, n_members, hint) from error

    def _huge_reward_hint(self) -> str:
        """A huge reward in the replay buffer, the likely cause of a non-finite training value (``""`` if none)."""
        return huge_reward_hint(self.replay_buffer, self.num_timesteps, self.n_envs)
