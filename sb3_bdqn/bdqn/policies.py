"""
Policies for Boosted DQN: :class:`BoostedQPolicy` (``MlpPolicy``), :class:`MultiInputBoostedQPolicy`
(``MultiInputPolicy``) and :class:`CnnBoostedQPolicy` (``CnnPolicy``).

The boosted Q-function is the additive model ``Q~ = Q^T + Q^R`` (the networks are in :mod:`sb3_bdqn.bdqn.networks`):

- ``Q^T`` (:class:`~sb3_bdqn.bdqn.ensemble.FusedEnsemble`, wrapped by
  :class:`~sb3_bdqn.bdqn.networks.BoostedTargetNetwork`) is the frozen sum of all merged residual
  networks, evaluated in one fused pass: the first layers of all members are one concatenated matrix product, the
  deeper hidden layers are batched per-member products (the block-diagonal product of the thesis, eq. 4.2, without
  storing its zeros), and the output layers are again one concatenated product whose result is the sum over members.
- ``Q^R`` is a fresh trainable MLP (the *residual*), the only part handed to the optimizer.

:meth:`~sb3_bdqn.BoostedQPolicy.merge` adds the residual to the ensemble and starts a new one. With BDQN's
``trainable_members > 1`` the latest merged members stay trainable in a window beside the fused ensemble
(:attr:`~sb3_bdqn.BoostedQPolicy.window`) and join it when they leave the window.
"""

import copy
from collections.abc import Mapping
from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_bdqn.bdqn.ensemble import CAPACITY_GROWTH, FusedEnsemble
from sb3_bdqn.bdqn.networks import BoostedQNetwork, BoostedTargetNetwork, make_q_net
from sb3_bdqn.bdqn.options import (
    check_cnn_policy,
    check_layer_norm,
    check_net_arch,
    check_residual_options,
    check_spaces,
    check_trainable_extractor,
)

__all__ = [
    "CAPACITY_GROWTH",
    "BoostedQNetwork",
    "BoostedQPolicy",
    "BoostedTargetNetwork",
    "CnnBoostedQPolicy",
    "CnnPolicy",
    "FusedEnsemble",
    "MlpPolicy",
    "MultiInputBoostedQPolicy",
    "MultiInputPolicy",
]


class BoostedQPolicy(BasePolicy):
    """
    Policy class for Boosted DQN: the frozen fused target ``Q^T``, the trainable residual ``Q^R`` and their sum.

    As in SB3's DQN, ``q_net`` is the network used for acting (``Q~``) and ``q_net_target`` is ``Q^T``.
    Only the residual's parameters are handed to the optimizer.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: Hidden layer sizes of the residual network (and so of every member). Default ``[64, 64]``
        as SB3's DQN; the thesis uses one hidden layer (e.g. ``[10]``)
    :param activation_fn: Activation function (element-wise)
    :param features_extractor_class: Features extractor to use. One without trainable parameters
        (``FlattenExtractor``, ``CombinedExtractor`` over vector observations) is shared by all members; one with
        trainable parameters (``NatureCNN``, ``CombinedExtractor`` with image keys, ...) is part of every member and of
        the residual (see :mod:`sb3_bdqn.bdqn.member_ensemble`)
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param residual_init: How each new residual starts: ``"zero_output"`` (the default: PyTorch's initialisation of
        the hidden layers, output layer zero, so ``Q~`` is continuous across a merge; chosen by the Pendulum ablation
        of ``docs/learning_quality.md``), ``"default"`` (PyTorch's initialisation of every layer, the thesis'
        Algorithm 2) or ``"warm_start"`` (a copy of the merged residual's hidden layers, output layer zero)
    :param shrinkage: Step size ``nu`` in ``(0, 1]`` of each merge, ``Q^T <- Q^T + nu * Q^R`` (gradient boosting's
        shrinkage; 1 is the thesis' merge)
    :param reset_optimizer: Whether the optimizer state (e.g. Adam's moments) starts afresh with every new residual
        (the thesis' "initialize new residual network") or carries over
    :param layer_norm: Whether every member (and the residual) has a ``LayerNorm`` after each hidden ``Linear``,
        before the activation, as in PQN (Gallici et al., "Simplifying Deep Temporal Difference Learning", ICLR 2025),
        to keep the values bounded when the targets move. ``False`` (the default) is the thesis' MLP. With
        ``CnnPolicy`` it applies to the Q head of every member. It needs at least one hidden layer
    """

    q_net: BoostedQNetwork
    _supported_extractors: ClassVar[tuple[type[BaseFeaturesExtractor], ...]] = (FlattenExtractor, CombinedExtractor)

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        residual_init: str = "zero_output",
        shrinkage: float = 1.0,
        reset_optimizer: bool = True,
        layer_norm: bool = False,
    ) -> None:
        check_spaces(observation_space, action_space, images=features_extractor_class is not FlattenExtractor)
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        if net_arch is None:
            net_arch = [64, 64]
        check_net_arch(net_arch)
        check_residual_options(residual_init, shrinkage)
        check_layer_norm(layer_norm, net_arch)
        self.net_arch = list(net_arch)
        self.activation_fn = activation_fn
        self.residual_init = residual_init
        self.shrinkage = float(shrinkage)
        self.reset_optimizer = reset_optimizer
        self.layer_norm = bool(layer_norm)
        self.net_args = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "net_arch": self.net_arch,
            "activation_fn": self.activation_fn,
            "normalize_images": normalize_images,
            "residual_init": residual_init,
            "shrinkage": self.shrinkage,
            "layer_norm": self.layer_norm,
        }
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        self.q_net = self._make_q_net(net_args).to(self.device)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.residual.parameters(),
            lr=lr_schedule(1),
            **self._optimizer_kwargs(),
        )

    def _make_q_net(self, net_args: dict[str, Any]) -> BoostedQNetwork:
        """The acting network: a shared parameter-free extractor, or (trainable extractors) one per member."""
        return make_q_net(net_args)

    @property
    def q_net_target(self) -> BoostedTargetNetwork:
        """The frozen target ``Q^T`` (sum of merged members)."""
        return self.q_net.target

    @property
    def residual(self) -> nn.Sequential:
        """The trainable residual network ``Q^R`` (acting on features)."""
        return self.q_net.residual

    @property
    def n_members(self) -> int:
        """Number of merged members."""
        return self.q_net.n_members

    @property
    def residual_is_mlp(self) -> bool:
        """Whether the residual is a plain MLP on vector features (``BoostedQNetwork``): what ``set_residual_arch`` resizes."""
        return type(self.q_net) is BoostedQNetwork and type(self.residual) is nn.Sequential

    @property
    def window(self) -> nn.ModuleList:
        """The merged members that still train (``trainable_members > 1``), oldest first."""
        return self.q_net.target.window

    def trainable_parameters(self) -> list[th.nn.Parameter]:
        """The parameters the optimizer trains: the residual's, then those of the window's members (oldest first)."""
        return [*self.q_net.residual.parameters(), *(param for member in self.window for param in member.parameters())]

    def merge(self, trainable_members: int = 1, tau: float = 1.0) -> None:
        """
        ``Q^T <- Q^T + nu * Q^R``; start a fresh residual and, if ``reset_optimizer``, a fresh optimizer state.
        The learning rate and other hyperparameters of the optimizer are kept.
        With ``tau < 1``: ``Q^T <- Q^T + tau * Q^R``, and the residual (with its optimizer state) goes on as
        ``(1 - tau) * Q^R`` (see :meth:`~sb3_bdqn.bdqn.networks.BoostedQNetwork.merge`; only with
        ``trainable_members=1``).

        With ``trainable_members > 1`` the residual joins the window of trainable members (the oldest beyond
        ``trainable_members - 1`` freeze) and the optimizer is rebuilt over the residual and the window: a member
        that stays in the window keeps its state (its moments go on with it, the merged residual's included), one
        that leaves loses it, and the new residual's starts afresh if ``reset_optimizer`` (else it carries over, as
        without a window).

        :param trainable_members: ``trainable_members`` of the model
        :param tau: Fraction of the residual moved into the target, in ``(0, 1]``
        """
        if trainable_members == 1 and not len(self.window):
            self.q_net.merge(tau)
            if self.reset_optimizer and tau == 1.0:
                # Keep param groups (learning rate set by the schedule), drop moments and step counters
                self.optimizer.state.clear()
            held = [param for group in self.optimizer.param_groups for param in group["params"]]
            trainable = self.trainable_parameters()
            if len(held) != len(trainable) or any(a is not b for a, b in zip(held, trainable, strict=True)):
                # the residual's parameters changed with the merge (the first merge of a shared extractor drops the
                # residual's own): an optimizer over those that train now, as a loaded model has
                self._rebuild_optimizer()
            return
        assert tau == 1.0, "a soft merge (tau < 1) is refused with trainable_members > 1 (check_tau)"
        old_state = self.optimizer.state
        residual_params = list(self.q_net.residual.parameters())
        member = self.q_net.merge_into_window(trainable_members)
        carried = {
            new: copy.deepcopy(old_state[old])
            for new, old in zip(member.parameters(), residual_params, strict=True)
            if old in old_state
        }
        if self.reset_optimizer:
            for param in residual_params:
                old_state.pop(param, None)
        self._rebuild_optimizer(carried)

    def _rebuild_optimizer(self, carried: dict[th.nn.Parameter, Any] | None = None) -> None:
        """
        A new optimizer (same class, keyword arguments and current learning rate) over :meth:`trainable_parameters`;
        the state of a parameter it held before is kept, ``carried`` gives the state of others.

        :param carried: The state of parameters that are new to the optimizer
        """
        old = self.optimizer
        learning_rate = old.param_groups[0]["lr"]
        params = self.trainable_parameters()
        self.optimizer = self.optimizer_class(params, lr=learning_rate, **self._optimizer_kwargs())  # type: ignore[call-arg]
        carried = carried or {}
        for param in params:
            if param in old.state:
                self.optimizer.state[param] = old.state[param]
            elif param in carried:
                self.optimizer.state[param] = carried[param]

    def set_residual_arch(self, net_arch: list[int]) -> bool:
        """
        Replace the residual by a new one of these hidden sizes (see
        :meth:`~sb3_bdqn.bdqn.networks.BoostedQNetwork.set_residual_arch`), with a new optimizer over its parameters
        (same class, keyword arguments and current learning rate; a fresh state whatever ``reset_optimizer``: moments
        of other shapes cannot carry over).

        :param net_arch: Hidden layer sizes of the new residual
        :return: Whether the residual was replaced
        """
        if not self.q_net.set_residual_arch(net_arch):
            return False
        if len(self.window):
            # the window's members keep their state
            self._rebuild_optimizer()
            return True
        learning_rate = self.optimizer.param_groups[0]["lr"]
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.residual.parameters(), lr=learning_rate, **self._optimizer_kwargs()
        )
        return True

    def _optimizer_kwargs(self) -> dict[str, Any]:
        optimizer_kwargs = dict(self.optimizer_kwargs)
        if self.optimizer_class in (th.optim.Adam, th.optim.AdamW) and not {"fused", "foreach"} & set(optimizer_kwargs):
            # The fused implementation: the same update, about 3x cheaper for a small residual
            optimizer_kwargs["fused"] = True
        return optimizer_kwargs

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        """
        ``nn.Module.load_state_dict``; a residual of other hidden sizes (saved by a model with a residual schedule)
        first rebuilds this policy's residual and optimizer with those sizes, and a saved window of trainable members
        (``trainable_members > 1``, built by the target network) gets one optimizer with the residual.
        """
        saved_arch = None
        if isinstance(self.q_net, BoostedQNetwork):
            saved_arch = self.q_net.saved_residual_arch(state_dict, "q_net.residual.")
        if saved_arch is not None:
            self.set_residual_arch(saved_arch)
        trained = [id(param) for param in self.trainable_parameters()]
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        if [id(param) for param in self.trainable_parameters()] != trained:
            # a saved window of trainable members (trainable_members > 1) was built: one optimizer over it
            self._rebuild_optimizer()
        return result

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self.q_net._predict(obs, deterministic=deterministic)

    def set_training_mode(self, mode: bool) -> None:
        self.q_net.set_training_mode(mode)
        object.__setattr__(self, "training", mode)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                lr_schedule=self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                residual_init=self.residual_init,
                shrinkage=self.shrinkage,
                reset_optimizer=self.reset_optimizer,
                layer_norm=self.layer_norm,
            )
        )
        return data


class MultiInputBoostedQPolicy(BoostedQPolicy):
    """
    Boosted Q policy for ``Dict`` observations: vector entries are flattened and concatenated; with image entries,
    every member has its own ``CombinedExtractor`` (a ``NatureCNN`` per image key, see :mod:`sb3_bdqn.bdqn.member_ensemble`).

    :param observation_space: Observation space (a ``Dict``)
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param features_extractor_class: Features extractor (``CombinedExtractor`` by default)
    :param kwargs: The other parameters of :class:`~sb3_bdqn.BoostedQPolicy`, with the same defaults
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_class=features_extractor_class, **kwargs
        )


class CnnBoostedQPolicy(BoostedQPolicy):
    """
    Boosted Q policy for image observations: every member has its own features extractor (SB3's ``NatureCNN`` by
    default) and Q head, and the frozen members are evaluated in one fused pass
    (:class:`~sb3_bdqn.bdqn.member_ensemble.FusedMemberEnsemble`). Here ``net_arch`` is the Q head on top of the
    extractor's features (default ``[64, 64]``, as SB3's DQN), ``features_extractor_class`` any extractor with trainable
    parameters and ``layer_norm`` applies to the Q head of every member.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param features_extractor_class: Features extractor of every member (``NatureCNN`` by default)
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param share_features_extractor: ``False`` (default): every member has its own extractor, trained with its
        residual. ``True``: the first residual's extractor is frozen at the first merge and shared by all members,
        whose later residuals are Q heads on its features: acting and merging then cost one extractor pass whatever
        the number of members, but the features are learned in the first boosting iteration only (on its target,
        the immediate reward) and never adapt afterwards
    :param kwargs: The other parameters of :class:`~sb3_bdqn.BoostedQPolicy`, with the same defaults
    """

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        share_features_extractor: bool = False,
        **kwargs: Any,
    ) -> None:
        check_cnn_policy(
            observation_space, features_extractor_class, features_extractor_kwargs, normalize_images, share_features_extractor
        )
        # read by _make_q_net, which the base class' __init__ calls
        self.share_features_extractor = bool(share_features_extractor)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            **kwargs,
        )

    def _make_q_net(self, net_args: dict[str, Any]) -> BoostedQNetwork:
        check_trainable_extractor(net_args["features_extractor"])
        return make_q_net(net_args, self.share_features_extractor)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(share_features_extractor=self.share_features_extractor)
        return data


MlpPolicy = BoostedQPolicy
MultiInputPolicy = MultiInputBoostedQPolicy
CnnPolicy = CnnBoostedQPolicy
