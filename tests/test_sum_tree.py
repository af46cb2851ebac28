import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_bdqn.common.sum_tree import SumTree


class ReferenceTree:
    """Brute force: a plain array, sequential writes."""

    def __init__(self, capacity: int) -> None:
        self.values = np.zeros(capacity)

    def update(self, indices, values) -> None:
        for index, value in zip(indices, values, strict=True):
            self.values[index] = value

    def min(self) -> float:
        positive = self.values[self.values > 0]
        return positive.min() if len(positive) else np.inf


def check_queries(tree: SumTree, ref: ReferenceTree, queries: np.ndarray) -> None:
    """Each query lands on a positive leaf whose [prefix, prefix + value] interval holds it (up to rounding)."""
    leaves = tree.find_prefixsum_idx(queries)
    inclusive = np.cumsum(ref.values)
    exclusive = inclusive - ref.values
    tolerance = 1e-9 * max(1.0, inclusive[-1])
    assert np.all(ref.values[leaves] > 0)
    assert np.all(exclusive[leaves] - tolerance <= queries)
    assert np.all(queries <= inclusive[leaves] + tolerance)


# capacity, max_top: small tops force several binary levels
layouts = st.tuples(st.integers(1, 300), st.integers(1, 9))


@st.composite
def update_batches(draw, capacity: int):
    n_batches = draw(st.integers(1, 8))
    batches = []
    for _ in range(n_batches):
        size = draw(st.integers(1, 40))
        # A narrow index range forces duplicates; zeros make empty leaves in the middle
        high = draw(st.sampled_from([min(capacity, 4), capacity]))
        indices = draw(st.lists(st.integers(0, high - 1), min_size=size, max_size=size))
        values = draw(
            st.lists(
                st.one_of(st.just(0.0), st.floats(1e-6, 1e3, allow_nan=False, allow_infinity=False)),
                min_size=size,
                max_size=size,
            )
        )
        batches.append((np.array(indices), np.array(values)))
    return batches


@settings(max_examples=150, deadline=None)
@given(data=st.data(), layout=layouts)
def test_against_brute_force(data, layout) -> None:
    capacity, max_top = layout
    tree = SumTree(capacity, max_top=max_top)
    ref = ReferenceTree(capacity)
    for indices, values in data.draw(update_batches(capacity)):
        tree.update(indices, values)
        ref.update(indices, values)
        assert np.array_equal(tree.leaves, ref.values)  # last write wins, exactly
        assert tree.get(indices).tolist() == ref.values[indices].tolist()
        assert tree.total() == pytest.approx(ref.values.sum(), rel=1e-12, abs=1e-12)
        assert tree.min() == ref.min()  # exact: rescanned after the minimum's leaf is overwritten
        assert tree.max_value == max(ref.values.max(), tree.max_value)
        if ref.values.sum() > 0:
            fractions = np.array(data.draw(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20)))
            check_queries(tree, ref, fractions * tree.total())
            indices_sampled, values_sampled = tree.sample(16)
            assert np.all(ref.values[indices_sampled] > 0)
            assert np.array_equal(values_sampled, ref.values[indices_sampled])


@pytest.mark.parametrize("capacity", [1, 2, 5, 64, 1000, 100_003])
@pytest.mark.parametrize("max_top", [1, 3, 4096])
def test_layouts_not_power_of_two(capacity: int, max_top: int) -> None:
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity, max_top=max_top)
    values = rng.random(capacity)
    tree.update(np.arange(capacity), values)  # one large batch (all levels in one np.add.at)
    assert tree.total() == pytest.approx(values.sum(), rel=1e-12)
    assert tree.min() == values.min()
    ref = ReferenceTree(capacity)
    ref.values[:] = values
    check_queries(tree, ref, rng.random(500) * tree.total())
    assert np.array_equal(tree.find_prefixsum_idx([0.0]), [0])
    assert tree.find_prefixsum_idx([]).shape == (0,) and tree.get([]).shape == (0,)
    assert tree.find_prefixsum_idx(0.0).shape == ()  # scalars in, scalars out
    assert tree.find_prefixsum_idx([tree.total()])[0] == capacity - 1  # v == total: the last positive leaf


def test_duplicates_last_write_wins() -> None:
    tree = SumTree(10, max_top=2)
    tree.update([3, 3, 7, 3, 7], [1.0, 2.0, 5.0, 4.0, 0.5])
    assert tree.get([3, 7]).tolist() == [4.0, 0.5]
    assert tree.total() == pytest.approx(4.5)
    assert tree.min() == 0.5
    assert tree.max_value == 5.0  # the maximum value ever written, not the current one
    tree.update([3], [0.0])
    assert tree.min() == 0.5 and tree.total() == pytest.approx(0.5)


def test_minimum_rises_when_its_leaf_is_overwritten() -> None:
    tree = SumTree(8, max_top=2)
    tree.update(np.arange(8), [5.0, 3.0, 0.5, 7.0, 0.5, 2.0, 0.0, 9.0])
    assert tree.min() == 0.5
    tree.update([2], [4.0])  # one of the two leaves holding the minimum: it stays
    assert tree.min() == 0.5
    tree.update([4], [6.0])  # the last one: the minimum rises to the next smallest positive leaf
    assert tree.min() == 2.0
    # Several writes before the next read, over the minimum's leaf and others, and a lower value elsewhere
    tree.update([5, 1], [8.0, 2.5])
    tree.update([0], [1.5])
    assert tree.min() == 1.5
    tree.update([0, 6], [0.0, 0.25])  # emptying the minimum's leaf; a new, lower value in an empty one
    assert tree.min() == 0.25
    tree.update([6], [0.0])
    assert tree.min() == 2.5
    tree.update(np.arange(8), np.zeros(8))
    assert tree.min() == math.inf
    tree.update([3], [1.0])
    assert tree.min() == 1.0
    # The path prioritized replay takes: the indices of the last sample, written with positive=True
    tree.update(np.arange(8), [5.0, 3.0, 0.5, 7.0, 0.6, 2.0, 0.7, 9.0])
    indices, _ = tree.sample(8, random=np.full(8, 0.5))
    tree._set(indices, np.full(8, 10.0), 10.0, positive=True)
    expected = np.array([5.0, 3.0, 0.5, 7.0, 0.6, 2.0, 0.7, 9.0])
    expected[indices] = 10.0
    assert tree.min() == expected.min()
    tree.clear()
    assert tree.min() == math.inf


def test_minimum_rescans_only_when_no_leaf_holds_it(monkeypatch: pytest.MonkeyPatch) -> None:
    rescans = []
    rescan = SumTree._rescan_min
    monkeypatch.setattr(SumTree, "_rescan_min", lambda self: (rescans.append(1), rescan(self))[1])
    tree = SumTree(1000, max_top=8)
    tree.update(np.arange(1000), np.ones(1000))  # equal priorities, as with alpha = 0
    for _ in range(20):
        indices, _ = tree.sample(64)
        tree._set(indices, np.ones(64), 1.0, positive=True)
        assert tree.min() == 1.0
    assert rescans == []
    tree.update([5, 9], [0.5, 0.5])
    tree.update([5], [2.0])  # leaf 9 still holds the minimum
    assert tree.min() == 0.5 and rescans == []
    tree.update([9, 9], [0.5, 3.0])  # a duplicate: the last write wins, so no leaf holds 0.5 any more
    assert tree.min() == 1.0 and len(rescans) == 1


def test_zero_leaves_are_never_sampled() -> None:
    rng = np.random.default_rng(0)
    tree = SumTree(1000, max_top=4)
    values = np.where(rng.random(1000) < 0.9, 0.0, rng.random(1000))
    tree.update(np.arange(1000), values)
    for _ in range(50):
        indices, sampled = tree.sample(128)
        assert np.all(values[indices] > 0) and np.all(sampled > 0)
        assert np.all(np.diff(indices) >= 0)  # stratified: sorted by segment
    # Queries at segment boundaries, where rounding matters most
    boundaries = np.cumsum(values)[values > 0]
    assert np.all(values[tree.find_prefixsum_idx(np.minimum(boundaries, tree.total()))] > 0)


def test_sampling_frequencies() -> None:
    rng = np.random.default_rng(1)
    np.random.seed(1)
    values = rng.random(20) ** 3 + 0.01
    tree = SumTree(20, max_top=2)
    tree.update(np.arange(20), values)
    counts = np.zeros(20)
    for _ in range(500):
        np.add.at(counts, tree.sample(64)[0], 1)
    expected = values / values.sum() * counts.sum()
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 43.82  # 99.9% quantile of chi-square with 19 degrees of freedom


def test_rebuild_bounds_drift() -> None:
    rng = np.random.default_rng(2)
    tree = SumTree(1000, max_top=8)
    for _ in range(300):  # 300 * 64 writes: several automatic rebuilds
        tree.update(rng.integers(0, 1000, 64), rng.random(64) * 100)
    exact = SumTree(1000, max_top=8)
    exact.update(np.arange(1000), tree.leaves)
    assert tree.total() == pytest.approx(exact.total(), rel=1e-12)
    tree.rebuild()
    exact.rebuild()
    assert np.array_equal(tree._sums, exact._sums) and tree.min() == exact.min()


def test_out_of_range_errors() -> None:
    tree = SumTree(10)
    with pytest.raises(ValueError, match="out of range"):
        tree.update([10], [1.0])
    with pytest.raises(ValueError, match="out of range"):
        tree.update([-1], [1.0])
    with pytest.raises(ValueError, match="out of range"):
        tree.get([0, 11])
    with pytest.raises(ValueError, match="integers"):
        tree.update([1.5], [1.0])
    with pytest.raises(ValueError, match="non-negative"):
        tree.update([1], [-1.0])
    with pytest.raises(ValueError, match="finite"):
        tree.update([1], [np.nan])
    with pytest.raises(ValueError, match="values"):
        tree.update([1, 2], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="empty"):
        tree.sample(4)
    with pytest.raises(ValueError, match="empty"):
        tree.find_prefixsum_idx([0.0])
    tree.update([2], [3.0])
    with pytest.raises(ValueError, match=r"\[0, total\]"):
        tree.find_prefixsum_idx([3.5])
    with pytest.raises(ValueError, match=r"\[0, total\]"):
        tree.find_prefixsum_idx([-0.1])
    with pytest.raises(ValueError, match="capacity"):
        SumTree(0)
    with pytest.raises(ValueError, match="max_top"):
        SumTree(10, max_top=0)
    with pytest.raises(ValueError, match="batch_size"):
        tree.sample(0)
    with pytest.raises(ValueError, match="random"):
        tree.sample(2, random=np.array([0.5, 1.5]))
    indices, _ = tree.sample(3, random=np.array([0.0, 0.5, 1.0]))
    assert indices.tolist() == [2, 2, 2]


def test_persistence_exact() -> None:
    rng = np.random.default_rng(3)
    tree = SumTree(5000, max_top=16)
    for _ in range(20):
        tree.update(rng.integers(0, 5000, 128), rng.random(128))
    restored = pickle.loads(pickle.dumps(tree))
    assert np.array_equal(restored._sums, tree._sums) and restored.min() == tree.min()
    assert restored.max_value == tree.max_value
    np.random.seed(0)
    expected = tree.sample(64)
    np.random.seed(0)
    got = restored.sample(64)
    assert np.array_equal(expected[0], got[0])
    # The restored views alias the restored arrays
    restored.update([0], [123.0])
    assert restored.get([0])[0] == 123.0 and restored.max_value == 123.0

    other = SumTree(5000, max_top=16)
    other.load_state_dict(tree.state_dict())
    assert np.array_equal(other._sums, tree._sums) and other.min() == tree.min()
    with pytest.raises(ValueError, match="capacity"):
        SumTree(10).load_state_dict(tree.state_dict())


def test_clear() -> None:
    tree = SumTree(100)
    tree.update(np.arange(100), np.ones(100))
    tree.clear()
    assert tree.total() == 0.0 and tree.min() == np.inf and tree.max_value == 0.0


def test_update_of_a_sample_with_duplicates() -> None:
    tree = SumTree(50, max_top=4)
    values = np.full(50, 0.01)
    values[7] = 100.0  # one leaf holds most of the mass: a stratified sample repeats it
    tree.update(np.arange(50), values)
    indices, _ = tree.sample(32)
    assert np.sum(indices == 7) > 20
    new_values = np.arange(32, dtype=np.float64) + 1.0
    tree.update(indices, new_values)
    ref = ReferenceTree(50)
    ref.values[:] = values
    ref.update(indices, new_values)
    assert np.array_equal(tree.leaves, ref.values)
    assert tree.total() == pytest.approx(ref.values.sum(), rel=1e-12) and tree.min() == ref.min()
