import math
import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.dqn.policies import CnnPolicy, DQNPolicy, MlpPolicy, MultiInputPolicy
from torch.nn import functional as F

from sb3_bdqn.common.buffers import PrioritizedReplayBuffer
from sb3_bdqn.common.checks import check_discrete_actions, check_dqn_options, is_number
from sb3_bdqn.common.indexed_buffers import N_STEPS_IGNORED_WARNING, end_stored_episodes, with_n_step_returns
from sb3_bdqn.common.exploration import (
    make_exploration_schedule,
    refuse_schedule_keyword,
    set_schedule_total_timesteps,
)

SelfBaselineDQN = TypeVar("SelfBaselineDQN", bound="BaselineDQN")


def check_baseline_options(model: "BaselineDQN") -> None:
    """
    Check a DQN baseline's options (its attributes, so also after ``load``) and its action space.

    :param model: The model
    :raises ValueError: Naming the first bad option and its allowed values (an ``UnsupportedSpaceError`` for the
        action space)
    """
    check_dqn_options(model, "BaselineDQN")
    if not (is_number(model.tau) and 0.0 < model.tau <= 1.0):
        raise ValueError(f"BaselineDQN: tau must be in (0, 1] (1: hard target updates), got {model.tau!r}")
    grad_norm = model.max_grad_norm
    if not ((is_number(grad_norm) or grad_norm == math.inf) and grad_norm > 0):
        raise ValueError(f"BaselineDQN: max_grad_norm must be a positive number (math.inf: no clipping), got {grad_norm!r}")
    check_discrete_actions(model.action_space, "BaselineDQN")


class BaselineDQN(DQN):
    """
    Deep Q-Network (DQN) baseline: SB3's ``DQN`` (same defaults, same policies) plus the options the Boosted DQN
    thesis compares against: Double DQN targets, prioritized experience replay and an exponential exploration
    schedule.

    Paper: https://arxiv.org/abs/1312.5602 (DQN), https://arxiv.org/abs/1509.06461 (Double DQN),
    https://arxiv.org/abs/1511.05952 (prioritized replay)

    Prioritized replay is used when ``replay_buffer_class`` is
    :class:`~sb3_bdqn.common.buffers.PrioritizedReplayBuffer` (or a subclass): each ``train`` call anneals its
    ``beta`` with the remaining progress, the Huber loss of each sample is weighted by its importance-sampling weight,
    and ``|Q(s, a) - y|`` is written back as the new TD error after every gradient step. With ``n_steps > 1`` the
    n-step settings are passed to that buffer (``replay_buffer_kwargs`` entries win).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param args: SB3's ``DQN`` parameters after ``env``, in its order (``learning_rate``, ``buffer_size``, ...)
    :param exploration_schedule_type: ``"linear"`` (SB3's: from initial to final over ``exploration_fraction`` of
        training) or ``"exponential"`` (the thesis':
        ``eps = final + (initial - final) * exp(-exploration_decay * num_timesteps)``); ``exploration_schedule`` is
        that schedule, as in SB3's DQN a function of the remaining progress
    :param exploration_decay: decay rate per environment step of the ``"exponential"`` schedule (>= 0; 0 keeps
        ``exploration_initial_eps``, with a warning)
    :param double_q: Use the Double DQN target ``r + gamma * Q_target(s', argmax_a' Q(s', a'))``
    :param kwargs: SB3's ``DQN`` parameters by name, with its defaults and meanings. ``replay_buffer_class`` may be
        :class:`~sb3_bdqn.common.buffers.PrioritizedReplayBuffer` (its ``replay_buffer_kwargs``: ``alpha``, ``beta``,
        ``final_beta``, ``eps``, ``n_steps``, ``gamma``), which does not support ``optimize_memory_usage``
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param exploration_schedule: Not an option (refused with an error naming ``exploration_schedule_type``): SB3's name
        of the schedule callable that the model builds
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        *args: Any,
        exploration_schedule_type: str = "linear",
        exploration_decay: float = 0.0,
        double_q: bool = False,
        _init_setup_model: bool = True,
        exploration_schedule: None = None,
        **kwargs: Any,
    ) -> None:
        refuse_schedule_keyword("BaselineDQN", exploration_schedule)
        # positional arguments are DQN's, so none of them is _init_setup_model (mypy cannot know)
        super().__init__(policy, env, *args, _init_setup_model=False, **kwargs)  # type: ignore[misc]
        # DQN's ``exploration_schedule`` attribute holds the schedule callable: the name of the kind lives here
        self.exploration_schedule_type = exploration_schedule_type
        self.exploration_decay = exploration_decay
        self.double_q = double_q

        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        schedule = self.__dict__.get("exploration_schedule")
        refuse_schedule_keyword(
            "BaselineDQN", None if callable(schedule) else schedule
        )  # e.g. load(..., exploration_schedule=...)
        check_baseline_options(self)
        uses_per = self.replay_buffer_class is not None and issubclass(self.replay_buffer_class, PrioritizedReplayBuffer)
        if uses_per and self.n_steps > 1:
            # SB3 only sets up n-step returns for its own buffer: hand the settings to the prioritized one
            self.replay_buffer_kwargs = with_n_step_returns(self.replay_buffer_kwargs, self.n_steps, self.gamma)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=N_STEPS_IGNORED_WARNING)
                super()._setup_model()
        else:
            super()._setup_model()
        if self.exploration_schedule_type != "linear":
            # SB3's DQN built its linear schedule: the exponential one, with the same callable interface, replaces it
            self.exploration_schedule = make_exploration_schedule(
                self.exploration_schedule_type,
                self.exploration_initial_eps,
                self.exploration_final_eps,
                self.exploration_fraction,
                self.exploration_decay,
                self._total_timesteps,
            )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        end_stored_episodes(self.replay_buffer, reset_num_timesteps or self._last_obs is None)
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        set_schedule_total_timesteps(self.exploration_schedule, self._total_timesteps)
        return result

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update learning rate according to schedule
        self._update_learning_rate(self.policy.optimizer)
        replay_buffer = self.replay_buffer
        prioritized = isinstance(replay_buffer, PrioritizedReplayBuffer)
        if prioritized:
            replay_buffer.update_beta(self._current_progress_remaining)  # type: ignore[union-attr]

        losses = []
        for _ in range(gradient_steps):
            # Sample replay buffer
            replay_data = replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # For n-step replay, discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            with th.no_grad():
                # Compute the next Q-values using the target network
                next_q_values = self.q_net_target(replay_data.next_observations)
                if self.double_q:
                    # Double DQN: the online network picks the action, the target network evaluates it
                    next_actions = self.q_net(replay_data.next_observations).argmax(dim=1, keepdim=True)
                    next_q_values = th.gather(next_q_values, dim=1, index=next_actions)
                else:
                    # Follow greedy policy: use the one with the highest value
                    next_q_values, _ = next_q_values.max(dim=1)
                # Avoid potential broadcast issue
                next_q_values = next_q_values.reshape(-1, 1)
                # 1-step (or n-step) TD target, [batch, 1]
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

            # Get current Q-values estimates
            current_q_values = self.q_net(replay_data.observations)

            # Retrieve the q-values for the actions from the replay buffer, [batch, 1]
            current_q_values = th.gather(current_q_values, dim=1, index=replay_data.actions.long())

            if prioritized:
                # Huber loss of each sample, weighted by its importance-sampling weight
                elementwise_loss = F.smooth_l1_loss(current_q_values, target_q_values, reduction="none")  # [batch, 1]
                loss = (replay_data.weights * elementwise_loss).mean()  # type: ignore[union-attr]
                td_errors = (current_q_values - target_q_values).detach()  # [batch, 1]
            else:
                # Compute Huber loss (less sensitive to outliers)
                loss = F.smooth_l1_loss(current_q_values, target_q_values)
            losses.append(loss.item())

            # Optimize the policy
            self.policy.optimizer.zero_grad()
            loss.backward()
            # Clip gradient norm
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

            if prioritized:
                replay_buffer.update_priorities(replay_data.indices, td_errors)  # type: ignore[union-attr]

        # Increase update counter
        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))
        if prioritized:
            self.logger.record("train/per_beta", replay_buffer.beta)  # type: ignore[union-attr]

    def learn(
        self: SelfBaselineDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "BaselineDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBaselineDQN:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
