import copy
import itertools

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_bdqn import FusedEnsemble
from sb3_bdqn.bdqn.policies import CnnPolicy
from sb3_bdqn.bdqn.ensemble import member_mlp, norm_layers

ARCHS = [[], [5], [5, 7], [6, 4, 3]]


def _mlp(input_dim: int, n_outputs: int, net_arch: list[int], activation_fn: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    mlp = nn.Sequential(*create_mlp(input_dim, n_outputs, net_arch, activation_fn))
    for param in mlp.parameters():
        nn.init.normal_(param)
    return mlp


@pytest.mark.parametrize("net_arch", ARCHS)
@pytest.mark.parametrize("activation_fn", [nn.ReLU, nn.Tanh])
@pytest.mark.parametrize("n_members", [0, 1, 3, 17])
def test_fused_pass_equals_per_member_reference(net_arch, activation_fn, n_members):
    th.manual_seed(0)
    input_dim, n_outputs = 4, 3
    ensemble = FusedEnsemble(input_dim, n_outputs, net_arch, activation_fn)
    members = [_mlp(input_dim, n_outputs, net_arch, activation_fn) for _ in range(n_members)]
    for member in members:
        ensemble.append(member)
    assert ensemble.n_members == n_members
    x = th.randn(11, input_dim)
    expected = sum((member(x) for member in members), th.zeros(11, n_outputs))
    with th.no_grad():
        th.testing.assert_close(ensemble(x), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("net_arch", ARCHS)
def test_member_state_round_trips_each_member(net_arch):
    ensemble = FusedEnsemble(3, 2, net_arch)
    members = [_mlp(3, 2, net_arch) for _ in range(4)]
    for member in members:
        ensemble.append(member)
    for index, member in enumerate(members):
        linears = [m for m in member if isinstance(m, nn.Linear)]
        for (weight, bias), linear in zip(ensemble.member_state(index), linears, strict=True):
            assert th.equal(weight, linear.weight.detach())
            assert th.equal(bias, linear.bias.detach())
    with pytest.raises(IndexError, match="member index 4"):
        ensemble.member_state(4)


def test_members_are_frozen_and_independent_of_the_source():
    ensemble = FusedEnsemble(3, 2, [4, 4])
    member = _mlp(3, 2, [4, 4])
    ensemble.append(member)
    x = th.randn(5, 3)
    before = ensemble(x).clone()
    with th.no_grad():
        for param in member.parameters():
            param.add_(1.0)
    assert th.equal(ensemble(x), before)
    assert all(not param.requires_grad for param in ensemble.parameters())


def test_memory_is_linear_in_members():
    # No dense block-diagonal matrix: every tensor grows by a constant per member
    net_arch = [8, 8, 8]
    ensemble = FusedEnsemble(4, 2, net_arch)
    counts = []
    for _ in range(6):
        ensemble.append(_mlp(4, 2, net_arch))
        counts.append(sum(param.numel() for param in ensemble.parameters()))
    per_member = sum(p.numel() for p in _mlp(4, 2, net_arch).parameters())
    assert [b - a for a, b in itertools.pairwise(counts)] == [per_member] * 5


def test_append_rejects_other_architectures():
    ensemble = FusedEnsemble(3, 2, [4])
    with pytest.raises(ValueError, match="Cannot merge"):
        ensemble.append(_mlp(3, 2, [5]))
    with pytest.raises(ValueError, match="Cannot merge"):
        ensemble.append(_mlp(3, 2, [4, 4]))


@pytest.mark.parametrize("net_arch", ARCHS)
def test_state_dict_of_grown_ensemble_loads_into_fresh_one(net_arch):
    grown = FusedEnsemble(3, 2, net_arch)
    for _ in range(5):
        grown.append(_mlp(3, 2, net_arch))
    fresh = FusedEnsemble(3, 2, net_arch)
    fresh.load_state_dict(grown.state_dict())
    assert fresh.n_members == 5
    x = th.randn(7, 3)
    assert th.equal(fresh(x), grown(x))
    # and shrinking back to fewer members works too
    fresh.load_state_dict(FusedEnsemble(3, 2, net_arch).state_dict())
    assert fresh.n_members == 0


def test_state_dict_of_other_architecture_fails_loudly():
    grown = FusedEnsemble(3, 2, [4])
    grown.append(_mlp(3, 2, [4]))
    with pytest.raises(RuntimeError, match="size mismatch"):
        FusedEnsemble(3, 2, [5]).load_state_dict(grown.state_dict())


def test_fingerprint_tracks_content():
    th.manual_seed(0)
    members = [_mlp(3, 2, [4, 4]) for _ in range(3)]
    a, b = FusedEnsemble(3, 2, [4, 4]), FusedEnsemble(3, 2, [4, 4])
    assert a.fingerprint == b.fingerprint == ""
    seen = set()
    for member in members:
        a.append(member)
        b.append(member)
        assert a.fingerprint == b.fingerprint and a.fingerprint not in seen
        seen.add(a.fingerprint)
    loaded = FusedEnsemble(3, 2, [4, 4])
    loaded.load_state_dict(a.state_dict())
    assert loaded.fingerprint == a.fingerprint
    other = FusedEnsemble(3, 2, [4, 4])
    for member in reversed(members):
        other.append(member)
    assert other.fingerprint != a.fingerprint


@pytest.mark.parametrize("net_arch", ARCHS)
def test_reset_to_replaces_every_member(net_arch):
    th.manual_seed(0)
    ensemble = FusedEnsemble(3, 2, net_arch)
    other = [w + 2 for w in net_arch]  # another width: a group (none without hidden layers)
    for _ in range(5):
        ensemble.append(_mlp(3, 2, other if net_arch else net_arch), other_widths=True)
    replacements = [_mlp(3, 2, other), _mlp(3, 2, net_arch)] if net_arch else [_mlp(3, 2, net_arch)]
    ensemble.reset_to(replacements)
    x = th.randn(7, 3)
    with th.no_grad():
        th.testing.assert_close(ensemble(x), sum(member(x) for member in replacements), rtol=1e-5, atol=1e-5)
        # the members as independent MLPs
        for index, member in enumerate(replacements):
            th.testing.assert_close(ensemble.member(index)(x), member(x))
    # as if grown from empty by merging them: the same fingerprint, and a state dict that loads exactly
    grown = FusedEnsemble(3, 2, net_arch)
    for member in replacements:
        grown.append(member, other_widths=True)
    assert ensemble.n_members == len(replacements) and ensemble.fingerprint == grown.fingerprint
    fresh = FusedEnsemble(3, 2, net_arch)
    fresh.load_state_dict(ensemble.state_dict())
    assert th.equal(fresh(x), ensemble(x)) and fresh.fingerprint == ensemble.fingerprint
    assert ensemble.nbytes == sum(sum(p.numel() * 4 for p in member.parameters()) for member in replacements)
    # a refused network leaves the ensemble as it was
    before = ensemble(x).clone()
    bad = _mlp(3, 2, net_arch)
    with th.no_grad():
        next(bad.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match="non-finite"):
        ensemble.reset_to([_mlp(3, 2, net_arch), bad])
    assert th.equal(ensemble(x), before) and ensemble.fingerprint == grown.fingerprint


# --- LayerNorm members (policy_kwargs=dict(layer_norm=True)) ---


def _norm_mlp(input_dim: int, n_outputs: int, net_arch: list[int], activation_fn: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """A member with a LayerNorm after each hidden Linear; every parameter random (LayerNorm weights and biases too)."""
    mlp = member_mlp(input_dim, n_outputs, net_arch, activation_fn, layer_norm=True)
    for param in mlp.parameters():
        nn.init.normal_(param)
    return mlp


@pytest.mark.parametrize("net_arch", ARCHS[1:])
@pytest.mark.parametrize("activation_fn", [nn.ReLU, nn.Tanh])
@pytest.mark.parametrize("n_members", [0, 1, 3, 17])
def test_layer_norm_fused_pass_equals_per_member_reference(net_arch, activation_fn, n_members):
    th.manual_seed(0)
    input_dim, n_outputs = 4, 3
    ensemble = FusedEnsemble(input_dim, n_outputs, net_arch, activation_fn, layer_norm=True)
    members = [_norm_mlp(input_dim, n_outputs, net_arch, activation_fn) for _ in range(n_members)]
    for member in members:
        assert len(norm_layers(member)) == len(net_arch)
        ensemble.append(member)
    x = 3 * th.randn(11, input_dim)
    with th.no_grad():
        expected = sum((member(x) for member in members), th.zeros(11, n_outputs))
        th.testing.assert_close(ensemble(x), expected, rtol=1e-5, atol=1e-5)
        outputs = ensemble.member_outputs(x)
        for member, output in zip(members, outputs, strict=True):
            th.testing.assert_close(output, member(x), rtol=1e-6, atol=1e-6)
    for index, member in enumerate(members):
        for (weight, bias), norm in zip(ensemble.member_norms(index), norm_layers(member), strict=True):
            assert th.equal(weight, norm.weight.detach()) and th.equal(bias, norm.bias.detach())


def test_layer_norm_normalises_each_member_over_its_own_units():
    # Two members whose pre-activations differ by a factor 1000: normalising over all members' units together (or
    # sharing one affine map) would change the small member's output
    th.manual_seed(0)
    small, large = _norm_mlp(3, 2, [5, 4]), _norm_mlp(3, 2, [5, 4])
    with th.no_grad():
        large[0].weight.mul_(1000.0)
        large[0].bias.mul_(1000.0)
    ensemble = FusedEnsemble(3, 2, [5, 4], layer_norm=True)
    ensemble.append(small)
    ensemble.append(large)
    x = th.randn(9, 3)
    with th.no_grad():
        th.testing.assert_close(ensemble(x), small(x) + large(x), rtol=1e-5, atol=1e-5)
        # LayerNorm makes a member (nearly: eps) invariant to the scale of its first layer
        unscaled = copy.deepcopy(large)
        unscaled[0].weight.div_(1000.0)
        unscaled[0].bias.div_(1000.0)
        th.testing.assert_close(ensemble.member_outputs(x)[1], unscaled(x), rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("net_arch", [[5], [5, 4]])
def test_layer_norm_members_of_other_widths(net_arch):
    # residual_schedule: members of other hidden sizes in groups, each with its own LayerNorm
    th.manual_seed(1)
    ensemble = FusedEnsemble(3, 2, net_arch, layer_norm=True)
    archs = [net_arch, [width + 2 for width in net_arch], net_arch, [2] * len(net_arch)]
    members = [_norm_mlp(3, 2, arch) for arch in archs]
    for member in members:
        ensemble.append(member, other_widths=True)
    assert ensemble.member_widths == archs and len(ensemble.groups) == 2
    x = th.randn(6, 3)
    with th.no_grad():
        th.testing.assert_close(ensemble(x), sum(member(x) for member in members), rtol=1e-5, atol=1e-5)
    fresh = FusedEnsemble(3, 2, net_arch, layer_norm=True)
    fresh.load_state_dict(ensemble.state_dict())
    assert fresh.member_widths == archs and fresh.fingerprint == ensemble.fingerprint
    assert th.equal(fresh(x), ensemble(x))


def test_layer_norm_state_dict_memory_and_fingerprint():
    th.manual_seed(2)
    net_arch = [6, 5]
    ensemble = FusedEnsemble(4, 3, net_arch, layer_norm=True)
    members = [_norm_mlp(4, 3, net_arch) for _ in range(3)]
    for member in members:
        ensemble.append(member)
    # the LayerNorm weights and biases are part of every member's memory
    per_member = sum(param.numel() for param in members[0].parameters())
    assert ensemble.member_numel == per_member == FusedEnsemble(4, 3, net_arch).member_numel + 2 * sum(net_arch)
    assert ensemble.member_nbytes == 4 * per_member and ensemble.nbytes == 3 * 4 * per_member
    state = ensemble.state_dict()
    assert {key for key in state if key.startswith("norm_")} == {
        "norm_weights.0",
        "norm_weights.1",
        "norm_biases.0",
        "norm_biases.1",
    }
    fresh = FusedEnsemble(4, 3, net_arch, layer_norm=True)
    fresh.load_state_dict(state)
    x = th.randn(7, 4)
    assert fresh.n_members == 3 and fresh.fingerprint == ensemble.fingerprint and th.equal(fresh(x), ensemble(x))
    # a member differing only in a LayerNorm parameter has another fingerprint
    changed = copy.deepcopy(members[-1])
    with th.no_grad():
        norm_layers(changed)[1].bias[0] += 1.0
    other = FusedEnsemble(4, 3, net_arch, layer_norm=True)
    for member in [*members[:-1], changed]:
        other.append(member)
    assert other.fingerprint != ensemble.fingerprint
    # without layer_norm nothing changes: no LayerNorm entries
    assert not any(key.startswith("norm_") for key in FusedEnsemble(4, 3, net_arch).state_dict())


def test_layer_norm_and_plain_members_do_not_mix():
    with pytest.raises(ValueError, match="LayerNorm"):
        FusedEnsemble(3, 2, [4], layer_norm=True).append(_mlp(3, 2, [4]))
    with pytest.raises(ValueError, match="LayerNorm"):
        FusedEnsemble(3, 2, [4]).append(_norm_mlp(3, 2, [4]))
    with pytest.raises(RuntimeError, match="norm_weights"):
        grown = FusedEnsemble(3, 2, [4], layer_norm=True)
        grown.append(_norm_mlp(3, 2, [4]))
        FusedEnsemble(3, 2, [4]).load_state_dict(grown.state_dict())
    member = _norm_mlp(3, 2, [4])
    with th.no_grad():
        norm_layers(member)[0].weight[0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        FusedEnsemble(3, 2, [4], layer_norm=True).append(member)


@pytest.mark.parametrize("share_features_extractor", [False, True])
def test_layer_norm_cnn_heads_fused_pass_equals_per_member_reference(share_features_extractor):
    # CnnPolicy: the Q head of every member has its LayerNorm; the layer plan (or the shared extractor's fused heads)
    # equals the members one by one
    space = spaces.Box(0, 255, (2, 36, 36), np.uint8)
    policy = CnnPolicy(
        space,
        spaces.Discrete(3),
        lambda _: 1e-3,
        net_arch=[8, 6],
        features_extractor_kwargs=dict(features_dim=16),
        layer_norm=True,
        share_features_extractor=share_features_extractor,
    )
    assert len(norm_layers(policy.residual.head)) == 2
    members = []
    with th.no_grad():
        for seed in range(4):
            th.manual_seed(seed)
            for param in (policy.residual.head if policy.n_members else policy.residual).parameters():
                param.normal_(0.0, 0.3)
            members.append(copy.deepcopy(policy.residual).eval())
            policy.merge()
    ensemble = policy.q_net_target.ensemble
    if not share_features_extractor:
        assert ensemble._plan is not None and [step[0] for step in ensemble._plan].count("norm") == 2
    obs = th.randint(0, 256, (7, *space.shape), dtype=th.uint8)
    features = policy.q_net.features(obs)
    with th.no_grad():
        if share_features_extractor:
            shared = members[0].extractor(members[0].packing.unpack(features))
            reference = sum(member.head(shared) for member in members)
        else:
            reference = sum(member(features) for member in members)
        th.testing.assert_close(policy.q_net_target(obs), reference, rtol=1e-5, atol=1e-5)
        if not share_features_extractor:
            planned = ensemble(features)
            ensemble._plan = None  # vmap of the members
            th.testing.assert_close(planned, ensemble(features), rtol=1e-5, atol=1e-5)
    per_member = sum(param.numel() for param in members[0].head.parameters())
    if not share_features_extractor:
        per_member += sum(param.numel() for param in members[0].extractor.parameters())
    assert ensemble.member_numel == per_member
