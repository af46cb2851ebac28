"""
Policies for Boosted DQN.

The boosted Q-function is the additive model ``Q~ = Q^T + Q^R``:

- ``Q^T`` (:class:`FusedEnsemble`, wrapped by :class:`BoostedTargetNetwork`) is the frozen sum of all merged residual
  networks, evaluated in one fused pass: the first layers of all members are one concatenated matrix product, the
  deeper hidden layers are batched per-member products (the block-diagonal product of the thesis, eq. 4.2, without
  storing its zeros), and the output layers are again one concatenated product whose result is the sum over members.
- ``Q^R`` is a fresh trainable MLP (the *residual*), the only part handed to the optimizer.

:meth:`BoostedQPolicy.merge` adds the residual to the ensemble and starts a new one.
"""

import hashlib
import itertools
import math
from collections.abc import Sequence
from typing import Any, ClassVar, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_bdqn.bdqn.options import check_residual_options, check_spaces


def _frozen(tensor: th.Tensor) -> nn.Parameter:
    return nn.Parameter(tensor, requires_grad=False)


def _recompute_fingerprint_hook(module: "FusedEnsemble", incompatible_keys: Any) -> None:
    module._recompute_fingerprint()


def _compact_state_dict_hook(module: "FusedEnsemble", state_dict: dict[str, Any], prefix: str, local_metadata: Any) -> None:
    # The parameters are views of storages with spare capacity: save only the members' values, not the spare rows
    for key, value in state_dict.items():
        if key.startswith(prefix) and not isinstance(value, nn.Parameter) and _has_spare_capacity(value):
            state_dict[key] = value.clone()
    if module._modules.get("groups"):  # FusedEnsemble (the CNN ensembles share this hook)
        # Members of several architectures: their hidden sizes in merge order rebuild the groups at loading
        state_dict[prefix + "member_widths"] = th.tensor(module.member_widths, dtype=th.int64).reshape(
            module.n_members, len(module.net_arch)
        )


def _has_spare_capacity(tensor: th.Tensor) -> bool:
    return tensor.untyped_storage().nbytes() > tensor.numel() * tensor.element_size()


#: Growth factor of the storages of :class:`FusedEnsemble` when they are full: a merge then copies the ensemble once,
#: so merges cost amortised O(one member) and the storages hold at most this factor times the members' bytes.
CAPACITY_GROWTH = 1.5


class FusedEnsemble(nn.Module):
    """
    The frozen sum of merged MLP members, evaluated in one pass with no Python loop over members.

    With ``M`` members, input dimension ``D``, hidden sizes ``h_1 .. h_L`` and ``A`` outputs, it stores:

    - ``first_weight`` ``[M * h_1, D]`` and ``first_bias`` ``[M * h_1]``: the first layers of all members concatenated
      (thesis eq. 4.1), one ``F.linear`` for all members;
    - ``hidden_weights[i]`` ``[M, h_{i+2}, h_{i+1}]`` and ``hidden_biases[i]`` ``[M, h_{i+2}]``: deeper hidden layers,
      applied as one batched matrix product (``baddbmm``), the block-diagonal product without its zeros;
    - ``output_weight`` ``[M * h_L, A]`` (transposed, so the concatenated product needs no copy) and
      ``output_bias`` ``[M, A]``: the output layers; the concatenated product sums the members' outputs.

    Memory is linear in the number of members. With no hidden layer (``net_arch=[]``) the members are linear maps
    and only ``output_weight`` ``[M * D, A]`` is stored.

    The parameters are views of storages with spare capacity (grown by :data:`CAPACITY_GROWTH` when full), so a
    merge copies one member, not the whole ensemble (amortised); ``state_dict`` holds only the members' values.
    A member with a non-finite parameter (NaN or inf) is refused.

    Members of other hidden sizes (same depth, e.g. from ``BDQN(residual_schedule=...)``) live in ``groups``: one
    ensemble of this class per architecture, in order of first appearance, each evaluated in its own fused pass, so
    ``forward`` loops over architectures, never over members. Their order of merge is kept (:meth:`member_state`,
    :attr:`fingerprint`); ``state_dict`` then carries ``member_widths`` ``[M, L]`` (hidden sizes of every member, in
    merge order) so that loading rebuilds the groups.

    :param input_dim: Dimension of the (flattened) features
    :param n_outputs: Number of outputs (actions)
    :param net_arch: Hidden layer sizes of every member
    :param activation_fn: Element-wise activation function applied after each hidden layer
    """

    def __init__(
        self,
        input_dim: int,
        n_outputs: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.n_outputs = n_outputs
        self.net_arch = list(net_arch)
        self.activation = activation_fn()
        self._init_empty()
        # Ensembles of the members of other hidden sizes, one per architecture (see the class docstring)
        self.groups = nn.ModuleList()
        # Group of every member in merge order (0: this ensemble's own members, g + 1: groups[g]); empty while all are own
        self._member_groups: list[int] = []
        self._fingerprint = ""
        # Storages with spare capacity behind the parameters, by parameter name (not part of the state)
        self._storages: dict[str, th.Tensor] = {}
        # after the whole ensemble (children included) is loaded
        self.register_load_state_dict_post_hook(_recompute_fingerprint_hook)
        self.register_state_dict_post_hook(_compact_state_dict_hook)

    def _init_empty(self) -> None:
        arch = self.net_arch
        if arch:
            self.first_weight = _frozen(th.empty(0, self.input_dim))
            self.first_bias = _frozen(th.empty(0))
        self.hidden_weights = nn.ParameterList([_frozen(th.empty(0, out, inp)) for inp, out in itertools.pairwise(arch)])
        self.hidden_biases = nn.ParameterList([_frozen(th.empty(0, out)) for out in arch[1:]])
        self.output_weight = _frozen(th.empty(0, self.n_outputs))
        self.output_bias = _frozen(th.empty(0, self.n_outputs))

    @property
    def _group_list(self) -> Sequence["FusedEnsemble"]:
        """:attr:`groups`, typed (``nn.ModuleList`` is typed as holding any ``nn.Module``); no copy, for the forward pass."""
        return cast(Sequence[FusedEnsemble], self.groups)

    @property
    def n_members(self) -> int:
        """Number of merged members (of all groups)."""
        return self.output_bias.shape[0] + sum(group.output_bias.shape[0] for group in self._group_list)

    @property
    def member_widths(self) -> list[list[int]]:
        """The hidden sizes of every member, in merge order."""
        archs = [self.net_arch, *(group.net_arch for group in self._group_list)]
        return [list(archs[group]) for group in self._group_of_members()]

    def _group_of_members(self) -> list[int]:
        """Group of every member in merge order (0 for this ensemble's own members)."""
        if len(self._member_groups) != self.n_members:
            # all members are this ensemble's own (no group was ever used)
            return [0] * self.n_members
        return self._member_groups

    def _locate(self, index: int) -> tuple["FusedEnsemble", int]:
        """The ensemble (this one or a group) holding member ``index`` and the member's index there."""
        if not self.groups:
            return self, index
        member_groups = self._group_of_members()
        group = member_groups[index]
        local = member_groups[:index].count(group)
        return (self if group == 0 else self._group_list[group - 1]), local

    @property
    def member_numel(self) -> int:
        """Number of parameters of one member."""
        dims = [self.input_dim, *self.net_arch, self.n_outputs]
        return sum(n_in * n_out + n_out for n_in, n_out in itertools.pairwise(dims))

    @property
    def member_nbytes(self) -> int:
        """Bytes of one member's parameters."""
        return self.member_numel * self.output_bias.element_size()

    @property
    def nbytes(self) -> int:
        """Bytes of the members' parameters (without the storages' spare capacity)."""
        own = self.output_bias.shape[0] * self.member_nbytes
        return own + sum(group.nbytes for group in self._group_list)

    @property
    def fingerprint(self) -> str:
        """
        A digest of the members' values, chained member by member (O(one member) per merge): equal for equal
        ensembles in any process, so values computed from the ensemble (e.g. cached targets) can be checked against it.
        """
        return self._fingerprint

    def _chain_fingerprint(self, previous: str, index: int) -> str:
        digest = hashlib.blake2b(previous.encode(), digest_size=16)
        for weight, bias in self.member_state(index):
            digest.update(weight.detach().cpu().contiguous().numpy().tobytes())
            digest.update(bias.detach().cpu().contiguous().numpy().tobytes())
        return digest.hexdigest()

    def _recompute_fingerprint(self) -> None:
        fingerprint = ""
        for index in range(self.n_members):
            fingerprint = self._chain_fingerprint(fingerprint, index)
        self._fingerprint = fingerprint

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        Sum of all members' outputs.

        :param features: Input features ``[batch, input_dim]``
        :return: ``[batch, n_outputs]``, zeros when the ensemble is empty
        """
        if self.groups and len(self.net_arch) == 1 and self.n_members:
            # One hidden layer: members of any widths fuse into one concatenated pass
            first_weight, first_bias, output_weight, bias = self._one_layer_concatenation()
            hidden = self.activation(nn.functional.linear(features, first_weight, first_bias))
            return th.addmm(bias, hidden, output_weight)
        values = self._forward_own(features)
        for group in self._group_list:
            values = values + group._forward_own(features)
        return values

    def _one_layer_concatenation(self) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        The first layers, output layers and summed output biases of all groups of one-hidden-layer members,
        concatenated along the hidden units (rebuilt when the members change: cached by fingerprint and device).
        """
        key = (self._fingerprint, self.output_bias.device, self.output_bias.dtype)
        cached: tuple[Any, tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]] | None = self.__dict__.get("_concatenation")
        if cached is None or cached[0] != key:
            ensembles = [self, *self._group_list]
            tensors = (
                th.cat([ensemble.first_weight for ensemble in ensembles]),
                th.cat([ensemble.first_bias for ensemble in ensembles]),
                th.cat([ensemble.output_weight for ensemble in ensembles]),
                th.cat([ensemble.output_bias for ensemble in ensembles]).sum(dim=0),
            )
            first_weight, first_bias, output_weight, bias = (tensor.detach() for tensor in tensors)
            cached = (key, (first_weight, first_bias, output_weight, bias))
            self.__dict__["_concatenation"] = cached
        return cached[1]

    def member_outputs(self, features: th.Tensor) -> th.Tensor:
        """
        Every member's output separately (for analysis: one pass per member).

        :param features: Input features ``[batch, input_dim]``
        :return: ``[n_members, batch, n_outputs]``, in merge order; they sum to ``forward(features)``
        """
        outputs = []
        for index in range(self.n_members):
            hidden = features
            layers = self.member_state(index)
            for weight, bias in layers[:-1]:
                hidden = self.activation(nn.functional.linear(hidden, weight, bias))
            outputs.append(nn.functional.linear(hidden, *layers[-1]))
        return th.stack(outputs) if outputs else features.new_zeros(0, features.shape[0], self.n_outputs)

    def _forward_own(self, features: th.Tensor) -> th.Tensor:
        """Sum of this ensemble's own members' outputs (not its groups')."""
        n_members = self.output_bias.shape[0]
        if n_members == 0:
            return features.new_zeros(features.shape[0], self.n_outputs)
        bias = self.output_bias.sum(dim=0)
        if not self.net_arch:
            # Linear members: the sum of linear maps is one linear map
            return th.addmm(bias, features, self.output_weight.view(n_members, self.input_dim, self.n_outputs).sum(dim=0))
        batch_size = features.shape[0]
        # [batch, n_members * h_1]
        hidden = self.activation(nn.functional.linear(features, self.first_weight, self.first_bias))
        if len(self.net_arch) == 1:
            # [batch, n_members * h_1] @ [n_members * h_1, n_outputs]: sums the members' outputs
            return th.addmm(bias, hidden, self.output_weight)
        # [n_members, batch, h_1]
        hidden = hidden.view(batch_size, n_members, self.net_arch[0]).transpose(0, 1)
        for weight, layer_bias in zip(self.hidden_weights, self.hidden_biases, strict=True):
            # [n_members, batch, h_out] = bias + [n_members, batch, h_in] @ [n_members, h_in, h_out]
            hidden = self.activation(th.baddbmm(layer_bias.unsqueeze(1), hidden, weight.transpose(1, 2)))
        out_weight = self.output_weight.view(n_members, self.net_arch[-1], self.n_outputs)
        # [n_members, batch, n_outputs] summed over members
        return th.bmm(hidden, out_weight).sum(dim=0) + bias

    @staticmethod
    def _linears(mlp: nn.Module) -> list[nn.Linear]:
        return [module for module in mlp.modules() if isinstance(module, nn.Linear)]

    @th.no_grad()
    def append(self, mlp: nn.Module, scale: float = 1.0, other_widths: bool = False) -> None:
        """
        Add a copy of an MLP (built by ``create_mlp`` with this ensemble's architecture) as a new member.

        :param mlp: The network to add; its parameters are copied, it stays independent of the ensemble
        :param scale: Factor on the member's output (its output layer is scaled): the ensemble becomes
            ``sum + scale * mlp``
        :param other_widths: Accept hidden sizes other than ``net_arch`` (same depth, same input and output): the
            member joins the group of its architecture (see the class docstring). ``False`` refuses them
        """
        linears = self._linears(mlp)
        dims = [self.input_dim, *self.net_arch, self.n_outputs]
        expected = list(itertools.pairwise(dims))
        shapes = [(linear.in_features, linear.out_features) for linear in linears]
        widths = [linear.out_features for linear in linears[:-1]]
        same_depth = len(widths) == len(self.net_arch) and bool(self.net_arch)
        if other_widths and shapes != expected and same_depth and shapes[0][0] == self.input_dim:
            if shapes[-1][1] == self.n_outputs:
                self._append_to_group(mlp, widths, scale)
                return
        if shapes != expected:
            raise ValueError(f"Cannot merge a network with layers {shapes} into an ensemble with layers {expected}")
        self._append_own(linears, scale)
        if self.groups:
            self._member_groups.append(0)
        self._fingerprint = self._chain_fingerprint(self._fingerprint, self.n_members - 1)

    def _append_to_group(self, mlp: nn.Module, widths: list[int], scale: float) -> None:
        """Add a member of other hidden sizes (same depth) to the group of its architecture."""
        linears = self._linears(mlp)
        self._check_finite(linears, scale)
        archs = [group.net_arch for group in self._group_list]
        if widths in archs:
            position = archs.index(widths)
        else:
            group = FusedEnsemble(self.input_dim, self.n_outputs, widths, type(self.activation))
            self.groups.append(group.to(device=self.output_bias.device, dtype=self.output_bias.dtype))
            position = len(self.groups) - 1
        member_groups = self._group_of_members()
        group = self._group_list[position]
        group._append_own(linears, scale)
        self._member_groups = [*member_groups, position + 1]
        self._fingerprint = self._chain_fingerprint(self._fingerprint, self.n_members - 1)

    def _append_own(self, linears: list[nn.Linear], scale: float) -> None:
        """Append a member of this ensemble's architecture (shapes already checked) to its own storages."""
        self._check_finite(linears, scale)
        last = linears[-1]
        if self.net_arch:
            first = linears[0]
            self.first_weight = self._appended("first_weight", self.first_weight, first.weight)
            self.first_bias = self._appended("first_bias", self.first_bias, first.bias)
        for i, linear in enumerate(linears[1:-1]):
            self.hidden_weights[i] = self._appended(f"hidden_weights.{i}", self.hidden_weights[i], linear.weight.unsqueeze(0))
            self.hidden_biases[i] = self._appended(f"hidden_biases.{i}", self.hidden_biases[i], linear.bias.unsqueeze(0))
        self.output_weight = self._appended("output_weight", self.output_weight, scale * last.weight.t())
        self.output_bias = self._appended("output_bias", self.output_bias, scale * last.bias.unsqueeze(0))

    def _check_finite(self, linears: list[nn.Linear], scale: float) -> None:
        values = th.cat([tensor.reshape(-1) for linear in linears for tensor in (linear.weight, linear.bias)])
        if not (math.isfinite(scale) and bool(th.isfinite(values).all())):
            raise ValueError(
                f"Cannot merge a network with non-finite parameters (NaN or inf) into the ensemble of {self.n_members} "
                "members: it would corrupt every later output"
            )

    def _appended(self, name: str, current: th.Tensor, rows: th.Tensor) -> nn.Parameter:
        """
        ``th.cat([current, rows])`` as a frozen parameter that is a prefix view of a storage with spare capacity:
        only ``rows`` is copied unless the storage is full (then it grows by :data:`CAPACITY_GROWTH`).

        :param name: Name of the parameter (key of its storage)
        :param current: The parameter now, ``[n, *shape]``
        :param rows: The rows to append, ``[k, *shape]``
        :return: The parameter ``[n + k, *shape]``
        """
        n_rows, n_new = current.shape[0], rows.shape[0]
        storages: dict[str, th.Tensor] = self.__dict__.setdefault("_storages", {})  # also for ensembles unpickled from before
        storage = storages.get(name)
        is_prefix = (
            storage is not None
            and storage.device == current.device
            and storage.dtype == current.dtype
            and storage.shape[1:] == current.shape[1:]
            and (n_rows == 0 or storage.data_ptr() == current.data_ptr())
        )
        if storage is None or not is_prefix or storage.shape[0] < n_rows + n_new:
            capacity = max(n_rows + n_new, math.ceil(CAPACITY_GROWTH * (n_rows + n_new)))
            storage = current.new_empty((capacity, *current.shape[1:]))
            storage[:n_rows] = current
            storages[name] = storage
        storage[n_rows : n_rows + n_new] = rows
        return _frozen(storage[: n_rows + n_new])

    def _apply(self, fn: Any, recurse: bool = True) -> "FusedEnsemble":
        # Moved or converted parameters are no longer views of the storages: new ones are made at the next merge
        self.__dict__.get("_storages", {}).clear()
        return super()._apply(fn, recurse)

    def member_state(self, index: int) -> list[tuple[th.Tensor, th.Tensor]]:
        """
        The ``(weight, bias)`` pairs of one member, in ``nn.Linear`` layout (``weight`` is ``[out, in]``).

        :param index: Index of the member, in merge order
        :return: One pair per layer, first to last
        """
        if not -self.n_members <= index < self.n_members:
            raise IndexError(f"member index {index} out of range for an ensemble of {self.n_members} members")
        index %= self.n_members
        ensemble, index = self._locate(index)
        return ensemble._own_member_state(index)

    def _own_member_state(self, index: int) -> list[tuple[th.Tensor, th.Tensor]]:
        layers = []
        if self.net_arch:
            h_1 = self.net_arch[0]
            rows = slice(index * h_1, (index + 1) * h_1)
            layers.append((self.first_weight[rows], self.first_bias[rows]))
        for weight, bias in zip(self.hidden_weights, self.hidden_biases, strict=True):
            layers.append((weight[index], bias[index]))
        last_dim = self.net_arch[-1] if self.net_arch else self.input_dim
        rows = slice(index * last_dim, (index + 1) * last_dim)
        layers.append((self.output_weight[rows].t(), self.output_bias[index]))
        return layers

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:  # type: ignore[override]
        # Resize to the stored member count before loading, so a checkpoint of a grown ensemble loads into a fresh one.
        # Shapes other than the member dimension are left alone: a different architecture still fails loudly.
        widths = state_dict.pop(prefix + "member_widths", None)
        if widths is not None or self.groups or self._member_groups:
            self._rebuild_groups([] if widths is None else [list(map(int, row)) for row in widths.tolist()])
        key = prefix + "output_bias"
        if key in state_dict:
            n_members = state_dict[key].shape[0]
            if n_members != self.output_bias.shape[0]:
                self._resize(n_members)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _rebuild_groups(self, widths: list[list[int]]) -> None:
        """Empty groups for members of these hidden sizes (merge order), before their values are loaded."""
        archs: list[list[int]] = []
        member_groups = []
        for row in widths:
            if row == self.net_arch:
                member_groups.append(0)
                continue
            if row not in archs:
                archs.append(row)
            member_groups.append(archs.index(row) + 1)
        groups: list[FusedEnsemble] = []
        for arch in archs:
            group = FusedEnsemble(self.input_dim, self.n_outputs, arch, type(self.activation))
            group._resize(sum(1 for g in member_groups if g == len(groups) + 1))
            groups.append(group.to(device=self.output_bias.device, dtype=self.output_bias.dtype))
        self.groups = nn.ModuleList(groups)
        self._member_groups = member_groups if archs else []

    def _resize(self, n_members: int) -> None:
        self.__dict__.get("_storages", {}).clear()
        device = self.output_bias.device
        dtype = self.output_bias.dtype
        arch = self.net_arch
        if arch:
            self.first_weight = _frozen(th.zeros(n_members * arch[0], self.input_dim, device=device, dtype=dtype))
            self.first_bias = _frozen(th.zeros(n_members * arch[0], device=device, dtype=dtype))
        for i, (inp, out) in enumerate(itertools.pairwise(arch)):
            self.hidden_weights[i] = _frozen(th.zeros(n_members, out, inp, device=device, dtype=dtype))
            self.hidden_biases[i] = _frozen(th.zeros(n_members, out, device=device, dtype=dtype))
        last_dim = arch[-1] if arch else self.input_dim
        self.output_weight = _frozen(th.zeros(n_members * last_dim, self.n_outputs, device=device, dtype=dtype))
        self.output_bias = _frozen(th.zeros(n_members, self.n_outputs, device=device, dtype=dtype))

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, input_dim={self.input_dim}, net_arch={self.net_arch}, n_outputs={self.n_outputs}"


class BoostedTargetNetwork(BasePolicy):
    """
    The frozen target ``Q^T``: the sum of all merged residuals, with the features extractor in front.

    It plays the role of SB3 DQN's ``q_net_target``: ``q_net_target(obs)`` gives ``Q^T(obs, .)``.

    :param observation_space: Observation space
    :param action_space: Action space
    :param features_extractor: Features extractor (shared with the residual; it has no trainable parameters)
    :param features_dim: Number of features
    :param net_arch: Hidden layer sizes of each member
    :param activation_fn: Activation function
    :param normalize_images: Whether to normalize images or not
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.ensemble = FusedEnsemble(features_dim, int(action_space.n), net_arch, activation_fn)
        self.set_training_mode(False)

    @property
    def n_members(self) -> int:
        """Number of merged members."""
        return self.ensemble.n_members

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observation
        :return: ``Q^T(obs, .)``, ``[batch, n_actions]``
        """
        return self.ensemble(self.extract_features(obs, self.features_extractor))

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self(observation).argmax(dim=1).reshape(-1)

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
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        residual_init: str = "zero_output",
        shrinkage: float = 1.0,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        check_residual_options(residual_init, shrinkage)
        self.shrinkage = float(shrinkage)
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.residual_init = residual_init
        self.target = BoostedTargetNetwork(
            observation_space,
            action_space,
            features_extractor,
            features_dim,
            net_arch,
            activation_fn,
            normalize_images,
        )
        self.residual = nn.Sequential(*create_mlp(features_dim, int(action_space.n), net_arch, activation_fn))
        self.reset_residual(initial=True)
        #: Vector observations through a FlattenExtractor: the features are the observations as float
        self.features_are_obs = (
            type(features_extractor) is FlattenExtractor
            and isinstance(observation_space, spaces.Box)
            and len(observation_space.shape) == 1
        )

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
        linears = FusedEnsemble._linears(self.residual)
        for linear in linears if initial or self.residual_init != "warm_start" else linears[-1:]:
            linear.reset_parameters()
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
        return [linear.out_features for linear in FusedEnsemble._linears(self.residual)[:-1]]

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
        residual = nn.Sequential(*create_mlp(self.features_dim, int(self.action_space.n), net_arch, self.activation_fn))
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
        return self.target.ensemble(features) + self.residual(features)

    def residual_forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observation
        :return: ``Q^R(obs, .)``, ``[batch, n_actions]``
        """
        return self.residual(self.features(obs))

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self(observation).argmax(dim=1).reshape(-1)

    def merge(self) -> None:
        """
        ``Q^T <- Q^T + nu * Q^R``, then a new residual according to ``residual_init``.
        With ``shrinkage`` 1, ``Q~`` before equals ``Q^T`` after.
        """
        ensemble = self.target.ensemble
        if isinstance(ensemble, FusedEnsemble):
            # the residual may have other hidden sizes than net_arch (BDQN's residual_schedule)
            ensemble.append(self.residual, scale=self.shrinkage, other_widths=True)
        else:
            ensemble.append(self.residual, scale=self.shrinkage)
        self.reset_residual()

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
            )
        )
        return data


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
        the residual (see :mod:`sb3_bdqn.bdqn.cnn`)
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
    """

    q_net: BoostedQNetwork
    _supported_extractors: ClassVar[tuple[type[BaseFeaturesExtractor], ...]] = (FlattenExtractor, CombinedExtractor)

    def __init__(
        self,
        observation_space: spaces.Space,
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
        if any(not isinstance(size, int) or size <= 0 for size in net_arch):
            raise ValueError(f"net_arch must be a list of positive layer sizes, got {net_arch!r}")
        check_residual_options(residual_init, shrinkage)
        self.net_arch = list(net_arch)
        self.activation_fn = activation_fn
        self.residual_init = residual_init
        self.shrinkage = float(shrinkage)
        self.reset_optimizer = reset_optimizer
        self.net_args = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "net_arch": self.net_arch,
            "activation_fn": self.activation_fn,
            "normalize_images": normalize_images,
            "residual_init": residual_init,
            "shrinkage": self.shrinkage,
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
        if any(param.requires_grad for param in net_args["features_extractor"].parameters()):
            # A trainable extractor (NatureCNN, CombinedExtractor with image keys, ...): one per member
            from sb3_bdqn.bdqn.cnn import MemberBoostedQNetwork

            return MemberBoostedQNetwork(**net_args)
        return BoostedQNetwork(**net_args)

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

    def merge(self) -> None:
        """
        ``Q^T <- Q^T + nu * Q^R``; start a fresh residual and, if ``reset_optimizer``, a fresh optimizer state.
        The learning rate and other hyperparameters of the optimizer are kept.
        """
        self.q_net.merge()
        if self.reset_optimizer:
            # Keep param groups (learning rate set by the schedule), drop moments and step counters
            self.optimizer.state.clear()

    def set_residual_arch(self, net_arch: list[int]) -> bool:
        """
        Replace the residual by a new one of these hidden sizes (see :meth:`BoostedQNetwork.set_residual_arch`), with a
        new optimizer over its parameters (same class, keyword arguments and current learning rate; a fresh state
        whatever ``reset_optimizer``: moments of other shapes cannot carry over).

        :param net_arch: Hidden layer sizes of the new residual
        :return: Whether the residual was replaced
        """
        if not self.q_net.set_residual_arch(net_arch):
            return False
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

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        """
        ``nn.Module.load_state_dict``; a residual of other hidden sizes (saved by a model with a residual schedule)
        first rebuilds this policy's residual and optimizer with those sizes.
        """
        prefix = "q_net.residual."
        weights = sorted(
            (int(key[len(prefix) :].split(".")[0]), value)
            for key, value in state_dict.items()
            if key.startswith(prefix) and key.endswith(".weight") and key[len(prefix) :].split(".")[0].isdigit()
        )
        if weights and isinstance(self.q_net, BoostedQNetwork) and type(self.q_net.residual) is nn.Sequential:
            saved_arch = [int(value.shape[0]) for _, value in weights[:-1]]
            if len(saved_arch) == len(self.net_arch) and saved_arch != self.q_net.residual_arch:
                self.set_residual_arch(saved_arch)
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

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
            )
        )
        return data


class MultiInputBoostedQPolicy(BoostedQPolicy):
    """
    Boosted Q policy for ``Dict`` observations: vector entries are flattened and concatenated; with image entries,
    every member has its own ``CombinedExtractor`` (a ``NatureCNN`` per image key, see :mod:`sb3_bdqn.bdqn.cnn`).
    See :class:`BoostedQPolicy` for the parameters.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        residual_init: str = "zero_output",
        shrinkage: float = 1.0,
        reset_optimizer: bool = True,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            residual_init,
            shrinkage,
            reset_optimizer,
        )


MlpPolicy = BoostedQPolicy
MultiInputPolicy = MultiInputBoostedQPolicy
