import itertools
import pytest
import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_bdqn import FusedEnsemble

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
