"""
The networks of Boosted DQN: the frozen target ``Q^T`` (:class:`BoostedTargetNetwork`, SB3 DQN's ``q_net_target``)
and the acting network ``Q~ = Q^T + Q^R`` (:class:`BoostedQNetwork`, SB3 DQN's ``q_net``), with a shared
parameter-free features extractor or (``Member...``) one extractor per member; :func:`make_q_net` picks one.
"""

import copy
from collections.abc import Callable, Mapping
from typing import Any, TypeAlias, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn

from sb3_bdqn.bdqn.ensemble import FusedEnsemble, linear_layers, member_mlp, norm_layers
from sb3_bdqn.bdqn.member_ensemble import (
    FusedMemberEnsemble,
    MemberNetwork,
    PackedObservations,
    SharedExtractorEnsemble,
    last_linear_name,
)
from sb3_bdqn.bdqn.options import check_residual_options

#: The ensemble of the merged members that a target network holds: MLP members fused
#: (:class:`~sb3_bdqn.bdqn.ensemble.FusedEnsemble`), whole members with their own extractors
#: (:class:`~sb3_bdqn.bdqn.member_ensemble.FusedMemberEnsemble`) or Q heads on one shared frozen extractor
#: (:class:`~sb3_bdqn.bdqn.member_ensemble.SharedExtractorEnsemble`)
MemberEnsemble: TypeAlias = FusedEnsemble | FusedMemberEnsemble | SharedExtractorEnsemble


class BoostedTargetNetwork(BasePolicy):
    """
    The frozen target ``Q^T``: the sum of all merged residuals, with the features extractor in front.

    It plays the role of SB3 DQN's ``q_net_target``: ``q_net_target(obs)`` gives ``Q^T(obs, .)``.

    :param observation_space: Observation space
    :param action_space: Action space
    :param features_extractor: Features extractor (shared with the residual; it has no trainable parameters)
    :param ensemble: The ensemble of the merged members (the members' architecture is the ensemble's)
    :param normalize_images: Whether to normalize images or not
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        ensemble: MemberEnsemble,
        normalize_images: bool = True,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.ensemble = ensemble
        #: The merged members that still train (BDQN's ``trainable_members > 1``), oldest first; they leave it for
        #: the frozen ``ensemble``. Empty with ``trainable_members=1``
        self.window = nn.ModuleList()
        #: The factor on each window member's output (the policy's ``shrinkage``, set by :class:`BoostedQNetwork`)
        self.window_scale = 1.0
        self.set_training_mode(False)

    @property
    def n_members(self) -> int:
        """Number of merged members (the frozen ones and those of the window)."""
        n_frozen: int = self.ensemble.n_members
        return n_frozen + len(self.window)

    def members_sum(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: Features ``[batch, features_dim]``
        :return: The sum of every merged member, ``ensemble(features) + window_scale * sum(window(features))``
        """
        return self.with_window(features, self.ensemble(features))

    def with_window(self, features: th.Tensor, frozen_values: th.Tensor) -> th.Tensor:
        """
        :param features: Features ``[batch, features_dim]``
        :param frozen_values: The frozen members' sum on them, ``ensemble(features)`` (e.g. cached targets)
        :return: ``frozen_values + window_scale * sum(window(features))``: ``frozen_values`` itself without a window
        """
        values = frozen_values
        for member in self.window:
            values = values + self.window_scale * member(features)
        return values

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observation
        :return: ``Q^T(obs, .)``, ``[batch, n_actions]``
        """
        return self.members_sum(self.extract_features(obs, self.features_extractor))

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        # A saved window (trainable_members > 1): as many MLP members, of the saved hidden sizes, before loading
        window_prefix = prefix + "window."
        sizes: dict[int, dict[int, int]] = {}
        for key, value in state_dict.items():
            # the Linear layers' weights (a LayerNorm's weight is 1-D)
            if key.startswith(window_prefix) and key.endswith(".weight") and value.dim() == 2:
                member, layer = (int(part) for part in key[len(window_prefix) :].split(".")[:2])
                sizes.setdefault(member, {})[layer] = int(value.shape[0])
        archs = [[size for _, size in sorted(sizes[member].items())][:-1] for member in sorted(sizes)]
        if [[linear.out_features for linear in linear_layers(member)[:-1]] for member in self.window] != archs:
            # a window holds MLP members (check_trainable_members_policy): the fused ensemble builds them
            ensemble = cast(FusedEnsemble, self.ensemble)
            self.window = nn.ModuleList(ensemble.new_member(arch).to(self.device) for arch in archs)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def previous_values(self, features: th.Tensor, values: th.Tensor) -> th.Tensor:
        """
        ``Q^T_{k-1}``, the sum of the members merged before the last one, from ``values = Q^T_k`` on the same
        features: ``values`` minus the last member's output (its shrinkage included); zeros with at most one member.
        Needs MLP members (a :class:`~sb3_bdqn.bdqn.ensemble.FusedEnsemble`).

        :param features: Features ``[batch, features_dim]`` (see :meth:`features_of`)
        :param values: ``Q^T_k`` on them ``[batch, n_actions]``
        :return: ``Q^T_{k-1}`` ``[batch, n_actions]``
        """
        if self.n_members <= 1:
            return th.zeros_like(values)
        last = cast(FusedEnsemble, self.ensemble).member_output(features, -1)
        return values - last

    def features_of(self, obs: PyTorchObs) -> th.Tensor:
        """:return: The features the ensemble takes for these observations"""
        return self.extract_features(obs, self.features_extractor)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return cast(th.Tensor, self(observation)).argmax(dim=1).reshape(-1)

    def set_training_mode(self, mode: bool) -> None:
        # Merged members never train: always in evaluation mode
        super().set_training_mode(False)


class BoostedQNetwork(BasePolicy):
    """
    The acting Q-network ``Q~ = Q^T + Q^R`` (SB3 DQN's ``q_net``).

    :param observation_space: Observation space
    :param action_space: Action space
    :param features_extractor: Features extractor (no trainable parameters)
    :param features_dim: Number of features
    :param net_arch: Hidden layer sizes of the residual (and of every member)
    :param activation_fn: Activation function
    :param normalize_images: Whether to normalize images or not
    :param residual_init: How each new residual starts: ``"zero_output"`` (the default: PyTorch's initialisation of
        the hidden layers, output layer zero, so ``Q~`` is unchanged by a merge and by the start of a new residual),
        ``"default"`` (PyTorch's initialisation of every layer, the thesis' Algorithm 2) or ``"warm_start"`` (the
        hidden layers of the residual just merged, output layer zero)
    :param shrinkage: Step size ``nu`` in ``(0, 1]`` of each merge, ``Q^T <- Q^T + nu * Q^R``, as in gradient boosting
    :param layer_norm: A ``LayerNorm`` after each hidden ``Linear`` of the residual and of every member, before the
        activation (:func:`~sb3_bdqn.bdqn.ensemble.member_mlp`)
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        residual_init: str = "zero_output",
        shrinkage: float = 1.0,
        layer_norm: bool = False,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor=self._input_extractor(observation_space, features_extractor),
            normalize_images=normalize_images,
        )
        check_residual_options(residual_init, shrinkage)
        self.shrinkage = float(shrinkage)
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.residual_init = residual_init
        self.layer_norm = bool(layer_norm)
        self._build_networks(features_extractor, normalize_images)
        self.target.window_scale = self.shrinkage
        self.reset_residual(initial=True)
        #: Vector observations through a FlattenExtractor: the features are the observations as float
        self.features_are_obs = (
            type(features_extractor) is FlattenExtractor
            and isinstance(observation_space, spaces.Box)
            and len(observation_space.shape) == 1
        )

    @staticmethod
    def _input_extractor(
        observation_space: spaces.Space[Any], features_extractor: BaseFeaturesExtractor
    ) -> BaseFeaturesExtractor:
        """The extractor in front of the networks (``features_extractor`` itself: it has no trainable parameters)."""
        return features_extractor

    def _build_networks(self, features_extractor: BaseFeaturesExtractor, normalize_images: bool) -> None:
        """Build the target ``Q^T`` and the residual ``Q^R``."""
        observation_space, action_space = self.observation_space, self.action_space
        ensemble = FusedEnsemble(self.features_dim, int(action_space.n), self.net_arch, self.activation_fn, self.layer_norm)
        self.target = BoostedTargetNetwork(observation_space, action_space, features_extractor, ensemble, normalize_images)
        self.residual = ensemble.new_member()

    def features(self, obs: PyTorchObs) -> th.Tensor:
        """
        The features of a (preprocessed) observation batch, as ``extract_features`` computes them, without the
        extractor's module calls for vector observations.

        :param obs: Observation
        :return: ``[batch, features_dim]``
        """
        if self.features_are_obs:
            return obs.float()  # type: ignore[union-attr]
        return self.extract_features(obs, self.features_extractor)

    @th.no_grad()
    def reset_residual(self, initial: bool = False) -> None:
        """
        Re-initialise the residual network in place according to ``residual_init``.

        :param initial: The first residual (``"warm_start"`` has no previous residual to start from)
        """
        linears = linear_layers(self.residual)
        for linear in linears if initial or self.residual_init != "warm_start" else linears[-1:]:
            linear.reset_parameters()
        if initial or self.residual_init != "warm_start":
            # weight 1, bias 0 (no random draw)
            for norm in norm_layers(self.residual):
                norm.reset_parameters()
        if self.residual_init in ("zero_output", "warm_start"):
            linears[-1].weight.zero_()
            linears[-1].bias.zero_()

    @property
    def n_members(self) -> int:
        """Number of merged members."""
        return self.target.n_members

    @property
    def residual_arch(self) -> list[int]:
        """Hidden layer sizes of the current residual (``net_arch`` unless a residual schedule changed them)."""
        return [linear.out_features for linear in linear_layers(self.residual)[:-1]]

    def saved_residual_arch(self, state_dict: Mapping[str, Any], prefix: str = "residual.") -> list[int] | None:
        """
        :param state_dict: A saved state dict (of this network, or of a module that holds it under ``prefix``)
        :param prefix: Where the residual's entries start
        :return: The hidden sizes of the saved residual where they differ from this residual's (a model with a
            residual schedule saved it), else ``None``
        """
        weights = sorted(
            (int(key[len(prefix) :].split(".")[0]), value)
            for key, value in state_dict.items()
            if key.startswith(prefix)
            and key.endswith(".weight")
            and key[len(prefix) :].split(".")[0].isdigit()
            and value.dim() == 2  # Linear layers (not LayerNorm)
        )
        if not weights or type(self.residual) is not nn.Sequential:
            return None
        saved_arch = [int(value.shape[0]) for _, value in weights[:-1]]
        return saved_arch if len(saved_arch) == len(self.net_arch) and saved_arch != self.residual_arch else None

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        """``nn.Module.load_state_dict``; a residual of other hidden sizes first rebuilds this one with those sizes."""
        saved_arch = self.saved_residual_arch(state_dict)
        if saved_arch is not None:
            self.set_residual_arch(saved_arch)
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def set_residual_arch(self, net_arch: list[int]) -> bool:
        """
        Replace the residual by a new one with these hidden sizes (same depth as ``net_arch``), initialised by
        ``residual_init`` (``"warm_start"`` cannot copy hidden layers of another size: it is refused with a schedule).

        :param net_arch: Hidden layer sizes of the new residual
        :return: Whether the residual was replaced (``False`` when it already has these sizes)
        """
        net_arch = [int(size) for size in net_arch]
        if net_arch == self.residual_arch:
            return False
        if len(net_arch) != len(self.net_arch) or any(size <= 0 for size in net_arch):
            raise ValueError(f"a residual needs {len(self.net_arch)} positive hidden sizes (as net_arch), got {net_arch}")
        reference = next(self.residual.parameters())
        residual = cast(FusedEnsemble, self.target.ensemble).new_member(net_arch)
        self.residual = residual.to(device=reference.device, dtype=reference.dtype)
        self.reset_residual(initial=True)
        # the modules switched by set_training_mode changed
        self.__dict__.pop("_mode_modules", None)
        self.set_training_mode(self.training)
        return True

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observation
        :return: ``Q~(obs, .) = Q^T(obs, .) + Q^R(obs, .)``, ``[batch, n_actions]``
        """
        features = self.features(obs)
        return self.target.members_sum(features) + cast(th.Tensor, self.residual(features))

    def residual_forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observation
        :return: ``Q^R(obs, .)``, ``[batch, n_actions]``
        """
        return cast(th.Tensor, self.residual(self.features(obs)))

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return cast(th.Tensor, self(observation)).argmax(dim=1).reshape(-1)

    def merge(self, tau: float = 1.0) -> None:
        """
        ``Q^T <- Q^T + nu * Q^R``, then a new residual according to ``residual_init``.
        With ``shrinkage`` 1, ``Q~`` before equals ``Q^T`` after.
        With ``tau < 1`` (and ``shrinkage`` 1): ``Q^T <- Q^T + tau * Q^R`` and the residual keeps training as
        ``(1 - tau) * Q^R`` (its output layer scaled), so ``Q~`` is unchanged, as by SB3's soft target update.

        :param tau: Fraction of the residual moved into the target, in ``(0, 1]``
        """
        ensemble = self.target.ensemble
        if isinstance(ensemble, FusedEnsemble):
            # the residual may have other hidden sizes than net_arch (BDQN's residual_schedule)
            ensemble.append(self.residual, scale=self.shrinkage * tau, other_widths=True)
        else:  # a MemberBoostedQNetwork's: its residual is a MemberNetwork
            ensemble.append(cast(MemberNetwork, self.residual), scale=self.shrinkage * tau)
        self._after_merge(tau)

    @th.no_grad()
    def _after_merge(self, tau: float) -> None:
        """The residual after a merge: a new one (``tau`` 1), or the rest ``(1 - tau) * Q^R`` of the merged one."""
        if tau == 1.0:
            self.reset_residual()
            return
        output = self._residual_output_layer()
        output.weight.mul_(1.0 - tau)
        output.bias.mul_(1.0 - tau)

    def _residual_output_layer(self) -> nn.Linear:
        """The residual's output layer."""
        return linear_layers(self.residual)[-1]

    def merged_outputs(self, trainable_members: int) -> Callable[[PyTorchObs], th.Tensor] | None:
        """
        What the next merge adds to the frozen ensemble, as a function of (preprocessed) observations, without the
        shrinkage: the residual ``Q^R`` (``trainable_members=1`` and no window), else the sum of the members that
        leave the window at that merge (:meth:`merge_into_window`), ``None`` where none leaves (the window fills).

        :param trainable_members: ``trainable_members`` of the model
        """
        if trainable_members == 1 and not len(self.target.window):
            return self.residual_forward
        leaving = [*self.target.window, self.residual][: self._n_leaving_window(trainable_members)]
        if not leaving:
            return None

        def outputs(obs: PyTorchObs) -> th.Tensor:
            features = self.features(obs)
            return cast(th.Tensor, sum(member(features) for member in leaving))

        return outputs

    def _n_leaving_window(self, trainable_members: int) -> int:
        """How many of the window's members and the residual, oldest first, freeze at the next merge into the window."""
        return max(len(self.target.window) + 1 - max(trainable_members - 1, 0), 0)

    def merge_into_window(self, trainable_members: int) -> nn.Module:
        """
        ``Q^T <- Q^T + nu * Q^R`` with a corrective window (``trainable_members > 1``): a copy of the residual joins the
        window of trainable members; the oldest members beyond ``trainable_members - 1`` leave it for the frozen
        ensemble. Then a new residual according to ``residual_init``.

        :param trainable_members: The number of trainable members, the residual included
        :return: The copy of the residual that joined the window
        """
        window = self.target.window
        n_leaving = self._n_leaving_window(trainable_members)
        member = copy.deepcopy(self.residual).requires_grad_(True)
        window.append(member)
        for _ in range(n_leaving):
            leaving = window[0]
            del window[0]
            # its hidden sizes may differ from net_arch (residual_schedule); a window holds MLP members (fused)
            cast(FusedEnsemble, self.target.ensemble).append(leaving, scale=self.shrinkage, other_widths=True)
        self.reset_residual()
        return member

    def set_training_mode(self, mode: bool) -> None:
        # Only the residual (and the features extractor) switch; the merged members stay in evaluation mode.
        # Called twice per environment step by SB3 (acting, training): set the flags without Module.train's recursion.
        if not hasattr(self, "_mode_modules"):
            self._mode_modules = [self, *self.residual.modules(), *self.features_extractor.modules()]
        for module in self._mode_modules:
            object.__setattr__(module, "training", mode)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                features_dim=self.features_dim,
                activation_fn=self.activation_fn,
                features_extractor=self.features_extractor,
                residual_init=self.residual_init,
                shrinkage=self.shrinkage,
                layer_norm=self.layer_norm,
            )
        )
        return data


def _reset_member(member: MemberNetwork, residual_init: str, initial: bool) -> None:
    """Re-initialise a residual member in place (see ``BoostedQNetwork.reset_residual``)."""
    last: nn.Linear = member.get_submodule(last_linear_name(member))  # type: ignore[assignment]
    if initial or residual_init != "warm_start":
        for module in member.modules():
            if module is not member and hasattr(module, "reset_parameters"):
                module.reset_parameters()  # type: ignore[operator]
    else:
        last.reset_parameters()
    if residual_init in ("zero_output", "warm_start"):
        last.weight.zero_()
        last.bias.zero_()


class MemberTargetNetwork(BoostedTargetNetwork):
    """
    The frozen target ``Q^T`` when every member has its own features extractor:
    :class:`~sb3_bdqn.bdqn.member_ensemble.FusedMemberEnsemble` on packed observations.

    :param observation_space: Observation space
    :param action_space: Action space
    :param packing: The observation packing (parameter-free features extractor)
    :param template: A network with the members' architecture
    :param normalize_images: Whether to normalize images or not
    """

    def __init__(
        self,
        observation_space: spaces.Space[Any],
        action_space: spaces.Discrete,
        packing: PackedObservations,
        template: MemberNetwork,
        normalize_images: bool = True,
    ) -> None:
        ensemble = FusedMemberEnsemble(template, int(action_space.n))
        super().__init__(observation_space, action_space, packing, ensemble, normalize_images)


class MemberBoostedQNetwork(BoostedQNetwork):
    """
    ``Q~ = Q^T + Q^R`` where the residual ``Q^R`` is a whole :class:`~sb3_bdqn.bdqn.member_ensemble.MemberNetwork` (its
    own trainable features extractor and Q head) and ``Q^T`` the fused sum of the merged ones.

    :param observation_space: Observation space
    :param action_space: Action space
    :param features_extractor: The residual's features extractor (trainable; each new residual re-initialises it
        according to ``residual_init``)
    :param features_dim: Number of features of the extractor
    :param net_arch: Hidden layer sizes of the Q head
    :param activation_fn: Activation function of the Q head
    :param normalize_images: Whether to normalize images or not
    :param residual_init: How each new residual starts, see :class:`BoostedQNetwork`
        (``"warm_start"`` keeps the merged residual's extractor and hidden layers)
    :param shrinkage: Step size ``nu`` in ``(0, 1]`` of each merge
    """

    residual: MemberNetwork  # type: ignore[assignment]
    target: MemberTargetNetwork

    @staticmethod
    def _input_extractor(
        observation_space: spaces.Space[Any], features_extractor: BaseFeaturesExtractor
    ) -> BaseFeaturesExtractor:
        """Packed observations: every member (and the residual) has its own extractor behind them."""
        return PackedObservations(observation_space)

    def _build_networks(self, features_extractor: BaseFeaturesExtractor, normalize_images: bool) -> None:
        """The residual, a whole network (extractor and Q head), and the fused target of the merged ones."""
        packing = self.features_extractor
        assert isinstance(packing, PackedObservations)
        head = member_mlp(self.features_dim, int(self.action_space.n), self.net_arch, self.activation_fn, self.layer_norm)
        self.residual = MemberNetwork(packing, features_extractor, head)
        self.target = MemberTargetNetwork(self.observation_space, self.action_space, packing, self.residual, normalize_images)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        # The residual's extractor (``features_extractor`` is the packing), as a trainable copy: saved beside the
        # state_dict by ``save``, a shared storage would be re-initialised by the loaded network's first reset
        data["features_extractor"] = copy.deepcopy(self.residual.extractor).requires_grad_(True)
        return data

    def _residual_output_layer(self) -> nn.Linear:
        return self.residual.get_submodule(last_linear_name(self.residual))  # type: ignore[return-value]

    @th.no_grad()
    def reset_residual(self, initial: bool = False) -> None:
        """
        Re-initialise the residual (extractor and head) in place according to ``residual_init``.

        :param initial: The first residual (``"warm_start"`` has no previous residual to start from)
        """
        _reset_member(self.residual, self.residual_init, initial)


class SharedExtractorBoostedQNetwork(MemberBoostedQNetwork):
    """
    ``Q~ = Q^T + Q^R`` with one features extractor for all members (``share_features_extractor=True``): the first
    residual trains its extractor and Q head; at the first merge the extractor is frozen and shared, and every later
    residual is a Q head on its features. See :class:`MemberBoostedQNetwork` for the parameters.
    """

    target: MemberTargetNetwork

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.target.ensemble = SharedExtractorEnsemble(
            self.residual.packing,
            self.residual.extractor,
            self.features_dim,
            int(self.action_space.n),
            self.net_arch,
            self.activation_fn,
            self.layer_norm,
        )
        # torch leaves this method unannotated
        self.register_load_state_dict_post_hook(_freeze_shared_extractor_hook)  # type: ignore[no-untyped-call]

    @property
    def shared(self) -> bool:
        """Whether the extractor is frozen and shared (after the first merge)."""
        return self.n_members > 0

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        features = self.features(obs)
        if not self.shared:
            return cast(th.Tensor, self.residual(features))
        # one extractor pass for Q^T and Q^R
        ensemble = cast(SharedExtractorEnsemble, self.target.ensemble)  # set by __init__
        shared = ensemble.shared_features(features)
        return cast(th.Tensor, ensemble.heads(shared) + self.residual.head(shared))

    def merge(self, tau: float = 1.0) -> None:
        """
        ``Q^T <- Q^T + nu * tau * Q^R``; at the first merge the residual's extractor is frozen and shared.

        :param tau: Fraction of the residual moved into the target (see :meth:`BoostedQNetwork.merge`)
        """
        self.target.ensemble.append(self.residual, scale=self.shrinkage * tau)
        self._freeze_extractor()
        self._after_merge(tau)

    def _freeze_extractor(self) -> None:
        ensemble = cast(SharedExtractorEnsemble, self.target.ensemble)  # set by __init__
        if self.shared and self.residual.extractor is not ensemble.extractor:
            # the residual uses the frozen shared module itself (in evaluation mode, see set_training_mode)
            self.residual.extractor = ensemble.extractor
            self.__dict__.pop("_mode_modules", None)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        if mode and self.shared:
            for module in self.residual.extractor.modules():
                object.__setattr__(module, "training", False)

    @th.no_grad()
    def reset_residual(self, initial: bool = False) -> None:
        """
        Re-initialise the residual according to ``residual_init``: extractor and Q head before the first merge, the
        Q head only afterwards.

        :param initial: The first residual
        """
        if not self.shared:
            super().reset_residual(initial)
            return
        linears = [module for module in self.residual.head.modules() if isinstance(module, nn.Linear)]
        for linear in linears if self.residual_init != "warm_start" else linears[-1:]:
            linear.reset_parameters()
        if self.residual_init != "warm_start":
            for norm in norm_layers(self.residual.head):
                norm.reset_parameters()
        if self.residual_init in ("zero_output", "warm_start"):
            linears[-1].weight.zero_()
            linears[-1].bias.zero_()


def _freeze_shared_extractor_hook(module: SharedExtractorBoostedQNetwork, incompatible_keys: Any) -> None:
    # a loaded grown ensemble: the residual's extractor is the frozen shared one
    module._freeze_extractor()


def make_q_net(net_args: dict[str, Any], share_features_extractor: bool = False) -> BoostedQNetwork:
    """
    The acting network of a policy: one shared parameter-free extractor (:class:`BoostedQNetwork`), or, for a
    trainable extractor (``NatureCNN``, ``CombinedExtractor`` with image keys, ...), one per member
    (:class:`MemberBoostedQNetwork`; :class:`SharedExtractorBoostedQNetwork` with ``share_features_extractor``).

    :param net_args: The keyword arguments of the network (``features_extractor`` included)
    :param share_features_extractor: Share the first residual's extractor among all members (trainable extractors)
    :return: The network
    """
    if not any(param.requires_grad for param in net_args["features_extractor"].parameters()):
        return BoostedQNetwork(**net_args)
    if share_features_extractor:
        return SharedExtractorBoostedQNetwork(**net_args)
    return MemberBoostedQNetwork(**net_args)
