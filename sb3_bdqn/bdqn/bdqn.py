import io
import math
import pathlib
import time
from collections.abc import Iterable, Mapping
from functools import partial
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule, TensorDict

from sb3_bdqn.common.buffers import PrioritizedReplayBuffer
from sb3_bdqn.common.exploration import (
    make_exploration_schedule,
    random_actions,
    refuse_schedule_keyword,
    set_schedule_total_timesteps,
)
from sb3_bdqn.common.indexed_buffers import (
    IndexedReplayBufferSamples,
    end_stored_episodes,
    select_replay_buffer,
    without_n_steps_warning,
)
from sb3_bdqn.common.io import atomic_write

from sb3_bdqn.bdqn.boosting import Boosting, BoostingCounts, FitTrigger, warn_merge_every_step
from sb3_bdqn.bdqn.non_finite import check_finite_observation, check_residual_parameters
from sb3_bdqn.bdqn.checkpoint import check_loaded_parameters
from sb3_bdqn.bdqn.memory_budget import default_memory_budget, warn_memory_budget
from sb3_bdqn.bdqn.consolidation import Distillation, consolidate_target
from sb3_bdqn.bdqn.model_io import EXCLUDED_SAVE_PARAMS, checked_load, load_checked_replay_buffer, save_at_completed_step
from sb3_bdqn.bdqn.target_cache import TargetCaching
from sb3_bdqn.bdqn.checked_learning import CheckedLearning
from sb3_bdqn.bdqn.options import (
    check_bdqn_options,
    check_consolidation_policy,
    check_residual_schedule_policy,
    check_residual_target_policy,
    check_spaces,
    check_tau,
    check_trainable_members_policy,
    takes_images,
    warn_no_merge,
)
from sb3_bdqn.bdqn.numpy_update import NumpyResidualUpdate
from sb3_bdqn.bdqn.residual_step import MemberFit, ResidualStep, StepSettings, TrainSummary, draw_fit_batch, member_fit
from sb3_bdqn.bdqn.window import ChainStep
from sb3_bdqn.bdqn.networks import BoostedQNetwork, BoostedTargetNetwork
from sb3_bdqn.bdqn.policies import BoostedQPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

SelfBDQN = TypeVar("SelfBDQN", bound="BDQN")


class BDQN(TargetCaching, CheckedLearning, BoostingCounts):
    """
    Boosted Deep Q-Network (BDQN)

    Thesis: J. E. Tschirner, "Boosted Deep Q-Network", Bachelor thesis, TU Darmstadt, Algorithm 2.
    The Q-function is ``Q~ = Q^T + Q^R``: ``Q^T`` the frozen sum of the merged residual networks, ``Q^R`` a residual
    fitted to the Bellman residual ``r + gamma * max_a' Q^T(s', a') - Q^T(s, a)`` and merged into ``Q^T`` every
    ``target_update_interval`` environment steps (:doc:`/modules/bdqn` has the details and the notes on each option).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: The fraction of the residual that a merge moves into the target, in ``[0, 1]``: ``Q^T <- Q^T + tau * Q^R``
        (SB3's soft update coefficient, in function space; 1, the default, is the thesis' merge; not with ``shrinkage``)
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps, or a tuple like ``(5, "step")`` or ``(2, "episode")``
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``); ``-1``: as many as
        steps done in the environment during the rollout; ``0`` collects transitions only (no gradient step, no merge)
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``); ``None``: the package's
        indexed buffers (:class:`~sb3_bdqn.IndexedReplayBuffer` or its Dict variant)
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer at a cost of more complexity.
    :param n_steps: When n_step > 1, uses n-step return in the Bellman residual (SB3's semantics)
    :param target_update_interval: the boosting interval ``C``: merge the residual into the target every
        ``target_update_interval`` environment steps (counted over all environments, as SB3's DQN does)
    :param cache_targets: Keep ``Q^T(s, .)`` and ``Q^T(s', .)`` of every stored transition, exact (thesis section 5.1):
        ``"auto"`` wherever that is exact, ``True`` (a ``ValueError`` where it is not) or ``False``; with
        ``trainable_members > 1`` the cache holds the frozen members' sum, without the window's members
    :param double_q: Double BDQN (thesis section 4.2.5): the next action is chosen by ``Q~`` and evaluated by ``Q^T``
    :param exploration_schedule_type: ``"linear"`` (SB3's schedule over ``exploration_fraction`` of training) or
        ``"exponential"`` (the thesis' schedule, decaying by ``exploration_decay`` per environment step)
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced (linear)
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param exploration_decay: decay rate (>= 0) per environment step of the ``"exponential"`` schedule
    :param loss: Regression loss of the residual on the Bellman residual: ``"huber"`` (the thesis' choice) or ``"mse"``
    :param max_grad_norm: The maximum value for the gradient clipping, ``None`` (the default, as the thesis): no clipping
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation, see :class:`BoostedQPolicy`
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run; auto: the GPU if possible
    :param check_finite: Stop training with a :class:`NonFiniteError` when a NaN or inf appears in the stored
        transitions, the training values or a loaded model or buffer (:doc:`/reliability`)
    :param max_members: Largest number of members (merges) of ``Q^T``, after which merges stop (``None``: no limit)
    :param ensemble_memory_budget: Bytes that the members' parameters may take (``learn`` warns beyond it); ``None``:
        half of the device's memory (the physical memory on the CPU)
    :param numpy_update: On the CPU, train a residual that is a plain MLP with ``th.optim.Adam`` by a hand-written
        NumPy step (:mod:`sb3_bdqn.bdqn.numpy_update`, the same update up to float32 rounding); autograd otherwise
    :param residual_schedule: Hidden sizes of each new residual (``None``, the default: the policy's ``net_arch``),
        see :func:`~sb3_bdqn.bdqn.boosting.scheduled_arch`
    :param boosting_stop: Early stopping of boosting (``None``, the default: none), see
        :class:`~sb3_bdqn.bdqn.boosting.BoostingStop`; ``boosting_stopped_at`` holds the step
    :param residual_target: What each residual fits: ``"bellman"`` (the thesis' Bellman residual) or
        ``"target_difference"`` (Boosted FQI: ``y_k - y_{k-1}``, consecutive Bellman targets; MLP members only)
    :param merge_trigger: When a residual is merged: ``"steps"`` (every ``target_update_interval`` environment steps)
        or ``"fit"`` (once its relative fit error is below ``merge_fit_threshold``, or after ``merge_max_periods``)
    :param merge_fit_threshold: The relative fit error (>= 0) below which ``merge_trigger="fit"`` merges
    :param merge_max_periods: The most boosting intervals (>= 1) a residual trains with ``merge_trigger="fit"``
    :param trainable_members: The corrective window: the number of members that train, the residual and the
        ``trainable_members - 1`` latest merged members (1, the default: a member freezes at its merge)
    :param consolidate_every: Consolidation (``None``, the default: none): every ``consolidate_every`` merges, ``Q^T``
        is distilled into one network that replaces the members it sums up (:mod:`sb3_bdqn.bdqn.consolidation`)
    :param consolidation_steps: Gradient steps of each distillation (batches of ``batch_size`` replay states)
    :param consolidation_arch: Hidden sizes of the distilled network (``None``, the default: a member's; MLP members)
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param exploration_schedule: Not an option (refused, naming ``exploration_schedule_type``): the schedule the model builds
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    exploration_schedule: Schedule
    q_net: BoostedQNetwork
    q_net_target: BoostedTargetNetwork
    policy: BoostedQPolicy

    def __init__(
        self,
        policy: str | type[BoostedQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,  # 1e6
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = 10000,
        cache_targets: bool | str = "auto",
        double_q: bool = False,
        exploration_schedule_type: str = "linear",
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        exploration_decay: float = 0.0,
        loss: str = "huber",
        max_grad_norm: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        check_finite: bool = True,
        max_members: int | None = None,
        ensemble_memory_budget: int | None = None,
        numpy_update: bool = True,
        residual_schedule: dict[str, Any] | None = None,
        boosting_stop: dict[str, Any] | None = None,
        residual_target: str = "bellman",
        merge_trigger: str = "steps",
        merge_fit_threshold: float = 0.5,
        merge_max_periods: int = 4,
        trainable_members: int = 1,
        consolidate_every: int | None = None,
        consolidation_steps: int = 1000,
        consolidation_arch: list[int] | None = None,
        _init_setup_model: bool = True,
        *,
        exploration_schedule: None = None,
    ) -> None:
        refuse_schedule_keyword("BDQN", exploration_schedule)
        super().__init__(
            policy, env, learning_rate, buffer_size, learning_starts, batch_size,
            tau,  # the fraction of the residual a merge moves into the target (checked in _validate_hyperparameters)
            gamma, train_freq, gradient_steps,
            action_noise=None,  # No action noise
            replay_buffer_class=replay_buffer_class, replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage, n_steps=n_steps, policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size, tensorboard_log=tensorboard_log, verbose=verbose, device=device, seed=seed,
            sde_support=False,
            # Checked in _setup_model with a clearer error (also for models built by ``load``)
            supported_action_spaces=None, support_multi_env=True,
        )  # fmt: skip

        self.target_update_interval = target_update_interval
        self.cache_targets = cache_targets
        self._use_target_cache = False  # cache_targets, decided for the buffer and the environment
        self.double_q = double_q
        self.exploration_schedule_type = exploration_schedule_type
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.exploration_decay = exploration_decay
        self.loss = loss
        self.max_grad_norm = max_grad_norm
        self.check_finite = check_finite
        self.max_members = max_members
        self.ensemble_memory_budget = ensemble_memory_budget
        self.numpy_update = numpy_update
        # copies (plain data, saved with the model); anything else is refused by _validate_hyperparameters
        self.residual_schedule = dict(residual_schedule) if isinstance(residual_schedule, Mapping) else residual_schedule
        self.boosting_stop = dict(boosting_stop) if isinstance(boosting_stop, Mapping) else boosting_stop
        self.residual_target = residual_target
        self.merge_trigger = merge_trigger
        self.merge_fit_threshold = merge_fit_threshold
        self.merge_max_periods = merge_max_periods
        self.trainable_members = trainable_members
        self.consolidate_every = consolidate_every
        self.consolidation_steps = consolidation_steps
        self.consolidation_arch = list(consolidation_arch) if isinstance(consolidation_arch, tuple) else consolidation_arch
        # When to merge: the current residual's counters, early stopping (built by _setup_model, kept by save and load)
        self._boosting = Boosting()
        # num_timesteps at the end of the last completed environment step (see save)
        self._completed_timesteps = 0
        # For merging with multiple envs:
        self._n_calls = 0
        # "epsilon" for the epsilon-greedy exploration
        self.exploration_rate = 0.0
        # The gradient step of the residual (autograd or NumPy)
        self._residual_step = ResidualStep()
        # The gradient step of the residual and the window's members (trainable_members > 1)
        self._chain_step = ChainStep()

        if _init_setup_model:
            self._setup_model()

    def _validate_hyperparameters(self) -> None:
        """Clear errors for values SB3 would accept silently. Called by ``_setup_model``, so also after ``load``."""
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, BoostedQPolicy)):
            raise ValueError(
                f"BDQN needs a BoostedQPolicy (MlpPolicy, CnnPolicy, MultiInputPolicy), got {self.policy_class!r}. Loading a "
                "checkpoint of another algorithm (e.g. DQN) with BDQN.load? Load it with the class that saved it."
            )
        schedule = self.__dict__.get("exploration_schedule")
        refuse_schedule_keyword("BDQN", None if callable(schedule) else schedule)  # e.g. load(..., exploration_schedule=...)
        check_bdqn_options(self)
        check_spaces(self.observation_space, self.action_space, images=takes_images(self.policy_class, self.policy_kwargs))

    def _setup_model(self) -> None:
        self._validate_hyperparameters()
        self._completed_timesteps = self.num_timesteps
        self._boosting.max_members_warned = False
        self.replay_buffer_class, self.replay_buffer_kwargs, buffer_takes_n_steps = select_replay_buffer(
            self.replay_buffer_class, self.replay_buffer_kwargs, self.observation_space, self.n_steps, self.gamma
        )
        with without_n_steps_warning(buffer_takes_n_steps):
            super()._setup_model()
        self._create_aliases()
        check_residual_schedule_policy(self.residual_schedule, self.policy)
        check_residual_target_policy(self.residual_target, self.policy)
        check_trainable_members_policy(self.trainable_members, self.policy)
        check_consolidation_policy(self.consolidate_every, self.consolidation_arch, self.policy)
        # Early stopping of boosting (a loaded model keeps its state)
        self._boosting.set_boosting_stop(self.boosting_stop)
        self._setup_target_cache()
        # SB3's DQN's exploration_schedule: a function of the remaining progress
        initial, final = self.exploration_initial_eps, self.exploration_final_eps
        schedule_type, fraction, decay = self.exploration_schedule_type, self.exploration_fraction, self.exploration_decay
        self.exploration_schedule = make_exploration_schedule(
            schedule_type, initial, final, fraction, decay, self._total_timesteps
        )
        warn_merge_every_step(self.n_envs, self.target_update_interval)

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target

    @property
    def n_members(self) -> int:
        """Number of members held in the target ``Q^T`` (after a consolidation: 1 plus the members merged since)."""
        return self.policy.n_members

    def _on_step(self) -> None:
        """Merge the residual into the target if needed and update the exploration rate (after each environment step)."""
        self._n_calls += 1
        # Account for multiple environments: each call to step() corresponds to n_envs transitions
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            self.merge()

        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self._completed_timesteps = self.num_timesteps

    def merge(self) -> bool:
        """
        ``Q^T <- Q^T + nu * Q^R`` and a fresh residual, every ``target_update_interval`` steps (:doc:`/modules/bdqn`).

        :return: Whether a member was added
        :raises NonFiniteError: If a parameter of the residual is NaN or inf (always checked: a merged member stays)
        """
        # tau may have been set after construction (as SB3's tests do)
        check_tau(self.tau, self.policy.shrinkage, self.residual_schedule, self.trainable_members, self.residual_target)
        if self.tau == 0.0:
            # Q^T + 0 * Q^R: the target stays as it is and the residual goes on
            return False
        trigger = FitTrigger(self.merge_fit_threshold, self.merge_max_periods) if self.merge_trigger == "fit" else None
        boosting = self._boosting
        step, fit = self.num_timesteps, self._member_fit
        if not boosting.decide(self.n_merges, self.max_members, step, self.boosting_stop, trigger, fit, self.logger):
            return False
        check_residual_parameters(self.policy.residual, step, self.n_members)
        boosting.record_fit(fit, step, self.logger)
        start = time.perf_counter()
        cache, merge_target = self.target_cache, partial(self.policy.merge, self.trainable_members, self.tau)
        if cache is None:
            merge_target()
        else:  # Q^T + nu * Q^R for every stored transition: only the new member's outputs are computed
            joining = self.q_net.merged_outputs(self.trainable_members)
            cache.merge(joining, self.policy.shrinkage * self.tau, merge_target)
        arch = boosting.merged(self.residual_schedule, self.policy.net_arch, self.n_merges)
        if arch is not None:
            self.policy.set_residual_arch(arch)
            self.logger.record("train/residual_width", sum(arch))
        self.logger.record("train/merge_time_ms", 1000 * (time.perf_counter() - start))
        keep_last = self.residual_target == "target_difference"  # target differences need Q^T_{k-1}
        if boosting.consolidation_due(self.consolidate_every, self.n_members, keep_last):
            lr = self.lr_schedule(self._current_progress_remaining)
            plan = Distillation(self.consolidation_arch, self.consolidation_steps, self.batch_size, lr, keep_last)
            consolidate_target(self.policy, self.replay_buffer, self._vec_normalize_env, plan, boosting, cache, self.logger)
        self.logger.record("train/n_members", self.n_members)
        return True

    def _member_fit(self) -> MemberFit:
        """The residual's fit on a fresh replay batch (:func:`member_fit`); NaN for both values on an empty buffer."""
        assert self.replay_buffer is not None
        if self.replay_buffer.size() == 0:
            return MemberFit(math.nan, math.nan)  # e.g. a loaded model without its buffer: a fit trigger waits
        batch = draw_fit_batch(self.replay_buffer, self.batch_size, self.seed, self.num_timesteps, self._vec_normalize_env)
        cache = self.target_cache
        batch = batch if cache is None else cache.fresh_batch(cast(IndexedReplayBufferSamples, batch))
        return member_fit(self.policy, batch, self.gamma, self._step_settings())

    def _step_settings(self) -> StepSettings:
        cached = self.target_cache is not None
        return StepSettings(self.loss, self.double_q, self.max_grad_norm, self.check_finite, cached, self.residual_target)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if gradient_steps == 0:
            # collect only (SB3's learn does not call train then)
            return
        # Switch to train mode (this affects batch norm / dropout of the residual only)
        self.policy.set_training_mode(True)
        # Update learning rate according to schedule
        self._update_learning_rate(self.policy.optimizer)

        buffer, cache = self.replay_buffer, self.target_cache
        assert buffer is not None
        if cache is not None:
            cache.sync()
        if isinstance(buffer, PrioritizedReplayBuffer):
            buffer.update_beta(self._current_progress_remaining)
        step = self._chain_step if self._trains_window else self._residual_step
        step.prepare(self.policy, self._step_settings(), self.device, self.numpy_update)
        summary = TrainSummary()
        for gradient_step in range(gradient_steps):
            # Sample replay buffer (an indexed buffer's batch, with the cached targets it lacks computed)
            replay_data: IndexedReplayBufferSamples = buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[assignment]
            if cache is not None:
                replay_data = cache.fresh_batch(replay_data)
            # For n-step replay, discount factor is gamma**n_steps (when no early termination)
            result = step(replay_data, replay_data.discounts if replay_data.discounts is not None else self.gamma)
            if result.td_errors is not None:
                self._update_priorities(replay_data.indices, result.td_errors, gradient_step)
            summary.add(result)

        self._n_updates += gradient_steps
        self._boosting.trained(gradient_steps, summary.bellman_residual_sum)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if self.check_finite:
            summary.check_finite(self._n_updates - gradient_steps, self.num_timesteps, self.n_members, self._huge_reward_hint)
        summary.record(self.logger)
        if isinstance(buffer, PrioritizedReplayBuffer):
            self.logger.record("train/per_beta", buffer.beta)
        self.logger.record("train/n_members", self.n_members)

    def _numpy_step(self) -> NumpyResidualUpdate | None:
        """The NumPy gradient step for the current residual and optimizer, or ``None`` if autograd trains it."""
        return self._residual_step.numpy_step(self.policy, self.loss, self.device, self.numpy_update)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict`` with epsilon-greedy exploration; with ``check_finite``, a NaN or inf observation raises."""
        if self.check_finite:
            check_finite_observation(observation)
        if not deterministic and np.random.rand() < self.exploration_rate:
            vectorized = self.policy.is_vectorized_observation(observation)
            return random_actions(self.action_space, observation, vectorized), state
        return self.policy.predict(observation, state, episode_start, deterministic)

    def learn(
        self: SelfBDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "BDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBDQN:
        budget = self.ensemble_memory_budget if self.ensemble_memory_budget is not None else default_memory_budget(self.device)
        max_held = None if self.consolidate_every is None else self.consolidate_every + 1
        member_nbytes, interval = self.q_net_target.ensemble.member_nbytes, self.target_update_interval
        warn_memory_budget(total_timesteps, self.n_members, member_nbytes, interval, self.max_members, budget, max_held)
        warn_no_merge(self, total_timesteps, reset_num_timesteps)
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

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
        self._completed_timesteps = self.num_timesteps
        set_schedule_total_timesteps(self.exploration_schedule, self._total_timesteps)
        return result

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """SB3's ``save``, written atomically, of the model as after its last completed step (:doc:`/reliability`)."""
        save = partial(super().save, exclude=exclude, include=include)
        save_at_completed_step(self, self._completed_timesteps, save, path)

    @classmethod
    def load(
        cls: type[SelfBDQN],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfBDQN:
        """SB3's ``load``, with clear errors for a file that is not a complete BDQN checkpoint (:doc:`/reliability`)."""
        load = super().load
        return checked_load(path, lambda: load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs))

    def set_parameters(
        self, load_path_or_dict: str | TensorDict, exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """SB3's ``set_parameters``; with ``check_finite``, non-finite parameters are refused."""
        super().set_parameters(load_path_or_dict, exact_match, device)
        if len(self.policy.window) and self.replay_buffer is not None:
            # a loaded window of trainable members: the cache is bound again and holds the frozen members' sum
            self._setup_target_cache()
        if self.check_finite:
            check_loaded_parameters(self.policy)

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """SB3's ``save_replay_buffer`` (with its cached targets, complete), written atomically (:doc:`/reliability`)."""
        assert self.replay_buffer is not None, "The replay buffer is not defined"
        self.refresh_target_cache()
        atomic_write(path, "pkl", super().save_replay_buffer)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """SB3's ``load_replay_buffer``, checked against the model (kept on an error, :doc:`/reliability`)."""
        previous, previous_cached = self.replay_buffer, self._use_target_cache
        try:
            load_checked_replay_buffer(self, path, partial(super().load_replay_buffer, path, truncate_last_traj))
            self._setup_target_cache()
        except BaseException:
            self.replay_buffer, self._use_target_cache = previous, previous_cached
            raise

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), *EXCLUDED_SAVE_PARAMS]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        return state_dicts, []
