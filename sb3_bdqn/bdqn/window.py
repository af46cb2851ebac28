"""
The corrective window (BDQN's ``trainable_members > 1``): the chain of Bellman targets of the trainable members
(:func:`chain_targets`) and its gradient step (:class:`ChainStep`).

The members of ``Q~``, oldest first, are the frozen ones (the fused ensemble), the window's members
``W_1, ..., W_{K-1}`` (the latest merged ones, still trainable) and the residual ``W_K = Q^R``. Each trainable member
``W_j`` fits the Bellman residual of the sum of the members before it, ``Q_{<j}``:

    ``y_j = r + discount * (1 - done) * max_a' Q_{<j}(s', a') - Q_{<j}(s, a)``

with ``Q_{<1}`` the frozen sum and ``Q_{<j+1} = Q_{<j} + nu * W_j`` (``nu`` the ``shrinkage``), so ``Q_{<K} = Q^T``
and ``y_K`` is the residual's target of Algorithm 2. The targets are computed without gradient (no gradient through a
member into the target of a later one). This is the chain of i-DQN (Vincent et al., "Iterated Q-Network", arXiv
2403.02107), where head ``k`` fits the Bellman backup of head ``k - 1``; here the links are the boosting iterations of
the sum. The loss is the sum of the members' losses (each the mean over the batch, as the residual's loss alone):
each member gets the gradient it would get alone, so ``learning_rate`` keeps its meaning (i-DQN averages over heads).
One optimizer trains the residual and the window (see :meth:`~sb3_bdqn.BoostedQPolicy.merge` for its state).

The step uses autograd (the NumPy update trains one plain MLP). With cached targets the frozen members' sum
``Q_{<1}`` comes from the cache (it changes only when a member leaves the window, and the cache follows it), and only
the window's members and the residual are evaluated on a batch; without, the frozen members are evaluated too.
"""

from typing import TYPE_CHECKING, cast

import torch as th

from sb3_bdqn.bdqn.residual_step import (
    LOSSES,
    CachedSamples,
    ReplaySamples,
    ResidualStep,
    StepResult,
    StepSettings,
    batch_td_errors,
    bellman_residual,
    optimizer_step,
    regression_loss,
)

if TYPE_CHECKING:  # the policy's module is above this one (it imports the networks, which the step trains)
    from sb3_bdqn.bdqn.policies import BoostedQPolicy


def chain_targets(
    replay_data: ReplaySamples,
    frozen_values: th.Tensor,
    next_frozen_values: th.Tensor,
    member_values: list[th.Tensor],
    next_member_values: list[th.Tensor],
    discounts: th.Tensor | float,
    double_q: bool,
    scale: float = 1.0,
) -> tuple[list[th.Tensor], list[th.Tensor]]:
    """
    The regression targets of the trainable members (see the module's docstring), oldest first.

    :param replay_data: A batch (``actions``, ``rewards``, ``dones``)
    :param frozen_values: The frozen members' sum ``Q_{<1}(s, .)`` ``[batch, n_actions]``
    :param next_frozen_values: ``Q_{<1}(s', .)``
    :param member_values: ``W_j(s, .)`` of the trainable members, oldest first, the residual last (only those before
        the last enter a target)
    :param next_member_values: ``W_j(s', .)``, in the same order (the residual's, last, is needed with ``double_q``
        only)
    :param discounts: ``gamma`` or the per-sample discount ``[batch, 1]`` (n-step returns)
    :param double_q: The next action of link ``j`` is chosen by ``Q_{<j} + W_j`` and evaluated by ``Q_{<j}``
    :param scale: The factor ``nu`` on each member in the sum (``shrinkage``)
    :return: ``Q_{<j}(s, a)`` and ``y_j`` of each trainable member, each ``[batch, 1]``
    """
    values, next_values = frozen_values, next_frozen_values
    prefixes, targets = [], []
    for j in range(len(member_values)):
        if j > 0:
            values = values + scale * member_values[j - 1]
            next_values = next_values + scale * next_member_values[j - 1]
        prefix_q, y = bellman_residual(
            replay_data, values, next_values, next_member_values[j] if double_q else None, discounts, double_q
        )
        prefixes.append(prefix_q)
        targets.append(y)
    return prefixes, targets


class ChainStep(ResidualStep):
    """
    The gradient step of the residual and the window's members (autograd, the policy's optimizer over
    :meth:`~sb3_bdqn.BoostedQPolicy.trainable_parameters`), on the chain of targets of :func:`chain_targets`.
    """

    def prepare(self, policy: "BoostedQPolicy", settings: StepSettings, device: th.device, numpy_update: bool) -> None:
        """
        :param policy: The :class:`~sb3_bdqn.bdqn.policies.BoostedQPolicy`
        :param settings: The model's options (with ``cached``, the batches carry the frozen members' sum)
        :param device: The model's device
        :param numpy_update: Unused: the chain is trained with autograd
        """
        self._policy, self._settings, self._chosen = policy, settings, None
        self._residual_params = policy.trainable_parameters()

    def __call__(self, replay_data: ReplaySamples, discounts: th.Tensor | float) -> StepResult:
        settings = self._settings
        assert settings is not None, "prepare() first"
        policy = cast("BoostedQPolicy", self._policy)  # set with the settings by prepare()
        q_net, target = policy.q_net, policy.q_net_target
        members = [*target.window, q_net.residual]
        batch_size = len(replay_data.actions)
        actions = replay_data.actions.long()
        loss_fn = LOSSES[settings.loss]
        weights = getattr(replay_data, "weights", None)

        both = th.cat([q_net.features(replay_data.observations), q_net.features(replay_data.next_observations)])
        # every member on s and s' (the residual on s' only for double_q); gradients through s only
        outputs = [member(both) for member in members[:-1]]
        if settings.double_q:
            outputs.append(q_net.residual(both))
        else:
            outputs.append(q_net.residual(both[:batch_size]))
        values = [output[:batch_size] for output in outputs]
        with th.no_grad():
            if settings.cached:
                cached = cast(CachedSamples, replay_data)
                frozen_values, next_frozen_values = cached.target_q, cached.next_target_q
            else:
                frozen_values, next_frozen_values = target.ensemble(both).split(batch_size)
            next_values = [output[batch_size:].detach() for output in outputs]
            prefixes, targets = chain_targets(
                replay_data,
                frozen_values,
                next_frozen_values,
                [value.detach() for value in values],
                next_values,
                discounts,
                settings.double_q,
                target.window_scale,
            )

        chosen = [value.gather(1, actions) for value in values]
        losses = [regression_loss(loss_fn, member_q, y, weights) for member_q, y in zip(chosen, targets, strict=True)]
        loss = th.stack(losses).sum() if len(losses) > 1 else losses[0]
        optimizer_step(loss, self._residual_params, settings.max_grad_norm, policy.optimizer)

        with th.no_grad():
            residual_q, y = chosen[-1].detach(), targets[-1]
            residual_sum = sum(value.detach().sum() for value in values) if settings.check_finite else None
            # the current residual's TD error |Q~(s, a) - t(s, a)| = |Q^R(s, a) - y_K|
            td_errors = batch_td_errors(residual_q - y) if weights is not None else None
            q_value = (prefixes[-1] + residual_q).mean().item()
            return StepResult(loss.item(), y.abs().mean().item(), q_value, residual_sum, td_errors)
