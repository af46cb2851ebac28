import io
import math
import pathlib
import time
import warnings
from collections.abc import Iterable, Mapping
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, Schedule, TensorDict, TrainFreq
from stable_baselines3.common.vec_env import VecEnv

from sb3_bdqn.common.buffers import PrioritizedReplayBuffer
from sb3_bdqn.common.exploration import make_exploration_schedule, refuse_schedule_keyword, set_schedule_total_timesteps
from sb3_bdqn.common.io import atomic_write
from sb3_bdqn.common.indexed_buffers import N_STEPS_IGNORED_WARNING, IndexedSamplingMixin, select_replay_buffer

from sb3_bdqn.bdqn.boosting import Boosting, FitTrigger
from sb3_bdqn.bdqn.observation_guard import ObservationGuard, observation_misfit
from sb3_bdqn.bdqn.non_finite import (
    check_finite_observation,
    check_residual_parameters,
    check_stored_transition,
    huge_reward_hint,
    non_finite_training_error,
)
from sb3_bdqn.bdqn.loaded_buffer import check_loaded_replay_buffer, readable_replay_buffer
from sb3_bdqn.bdqn.checkpoint import check_loaded_parameters, readable_checkpoint
from sb3_bdqn.bdqn.memory_budget import default_memory_budget, warn_memory_budget
from sb3_bdqn.bdqn.consolidation import consolidate
from sb3_bdqn.bdqn.loaded_state import check_loaded_state
from sb3_bdqn.bdqn.target_cache import TargetCache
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


class BDQN(OffPolicyAlgorithm):
    """
    Boosted Deep Q-Network (BDQN)

    Thesis: J. E. Tschirner, "Boosted Deep Q-Network", Bachelor thesis, TU Darmstadt, Algorithm 2.
    The Q-function is ``Q~ = Q^T + Q^R``: ``Q^T`` the frozen sum of the merged residual networks, ``Q^R`` a residual
    fitted to the Bellman residual ``r + gamma * max_a' Q^T(s', a') - Q^T(s, a)`` and merged into ``Q^T`` every
    ``target_update_interval`` environment steps (:doc:`/modules/bdqn` has the details and the notes on each option).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function
        of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: The fraction of the residual that a merge moves into the target, in ``[0, 1]`` (SB3's soft update
        coefficient, in function space): ``Q^T <- Q^T + tau * Q^R``, the residual going on as ``(1 - tau) * Q^R`` so
        that ``Q~`` is unchanged; ``1`` (the default) is the thesis' merge, which starts a new residual; ``0`` keeps
        the target as it is (no member is added). Not with ``shrinkage`` other than 1
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment
        during the rollout; ``0`` collects transitions only (no gradient step, so no merge).
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected (:class:`~sb3_bdqn.IndexedReplayBuffer` or its Dict variant).
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
        See https://github.com/DLR-RM/stable-baselines3/issues/37#issuecomment-637501195
    :param n_steps: When n_step > 1, uses n-step return in the Bellman residual (SB3's semantics, computed by the
        package's indexed buffers, also for Dict observations and prioritized replay)
    :param target_update_interval: the boosting interval ``C``: merge the residual into the target
        every ``target_update_interval`` environment steps (counted over all environments, as SB3's DQN does).
    :param cache_targets: Keep ``Q^T(s, .)`` and ``Q^T(s', .)`` of every stored transition, exact, so that a gradient
        step evaluates only the residual (thesis section 5.1): ``"auto"`` wherever that is exact, ``True`` (a
        ``ValueError`` where it is not) or ``False`` (``Q^T`` evaluated on every batch, as the thesis does)
    :param double_q: Double BDQN (thesis section 4.2.5): the next action is chosen by ``Q~`` and evaluated by ``Q^T``
    :param exploration_schedule_type: ``"linear"`` (SB3's schedule over ``exploration_fraction`` of training) or
        ``"exponential"`` (the thesis' schedule, decaying by ``exploration_decay`` per environment step)
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
        (``"linear"`` schedule only)
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param exploration_decay: decay rate per environment step of the ``"exponential"`` schedule (>= 0; 0 keeps
        ``exploration_initial_eps``, with a warning; thesis Table 4.1: 0.0005 Pendulum, 0.00002 Mountain Car, 0.00006
        Lunar Lander)
    :param loss: Regression loss of the residual on the Bellman residual: ``"huber"`` (smooth L1, the thesis' choice,
        section 4.1.1) or ``"mse"`` (squared error, Algorithm 2's formula)
    :param max_grad_norm: The maximum value for the gradient clipping, ``None`` (the default, as the thesis) for no
        clipping; SB3's DQN default is 10
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
        (``net_arch``, ``activation_fn``, ``residual_init``, ``reset_optimizer``, ...), see :class:`BoostedQPolicy`
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param check_finite: Stop training with a :class:`NonFiniteError` when a NaN or inf appears in the stored
        transitions, the training values or a loaded model or buffer, before it reaches the ensemble
        (:doc:`/reliability`); ``False`` turns the checks off (a merge still refuses a non-finite member)
    :param max_members: Largest number of members of ``Q^T`` (``None``: no limit); once reached, merges stop and the
        residual keeps training against the final target. With ``consolidate_every`` it counts merges (boosting
        iterations, :attr:`n_merges`), not the members held
    :param ensemble_memory_budget: Bytes that the members' parameters may take: ``learn`` warns when the ensemble it
        will grow to exceeds it. ``None``: half of the device's memory (the physical memory on the CPU)
    :param numpy_update: On the CPU, train a residual that is a plain MLP with ``th.optim.Adam`` by a hand-written
        NumPy step (:mod:`sb3_bdqn.bdqn.numpy_update`, the same update up to float32 rounding); autograd otherwise
    :param residual_schedule: Hidden sizes of each new residual (thesis section 5.1; ``None``, the default: the
        policy's ``net_arch``, as in the thesis), see :func:`~sb3_bdqn.bdqn.boosting.scheduled_arch`
    :param boosting_stop: Early stopping of boosting (``None``, the default: boost until the end or ``max_members``),
        see :class:`~sb3_bdqn.bdqn.boosting.BoostingStop`; ``boosting_stopped_at`` holds the step
    :param residual_target: What each residual fits: ``"bellman"`` (the thesis' Bellman residual
        ``y_k - Q^T_k(s, a)``) or ``"target_difference"`` (Boosted FQI: ``y_k - y_{k-1}``, the difference of
        consecutive Bellman targets ``y_k = r + gamma * (1 - done) * max_a' Q^T_k(s', a')``, see
        :func:`~sb3_bdqn.bdqn.residual_step.target_difference`; MLP members only)
    :param merge_trigger: When a residual is merged: ``"steps"`` (every ``target_update_interval`` environment steps)
        or ``"fit"`` (considered every ``target_update_interval`` steps, made once the residual's relative fit error
        on a fresh replay batch is below ``merge_fit_threshold``, at the latest after ``merge_max_periods`` intervals)
    :param merge_fit_threshold: The relative fit error (>= 0) below which ``merge_trigger="fit"`` merges
    :param merge_max_periods: The most boosting intervals (>= 1) a residual trains with ``merge_trigger="fit"``
    :param trainable_members: The corrective window: the number of members that train, the residual and the
        ``trainable_members - 1`` latest merged members (1, the default: a member freezes at its merge, Algorithm 2).
        Each fits the Bellman residual of the sum of the members before it (the chain of i-DQN, see
        :mod:`sb3_bdqn.bdqn.window`), and ``q_net_target``, the sum of every member but the residual, changes between
        merges. Above 1: an MLP residual, autograd (not the NumPy update) and no cached targets (``cache_targets``
        ``"auto"`` does not cache, ``True`` is refused)
    :param consolidate_every: Consolidation (``None``, the default: none): every ``consolidate_every`` merges,
        ``Q^T`` is distilled into one network, which then replaces the members it sums up, so ``n_members`` is 1 plus
        the members merged since (see :mod:`sb3_bdqn.bdqn.consolidation`; logged: ``train/distillation_error``, the
        relative error on fresh replay states, and ``train/n_consolidations``). With
        ``residual_target="target_difference"`` the last merged member is kept beside the distilled network (2 plus
        those merged since), so that ``Q^T_{k-1}`` stays the sum without it
    :param consolidation_steps: Gradient steps of each distillation (batches of ``batch_size`` replay states, the
        current learning rate, a fresh optimizer of the policy's ``optimizer_class``)
    :param consolidation_arch: Hidden sizes of the distilled network (``None``, the default: a member's, the
        distillation then starts from a copy of the first member); as many layers as ``net_arch``, MLP members only
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param exploration_schedule: Not an option (refused with an error naming ``exploration_schedule_type``): SB3's name
        of the schedule callable that the model builds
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
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,  # the fraction of the residual a merge moves into the target (checked in _validate_hyperparameters)
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,  # No action noise
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            # Checked in _setup_model with a clearer error (also for models built by ``load``)
            supported_action_spaces=None,
            support_multi_env=True,
        )

        self.target_update_interval = target_update_interval
        self.cache_targets = cache_targets
        # Whether targets are cached: cache_targets, decided for the buffer and the environment (_setup_target_cache)
        self._use_target_cache = False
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
        with warnings.catch_warnings():
            if buffer_takes_n_steps:
                # n_steps goes to our default buffer: SB3's note about custom buffers ignoring n_steps does not apply
                warnings.filterwarnings("ignore", message=N_STEPS_IGNORED_WARNING)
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
        self.exploration_schedule = make_exploration_schedule(
            self.exploration_schedule_type,
            self.exploration_initial_eps,
            self.exploration_final_eps,
            self.exploration_fraction,
            self.exploration_decay,
            self._total_timesteps,
        )
        if self.n_envs > 1 and self.n_envs > self.target_update_interval:
            warnings.warn(
                "The number of environments used is greater than the boosting interval "
                f"({self.n_envs} > {self.target_update_interval}), "
                "therefore the residual will be merged after each call to env.step() "
                f"which corresponds to {self.n_envs} steps."
            )

    def _setup_target_cache(self) -> None:
        """Decide whether targets are cached (see ``cache_targets``) and attach the cache to the replay buffer."""
        self._use_target_cache = False
        cache_targets = self.cache_targets
        if self._trains_window and cache_targets:
            # the window's members keep training: Q^T is evaluated on every batch (True is refused by the checks)
            cache_targets = False
            if self.verbose >= 1:
                print("BDQN: cached targets off (cache_targets='auto'): trainable_members > 1, Q^T evaluated on every batch")
        cache = TargetCache.setup(
            cache_targets,
            self.replay_buffer,
            self._vec_normalize_env,
            self.q_net_target,
            self.device,
            self.verbose,
            previous=self.residual_target == "target_difference",
        )
        self._use_target_cache = cache is not None

    @property
    def _trains_window(self) -> bool:
        """Whether merged members train too (``trainable_members > 1``, or a loaded window not yet frozen)."""
        return self.trainable_members > 1 or len(self.policy.window) > 0

    @property
    def target_cache(self) -> TargetCache | None:
        """The cached target values of the replay buffer (``None`` where targets are not cached, see ``cache_targets``)."""
        if not (self.cache_targets and self._use_target_cache):
            return None
        return getattr(self.replay_buffer, "target_cache", None)

    def refresh_target_cache(self) -> None:
        """
        Compute the cached target values of the transitions stored since the last refresh, in one batched pass.
        Training does this by itself before a batch uses any of them; call it before reading the cache directly.
        """
        cache = self.target_cache
        if cache is not None:
            cache.refresh(self.replay_buffer, self.q_net_target, self.device)

    def _store_transition(self, replay_buffer: ReplayBuffer, *args: Any, **kwargs: Any) -> None:
        super()._store_transition(replay_buffer, *args, **kwargs)
        if self.check_finite:
            position = (replay_buffer.pos - 1) % replay_buffer.buffer_size
            check_stored_transition(replay_buffer, position, self.action_space, self.num_timesteps, self.n_members)  # type: ignore[arg-type]
        cache = self.target_cache
        if cache is not None:
            # The new position's values are computed in a batch with the others before they are used
            cache.stored()

    def _update_priorities(self, indices: np.ndarray, td_errors: th.Tensor | np.ndarray, gradient_step: int) -> None:
        """``update_priorities`` of the prioritized buffer; a non-finite TD error raises :class:`NonFiniteError`."""
        try:
            self.replay_buffer.update_priorities(indices, td_errors)  # type: ignore[union-attr]
        except ValueError as error:
            if not self.check_finite:
                raise
            raise non_finite_training_error(
                "TD error", self._n_updates + gradient_step, self.num_timesteps, self.n_members, self._huge_reward_hint()
            ) from error

    def _huge_reward_hint(self) -> str:
        """A huge reward in the replay buffer, the likely cause of a non-finite training value (``""`` if none)."""
        return huge_reward_hint(self.replay_buffer, self.num_timesteps, self.n_envs)

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target

    @property
    def boosting_stopped_at(self) -> int | None:
        """Step at which ``boosting_stop`` stopped boosting (``None`` while it goes on)."""
        return self._boosting.stopped_at

    @property
    def n_members(self) -> int:
        """Number of members held in the target ``Q^T`` (after a consolidation: 1 plus the members merged since)."""
        return self.policy.n_members

    @property
    def n_merges(self) -> int:
        """Number of merges made (boosting iterations): ``n_members`` unless ``consolidate_every`` consolidated them."""
        return self._boosting.n_merges(self.n_members)

    @property
    def n_consolidations(self) -> int:
        """Number of consolidations made (``consolidate_every``)."""
        return self._boosting.consolidations

    @property
    def last_fit(self) -> MemberFit | None:
        """
        The last measured fit of a residual to its regression target (``relative_fit_error``, ``residual_rms``; logged
        as ``train/relative_fit_error`` and ``train/residual_rms`` at every merge); ``None`` before the first.
        """
        return self._boosting.fit

    def _step_settings(self) -> StepSettings:
        cached = self.target_cache is not None
        return StepSettings(self.loss, self.double_q, self.max_grad_norm, self.check_finite, cached, self.residual_target)

    def _member_fit(self) -> MemberFit:
        """
        The residual's fit to its regression target on a fresh replay batch (:func:`member_fit`); NaN for both values
        when the replay buffer is empty (e.g. a loaded model without its buffer), which a fit-triggered merge reads as
        not fitted yet.
        """
        assert self.replay_buffer is not None
        if self.replay_buffer.size() == 0:
            return MemberFit(math.nan, math.nan)
        replay_data = draw_fit_batch(
            self.replay_buffer, self.batch_size, self.seed, self.num_timesteps, self._vec_normalize_env
        )
        cache = self.target_cache
        if cache is not None:
            replay_data = cache.fresh_batch(replay_data, self.replay_buffer, self.q_net_target, self.device)
        return member_fit(self.policy, replay_data, self.gamma, self._step_settings())

    def _current_exploration_rate(self) -> float:
        return self.exploration_schedule(self._current_progress_remaining)

    def _on_step(self) -> None:
        """
        Update the exploration rate and merge the residual into the target if needed.
        This method is called in ``collect_rollouts()`` after each step in the environment.
        """
        self._n_calls += 1
        # Account for multiple environments: each call to step() corresponds to n_envs transitions
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            self.merge()

        self.exploration_rate = self._current_exploration_rate()
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self._completed_timesteps = self.num_timesteps

    def merge(self) -> bool:
        """
        ``Q^T <- Q^T + nu * Q^R`` and start a fresh residual (and optimizer state), of the sizes ``residual_schedule``
        gives; with ``tau < 1``, ``Q^T <- Q^T + tau * Q^R`` and the residual goes on as ``(1 - tau) * Q^R``; with
        ``tau`` 0 nothing is merged. Called every ``target_update_interval`` environment steps; a residual without any
        gradient step is not merged, and none is once ``max_members`` is reached or ``boosting_stop`` has stopped
        boosting; with ``merge_trigger="fit"``, none until the residual fits its target (or ``merge_max_periods`` calls).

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
        refusal = boosting.refusal(
            self.n_merges, self.max_members, self.num_timesteps, self.boosting_stop, trigger, self._member_fit
        )
        if refusal is not None:
            if refusal != "untrained":
                self.logger.record(f"train/{refusal}", 1)
            if refusal == "merge_skipped" and boosting.fit is not None:
                self.logger.record("train/relative_fit_error", boosting.fit.relative_fit_error)
            return False
        check_residual_parameters(self.policy.residual, self.num_timesteps, self.n_members)
        fit = boosting.measure_fit(self._member_fit, self.num_timesteps)
        if not math.isnan(fit.residual_rms):
            self.logger.record("train/relative_fit_error", fit.relative_fit_error)
            self.logger.record("train/residual_rms", fit.residual_rms)
        start = time.perf_counter()
        cache = self.target_cache
        if cache is not None:
            # Q^T + nu * Q^R for every stored transition: only the new member's outputs are computed
            member, scale = self.q_net.residual_forward, self.policy.shrinkage * self.tau
            cache.add_member(self.replay_buffer, self.q_net_target, member, self.device, scale)
        self.policy.merge(self.trainable_members, self.tau)
        arch = self._boosting.merged(self.residual_schedule, self.policy.net_arch, self.n_merges)
        if arch is not None:
            self.policy.set_residual_arch(arch)
            self.logger.record("train/residual_width", sum(arch))
        if cache is not None:
            cache.merged(self.q_net_target)
        self.logger.record("train/merge_time_ms", 1000 * (time.perf_counter() - start))
        if self._boosting.consolidation_due(self.consolidate_every, self.n_members, self._keeps_last_member):
            self._consolidate()
        self.logger.record("train/n_members", self.n_members)
        return True

    @property
    def _keeps_last_member(self) -> bool:
        """Whether a consolidation keeps the last merged member (target differences need ``Q^T_{k-1}``)."""
        return self.residual_target == "target_difference"

    def _consolidate(self) -> None:
        """Distil ``Q^T`` into one network that replaces its members (``consolidate_every``); the cache follows."""
        start = time.perf_counter()
        n_members = self.n_members
        error = consolidate(
            self.policy,
            self.replay_buffer,
            self._vec_normalize_env,
            self.consolidation_arch,
            self.consolidation_steps,
            self.batch_size,
            self.lr_schedule(self._current_progress_remaining),
            self._keeps_last_member,
        )
        self._boosting.consolidated(n_members, self.n_members)
        cache = self.target_cache
        if cache is not None:
            # Q^T changed as a whole: every stored transition's values are computed again
            cache.sync(self.replay_buffer, self.q_net_target, self.device)
        self.logger.record("train/distillation_error", error)
        self.logger.record("train/n_consolidations", self.n_consolidations)
        self.logger.record("train/consolidation_time_ms", 1000 * (time.perf_counter() - start))

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if gradient_steps == 0:
            # collect only (SB3's learn does not call train then)
            return
        # Switch to train mode (this affects batch norm / dropout of the residual only)
        self.policy.set_training_mode(True)
        # Update learning rate according to schedule
        self._update_learning_rate(self.policy.optimizer)

        cache = self.target_cache
        if cache is not None:
            cache.sync(self.replay_buffer, self.q_net_target, self.device)
        prioritized = isinstance(self.replay_buffer, PrioritizedReplayBuffer)
        if prioritized:
            self.replay_buffer.update_beta(self._current_progress_remaining)  # type: ignore[union-attr]
        step = self._chain_step if self._trains_window else self._residual_step
        settings = self._step_settings()
        step.prepare(self.policy, settings, self.device, self.numpy_update)
        summary = TrainSummary()
        for gradient_step in range(gradient_steps):
            # Sample replay buffer
            replay_data: Any = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            if cache is not None:
                replay_data = cache.fresh_batch(replay_data, self.replay_buffer, self.q_net_target, self.device)
            # For n-step replay, discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            result = step(replay_data, discounts)
            if result.td_errors is not None:
                self._update_priorities(replay_data.indices, result.td_errors, gradient_step)
            summary.add(result)

        self._n_updates += gradient_steps
        self._boosting.trained(gradient_steps, summary.bellman_residual_sum)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if self.check_finite:
            summary.check_finite(self._n_updates - gradient_steps, self.num_timesteps, self.n_members, self._huge_reward_hint)
        loss, bellman_residual, q_value = summary.means
        self.logger.record("train/loss", loss)
        self.logger.record("train/bellman_residual", bellman_residual)
        self.logger.record("train/q_value", q_value)
        if prioritized:
            self.logger.record("train/per_beta", self.replay_buffer.beta)  # type: ignore[union-attr]
        self.logger.record("train/n_members", self.n_members)

    def _numpy_step(self) -> NumpyResidualUpdate | None:
        """The NumPy gradient step for the current residual and optimizer, or ``None`` if autograd trains it."""
        return self._residual_step.numpy_step(self.policy, self.loss, self.device, self.numpy_update)

    def save_replay_buffer(self, path: Any) -> None:
        """
        Save the replay buffer (with its cached target values, complete, and a prioritized buffer's sum tree) as a
        pickle file; a path is written atomically (:doc:`/reliability`).

        :param path: Path to the file where the replay buffer should be saved, or a writable file object
        """
        assert self.replay_buffer is not None, "The replay buffer is not defined"
        self.refresh_target_cache()
        save = super().save_replay_buffer
        atomic_write(path, "pkl", save)

    def load_replay_buffer(self, path: Any, truncate_last_traj: bool = True) -> None:
        """
        Load a replay buffer from a pickle file; its cached target values are recomputed if they do not belong to the
        current ensemble. A buffer of another environment or other settings is refused with a ``ValueError`` naming
        the setting, and the model keeps its buffer (:doc:`/reliability`).

        :param path: Path to the pickled replay buffer.
        :param truncate_last_traj: See SB3's ``OffPolicyAlgorithm.load_replay_buffer``
        """
        previous, previous_cached = self.replay_buffer, self._use_target_cache
        try:
            with readable_replay_buffer(path):
                super().load_replay_buffer(path, truncate_last_traj)
            check_loaded_replay_buffer(self.replay_buffer, path, self)
            self._setup_target_cache()
        except BaseException:
            self.replay_buffer, self._use_target_cache = previous, previous_cached
            raise

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Overrides the base_class predict function to include epsilon-greedy exploration.

        :param observation: the input observation
        :param state: The last states (can be None, used in recurrent policies)
        :param episode_start: The last masks (can be None, used in recurrent policies)
        :param deterministic: Whether or not to return deterministic actions.
        :return: the model's action and the next state
            (used in recurrent policies)
        :raises NonFiniteError: With ``check_finite``, for an observation holding a NaN or inf
        """
        if self.check_finite:
            check_finite_observation(observation)
        if not deterministic and np.random.rand() < self.exploration_rate:
            if self.policy.is_vectorized_observation(observation):
                if isinstance(observation, dict):
                    n_batch = observation[next(iter(observation.keys()))].shape[0]
                else:
                    n_batch = observation.shape[0]
                action = np.array([self.action_space.sample() for _ in range(n_batch)])
            else:
                action = np.array(self.action_space.sample())
        else:
            action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return action, state

    def learn(
        self: SelfBDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "BDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBDQN:
        budget = self.ensemble_memory_budget
        warn_memory_budget(
            total_timesteps,
            self.n_members,
            self.q_net_target.ensemble.member_nbytes,
            self.target_update_interval,
            self.max_members,
            budget if budget is not None else default_memory_budget(self.device),
            None if self.consolidate_every is None else self.consolidate_every + 1,
        )
        warn_no_merge(self, total_timesteps, reset_num_timesteps)
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if (reset_num_timesteps or self._last_obs is None) and isinstance(self.replay_buffer, IndexedSamplingMixin):
            # The environment is reset: the stored episodes do not go on
            self.replay_buffer.truncate_last_transitions()
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._completed_timesteps = self.num_timesteps
        set_schedule_total_timesteps(self.exploration_schedule, self._total_timesteps)
        return result

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        # A gym.Env gets the ObservationGuard below the DummyVecEnv that SB3 makes for it
        if isinstance(env, gym.Env) and not is_wrapped(env, ObservationGuard):
            env = ObservationGuard(env)
        return OffPolicyAlgorithm._wrap_env(env, verbose, monitor_wrapper)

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
            clear = observation_misfit(error, self._completed_timesteps + self.n_envs, self.n_members, self.observation_space)
            if clear is error:
                raise
            raise clear from error

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save all the attributes of the object and the model parameters in a zip-file; a path is written atomically.
        Saved by a callback during an environment step (e.g. ``CheckpointCallback``), the model is saved as it was
        after the previous step (:doc:`/reliability`).

        :param path: path to the file where the rl agent should be saved, or a writable file object
        :param exclude: name of parameters that should be excluded in addition to the default ones
        :param include: name of parameters that might be excluded but should be included anyway
        """
        num_timesteps = self.num_timesteps
        if num_timesteps == self._completed_timesteps + self.n_envs:
            # Between the step's num_timesteps += n_envs and the end of its _on_step: the state of the previous step
            self.num_timesteps = self._completed_timesteps
        save = super().save
        try:
            atomic_write(path, "zip", lambda file: save(file, exclude, include))
        finally:
            self.num_timesteps = num_timesteps

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfBDQN],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfBDQN:
        """
        Load the model from a zip-file (see SB3's ``BaseAlgorithm.load``), with clear errors for a file that is not a
        complete BDQN checkpoint: truncated or corrupted, saved by another algorithm, holding non-finite parameters
        (``check_finite``) or a counter, the exploration rate or another restored number out of its range
        (:func:`~sb3_bdqn.bdqn.loaded_state.check_loaded_state`).

        :param path: path to the file (or a file-like) where to load the agent from
        :param env: the new environment to run the loaded model on (can be None if you only need prediction from a
            trained model); it has priority over any saved environment
        :param device: Device on which the code should run.
        :param custom_objects: Dictionary of objects to replace upon loading (see SB3)
        :param print_system_info: Whether to print system info from the saved model and the current system info
        :param force_reset: Force call to ``reset()`` before training to avoid unexpected behavior
        :param kwargs: extra arguments to change the model when loading
        :return: new model instance with loaded parameters
        """
        with readable_checkpoint(path):
            model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        check_loaded_state(model, path)
        return model  # type: ignore[return-value]

    def set_parameters(
        self,
        load_path_or_dict: str | TensorDict,
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        """
        Load parameters from a given zip-file or a nested dictionary containing parameters for different modules
        (see SB3's ``BaseAlgorithm.set_parameters``); with ``check_finite``, non-finite parameters are refused.

        :param load_path_or_dict: Location of the saved data (path or file-like), or a nested dictionary
        :param exact_match: If True, the given parameters should include parameters for each module and each of their
            parameters, otherwise raises an Exception.
        :param device: Device on which the code should run.
        """
        super().set_parameters(load_path_or_dict, exact_match, device)
        if len(self.policy.window) and self.replay_buffer is not None:
            # a loaded window of trainable members: its Q^T is not cached
            self._setup_target_cache()
        if self.check_finite:
            check_loaded_parameters(self.policy)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "q_net",
            "q_net_target",
            "exploration_schedule",
            "_completed_timesteps",
            "_residual_step",
            "_chain_step",
            "_use_target_cache",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        return state_dicts, []
