"""
One gradient step of the residual ``Q^R`` behind one call (:class:`ResidualStep`): autograd with the policy's
optimizer, or the hand-written NumPy step (:mod:`sb3_bdqn.bdqn.numpy_update`) for small MLP residuals on the CPU.
Both fit ``Q^R(s, a)`` to the Bellman residual ``y = r + discount * (1 - done) * V^T(s') - Q^T(s, a)`` (or, with
``residual_target="target_difference"``, to the difference of consecutive Bellman targets, :func:`target_difference`)
and return the same :class:`StepResult`. :func:`member_fit` measures how well the residual fits its target on a fresh
replay batch (:func:`draw_fit_batch`): the relative fit error logged at every merge.
"""

import functools
import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, NamedTuple, Protocol, TypeAlias, TypeVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
from torch.nn import functional as F

from sb3_bdqn.common.indexed_buffers import IndexedReplayBufferSamples

from sb3_bdqn.bdqn.non_finite import check_training_values
from sb3_bdqn.bdqn.numpy_update import NumpyResidualUpdate, numpy_update_unsupported, scalar_mean, take_actions

if TYPE_CHECKING:  # the policy's module is above this one (it imports the networks, which the steps train)
    from sb3_bdqn.bdqn.policies import BoostedQPolicy

#: The regression losses of the residual (``loss``)
LOSSES = {"huber": F.smooth_l1_loss, "mse": F.mse_loss}
#: Q-values as PyTorch tensors or NumPy arrays (the regression targets are computed in either)
QValues = TypeVar("QValues", th.Tensor, np.ndarray)
#: A batch of the replay buffer: an indexed buffer's (this package's, with cached targets and importance weights where
#: the buffer gives them) or SB3's (a ``replay_buffer_class`` of SB3)
ReplaySamples: TypeAlias = IndexedReplayBufferSamples | ReplayBufferSamples | DictReplayBufferSamples


class ReplayBatch(Protocol):
    """The fields of a replay batch that the regression targets read (SB3's ``ReplayBufferSamples`` has them)."""

    @property
    def actions(self) -> th.Tensor: ...

    @property
    def rewards(self) -> th.Tensor: ...

    @property
    def dones(self) -> th.Tensor: ...


class CachedSamples(Protocol):
    """A batch with its cached target values (``StepSettings.cached``: an indexed buffer's, completed by the cache)."""

    @property
    def target_q(self) -> th.Tensor: ...

    @property
    def next_target_q(self) -> th.Tensor: ...


class WeightedSamples(Protocol):
    """A batch of a prioritized buffer: with the importance-sampling weights of its samples."""

    @property
    def weights(self) -> th.Tensor: ...


class StepResult(NamedTuple):
    """What one gradient step of the residual reports."""

    #: The loss of the batch
    loss: float
    #: The mean absolute Bellman residual of the batch
    bellman_residual: float
    #: The mean ``Q~(s, a)`` of the batch
    q_value: float
    #: The sum of the residual's outputs on the batch (``check_finite``; ``None`` otherwise)
    residual_sum: th.Tensor | float | None
    #: ``|Q~(s, a) - t(s, a)| = Q^R(s, a) - y`` of each sample, before the step (a prioritized batch; ``None`` otherwise)
    td_errors: th.Tensor | np.ndarray | None


class TrainSummary:
    """
    The results of the gradient steps of one ``train`` call: their means for the logs, the sum of their Bellman
    residuals for the boosting counters, and the check that they are finite (``check_finite``).
    """

    def __init__(self) -> None:
        #: ``(loss, mean |Bellman residual|, mean Q~(s, a))`` of each gradient step
        self.stats: list[tuple[float, float, float]] = []
        #: The sum of the residual's outputs on each batch (``check_finite``)
        self.residual_sums: list[th.Tensor | float] = []

    def add(self, result: StepResult) -> None:
        """Count one gradient step."""
        if result.residual_sum is not None:
            self.residual_sums.append(result.residual_sum)
        self.stats.append(result[:3])

    @property
    def bellman_residual_sum(self) -> float:
        """The mean absolute Bellman residual of each gradient step, summed over the steps."""
        return float(sum(step[1] for step in self.stats))

    @functools.cached_property
    def means(self) -> tuple[float, float, float]:
        """The mean loss, mean absolute Bellman residual and mean ``Q~(s, a)`` over the gradient steps (after the last)."""
        if len(self.stats) == 1:
            return self.stats[0]
        loss, bellman_residual, q_value = np.mean(self.stats, axis=0).tolist()
        return loss, bellman_residual, q_value

    def record(self, logger: Logger) -> None:
        """Log the means: ``train/loss``, ``train/bellman_residual`` and ``train/q_value``."""
        loss, bellman_residual, q_value = self.means
        logger.record("train/loss", loss)
        logger.record("train/bellman_residual", bellman_residual)
        logger.record("train/q_value", q_value)

    def check_finite(self, first_update: int, step: int, n_members: int, hint: Callable[[], str] | None = None) -> None:
        """
        :param first_update: Number of gradient steps before the first of this call (counted over the whole run)
        :param step: The environment step
        :param n_members: The number of merged members
        :param hint: What else is known of the cause (called only for the error)
        :raises NonFiniteError: Naming the first gradient step with a non-finite value
            (:func:`~sb3_bdqn.bdqn.non_finite.check_training_values`)
        """
        loss, bellman_residual, q_value = self.means
        check_training_values(
            self.stats, self.residual_sums, loss + bellman_residual + q_value, first_update, step, n_members, hint
        )


class StepSettings(NamedTuple):
    """The model's options that a gradient step uses."""

    loss: str
    double_q: bool
    max_grad_norm: float | None
    check_finite: bool
    #: Whether the batches carry cached target values (``target_q``, ``next_target_q``)
    cached: bool
    #: What the residual fits: ``"bellman"`` or ``"target_difference"`` (BDQN's ``residual_target``)
    residual_target: str = "bellman"


def clip_grad_norm(parameters: Iterable[th.Tensor], max_norm: float) -> th.Tensor:
    """
    Scale gradients so that their joint norm is at most ``max_norm``: the result of ``th.nn.utils.clip_grad_norm_``,
    at a fraction of its cost for small networks (one concatenated norm; on the CPU, no multiplication when the
    norm is within bounds).

    :param parameters: Parameters whose ``.grad`` to clip
    :param max_norm: Maximum norm
    :return: The total norm before clipping
    """
    grads = [param.grad for param in parameters if param.grad is not None]
    if not grads:
        return th.tensor(0.0)
    total_norm: th.Tensor = th.linalg.vector_norm(th.cat([grad.reshape(-1) for grad in grads]))
    if total_norm.device.type == "cpu":
        if total_norm > max_norm:
            scale = max_norm / (float(total_norm) + 1e-6)
            for grad in grads:
                grad.mul_(scale)
    else:
        # no host synchronisation on accelerators
        scale_tensor = th.clamp(max_norm / (total_norm + 1e-6), max=1.0)
        for grad in grads:
            grad.mul_(scale_tensor)
    return total_norm


def regression_loss(
    loss_fn: Callable[..., th.Tensor], q_values: th.Tensor, targets: th.Tensor, weights: th.Tensor | None
) -> th.Tensor:
    """
    :param loss_fn: One of :data:`LOSSES`
    :param q_values: ``Q(s, a)`` of the network that is fitted ``[batch, 1]``
    :param targets: Its regression targets ``[batch, 1]``
    :param weights: The importance-sampling weights of a prioritized batch ``[batch, 1]`` (``None``: unweighted)
    :return: The loss of the batch: the mean of each sample's loss, weighted by its importance-sampling weight
    """
    if weights is not None:
        return (weights * loss_fn(q_values, targets, reduction="none")).mean()
    return loss_fn(q_values, targets)


def optimizer_step(
    loss: th.Tensor, params: list[th.nn.Parameter], max_grad_norm: float | None, optimizer: th.optim.Optimizer
) -> None:
    """
    One step of ``optimizer`` on ``loss``: the gradients of ``params`` set to ``None`` (``zero_grad(set_to_none=True)``
    without the optimizer's hooks), backpropagation, clipping to ``max_grad_norm`` (:func:`clip_grad_norm`, ``None``:
    no clipping).
    """
    for param in params:
        param.grad = None
    loss.backward()  # type: ignore[no-untyped-call]  # torch leaves Tensor.backward unannotated
    if max_grad_norm is not None:
        clip_grad_norm(params, max_grad_norm)
    optimizer.step()


def batch_td_errors(errors: th.Tensor) -> th.Tensor | np.ndarray:
    """The TD errors of a prioritized batch, for the buffer: NumPy on the CPU (its cheapest input, no conversion)."""
    return errors.numpy() if errors.device.type == "cpu" else errors


def _values_at(values: QValues, chooser: QValues) -> QValues:
    """``values(s', argmax_a' chooser(s', a'))`` ``[batch, 1]``, in PyTorch or NumPy as the values are."""
    if isinstance(values, np.ndarray):
        return take_actions(values, chooser.argmax(axis=1)[:, None])
    return values.gather(1, chooser.argmax(dim=1, keepdim=True))


def _max_values(values: QValues) -> QValues:
    """``max_a' values(s', a')`` ``[batch, 1]``, in PyTorch or NumPy as the values are."""
    if isinstance(values, np.ndarray):
        return cast(np.ndarray, values.max(axis=1, keepdims=True))
    return values.max(dim=1, keepdim=True)[0]


def _numpy_discount(discounts: th.Tensor | float) -> np.ndarray | np.float32:
    return discounts.numpy() if isinstance(discounts, th.Tensor) else np.float32(discounts)


def next_state_values(next_target_values: QValues, next_residual_values: QValues | None, double_q: bool) -> QValues:
    """
    :param next_target_values: ``Q^T(s', .)`` ``[batch, n_actions]`` (a tensor or a NumPy array)
    :param next_residual_values: ``Q^R(s', .)`` ``[batch, n_actions]``, needed with ``double_q``
    :param double_q: Double BDQN: the next action is chosen by ``Q~`` and evaluated by ``Q^T``
    :return: ``V^T(s') = max_a' Q^T(s', a')``, or ``Q^T(s', argmax_a' Q~(s', a'))`` with ``double_q`` ``[batch, 1]``
    """
    if double_q:
        assert next_residual_values is not None, "double_q needs Q^R(s', .)"
        # Choose with Q~ = Q^T + Q^R, evaluate with Q^T
        return _values_at(next_target_values, next_target_values + next_residual_values)
    return _max_values(next_target_values)


def bellman_residual(
    replay_data: ReplayBatch,
    target_values: QValues,
    next_target_values: QValues,
    next_residual_values: QValues | None,
    discounts: th.Tensor | float,
    double_q: bool,
) -> tuple[QValues, QValues]:
    """
    The regression target of the residual (Algorithm 2, line 9), with SB3's done / timeout semantics
    (``dones`` is 0 for a time-limit truncation, which therefore bootstraps). On NumPy arrays of Q-values
    (``replay_data`` holding CPU tensors) the same formula in NumPy, the same float32 results, at a fraction of
    PyTorch's per-operation cost.

    :param replay_data: A batch from the replay buffer (``actions``, ``rewards``, ``dones`` are used)
    :param target_values: ``Q^T(s, .)`` ``[batch, n_actions]``
    :param next_target_values: ``Q^T(s', .)`` ``[batch, n_actions]``
    :param next_residual_values: ``Q^R(s', .)`` ``[batch, n_actions]``, needed with ``double_q``
    :param discounts: ``gamma`` or, for n-step returns, the per-sample discount ``[batch, 1]``
    :param double_q: Double BDQN: the next action is chosen by ``Q~`` and evaluated by ``Q^T``
    :return: ``Q^T(s, a)`` and the Bellman residual ``y = r + discount * (1 - done) * V^T(s') - Q^T(s, a)``,
        both ``[batch, 1]``, where ``V^T(s')`` is :func:`next_state_values`
    """
    next_q = next_state_values(next_target_values, next_residual_values, double_q)
    if isinstance(target_values, np.ndarray):
        target_q = take_actions(target_values, replay_data.actions.numpy().astype(np.int64, copy=False))
        discount = _numpy_discount(discounts)
        return target_q, replay_data.rewards.numpy() + (1 - replay_data.dones.numpy()) * discount * next_q - target_q
    target_q = target_values.gather(1, replay_data.actions.long())
    return target_q, replay_data.rewards + (1 - replay_data.dones) * discounts * next_q - target_q


def target_difference(
    replay_data: ReplayBatch,
    next_target_values: QValues,
    previous_next_values: QValues | None,
    next_residual_values: QValues | None,
    discounts: th.Tensor | float,
    double_q: bool,
    first: bool,
) -> QValues:
    """
    The regression target of ``residual_target="target_difference"`` (Boosted FQI, Tosatto et al. 2017, as MushroomRL's
    ``BoostedFQI`` computes it): member ``k`` fits ``y_k - y_{k-1}``, the difference of consecutive Bellman targets
    ``y_k = r + discount * (1 - done) * V^T_k(s')``, where ``Q^T_k`` is the sum of the ``k`` members merged before it.
    The first member fits ``y_0 = r`` (``Q^T_0 = 0``, ``y_{-1} = 0``); later ones
    ``discount * (1 - done) * (V^T_k(s') - V^T_{k-1}(s'))``, the reward cancelling. With ``double_q``, ``V^T_k(s')`` is
    ``Q^T_k(s', argmax Q~(s', .))`` and ``y_{k-1}`` is the previous member's double target at its merge:
    ``Q^T_{k-1}(s', argmax Q^T_k(s', .))``, ``Q^T_k`` being what ``Q~`` was then. On NumPy arrays of Q-values
    (``replay_data`` holding CPU tensors) the same float32 arithmetic in NumPy, returning an array.

    :param replay_data: A batch from the replay buffer (``rewards``, ``dones`` are used)
    :param next_target_values: ``Q^T_k(s', .)`` ``[batch, n_actions]``
    :param previous_next_values: ``Q^T_{k-1}(s', .)`` ``[batch, n_actions]`` (unused for the first member)
    :param next_residual_values: ``Q^R(s', .)`` ``[batch, n_actions]``, needed with ``double_q``
    :param discounts: ``gamma`` or, for n-step returns, the per-sample discount ``[batch, 1]``
    :param double_q: Double BDQN
    :param first: Whether no member is merged yet (``k = 0``)
    :return: The target ``[batch, 1]``
    """
    if first:
        return replay_data.rewards.numpy() if isinstance(next_target_values, np.ndarray) else replay_data.rewards
    assert previous_next_values is not None, "target differences need Q^T_{k-1}(s', .)"
    next_q = next_state_values(next_target_values, next_residual_values, double_q)
    previous_q = _values_at(previous_next_values, next_target_values) if double_q else _max_values(previous_next_values)
    if isinstance(next_target_values, np.ndarray):
        return cast(np.ndarray, (1 - replay_data.dones.numpy()) * _numpy_discount(discounts) * (next_q - previous_q))
    return (1 - replay_data.dones) * discounts * (next_q - previous_q)


class MemberFit(NamedTuple):
    """How well a residual fits its regression target ``t`` on a batch (logged at every merge)."""

    #: ``mean((t - Q^R(s, a))^2) / mean(t^2)``: 0 for a perfect fit, 1 for no better than a zero member (``0 / 0``
    #: counts as 1)
    relative_fit_error: float
    #: ``sqrt(mean(t^2))``: the size of the target
    residual_rms: float


def fit_of(residual_q: np.ndarray, target: np.ndarray) -> MemberFit:
    """
    :param residual_q: ``Q^R(s, a)`` ``[batch, 1]``
    :param target: The regression target ``[batch, 1]``
    :return: The fit (computed in float64)
    """
    target64 = np.asarray(target, dtype=np.float64)
    square_target = float(np.mean(np.square(target64)))
    square_error = float(np.mean(np.square(target64 - np.asarray(residual_q, dtype=np.float64))))
    if square_target > 0:
        relative = square_error / square_target
    else:
        relative = 1.0 if square_error == 0 else math.inf
    return MemberFit(relative, math.sqrt(square_target))


def draw_fit_batch(
    buffer: ReplayBuffer, batch_size: int, seed: int | None, step: int, env: VecNormalize | None = None
) -> ReplaySamples:
    """
    A fresh replay batch for :func:`member_fit`, drawn by the buffer's own ``sample`` from NumPy's global generator
    seeded by ``(seed, step)`` for the draw; the generator's state is restored afterwards, so training draws the same
    batches as without the measurement.

    :param buffer: The replay buffer
    :param batch_size: The batch size
    :param seed: The model's seed (``None``: 0)
    :param step: The environment step
    :param env: The model's ``VecNormalize`` wrapper, if any
    :return: The batch
    """
    state = np.random.get_state()
    try:
        np.random.seed(int(np.random.SeedSequence([0 if seed is None else int(seed), int(step)]).generate_state(1)[0]))
        return buffer.sample(batch_size, env=env)
    finally:
        np.random.set_state(state)


def _previous_next_values(
    policy: "BoostedQPolicy", replay_data: ReplaySamples, next_features: th.Tensor | None, next_target_values: th.Tensor
) -> th.Tensor:
    """``Q^T_{k-1}(s', .)``: cached, or computed from ``Q^T_k(s', .)`` and the last member."""
    cached: th.Tensor | None = getattr(replay_data, "previous_next_target_q", None)
    if cached is not None:
        return cached
    assert next_features is not None, "cached targets without Q^T_{k-1}(s', .)"
    previous: th.Tensor = policy.q_net_target.previous_values(next_features, next_target_values)
    return previous


@th.no_grad()
def member_fit(policy: "BoostedQPolicy", replay_data: ReplaySamples, gamma: float, settings: StepSettings) -> MemberFit:
    """
    The residual's fit (:class:`MemberFit`) to its regression target (the Bellman residual or the target difference,
    as the gradient steps compute it) on a batch.

    :param policy: The :class:`~sb3_bdqn.bdqn.policies.BoostedQPolicy`
    :param replay_data: The batch (e.g. :func:`draw_fit_batch`, with cached targets if ``settings.cached``)
    :param gamma: The discount factor (for a batch without n-step discounts)
    :param settings: The model's options
    """
    q_net = policy.q_net
    batch_size = len(replay_data.actions)
    discounts = replay_data.discounts if replay_data.discounts is not None else gamma
    features = q_net.features(replay_data.observations)
    next_features = q_net.features(replay_data.next_observations)
    residual_values, next_residual_values = q_net.residual(th.cat([features, next_features])).split(batch_size)
    target = policy.q_net_target
    if settings.cached:
        cached = cast(CachedSamples, replay_data)
        target_values, next_target_values = cached.target_q, cached.next_target_q
    else:
        target_values, next_target_values = target.ensemble(th.cat([features, next_features])).split(batch_size)
    # Q^T: the frozen members and a corrective window's (the residual's target, y_K of the chain)
    target_values, next_target_values = (
        target.with_window(features, target_values),
        target.with_window(next_features, next_target_values),
    )
    _, y = bellman_residual(replay_data, target_values, next_target_values, next_residual_values, discounts, settings.double_q)
    if settings.residual_target == "target_difference":
        first = policy.n_members == 0
        previous = None if first else _previous_next_values(policy, replay_data, next_features, next_target_values)
        y = target_difference(
            replay_data, next_target_values, previous, next_residual_values, discounts, settings.double_q, first
        )
    residual_q = residual_values.gather(1, replay_data.actions.long())
    return fit_of(residual_q.cpu().numpy(), y.cpu().numpy())


class ResidualStep:
    """
    The gradient step of the residual: :meth:`prepare` (once per ``train`` call) chooses the NumPy step when it can
    train the policy's residual and optimizer (decided once per residual and optimizer), autograd otherwise; a call
    then takes one step on a batch.
    """

    def __init__(self) -> None:
        self._numpy_step: NumpyResidualUpdate | None = None
        self._refused: tuple[int, int, str] | None = None
        self._policy: BoostedQPolicy | None = None
        self._settings: StepSettings | None = None
        self._chosen: NumpyResidualUpdate | None = None
        self._residual_params: list[th.nn.Parameter] = []

    def numpy_step(self, policy: "BoostedQPolicy", loss: str, device: th.device, enabled: bool) -> NumpyResidualUpdate | None:
        """
        The NumPy gradient step for the policy's current residual and optimizer, or ``None`` if autograd trains it.

        :param policy: The :class:`~sb3_bdqn.bdqn.policies.BoostedQPolicy`
        :param loss: The loss (``"huber"`` or ``"mse"``)
        :param device: The model's device
        :param enabled: ``numpy_update``
        """
        if not enabled:
            return None
        residual, optimizer = policy.residual, policy.optimizer
        numpy_step = self._numpy_step
        if numpy_step is not None and numpy_step.matches(residual, optimizer) and numpy_step.loss == loss:
            return numpy_step
        self._numpy_step = None
        if not policy.q_net.features_are_obs:
            return None
        # Decided once per residual and optimizer (a loaded policy brings new ones)
        key = (id(residual), id(optimizer), loss)
        if self._refused == key:
            return None
        if numpy_update_unsupported(residual, optimizer, device) is not None:
            self._refused = key
            return None
        self._numpy_step = NumpyResidualUpdate(residual, optimizer, loss)
        return self._numpy_step

    def prepare(self, policy: "BoostedQPolicy", settings: StepSettings, device: th.device, numpy_update: bool) -> None:
        """
        Choose the step for the coming batches.

        :param policy: The :class:`~sb3_bdqn.bdqn.policies.BoostedQPolicy`
        :param settings: The model's options
        :param device: The model's device
        :param numpy_update: Whether the NumPy step may be used
        """
        self._policy, self._settings = policy, settings
        self._chosen = self.numpy_step(policy, settings.loss, device, numpy_update)
        self._residual_params = list(policy.residual.parameters()) if self._chosen is None else []

    def __call__(self, replay_data: ReplaySamples, discounts: th.Tensor | float) -> StepResult:
        """
        One gradient step of the residual on a batch.

        :param replay_data: The batch
        :param discounts: ``gamma`` or, for n-step returns, the per-sample discount ``[batch, 1]``
        """
        assert self._settings is not None, "prepare() first"
        policy = cast("BoostedQPolicy", self._policy)  # set with the settings by prepare()
        if self._chosen is not None:
            return _numpy_gradient_step(self._chosen, policy, replay_data, discounts, self._settings)
        return _autograd_gradient_step(policy, replay_data, discounts, self._residual_params, self._settings)


def _autograd_gradient_step(
    policy: "BoostedQPolicy",
    replay_data: ReplaySamples,
    discounts: th.Tensor | float,
    residual_params: list[th.nn.Parameter],
    settings: StepSettings,
) -> StepResult:
    """One gradient step of the residual with autograd and the policy's optimizer."""
    q_net, residual = policy.q_net, policy.residual
    batch_size = len(replay_data.actions)
    prioritized = getattr(replay_data, "weights", None) is not None
    loss_fn = LOSSES[settings.loss]

    features = q_net.features(replay_data.observations)
    if settings.double_q:
        # Q^R(s, .) and Q^R(s', .) in one pass; only the first half gets gradients
        next_features = q_net.features(replay_data.next_observations)
        residual_values, next_residual_values = residual(th.cat([features, next_features])).split(batch_size)
        next_residual_values = next_residual_values.detach()
    else:
        residual_values, next_residual_values = residual(features), None
    with th.no_grad():
        if settings.cached:
            cached = cast(CachedSamples, replay_data)
            target_values, next_target_values = cached.target_q, cached.next_target_q
        else:
            # Q^T(s, .) and Q^T(s', .) in one fused pass
            next_features = q_net.features(replay_data.next_observations)
            target_values, next_target_values = policy.q_net_target.ensemble(th.cat([features, next_features])).split(
                batch_size
            )
        differences = settings.residual_target == "target_difference"
        first = policy.n_members == 0
        previous = None
        if differences and not first:
            previous = _previous_next_values(
                policy, replay_data, None if settings.cached else next_features, next_target_values
            )
        if target_values.device.type == "cpu":
            # The same arithmetic in NumPy, on the same memory: a fraction of PyTorch's per-operation cost
            target_q_array, residual_array = bellman_residual(
                replay_data,
                target_values.numpy(),
                next_target_values.numpy(),
                None if next_residual_values is None else next_residual_values.numpy(),
                discounts,
                settings.double_q,
            )
            target_q, y = th.from_numpy(target_q_array), th.from_numpy(residual_array)
            if differences:
                difference = target_difference(
                    replay_data,
                    next_target_values.numpy(),
                    None if previous is None else previous.numpy(),
                    None if next_residual_values is None else next_residual_values.numpy(),
                    discounts,
                    settings.double_q,
                    first,
                )
                bellman, y = y, th.from_numpy(difference)
        else:
            target_q, y = bellman_residual(
                replay_data, target_values, next_target_values, next_residual_values, discounts, settings.double_q
            )
            if differences:
                bellman, y = (
                    y,
                    target_difference(
                        replay_data, next_target_values, previous, next_residual_values, discounts, settings.double_q, first
                    ),
                )
        if not differences:
            bellman = y

    residual_q = residual_values.gather(1, replay_data.actions.long())
    loss = regression_loss(loss_fn, residual_q, y, cast(WeightedSamples, replay_data).weights if prioritized else None)
    optimizer_step(loss, residual_params, settings.max_grad_norm, policy.optimizer)

    with th.no_grad():
        residual_sum = residual_values.detach().sum() if settings.check_finite else None
        # |Q~(s, a) - t(s, a)| = |Q^R(s, a) - y| of this batch (thesis section 4.2.7)
        td_errors = batch_td_errors(residual_q - y) if prioritized else None
        return StepResult(
            loss.item(), bellman.abs().mean().item(), (target_q + residual_q).mean().item(), residual_sum, td_errors
        )


def _numpy_gradient_step(
    numpy_step: NumpyResidualUpdate,
    policy: "BoostedQPolicy",
    replay_data: ReplaySamples,
    discounts: th.Tensor | float,
    settings: StepSettings,
) -> StepResult:
    """
    One gradient step by :class:`~sb3_bdqn.bdqn.numpy_update.NumpyResidualUpdate`: the autograd step (same targets,
    loss, clipping and result) without autograd.
    """
    batch_size = len(replay_data.actions)
    # vector observations (the NumPy step trains an MLP on them): tensors
    obs, next_obs = cast(th.Tensor, replay_data.observations), cast(th.Tensor, replay_data.next_observations)
    observations = obs.float().numpy()
    if settings.double_q:
        # Q^R(s, .) and Q^R(s', .) in one pass
        activations = numpy_step.forward(np.concatenate([observations, next_obs.float().numpy()]))
        next_residual_values = activations[-1][batch_size:]
    else:
        activations, next_residual_values = numpy_step.forward(observations), None
    if settings.cached:
        cached = cast(CachedSamples, replay_data)
        target_values, next_target_values = cached.target_q.numpy(), cached.next_target_q.numpy()
    else:
        with th.no_grad():
            # Q^T(s, .) and Q^T(s', .) in one fused pass
            all_values = policy.q_net_target.ensemble(th.cat([obs.float(), next_obs.float()])).numpy()
        target_values, next_target_values = all_values[:batch_size], all_values[batch_size:]
    target_q, y = bellman_residual(
        replay_data, target_values, next_target_values, next_residual_values, discounts, settings.double_q
    )
    bellman = y
    if settings.residual_target == "target_difference":
        first = policy.n_members == 0
        previous = None
        if not first:
            with th.no_grad():
                next_features = None if settings.cached else next_obs.float()
                previous = _previous_next_values(policy, replay_data, next_features, th.from_numpy(next_target_values)).numpy()
        y = target_difference(
            replay_data, next_target_values, previous, next_residual_values, discounts, settings.double_q, first
        )
    residual_values = activations[-1][:batch_size]
    actions = replay_data.actions.numpy().astype(np.int64, copy=False)
    residual_q = take_actions(residual_values, actions)
    residual_sum = float(np.add.reduce(residual_values, axis=None)) if settings.check_finite else None
    prioritized = getattr(replay_data, "weights", None) is not None
    loss, td_errors = numpy_step.step(
        activations,
        actions,
        y,
        cast(WeightedSamples, replay_data).weights.numpy() if prioritized else None,
        settings.max_grad_norm,
    )
    residual_q += target_q
    return StepResult(
        loss, scalar_mean(np.abs(bellman)), scalar_mean(residual_q), residual_sum, td_errors if prioritized else None
    )
