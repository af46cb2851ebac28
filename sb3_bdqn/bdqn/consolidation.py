"""
Consolidation (``BDQN(consolidate_every=N)``): every ``N`` merges, the target ``Q^T`` is distilled into one network,
which then replaces the members it sums up, so the number of members held, the ensemble's memory and the cost of
acting stay bounded.

The distillation is policy distillation's regression of all action values at once (Rusu et al., *Policy
Distillation*, ICLR 2016, its MSE variant): ``consolidation_steps`` gradient steps of the mean squared error between
the network's ``Q(s, .)`` and ``Q^T(s, .)`` on batches of states drawn uniformly from the replay buffer, with the
policy's optimizer class (a fresh optimizer, not saved: a consolidation is complete within one merge). The network
starts as a copy of the first member of ``Q^T`` (after the first consolidation: the previous distilled network), or
from PyTorch's initialisation where ``consolidation_arch`` gives it other hidden sizes. Its error is measured after
the distillation on fresh replay states, relative to the size of ``Q^T``:
``mean((Q_distilled - Q^T)^2) / mean((Q^T)^2)`` (:func:`distillation_error`).
"""

import math
import time
from collections.abc import Callable
from typing import NamedTuple, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from sb3_bdqn.bdqn.boosting import Boosting
from sb3_bdqn.bdqn.ensemble import FusedEnsemble, member_mlp
from sb3_bdqn.bdqn.member_ensemble import FusedMemberEnsemble
from sb3_bdqn.bdqn.policies import BoostedQPolicy
from sb3_bdqn.bdqn.target_cache import TargetCache, observation_chunk_rows

#: Replay states on which the distillation error is measured (drawn afresh after the distillation)
DISTILLATION_ERROR_STATES = 1024


def replay_states(
    buffer: ReplayBuffer, n_states: int, vec_normalize_env: VecNormalize | None, device: th.device
) -> PyTorchObs:
    """
    Stored observations drawn uniformly over positions and environments (NumPy's global generator, as SB3's
    ``sample``), normalized as SB3's samples are.

    :param buffer: The replay buffer (SB3's layout, ``observations[position, env]``)
    :param n_states: How many
    :param vec_normalize_env: The model's ``VecNormalize`` wrapper, if any
    :param device: Where the tensor goes
    :return: The observations, a tensor or (``Dict`` spaces) a dict of tensors
    """
    positions = np.random.randint(0, buffer.size(), size=n_states)
    envs = np.random.randint(0, buffer.n_envs, size=n_states)
    stored = buffer.observations
    if isinstance(stored, dict):
        picked: np.ndarray | dict[str, np.ndarray] = {key: value[positions, envs] for key, value in stored.items()}
    else:
        picked = stored[positions, envs]
    return obs_as_tensor(buffer._normalize_obs(picked, vec_normalize_env), device)


def initial_network(
    ensemble: FusedEnsemble | FusedMemberEnsemble, arch: list[int] | None, activation_fn: type[nn.Module]
) -> nn.Module:
    """
    The network that the distillation starts from: a trainable copy of the first member of ``Q^T`` if it has the
    wanted hidden sizes, otherwise (another ``consolidation_arch``) a fresh MLP.

    :param ensemble: The ensemble of ``Q^T`` (at least one member)
    :param arch: Hidden sizes of the distilled network (``None``: those of the first member)
    :param activation_fn: Activation of a fresh MLP
    """
    if isinstance(ensemble, FusedEnsemble) and arch is not None and ensemble.member_widths[0] != list(arch):
        reference = ensemble.output_bias
        mlp = member_mlp(ensemble.input_dim, ensemble.n_outputs, list(arch), activation_fn, ensemble.layer_norm)
        return mlp.to(device=reference.device, dtype=reference.dtype)
    first: nn.Module = ensemble.member(0)
    return first.requires_grad_(True).train()


def distil(
    network: nn.Module,
    features: Callable[[PyTorchObs], th.Tensor],
    target: Callable[[th.Tensor], th.Tensor],
    sample: Callable[[int], PyTorchObs],
    steps: int,
    batch_size: int,
    optimizer: th.optim.Optimizer,
    chunk_steps: int = 1,
) -> None:
    """
    Regress ``network(features(s))`` on ``target(features(s))`` (all actions at once, mean squared error). The
    states of ``chunk_steps`` gradient steps are drawn, and their targets computed, in one pass.

    :param network: The network to train (in place)
    :param features: Observations to the members' input
    :param target: ``Q^T`` on the members' input
    :param sample: ``n`` replay observations
    :param steps: Gradient steps
    :param batch_size: States per gradient step
    :param optimizer: Over ``network``'s parameters
    :param chunk_steps: Gradient steps per pass
    """
    for first in range(0, steps, chunk_steps):
        n_steps = min(chunk_steps, steps - first)
        with th.no_grad():
            inputs = features(sample(n_steps * batch_size))
            values = target(inputs)
        # torch leaves Tensor.split and Tensor.backward unannotated
        with th.enable_grad():  # also where the caller turned gradients off
            for batch, batch_values in zip(inputs.split(batch_size), values.split(batch_size), strict=True):  # type: ignore[no-untyped-call]
                loss = F.mse_loss(network(batch), batch_values)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[no-untyped-call]
                optimizer.step()


@th.no_grad()
def distillation_error(network: nn.Module, inputs: th.Tensor, target: Callable[[th.Tensor], th.Tensor]) -> float:
    """
    ``mean((network - Q^T)^2) / mean((Q^T)^2)`` over the inputs and all actions (0 for two zero functions, inf for a
    non-zero network fitted to a zero ``Q^T``).

    :param network: The distilled network
    :param inputs: The members' input ``[batch, ...]``
    :param target: ``Q^T`` on the members' input
    """
    values = target(inputs)
    error = float((network(inputs) - values).pow(2).mean())
    size = float(values.pow(2).mean())
    if size > 0:
        return error / size
    return 0.0 if error == 0 else math.inf


def consolidate(
    policy: BoostedQPolicy,
    buffer: ReplayBuffer,
    vec_normalize_env: VecNormalize | None,
    arch: list[int] | None,
    steps: int,
    batch_size: int,
    learning_rate: float,
    keep_last: bool = False,
) -> float:
    """
    Distil the policy's ``Q^T`` into one network on replay states and make it the only member; with ``keep_last``,
    distil ``Q^T`` without its last member (``Q^T_{k-1}``, which target differences need) and keep that member
    beside the distilled network.

    :param policy: The model's policy (:class:`~sb3_bdqn.BoostedQPolicy`; ``Q^T`` has at least one member)
    :param buffer: The replay buffer the states come from
    :param vec_normalize_env: The model's ``VecNormalize`` wrapper, if any
    :param arch: ``consolidation_arch``
    :param steps: ``consolidation_steps``
    :param batch_size: States per gradient step
    :param learning_rate: The learning rate of the distillation
    :param keep_last: Keep the last merged member (a :class:`~sb3_bdqn.bdqn.ensemble.FusedEnsemble` of at least two)
    :return: The distillation error (:func:`distillation_error`) on :data:`DISTILLATION_ERROR_STATES` fresh states
    :raises ValueError: If the distilled network has a non-finite parameter (``Q^T`` is then left as it was)
    """
    q_net = policy.q_net
    # members of their own (check_consolidation_policy refuses the ensemble of a shared extractor)
    ensemble = cast(FusedEnsemble | FusedMemberEnsemble, policy.q_net_target.ensemble)
    network = initial_network(ensemble, arch, policy.activation_fn)
    kept = [ensemble.member(-1)] if keep_last else []

    def target(features: th.Tensor) -> th.Tensor:
        values: th.Tensor = ensemble(features)
        # keep_last: target differences, which need MLP members (fused)
        return values - cast(FusedEnsemble, ensemble).member_output(features, -1) if keep_last else values

    optimizer = policy.optimizer_class(network.parameters(), lr=learning_rate, **policy._optimizer_kwargs())  # type: ignore[call-arg]

    def sample(n_states: int) -> PyTorchObs:
        return replay_states(buffer, n_states, vec_normalize_env, policy.device)

    # as many states per pass as the target cache's passes over stored observations take
    chunk_steps = max(1, observation_chunk_rows(buffer.observation_space) // batch_size)
    distil(network, q_net.features, target, sample, steps, batch_size, optimizer, chunk_steps)
    network.eval()
    error = distillation_error(network, q_net.features(sample(DISTILLATION_ERROR_STATES)), target)
    if not all(bool(th.isfinite(param).all()) for param in network.parameters()):
        raise ValueError(
            f"BDQN: the network distilled from the {ensemble.n_members} members of Q^T (consolidate_every) has "
            "non-finite parameters (NaN or inf); Q^T is kept: lower the learning rate or consolidation_steps"
        )
    ensemble.reset_to([network, *kept])
    return error


class Distillation(NamedTuple):
    """The settings of one consolidation (the model's options and the current learning rate)."""

    #: ``consolidation_arch``
    arch: list[int] | None
    #: ``consolidation_steps``
    steps: int
    #: States per gradient step (the model's ``batch_size``)
    batch_size: int
    #: The learning rate of the distillation (the model's current one)
    learning_rate: float
    #: Whether the last merged member is kept beside the distilled one (``residual_target="target_difference"``)
    keep_last: bool


def consolidate_target(
    policy: BoostedQPolicy,
    buffer: ReplayBuffer | None,
    vec_normalize_env: VecNormalize | None,
    settings: Distillation,
    boosting: Boosting,
    cache: TargetCache | None,
    logger: Logger,
) -> None:
    """
    One consolidation of a model (``consolidate_every``): :func:`consolidate`, the boosting counts
    (:meth:`~sb3_bdqn.bdqn.boosting.Boosting.consolidated`), the cached targets recomputed for the new ``Q^T``, and the
    logs ``train/distillation_error``, ``train/n_consolidations`` and ``train/consolidation_time_ms``.

    :param policy: The model's policy (:class:`~sb3_bdqn.BoostedQPolicy`)
    :param buffer: The replay buffer the states come from
    :param vec_normalize_env: The model's ``VecNormalize`` wrapper, if any
    :param settings: The settings of the distillation
    :param boosting: The model's boosting state
    :param cache: The model's target cache (``None`` where targets are not cached)
    :param logger: The model's logger
    """
    assert buffer is not None, "a consolidation distils Q^T on replay states"
    start = time.perf_counter()
    n_members = policy.n_members
    error = consolidate(policy, buffer, vec_normalize_env, *settings)
    boosting.consolidated(n_members, policy.n_members)
    if cache is not None:
        # Q^T changed as a whole: every stored transition's values are computed again
        cache.sync()
    logger.record("train/distillation_error", error)
    logger.record("train/n_consolidations", boosting.consolidations)
    logger.record("train/consolidation_time_ms", 1000 * (time.perf_counter() - start))
