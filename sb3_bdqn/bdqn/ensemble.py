"""
The frozen ensembles of merged members: :class:`GrowableEnsemble`, the storage and fingerprint that every ensemble kind
shares, and :class:`FusedEnsemble`, the fused sum of MLP members (the ensembles of members with their own features
extractor are in :mod:`sb3_bdqn.bdqn.member_ensemble`).
"""

import hashlib
import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.nn import functional as F


def frozen(tensor: th.Tensor) -> nn.Parameter:
    """A parameter that takes no gradient (a merged member's values)."""
    return nn.Parameter(tensor, requires_grad=False)


def linear_layers(mlp: nn.Module) -> list[nn.Linear]:
    """The ``nn.Linear`` layers of a network, first to last."""
    return [module for module in mlp.modules() if isinstance(module, nn.Linear)]


def norm_layers(mlp: nn.Module) -> list[nn.LayerNorm]:
    """The ``nn.LayerNorm`` layers of a network, first to last."""
    return [module for module in mlp.modules() if isinstance(module, nn.LayerNorm)]


def member_mlp(
    input_dim: int, n_outputs: int, net_arch: list[int], activation_fn: type[nn.Module], layer_norm: bool = False
) -> nn.Sequential:
    """
    One member's MLP, as SB3's ``create_mlp`` builds it: ``Linear``, (``LayerNorm``,) activation per hidden layer,
    then the output ``Linear``.

    :param input_dim: Dimension of the features
    :param n_outputs: Number of outputs (actions)
    :param net_arch: Hidden layer sizes
    :param activation_fn: Activation function
    :param layer_norm: A ``LayerNorm`` (PyTorch's defaults: affine, ``eps=1e-5``) after each hidden ``Linear``, before
        its activation, as in PQN (Gallici et al., 2025)
    :return: The network
    """
    post_linear_modules: list[type[nn.Module]] | None = [nn.LayerNorm] if layer_norm else None
    return nn.Sequential(*create_mlp(input_dim, n_outputs, net_arch, activation_fn, post_linear_modules=post_linear_modules))


def _has_spare_capacity(tensor: th.Tensor) -> bool:
    return tensor.untyped_storage().nbytes() > tensor.numel() * tensor.element_size()


def _recompute_fingerprint_hook(module: "GrowableEnsemble", incompatible_keys: Any) -> None:
    module._recompute_fingerprint()


def _compact_state_dict_hook(module: "GrowableEnsemble", state_dict: dict[str, Any], prefix: str, local_metadata: Any) -> None:
    if module.n_members == 0:
        # The empty sum has no values: no entries (zero-size tensors would look unchanged to any comparison of values)
        for key in [key for key in state_dict if key.startswith(prefix)]:
            del state_dict[key]
        return
    # The parameters are views of storages with spare capacity: save only the members' values, not the spare rows
    for key, value in state_dict.items():
        if key.startswith(prefix) and not isinstance(value, nn.Parameter) and _has_spare_capacity(value):
            state_dict[key] = value.clone()
    module._add_state(state_dict, prefix)


#: Growth factor of the storages of the ensembles when they are full: a merge then copies the ensemble once,
#: so merges cost amortised O(one member) and the storages hold at most this factor times the members' bytes.
CAPACITY_GROWTH = 1.5


class GrowableEnsemble(nn.Module):
    """
    What every ensemble of merged members shares: frozen parameters that are prefix views of storages with spare
    capacity (grown by :data:`CAPACITY_GROWTH` when full), so that a merge copies one member, not the whole ensemble
    (amortised), and ``state_dict`` holds only the members' values; and a :attr:`fingerprint` of the members' values,
    chained member by member. Subclasses give :attr:`n_members`, :meth:`member_tensors` and ``_make_empty``.

    The empty ensemble (before the first merge) has zero-size parameters but no ``state_dict`` entries: the empty sum
    has no values to store. A ``state_dict`` without entries of the ensemble loads as the empty ensemble.
    """

    def __init__(self) -> None:
        super().__init__()
        self._fingerprint = ""
        # Storages with spare capacity behind the parameters, by parameter name (not part of the state)
        self._storages: dict[str, th.Tensor] = {}
        # after the whole ensemble (children included) is loaded (torch leaves the hooks' registration unannotated)
        self.register_load_state_dict_post_hook(_recompute_fingerprint_hook)  # type: ignore[no-untyped-call]
        self.register_state_dict_post_hook(_compact_state_dict_hook)  # type: ignore[no-untyped-call]

    @property
    def n_members(self) -> int:
        """Number of merged members."""
        raise NotImplementedError

    def member_tensors(self, index: int) -> list[th.Tensor]:
        """The values of one member that its fingerprint digests, in a fixed order."""
        raise NotImplementedError

    @property
    def fingerprint(self) -> str:
        """
        A digest of the members' values, chained member by member (O(one member) per merge): equal for equal
        ensembles in any process, so values computed from the ensemble (e.g. cached targets) can be checked against it.
        """
        return self._fingerprint

    def _chain_fingerprint(self, previous: str, index: int) -> str:
        digest = hashlib.blake2b(previous.encode(), digest_size=16)
        for tensor in self.member_tensors(index):
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        return digest.hexdigest()

    def _recompute_fingerprint(self) -> None:
        fingerprint = ""
        for index in range(self.n_members):
            fingerprint = self._chain_fingerprint(fingerprint, index)
        self._fingerprint = fingerprint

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
        storages = self._storages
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
        return frozen(storage[: n_rows + n_new])

    def _apply(self, fn: Callable[[th.Tensor], th.Tensor], recurse: bool = True) -> "GrowableEnsemble":
        # Moved or converted parameters are no longer views of the storages: new ones are made at the next merge
        self._storages.clear()
        # torch leaves Module._apply unannotated; it returns the module
        return cast(GrowableEnsemble, super()._apply(fn, recurse))  # type: ignore[no-untyped-call]

    def _add_state(self, state_dict: dict[str, Any], prefix: str) -> None:
        """Add entries to the ensemble's ``state_dict`` (none here)."""

    def _append_member(self, member: nn.Module) -> None:
        """Add a copy of a network as a new member (for :meth:`reset_to`)."""
        raise NotImplementedError

    @th.no_grad()
    def reset_to(self, members: Sequence[nn.Module]) -> None:
        """
        Replace every member by copies of these networks, in this order: the ensemble becomes their sum (e.g. one
        network distilled from the sum, see ``BDQN(consolidate_every=...)``). The storages are released, the
        fingerprint is the chain of the new members (as for an ensemble grown from empty by merging them, so
        ``state_dict`` and loading stay exact). If a network is refused (another architecture, a non-finite
        parameter), the ensemble is left as it was.

        :param members: The networks, each of a kind that a merge takes
        """
        state = self.state_dict()
        try:
            self._make_empty()
            self._fingerprint = ""
            for member in members:
                self._append_member(member)
        except BaseException:
            self.load_state_dict(state)
            raise

    def _make_empty(self) -> None:
        """Remove every member (zero-size parameters)."""
        raise NotImplementedError

    def _load_empty(self, state_dict: dict[str, Any], prefix: str) -> None:
        """
        A ``state_dict`` with no entry of this ensemble is the empty ensemble's (see ``state_dict``): empty this one
        and hand its (zero-size) tensors to the loading of its children, which look for their own keys.
        """
        if any(key.startswith(prefix) for key in state_dict):
            return
        if self.n_members:
            self._make_empty()
        for name, value in itertools.chain(self.named_parameters(), self.named_buffers()):
            state_dict[prefix + name] = value.detach()


class FusedEnsemble(GrowableEnsemble):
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

    With ``layer_norm=True`` every hidden layer of a member is ``Linear``, ``LayerNorm``, activation (see
    :func:`~sb3_bdqn.bdqn.ensemble.member_mlp`), and ``norm_weights[i]`` ``[M, h_{i+1}]`` and ``norm_biases[i]``
    ``[M, h_{i+1}]`` store the members' affine parameters of the ``LayerNorm`` of hidden layer ``i + 1``: the fused
    pass normalises each member over its own hidden units and applies its own weight and bias.

    The parameters are views of storages with spare capacity (grown by
    :data:`~sb3_bdqn.bdqn.ensemble.CAPACITY_GROWTH` when full), so a merge copies one member, not the whole ensemble
    (amortised); ``state_dict`` holds only the members' values. A member with a non-finite parameter (NaN or inf) is refused.

    Members of other hidden sizes (same depth, e.g. from ``BDQN(residual_schedule=...)``) live in ``groups``: one
    ensemble of this class per architecture, in order of first appearance, each evaluated in its own fused pass, so
    ``forward`` loops over architectures, never over members. Their order of merge is kept (:meth:`member_state`,
    :attr:`~sb3_bdqn.bdqn.ensemble.GrowableEnsemble.fingerprint`); ``state_dict`` then carries ``member_widths``
    ``[M, L]`` (hidden sizes of every member, in merge order) so that loading rebuilds the groups.

    :param input_dim: Dimension of the (flattened) features
    :param n_outputs: Number of outputs (actions)
    :param net_arch: Hidden layer sizes of every member
    :param activation_fn: Element-wise activation function applied after each hidden layer
    :param layer_norm: Whether the members have a ``LayerNorm`` after each hidden ``Linear`` (before the activation)
    """

    #: ``eps`` of the members' ``LayerNorm`` (PyTorch's default)
    norm_eps = 1e-5

    def __init__(
        self,
        input_dim: int,
        n_outputs: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.n_outputs = n_outputs
        self.net_arch = list(net_arch)
        self.layer_norm = bool(layer_norm)
        self.activation = activation_fn()
        self._init_empty()
        # Ensembles of the members of other hidden sizes, one per architecture (see the class docstring)
        self.groups = nn.ModuleList()
        # Group of every member in merge order (0: this ensemble's own members, g + 1: groups[g]); empty while all are own
        self._member_groups: list[int] = []

    def _init_empty(self) -> None:
        arch = self.net_arch
        if arch:
            self.first_weight = frozen(th.empty(0, self.input_dim))
            self.first_bias = frozen(th.empty(0))
        self.hidden_weights = nn.ParameterList([frozen(th.empty(0, out, inp)) for inp, out in itertools.pairwise(arch)])
        self.hidden_biases = nn.ParameterList([frozen(th.empty(0, out)) for out in arch[1:]])
        norm_sizes = arch if self.layer_norm else []
        self.norm_weights = nn.ParameterList([frozen(th.empty(0, size)) for size in norm_sizes])
        self.norm_biases = nn.ParameterList([frozen(th.empty(0, size)) for size in norm_sizes])
        self.output_weight = frozen(th.empty(0, self.n_outputs))
        self.output_bias = frozen(th.empty(0, self.n_outputs))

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
        norms = 2 * sum(self.net_arch) if self.layer_norm else 0
        return sum(n_in * n_out + n_out for n_in, n_out in itertools.pairwise(dims)) + norms

    @property
    def member_nbytes(self) -> int:
        """Bytes of one member's parameters."""
        return self.member_numel * self.output_bias.element_size()

    @property
    def nbytes(self) -> int:
        """Bytes of the members' parameters (without the storages' spare capacity)."""
        own = self.output_bias.shape[0] * self.member_nbytes
        return own + sum(group.nbytes for group in self._group_list)

    def member_tensors(self, index: int) -> list[th.Tensor]:
        """
        The weights and biases of one member, layer by layer (see :meth:`member_state`), then those of its
        ``LayerNorm`` layers (:meth:`member_norms`).
        """
        pairs = [*self.member_state(index), *self.member_norms(index)]
        return [tensor for pair in pairs for tensor in pair]

    def _normalized(self, hidden: th.Tensor, index: int, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        """
        Every member's ``LayerNorm`` of hidden layer ``index + 1``: each member normalised over its own hidden units
        (the last dimension of ``hidden``), then its own weight and bias.

        :param hidden: ``[..., n_members, h]`` or (``weight`` and ``bias`` broadcast against it) ``[n_members, batch, h]``
        :param weight: The members' weights, broadcastable to ``hidden``
        :param bias: The members' biases, broadcastable to ``hidden``
        """
        # in place on layer_norm's output (which its backward does not use): a fraction of a broadcast addcmul's cost
        return F.layer_norm(hidden, (self.net_arch[index],), eps=self.norm_eps).mul_(weight).add_(bias)

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        Sum of all members' outputs.

        :param features: Input features ``[batch, input_dim]``
        :return: ``[batch, n_outputs]``, zeros when the ensemble is empty
        """
        if self.groups and len(self.net_arch) == 1 and self.n_members and not self.layer_norm:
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
        outputs = [self.member_output(features, index) for index in range(self.n_members)]
        return th.stack(outputs) if outputs else features.new_zeros(0, features.shape[0], self.n_outputs)

    def member_output(self, features: th.Tensor, index: int) -> th.Tensor:
        """
        One member's output (as stored: times the shrinkage it was merged with).

        :param features: Input features ``[batch, input_dim]``
        :param index: Index of the member, in merge order (``-1``: the last merged)
        :return: ``[batch, n_outputs]``
        """
        hidden = features
        layers = self.member_state(index)
        norms = self.member_norms(index)
        for layer, (weight, bias) in enumerate(layers[:-1]):
            hidden = nn.functional.linear(hidden, weight, bias)
            if norms:
                hidden = F.layer_norm(hidden, (hidden.shape[-1],), *norms[layer], eps=self.norm_eps)
            hidden = self.activation(hidden)
        return nn.functional.linear(hidden, *layers[-1])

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
        hidden = nn.functional.linear(features, self.first_weight, self.first_bias)
        if self.layer_norm:
            # [batch, n_members, h_1]: each member's LayerNorm over its own units
            members = hidden.view(batch_size, n_members, self.net_arch[0])
            hidden = self._normalized(members, 0, self.norm_weights[0], self.norm_biases[0]).view(batch_size, -1)
        hidden = self.activation(hidden)
        if len(self.net_arch) == 1:
            # [batch, n_members * h_1] @ [n_members * h_1, n_outputs]: sums the members' outputs
            return th.addmm(bias, hidden, self.output_weight)
        # [n_members, batch, h_1]
        hidden = hidden.view(batch_size, n_members, self.net_arch[0]).transpose(0, 1)
        for layer, (weight, layer_bias) in enumerate(zip(self.hidden_weights, self.hidden_biases, strict=True)):
            # [n_members, batch, h_out] = bias + [n_members, batch, h_in] @ [n_members, h_in, h_out]
            hidden = th.baddbmm(layer_bias.unsqueeze(1), hidden, weight.transpose(1, 2))
            if self.layer_norm:
                norm_weight, norm_bias = self.norm_weights[layer + 1], self.norm_biases[layer + 1]
                hidden = self._normalized(hidden, layer + 1, norm_weight.unsqueeze(1), norm_bias.unsqueeze(1))
            hidden = self.activation(hidden)
        out_weight = self.output_weight.view(n_members, self.net_arch[-1], self.n_outputs)
        # [n_members, batch, n_outputs] summed over members
        return th.bmm(hidden, out_weight).sum(dim=0) + bias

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
        linears = linear_layers(mlp)
        dims = [self.input_dim, *self.net_arch, self.n_outputs]
        expected = list(itertools.pairwise(dims))
        shapes = [(linear.in_features, linear.out_features) for linear in linears]
        widths = [linear.out_features for linear in linears[:-1]]
        self._check_norms(mlp, widths)
        same_depth = len(widths) == len(self.net_arch) and bool(self.net_arch)
        if other_widths and shapes != expected and same_depth and shapes[0][0] == self.input_dim:
            if shapes[-1][1] == self.n_outputs:
                self._append_to_group(mlp, widths, scale)
                return
        if shapes != expected:
            raise ValueError(f"Cannot merge a network with layers {shapes} into an ensemble with layers {expected}")
        self._append_own(linears, norm_layers(mlp), scale)
        if self.groups:
            self._member_groups.append(0)
        self._fingerprint = self._chain_fingerprint(self._fingerprint, self.n_members - 1)

    def _check_norms(self, mlp: nn.Module, widths: list[int]) -> None:
        """Refuse a network whose ``LayerNorm`` layers are not this ensemble's (one per hidden layer, or none)."""
        norms = [
            (tuple(norm.normalized_shape), norm.eps, norm.elementwise_affine, norm.bias is not None)
            for norm in norm_layers(mlp)
        ]
        expected = [((width,), self.norm_eps, True, True) for width in widths] if self.layer_norm else []
        if norms != expected:
            raise ValueError(
                f"Cannot merge a network with LayerNorm layers {norms} (shape, eps, affine, bias) into an ensemble of "
                f"members with {expected} (layer_norm={self.layer_norm})"
            )

    def _append_to_group(self, mlp: nn.Module, widths: list[int], scale: float) -> None:
        """Add a member of other hidden sizes (same depth) to the group of its architecture."""
        linears, norms = linear_layers(mlp), norm_layers(mlp)
        self._check_finite(linears, norms, scale)
        archs = [group.net_arch for group in self._group_list]
        if widths in archs:
            position = archs.index(widths)
        else:
            group = FusedEnsemble(self.input_dim, self.n_outputs, widths, type(self.activation), self.layer_norm)
            self.groups.append(group.to(device=self.output_bias.device, dtype=self.output_bias.dtype))
            position = len(self.groups) - 1
        member_groups = self._group_of_members()
        group = self._group_list[position]
        group._append_own(linears, norms, scale)
        self._member_groups = [*member_groups, position + 1]
        self._fingerprint = self._chain_fingerprint(self._fingerprint, self.n_members - 1)

    def _append_own(self, linears: list[nn.Linear], norms: list[nn.LayerNorm], scale: float) -> None:
        """Append a member of this ensemble's architecture (shapes already checked) to its own storages."""
        self._check_finite(linears, norms, scale)
        last = linears[-1]
        if self.net_arch:
            first = linears[0]
            self.first_weight = self._appended("first_weight", self.first_weight, first.weight)
            self.first_bias = self._appended("first_bias", self.first_bias, first.bias)
        for i, linear in enumerate(linears[1:-1]):
            self.hidden_weights[i] = self._appended(f"hidden_weights.{i}", self.hidden_weights[i], linear.weight.unsqueeze(0))
            self.hidden_biases[i] = self._appended(f"hidden_biases.{i}", self.hidden_biases[i], linear.bias.unsqueeze(0))
        for i, norm in enumerate(norms):
            self.norm_weights[i] = self._appended(f"norm_weights.{i}", self.norm_weights[i], norm.weight.unsqueeze(0))
            self.norm_biases[i] = self._appended(f"norm_biases.{i}", self.norm_biases[i], norm.bias.unsqueeze(0))
        self.output_weight = self._appended("output_weight", self.output_weight, scale * last.weight.t())
        self.output_bias = self._appended("output_bias", self.output_bias, scale * last.bias.unsqueeze(0))

    def _check_finite(self, linears: list[nn.Linear], norms: list[nn.LayerNorm], scale: float) -> None:
        layers: list[nn.Linear | nn.LayerNorm] = [*linears, *norms]
        values = th.cat([tensor.reshape(-1) for layer in layers for tensor in (layer.weight, layer.bias)])
        if not (math.isfinite(scale) and bool(th.isfinite(values).all())):
            raise ValueError(
                f"Cannot merge a network with non-finite parameters (NaN or inf) into the ensemble of {self.n_members} "
                "members: it would corrupt every later output"
            )

    def _append_member(self, member: nn.Module) -> None:
        self.append(member, other_widths=True)

    def new_member(self, net_arch: list[int] | None = None) -> nn.Sequential:
        """
        A new MLP member of this ensemble's kind (:func:`~sb3_bdqn.bdqn.ensemble.member_mlp`: its input, outputs,
        activation and ``LayerNorm`` setting), freshly initialised, on the CPU.

        :param net_arch: Its hidden layer sizes (``None``: the ensemble's ``net_arch``)
        :return: The member
        """
        widths = self.net_arch if net_arch is None else net_arch
        return member_mlp(self.input_dim, self.n_outputs, widths, type(self.activation), self.layer_norm)

    @th.no_grad()
    def member(self, index: int) -> nn.Sequential:
        """
        A copy of one member as an independent MLP (:func:`~sb3_bdqn.bdqn.ensemble.member_mlp` of its hidden sizes,
        its ``LayerNorm`` layers included, trainable).

        :param index: Index of the member, in merge order
        :return: The member, on the ensemble's device and in its dtype
        """
        layers = self.member_state(index)
        widths = [weight.shape[0] for weight, _ in layers[:-1]]
        mlp = self.new_member(widths).to(device=self.output_bias.device, dtype=self.output_bias.dtype)
        modules: list[nn.Linear | nn.LayerNorm] = [*linear_layers(mlp), *norm_layers(mlp)]
        for module, (weight, bias) in zip(modules, [*layers, *self.member_norms(index)], strict=True):
            module.weight.copy_(weight)
            module.bias.copy_(bias)
        return mlp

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

    def member_norms(self, index: int) -> list[tuple[th.Tensor, th.Tensor]]:
        """
        The ``(weight, bias)`` pairs of one member's ``LayerNorm`` layers (one per hidden layer; none without
        ``layer_norm``).

        :param index: Index of the member, in merge order
        :return: One pair per hidden layer, first to last
        """
        if not -self.n_members <= index < self.n_members:
            raise IndexError(f"member index {index} out of range for an ensemble of {self.n_members} members")
        ensemble, index = self._locate(index % self.n_members)
        return [(weight[index], bias[index]) for weight, bias in zip(ensemble.norm_weights, ensemble.norm_biases, strict=True)]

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

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        # Resize to the stored member count before loading, so a checkpoint of a grown ensemble loads into a fresh one.
        # Shapes other than the member dimension are left alone: a different architecture still fails loudly.
        self._load_empty(state_dict, prefix)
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
            group = FusedEnsemble(self.input_dim, self.n_outputs, arch, type(self.activation), self.layer_norm)
            group._resize(sum(1 for g in member_groups if g == len(groups) + 1))
            groups.append(group.to(device=self.output_bias.device, dtype=self.output_bias.dtype))
        self.groups = nn.ModuleList(groups)
        self._member_groups = member_groups if archs else []

    def _make_empty(self) -> None:
        self._rebuild_groups([])
        self._resize(0)

    def _resize(self, n_members: int) -> None:
        self._storages.clear()
        device = self.output_bias.device
        dtype = self.output_bias.dtype
        arch = self.net_arch
        if arch:
            self.first_weight = frozen(th.zeros(n_members * arch[0], self.input_dim, device=device, dtype=dtype))
            self.first_bias = frozen(th.zeros(n_members * arch[0], device=device, dtype=dtype))
        for i, (inp, out) in enumerate(itertools.pairwise(arch)):
            self.hidden_weights[i] = frozen(th.zeros(n_members, out, inp, device=device, dtype=dtype))
            self.hidden_biases[i] = frozen(th.zeros(n_members, out, device=device, dtype=dtype))
        for i, size in enumerate(arch if self.layer_norm else []):
            self.norm_weights[i] = frozen(th.zeros(n_members, size, device=device, dtype=dtype))
            self.norm_biases[i] = frozen(th.zeros(n_members, size, device=device, dtype=dtype))
        last_dim = arch[-1] if arch else self.input_dim
        self.output_weight = frozen(th.zeros(n_members * last_dim, self.n_outputs, device=device, dtype=dtype))
        self.output_bias = frozen(th.zeros(n_members, self.n_outputs, device=device, dtype=dtype))

    def _add_state(self, state_dict: dict[str, Any], prefix: str) -> None:
        if self.groups:
            # Members of several architectures: their hidden sizes in merge order rebuild the groups at loading
            state_dict[prefix + "member_widths"] = th.tensor(self.member_widths, dtype=th.int64).reshape(
                self.n_members, len(self.net_arch)
            )

    def extra_repr(self) -> str:
        layer_norm = ", layer_norm=True" if self.layer_norm else ""
        return (
            f"n_members={self.n_members}, input_dim={self.input_dim}, net_arch={self.net_arch}, "
            f"n_outputs={self.n_outputs}{layer_norm}"
        )
