"""
The ensembles of members that each have their own features extractor (``CnnPolicy``, ``MultiInputPolicy`` with image
keys): :class:`FusedMemberEnsemble` and, with ``share_features_extractor=True``, :class:`SharedExtractorEnsemble`.

With a trainable features extractor (SB3's ``NatureCNN`` by default, or any ``features_extractor_class``), every
member of ``Q^T`` is a whole network, extractor and Q head, and so is the residual ``Q^R``. The members are frozen
copies with the same architecture; :class:`FusedMemberEnsemble` stacks their parameters along a leading member
dimension and evaluates them all in one pass, with no Python loop over members:

- chains of convolutions, linear layers, flattening, element-wise activations and ``LayerNorm`` after a linear layer
  (``NatureCNN``, ``MinAtarCNN`` and the Q head) follow a layer plan: the first convolution, whose input all members
  share, is one convolution with the members' filters concatenated, later convolutions are grouped
  (``groups = members``), linear layers are batched matrix products and each member's ``LayerNorm`` normalises its
  own units with its own weight and bias;
- any other architecture goes through ``torch.func.vmap`` of a ``functional_call`` over the stacked parameters and
  buffers (the same computation by vmap's batching rules, with more per-call overhead).

Parameters and activations are linear in the number of members. With ``share_features_extractor=True``
(:class:`~sb3_bdqn.bdqn.networks.SharedExtractorBoostedQNetwork`) the first residual's extractor is frozen at the first
merge and shared, and the members are Q heads fused by :class:`~sb3_bdqn.bdqn.ensemble.FusedEnsemble`.

Observations reach the networks as one ``[batch, D]`` tensor (:class:`PackedObservations`: preprocessed, flattened
and, for ``Dict`` observations, concatenated), so the algorithm's training loop is the same as for vector
observations; each member unpacks them to the shapes its extractor expects.
"""

import copy
import hashlib
import math
from collections.abc import Callable
from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn
from torch.func import functional_call, vmap
from torch.nn import functional as F

from sb3_bdqn.bdqn.ensemble import FusedEnsemble, GrowableEnsemble, frozen

#: Rows (members x batch) of one fused pass of :class:`FusedMemberEnsemble`: larger batches are split into chunks
#: of ``max(1, MAX_MEMBER_ROWS // n_members)`` observations, so that the activations of a pass stay bounded.
MAX_MEMBER_ROWS = 8192


class PackedObservations(BaseFeaturesExtractor):
    """
    The preprocessed observation as one flat tensor ``[batch, D]``: a ``Box`` observation flattened, the entries of a
    ``Dict`` observation flattened and concatenated in key order. No parameters; :meth:`unpack` is its inverse.

    :param observation_space: Observation space
    """

    def __init__(self, observation_space: spaces.Space[Any]) -> None:
        subspaces = (
            list(observation_space.spaces.items())
            if isinstance(observation_space, spaces.Dict)
            else [(None, observation_space)]
        )
        self.keys: list[Any] = [key for key, _ in subspaces]
        # shapes after SB3's preprocess_obs (one-hot encodings flattened)
        self.shapes = [
            tuple(space.shape) if isinstance(space, spaces.Box) else (get_flattened_obs_dim(space),) for _, space in subspaces
        ]
        self.sizes = [math.prod(shape) for shape in self.shapes]
        super().__init__(observation_space, sum(self.sizes))

    def forward(self, observations: PyTorchObs) -> th.Tensor:
        if isinstance(observations, dict):
            return th.cat([observations[key].flatten(1) for key in self.keys], dim=1)
        return observations.flatten(1)

    def unpack(self, features: th.Tensor) -> PyTorchObs:
        """
        :param features: Packed observations ``[batch, D]``
        :return: The preprocessed observations, a tensor or (``Dict`` spaces) a dict of tensors
        """
        if self.keys == [None]:
            return features.view(-1, *self.shapes[0])
        parts = features.split(self.sizes, dim=1)  # type: ignore[no-untyped-call]  # torch leaves Tensor.split unannotated
        return {key: part.view(-1, *shape) for key, part, shape in zip(self.keys, parts, self.shapes, strict=True)}


class MemberNetwork(nn.Module):
    """
    One member of the boosted Q-function (and the residual): a features extractor and a Q head, on packed observations.

    :param packing: How observations are packed (see :class:`PackedObservations`)
    :param extractor: Features extractor (its own parameters)
    :param head: Q head, ``create_mlp(features_dim, n_actions, net_arch)``
    """

    def __init__(self, packing: PackedObservations, extractor: BaseFeaturesExtractor, head: nn.Sequential) -> None:
        super().__init__()
        self.packing = packing
        self.extractor = extractor
        self.head = head

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: Packed observations ``[batch, D]``
        :return: Q-values ``[batch, n_actions]``
        """
        return cast(th.Tensor, self.head(self.extractor(self.packing.unpack(features))))

    def buffer_names_of(self) -> list[str]:
        """Names of the network's buffers (e.g. batch-norm statistics)."""
        return [name for name, _ in self.named_buffers()]


#: Element-wise activations that the layer plan of :class:`FusedMemberEnsemble` applies as they are
ELEMENTWISE_ACTIVATIONS: tuple[type[nn.Module], ...] = (
    nn.ReLU, nn.Tanh, nn.Sigmoid, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU, nn.Softplus, nn.Identity,
)  # fmt: skip


def _sequential_extractors() -> tuple[type[BaseFeaturesExtractor], ...]:
    """Extractors whose ``forward`` is ``self.linear(self.cnn(x))`` (exact classes: a subclass may change it)."""
    from sb3_bdqn.common.torch_layers import MinAtarCNN

    return (NatureCNN, MinAtarCNN)


def _layer_plan(template: MemberNetwork, param_names: list[str]) -> list[tuple[Any, ...]] | None:
    """
    The members' layers as a flat list for the fused grouped pass, or ``None`` if the architecture is not a chain of
    convolutions, linear layers, flattening and element-wise activations on a single image or vector observation.

    :param template: A network with the members' architecture
    :param param_names: Names of its parameters, in the order of the stacked storages
    :return: ``("conv", weight, bias, stride, padding, dilation)``, ``("linear", weight, bias)``,
        ``("norm", weight, bias, normalized_shape, eps)``, ``("flatten",)`` and ``("act", module)`` steps (``weight``,
        ``bias``: indices into ``param_names``, ``bias`` may be ``None``)
    """
    extractor = template.extractor
    if template.packing.keys != [None] or template.buffer_names_of() or type(extractor) not in _sequential_extractors():
        return None
    modules = [
        *((f"extractor.cnn.{name}", module) for name, module in extractor.cnn.named_children()),  # type: ignore[union-attr]
        *((f"extractor.linear.{name}", module) for name, module in extractor.linear.named_children()),  # type: ignore[union-attr]
        *((f"head.{name}", module) for name, module in template.head.named_children()),
    ]
    index = {name: i for i, name in enumerate(param_names)}
    plan: list[tuple[Any, ...]] = []
    for name, module in modules:
        bias = index.get(f"{name}.bias")
        if type(module) is nn.Conv2d:
            if module.groups != 1 or module.padding_mode != "zeros" or isinstance(module.padding, str):
                return None
            plan.append(("conv", index[f"{name}.weight"], bias, module.stride, module.padding, module.dilation))
        elif type(module) is nn.Linear:
            plan.append(("linear", index[f"{name}.weight"], bias))
        elif type(module) is nn.Flatten and module.start_dim == 1 and module.end_dim == -1:
            plan.append(("flatten",))
        elif type(module) in ELEMENTWISE_ACTIVATIONS:
            plan.append(("act", module))
        elif type(module) is nn.LayerNorm and _normalizes_units(module) and plan and plan[-1][0] == "linear":
            # after a linear layer: the members' rows [members, batch, units]
            plan.append(("norm", index[f"{name}.weight"], bias, tuple(module.normalized_shape), module.eps))
        else:
            return None
    # every parameter is used once, in order
    used = [step[i] for step in plan for i in (1, 2) if step[0] in ("conv", "linear", "norm") and step[i] is not None]
    return plan if used == list(range(len(param_names))) else None


def _normalizes_units(norm: nn.LayerNorm) -> bool:
    """Whether a ``LayerNorm`` normalises the last dimension only, with an affine weight."""
    return norm.elementwise_affine and len(norm.normalized_shape) == 1


def last_linear_name(member: MemberNetwork) -> str:
    """The name of a member's output layer (the last linear layer of its Q head)."""
    names = [f"head.{name}" for name, module in member.head.named_modules() if isinstance(module, nn.Linear)]
    if not names:
        raise ValueError("The Q head of a member needs a linear output layer")
    return names[-1]


class FusedMemberEnsemble(GrowableEnsemble):
    """
    The frozen sum of merged :class:`MemberNetwork` members (extractor and head each), evaluated in one fused pass
    (a layer plan of grouped convolutions and batched products, or ``vmap`` for other architectures).

    Every parameter (and buffer) of the members' architecture is stored once, stacked over members ``[M, *shape]``,
    as a frozen parameter in ``member_params`` (``member_buffers``), in the order of ``template.named_parameters()``
    (``named_buffers()``). The storages keep spare capacity (grown by
    :data:`~sb3_bdqn.bdqn.ensemble.CAPACITY_GROWTH`), so a merge copies one member (amortised); ``state_dict`` holds
    only the members' values and loading resizes to the stored member count.

    :param template: A network with the members' architecture (copied; its values are not used)
    :param n_outputs: Number of outputs (actions)
    """

    _template: MemberNetwork

    def __init__(self, template: MemberNetwork, n_outputs: int) -> None:
        super().__init__()
        self.n_outputs = n_outputs
        # Not a submodule: the architecture only, on the meta device (functional_call supplies every tensor)
        self.__dict__["_template"] = copy.deepcopy(template).to("meta").eval()
        self.param_names = [name for name, _ in template.named_parameters()]
        self.buffer_names = [name for name, _ in template.named_buffers()]
        self._scaled = {f"{last_linear_name(template)}.weight", f"{last_linear_name(template)}.bias"}
        # Chains of convolutions and linear layers (NatureCNN, MinAtarCNN): grouped convolutions, batched products
        self._plan = _layer_plan(template, self.param_names)
        self.member_params = nn.ParameterList(
            [frozen(param.detach().new_empty(0, *param.shape)) for param in template.parameters()]
        )
        self.member_buffers = nn.ParameterList(
            [frozen(buffer.detach().new_empty(0, *buffer.shape)) for buffer in template.buffers()]
        )
        self._member_numel = sum(param.numel() for param in template.parameters()) + sum(
            buffer.numel() for buffer in template.buffers()
        )
        self._member_nbytes = sum(param.numel() * param.element_size() for param in template.parameters()) + sum(
            buffer.numel() * buffer.element_size() for buffer in template.buffers()
        )

    @property
    def n_members(self) -> int:
        """Number of merged members."""
        first: th.Tensor = self.member_params[0]
        return first.shape[0]

    @property
    def member_numel(self) -> int:
        """Number of parameters (and buffer values) of one member."""
        return self._member_numel

    @property
    def member_nbytes(self) -> int:
        """Bytes of one member's parameters and buffers."""
        return self._member_nbytes

    @property
    def nbytes(self) -> int:
        """Bytes of the members' parameters (without the storages' spare capacity)."""
        return self.n_members * self._member_nbytes

    def member_tensors(self, index: int) -> list[th.Tensor]:
        """The parameters and buffers of one member, in the order of ``member_params`` and ``member_buffers``."""
        return [stacked[index] for stacked in [*self.member_params, *self.member_buffers]]

    def _members_output(self, params: tuple[th.Tensor, ...], buffers: tuple[th.Tensor, ...], features: th.Tensor) -> th.Tensor:
        state = {**dict(zip(self.param_names, params, strict=True)), **dict(zip(self.buffer_names, buffers, strict=True))}
        return cast(th.Tensor, functional_call(self._template, state, (features,)))

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        Sum of all members' outputs.

        :param features: Packed observations ``[batch, D]``
        :return: ``[batch, n_outputs]``, zeros when the ensemble is empty
        """
        n_members = self.n_members
        if n_members == 0:
            return features.new_zeros(features.shape[0], self.n_outputs)
        params, buffers = tuple(self.member_params), tuple(self.member_buffers)
        if self._plan is not None:
            members_output: Callable[[tuple[th.Tensor, ...], tuple[th.Tensor, ...], th.Tensor], th.Tensor] = (
                self._planned_output
            )
        else:
            members_output = vmap(self._members_output, in_dims=(0, 0, None))
        chunk = max(1, MAX_MEMBER_ROWS // n_members)
        # [n_members, rows, n_outputs] summed over members, chunk by chunk of rows
        outputs = [members_output(params, buffers, rows).sum(dim=0) for rows in features.split(chunk)]  # type: ignore[no-untyped-call]
        return outputs[0] if len(outputs) == 1 else th.cat(outputs)

    def _planned_output(self, params: tuple[th.Tensor, ...], buffers: tuple[th.Tensor, ...], features: th.Tensor) -> th.Tensor:
        """
        All members' outputs ``[n_members, batch, n_outputs]`` by the layer plan: the first layer, whose input all
        members share, is one convolution (linear layer) with the members' filters concatenated; later convolutions
        are grouped (``groups = members``) and later linear layers batched products over members.
        """
        n_members, batch = params[0].shape[0], features.shape[0]
        hidden: th.Tensor = self._template.packing.unpack(features)  # type: ignore[assignment]  # one Box observation
        # "shared": [batch, ...] for all members; "channels": [batch, members * channels, h, w]; "rows": [members, batch, f]
        layout = "shared"
        for step in self._plan:  # type: ignore[union-attr]
            kind = step[0]
            if kind == "act":
                hidden = step[1](hidden)
            elif kind == "norm":
                # [members, batch, units]: each member normalised over its own units, then its own weight and bias
                _, weight_index, bias_index, normalized_shape, eps = step
                hidden = F.layer_norm(hidden, normalized_shape, eps=eps).mul_(params[weight_index].unsqueeze(1))
                if bias_index is not None:
                    hidden = hidden.add_(params[bias_index].unsqueeze(1))
            elif kind == "conv":
                _, weight_index, bias_index, stride, padding, dilation = step
                weight = params[weight_index]
                bias = None if bias_index is None else params[bias_index].reshape(-1)
                if layout == "rows":
                    raise RuntimeError("a convolution after a linear layer is not planned")
                groups = 1 if layout == "shared" else n_members
                hidden = F.conv2d(hidden, weight.reshape(-1, *weight.shape[2:]), bias, stride, padding, dilation, groups)
                layout = "channels"
            elif kind == "flatten":
                if layout == "channels":
                    # [batch, members * c, h, w] -> [members, batch, c * h * w] (each member's nn.Flatten order)
                    hidden = hidden.reshape(batch, n_members, -1).transpose(0, 1)
                    layout = "rows"
                else:
                    hidden = hidden.flatten(1) if layout == "shared" else hidden
            else:  # linear
                _, weight_index, bias_index = step
                weight = params[weight_index]
                if layout == "shared":
                    bias = None if bias_index is None else params[bias_index].reshape(-1)
                    # [batch, members * out] -> [members, batch, out]
                    hidden = F.linear(hidden, weight.reshape(-1, weight.shape[-1]), bias)
                    hidden = hidden.view(batch, n_members, -1).transpose(0, 1)
                elif bias_index is None:
                    hidden = th.bmm(hidden, weight.transpose(1, 2))
                else:
                    hidden = th.baddbmm(params[bias_index].unsqueeze(1), hidden, weight.transpose(1, 2))
                layout = "rows"
        return hidden

    @th.no_grad()
    def append(self, member: MemberNetwork, scale: float = 1.0) -> None:
        """
        Add a copy of a network with the members' architecture as a new member.

        :param member: The network to add; its values are copied, it stays independent of the ensemble
        :param scale: Factor on the member's output (its output layer is scaled): the ensemble becomes
            ``sum + scale * member``
        """
        params = dict(member.named_parameters())
        buffers = dict(member.named_buffers())
        expected = [
            (name, tuple(stacked.shape[1:])) for name, stacked in zip(self.param_names, self.member_params, strict=True)
        ]
        got = [(name, tuple(param.shape)) for name, param in params.items()]
        if got != expected or list(buffers) != self.buffer_names:
            raise ValueError(f"Cannot merge a network with parameters {got} into an ensemble of members with {expected}")
        values = [param.detach() * scale if name in self._scaled else param.detach() for name, param in params.items()]
        if not (math.isfinite(scale) and all(bool(th.isfinite(value).all()) for value in values)):
            raise ValueError(
                f"Cannot merge a network with non-finite parameters (NaN or inf) into the ensemble of {self.n_members} "
                "members: it would corrupt every later output"
            )
        for i, value in enumerate(values):
            self.member_params[i] = self._appended(f"p{i}", self.member_params[i], value[None])
        for i, buffer in enumerate(buffers.values()):
            self.member_buffers[i] = self._appended(f"b{i}", self.member_buffers[i], buffer.detach()[None])
        self._fingerprint = self._chain_fingerprint(self._fingerprint, self.n_members - 1)

    def _append_member(self, member: nn.Module) -> None:
        self.append(member)  # type: ignore[arg-type]

    def member(self, index: int) -> MemberNetwork:
        """
        A copy of one member as an independent network (for inspection and tests).

        :param index: Index of the member, in merge order
        :return: The member, on the ensemble's device
        """
        if not -self.n_members <= index < self.n_members:
            raise IndexError(f"member index {index} out of range for an ensemble of {self.n_members} members")
        network = copy.deepcopy(self._template).to_empty(device=self.member_params[0].device)
        state = {name: stacked[index] for name, stacked in zip(self.param_names, self.member_params, strict=True)}
        state.update({name: stacked[index] for name, stacked in zip(self.buffer_names, self.member_buffers, strict=True)})
        network.load_state_dict(state)
        return network.eval()

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any) -> None:
        # Resize to the stored member count before loading (a checkpoint of a grown ensemble loads into a fresh one)
        self._load_empty(state_dict, prefix)
        key = prefix + "member_params.0"
        if key in state_dict and state_dict[key].shape[0] != self.n_members:
            self._resize(state_dict[key].shape[0])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _make_empty(self) -> None:
        self._resize(0)

    def _resize(self, n_members: int) -> None:
        self._storages.clear()
        for stacked_list in (self.member_params, self.member_buffers):
            for i, stacked in enumerate(stacked_list):
                stacked_list[i] = frozen(stacked.new_zeros(n_members, *stacked.shape[1:]))

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, member_numel={self.member_numel}, n_outputs={self.n_outputs}"


class SharedExtractorEnsemble(nn.Module):
    """
    ``Q^T`` whose members share one frozen features extractor (``share_features_extractor=True``): the first merged
    residual's extractor, and a :class:`~sb3_bdqn.bdqn.ensemble.FusedEnsemble` of all members' Q heads on its
    features. One extractor pass whatever the number of members.

    :param packing: The observation packing
    :param extractor: A features extractor with the members' architecture (copied; its values are set at the first
        merge)
    :param features_dim: Number of features of the extractor
    :param n_outputs: Number of outputs (actions)
    :param net_arch: Hidden layer sizes of the Q heads
    :param activation_fn: Activation function of the Q heads
    :param layer_norm: Whether the Q heads have a ``LayerNorm`` after each hidden ``Linear``
    """

    def __init__(
        self,
        packing: PackedObservations,
        extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_outputs: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.packing = packing
        self.extractor = copy.deepcopy(extractor).requires_grad_(False).eval()
        self.heads = FusedEnsemble(features_dim, n_outputs, net_arch, activation_fn, layer_norm)
        self.n_outputs = n_outputs
        self._extractor_digest = ""
        # torch leaves this method unannotated
        self.register_load_state_dict_post_hook(_recompute_extractor_digest_hook)  # type: ignore[no-untyped-call]

    @property
    def n_members(self) -> int:
        """Number of merged members."""
        return self.heads.n_members

    @property
    def member_numel(self) -> int:
        """Number of parameters of one member's Q head (the extractor is stored once)."""
        return self.heads.member_numel

    @property
    def member_nbytes(self) -> int:
        """Bytes of one member's Q head."""
        return self.heads.member_nbytes

    @property
    def nbytes(self) -> int:
        """Bytes of the Q heads and of the shared extractor."""
        return self.heads.nbytes + sum(param.numel() * param.element_size() for param in self.extractor.parameters())

    @property
    def fingerprint(self) -> str:
        """The Q heads' fingerprint and a digest of the shared extractor (fixed by the first member)."""
        return f"{self.heads.fingerprint}:{self._extractor_digest}" if self.n_members else self.heads.fingerprint

    def _recompute_extractor_digest(self) -> None:
        digest = hashlib.blake2b(digest_size=16)
        for tensor in [*self.extractor.parameters(), *self.extractor.buffers()]:
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        self._extractor_digest = digest.hexdigest()

    def shared_features(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: Packed observations ``[batch, D]``
        :return: The shared extractor's features ``[batch, features_dim]``
        """
        return cast(th.Tensor, self.extractor(self.packing.unpack(features)))

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: Packed observations ``[batch, D]``
        :return: Sum of the members' outputs ``[batch, n_outputs]``, zeros when the ensemble is empty
        """
        if self.n_members == 0:
            return features.new_zeros(features.shape[0], self.n_outputs)
        return cast(th.Tensor, self.heads(self.shared_features(features)))

    @th.no_grad()
    def append(self, member: MemberNetwork, scale: float = 1.0) -> None:
        """
        Add a member: its Q head, and at the first merge its extractor, which becomes the shared one.

        :param member: The network to add (its extractor must equal the shared one after the first merge)
        :param scale: Factor on the member's output
        """
        if self.n_members == 0:
            values = [param.detach() for param in member.extractor.parameters()]
            if not all(bool(th.isfinite(value).all()) for value in values):
                raise ValueError("Cannot merge a network with non-finite parameters (NaN or inf) into the ensemble")
            self.heads.append(member.head, scale=scale)
            self.extractor.load_state_dict(member.extractor.state_dict())
            self._recompute_extractor_digest()
        else:
            self.heads.append(member.head, scale=scale)


def _recompute_extractor_digest_hook(module: SharedExtractorEnsemble, incompatible_keys: Any) -> None:
    module._recompute_extractor_digest()
