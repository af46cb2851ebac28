"""
Property tests (hypothesis): the sum tree against a brute-force array, and the fused ensemble pass against a loop over
its members, for random shapes, member counts and operation sequences.
"""

import math

import numpy as np
import pytest
import torch as th
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_bdqn import FusedEnsemble
from sb3_bdqn.common.sum_tree import SumTree

# Small layout limits (max_top) give trees with several binary levels at small capacities
PROPERTY_SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --- Sum tree


@st.composite
def _tree_operations(draw: st.DrawFn) -> tuple[int, int, bool, list[tuple[np.ndarray, np.ndarray]]]:
    capacity = draw(st.integers(1, 300))
    max_top = draw(st.sampled_from([1, 2, 3, 8, 64, 4096]))
    # Whether to read the (lazily kept) minimum after every batch, or only at the end
    check_every = draw(st.booleans())
    value = st.one_of(st.just(0.0), st.floats(1e-6, 1e3, allow_nan=False, allow_infinity=False))
    batches = []
    for _ in range(draw(st.integers(1, 6))):
        size = draw(st.integers(0, 2 * capacity))
        # duplicates are likely: indices are drawn with replacement
        indices = draw(st.lists(st.integers(0, capacity - 1), min_size=size, max_size=size))
        values = draw(st.lists(value, min_size=size, max_size=size))
        batches.append((np.array(indices, dtype=np.int64), np.array(values, dtype=np.float64)))
    return capacity, max_top, check_every, batches


def _brute_force(capacity: int, batches: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    leaves = np.zeros(capacity)
    for indices, values in batches:
        for index, value in zip(indices, values, strict=True):  # sequential: the last write wins
            leaves[index] = value
    return leaves


@PROPERTY_SETTINGS
@given(operations=_tree_operations(), queries=st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=1, max_size=40))
def test_sum_tree_matches_brute_force(operations, queries):
    capacity, max_top, check_every, batches = operations
    tree = SumTree(capacity, max_top=max_top)
    for done, (indices, values) in enumerate(batches, start=1):
        tree.update(indices, values)
        if check_every:
            so_far = _brute_force(capacity, batches[:done])
            assert tree.min() == (so_far[so_far > 0].min() if (so_far > 0).any() else math.inf)
    expected = _brute_force(capacity, batches)
    np.testing.assert_array_equal(tree.leaves, expected)
    np.testing.assert_array_equal(tree.get(np.arange(capacity)), expected)
    total = expected.sum()
    assert tree.total() == pytest.approx(total, rel=1e-12, abs=1e-12)
    positive = expected[expected > 0]
    assert tree.min() == (positive.min() if len(positive) else math.inf)
    assert tree.max_value == max((values.max() for _, values in batches if len(values)), default=0.0)
    if total == 0:
        with pytest.raises(ValueError):
            tree.sample(4)
        return
    # Prefix-sum queries land on the positive leaf whose interval holds them (up to rounding at the edges)
    prefix_sums = np.array(queries) * tree.total()
    found = tree.find_prefixsum_idx(prefix_sums)
    cumulative = np.cumsum(expected)
    tolerance = 1e-9 * total
    for value, index in zip(prefix_sums, found, strict=True):
        assert expected[index] > 0
        assert cumulative[index] - expected[index] - tolerance <= value <= cumulative[index] + tolerance
    # Stratified sampling: one positive leaf per segment, in segment order, with its value
    batch_size = len(queries)
    indices, values = tree.sample(batch_size, random=np.array(queries))
    np.testing.assert_array_equal(values, expected[indices])
    assert (values > 0).all()
    assert (np.diff(indices) >= 0).all()
    segment = tree.total() / batch_size
    for k, index in enumerate(indices):
        low, high = cumulative[index] - expected[index], cumulative[index]
        assert low - tolerance <= (k + 1) * segment and high + tolerance >= k * segment


@PROPERTY_SETTINGS
@given(operations=_tree_operations())
def test_sum_tree_state_round_trip_and_rebuild(operations):
    capacity, max_top, _, batches = operations
    tree = SumTree(capacity, max_top=max_top)
    for indices, values in batches:
        tree.update(indices, values)
    copy = SumTree(capacity, max_top=max_top)
    copy.load_state_dict(tree.state_dict())
    np.testing.assert_array_equal(copy.leaves, tree.leaves)
    assert copy.total() == tree.total() and copy.min() == tree.min() and copy.max_value == tree.max_value
    # An exact rebuild agrees with the incrementally updated nodes
    total, minimum = tree.total(), tree.min()
    tree.rebuild()
    assert tree.total() == pytest.approx(total, rel=1e-12, abs=1e-12) and tree.min() == minimum


# --- Fused ensemble

ACTIVATIONS = [nn.ReLU, nn.Tanh, nn.LeakyReLU, nn.ELU]


def _member(input_dim: int, n_outputs: int, net_arch: list[int], activation_fn: type[nn.Module]) -> nn.Sequential:
    mlp = nn.Sequential(*create_mlp(input_dim, n_outputs, net_arch, activation_fn))
    for param in mlp.parameters():
        nn.init.normal_(param, std=0.5)
    return mlp


@PROPERTY_SETTINGS
@given(
    input_dim=st.integers(1, 9),
    n_outputs=st.integers(1, 6),
    net_arch=st.lists(st.integers(1, 12), min_size=0, max_size=3),
    n_members=st.integers(0, 20),
    activation_fn=st.sampled_from(ACTIVATIONS),
    batch_size=st.integers(1, 17),
    scales=st.lists(st.floats(0.05, 1.0), min_size=20, max_size=20),
    seed=st.integers(0, 2**16),
)
def test_fused_pass_equals_per_member_reference(
    input_dim, n_outputs, net_arch, n_members, activation_fn, batch_size, scales, seed
):
    th.manual_seed(seed)
    ensemble = FusedEnsemble(input_dim, n_outputs, net_arch, activation_fn)
    members = [_member(input_dim, n_outputs, net_arch, activation_fn) for _ in range(n_members)]
    for member, scale in zip(members, scales, strict=False):
        ensemble.append(member, scale=scale)
    assert ensemble.n_members == n_members
    assert ensemble.nbytes == n_members * ensemble.member_numel * 4
    x = th.randn(batch_size, input_dim)
    with th.no_grad():
        outputs = [scale * member(x) for member, scale in zip(members, scales, strict=False)]
        expected = sum(outputs, th.zeros(batch_size, n_outputs))
        th.testing.assert_close(ensemble(x), expected, rtol=1e-4, atol=1e-4)
        # Saved and loaded into a fresh ensemble (resized on load, compact state): the same function and fingerprint
        state = ensemble.state_dict()
        for value in state.values():
            assert value.untyped_storage().nbytes() == value.numel() * value.element_size()
        fresh = FusedEnsemble(input_dim, n_outputs, net_arch, activation_fn)
        fresh.load_state_dict(state)
        assert fresh.n_members == n_members and fresh.fingerprint == ensemble.fingerprint
        th.testing.assert_close(fresh(x), ensemble(x), rtol=0, atol=0)
