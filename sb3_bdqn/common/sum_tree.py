"""
Vectorised sum tree (with minimum tracking) for prioritized experience replay.

Layout and costs, for ``capacity`` leaves and a batch of ``b`` indices / queries:

- **Sums** live in a binary tree stored level by level in one flat ``float64`` array (leaves first, precomputed level
  offsets). The tree is cut where a level has at most ``max_top`` nodes: that *top* level is scanned once per batch
  (``torch.cumsum`` on the same memory, ~3x faster than ``np.cumsum``, then ``np.searchsorted``) instead of
  descending its last ``log2(max_top)`` binary levels one NumPy call at a time. Sampling is then one scan of at most
  ``max_top`` nodes plus ``log2(capacity / max_top)`` vectorised binary steps, i.e. ``O(log n)`` per query plus a
  constant per batch (the branchy ``searchsorted`` over the top still costs less per level than a vectorised step).
- **Updates** write the leaves exactly and propagate ``new - old`` to every ancestor level in a single ``np.add.at``
  call (``O(log n)`` per element, one NumPy call for all levels). Duplicate indices follow sequential "last write
  wins" semantics, deduplicated with a stamp array and ``np.maximum.at`` (no sort, no ``np.unique``); the result of
  :meth:`SumTree.sample` is sorted, so updating exactly those indices only compares neighbours. Rounding drift
  of the propagated deltas is bounded by an exact rebuild from the leaves every ``capacity`` leaf writes
  (amortised ``O(1)`` per write).
- **Minimum** of the positive leaves (what importance-sampling weights are normalised with) is kept exactly and
  lazily, with the number of leaves holding it: a write updates both in ``O(b)``; once every leaf holding the
  minimum has been overwritten with a larger value, the next :meth:`SumTree.min` rescans a dense copy of the leaves
  (empty ones as ``inf``), ``O(n)``. In prioritized replay the minimum is the least likely leaf to be sampled, so
  the rescan is rare (it happens when the oldest transitions are overwritten or the least likely one is drawn;
  equal priorities, as with ``alpha = 0``, never cause one). It replaced an 8-ary min tree whose per-update cost
  was larger than the rescans it saves (docs/benchmarks.md).

The tree stores whatever non-negative values it is given; :class:`~sb3_bdqn.common.buffers.PrioritizedReplayBuffer`
stores ``p = (|delta| + eps) ** alpha``, so :meth:`SumTree.min` is the minimum of ``p`` (already raised to ``alpha``),
which is what the maximum weight ``(N * min_k P_k) ** -beta`` needs. A leaf of value ``0`` is empty: it is never
sampled and does not count for the minimum.
"""

import math
from typing import Any

import numpy as np
import torch as th

# Reductions without the Python wrappers of ndarray.min() & co. (they cost about a microsecond per call)
_min = np.minimum.reduce
_max = np.maximum.reduce
_all = np.logical_and.reduce


class SumTree:
    """
    Sum tree over ``capacity`` non-negative leaves, with batched updates, batched prefix-sum descent,
    the total, the minimum positive leaf and the maximum value written.

    :param capacity: Number of leaves (any positive integer, not necessarily a power of two)
    :param max_top: Largest number of nodes in the top level of the sum tree, scanned once per batch
        (cumulative sum + ``np.searchsorted``); larger values trade binary levels for a longer scan
    """

    def __init__(self, capacity: int, max_top: int = 4096) -> None:
        if not isinstance(capacity, (int, np.integer)) or isinstance(capacity, bool) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
        if not isinstance(max_top, (int, np.integer)) or isinstance(max_top, bool) or max_top < 1:
            raise ValueError(f"max_top must be a positive integer, got {max_top!r}")
        self.capacity = int(capacity)
        self.max_top = int(max_top)

        # Sum tree: n_levels binary levels below a top level of top_size nodes
        n_levels = 0
        while -(-self.capacity // (1 << n_levels)) > self.max_top:
            n_levels += 1
        self._n_levels = n_levels
        top_size = -(-self.capacity // (1 << n_levels))
        self._sum_sizes = [top_size << (n_levels - level) for level in range(n_levels + 1)]
        self._sum_offsets = np.cumsum([0, *self._sum_sizes[:-1]]).astype(np.int64)
        self._sums = np.zeros(sum(self._sum_sizes), dtype=np.float64)
        # For np.add.at over all levels above the leaves at once: [n_levels, 1]
        self._anc_shifts = np.arange(1, n_levels + 1, dtype=np.int64)[:, None]
        self._anc_offsets = self._sum_offsets[1:, None].copy()

        # The leaves again, with inf for empty (zero) leaves: the minimum's rescan is one reduction
        self._min_leaves = np.full(self.capacity, np.inf, dtype=np.float64)
        # Exact minimum of the positive leaves and how many leaves hold it, unless _min_stale (all of them were
        # overwritten with larger values since)
        self._min_value = math.inf
        self._min_count = 0
        self._min_stale = False

        self.max_value = 0.0
        self._writes_since_rebuild = 0
        self._build_scratch()

    # ------------------------------------------------------------------ internals

    def _build_scratch(self) -> None:
        """(Re)create the views and scratch arrays that are not part of the state (they are not pickled)."""
        sizes, offsets = self._sum_sizes, self._sum_offsets
        self._sum_levels = [self._sums[offsets[level] : offsets[level] + sizes[level]] for level in range(len(sizes))]
        # Left children of level ``level + 1`` nodes: element j is the left child of node j one level up
        self._left_children = [lvl[0::2] for lvl in self._sum_levels[:-1]]
        self._left_children_top_down = self._left_children[::-1]
        self._leaves = self._sum_levels[0]
        self._top = self._sum_levels[-1]
        self._top_cumsum = np.zeros(len(self._top) + 1, dtype=np.float64)  # exclusive prefix sums, [0] stays 0
        self._top_cumsum_inclusive = self._top_cumsum[1:]
        # Torch views of the same memory: th.cumsum is ~3x faster than np.cumsum on a few thousand float64
        self._top_torch = th.from_numpy(self._top)
        self._top_cumsum_torch = th.from_numpy(self._top_cumsum_inclusive)

        # Dedup stamps: the last occurrence of an index in a batch holds the largest stamp
        self._stamps = np.full(self.capacity, -1, dtype=np.int64)
        self._stamp_base = 0
        self._aranges: dict[int, np.ndarray] = {}
        self._float_aranges: dict[int, np.ndarray] = {}
        # The last result of sample() and the mask of the last occurrence of each of its indices (None: no
        # duplicates). A stratified sample is sorted, so duplicates are adjacent and the mask is cheap; an update with
        # that very array uses it instead of the general deduplication
        self._last_sample: np.ndarray | None = None
        self._last_sample_last: np.ndarray | None = None

    def _arange(self, n: int) -> np.ndarray:
        arange = self._aranges.get(n)
        if arange is None:
            if len(self._aranges) > 16:
                self._aranges.clear()
            arange = self._aranges[n] = np.arange(n, dtype=np.int64)
        return arange

    def _last_occurrences(self, indices: np.ndarray) -> np.ndarray | None:
        """
        Mask of the last occurrence of each index, or ``None`` when there are no duplicates.

        :param indices: Leaf indices, already validated, ``int64``
        """
        stamps = self._arange(len(indices)) + self._stamp_base
        self._stamp_base += len(indices)
        np.maximum.at(self._stamps, indices, stamps)
        last = self._stamps[indices] == stamps
        return None if _all(last) else last

    def _set(
        self, indices: np.ndarray, values: np.ndarray, max_value: float, unique: bool = False, positive: bool = False
    ) -> None:
        """
        Write leaves without validation.

        :param indices: Leaf indices in ``[0, capacity)``, ``int64``, shape ``[b]``
        :param values: Finite non-negative ``float64`` values, shape ``[b]``
        :param max_value: ``values.max()`` (the caller usually has it already)
        :param unique: Whether ``indices`` is known to hold no duplicates
        :param positive: Whether ``values`` is known to be strictly positive
        """
        if not unique:
            last = self._last_sample_last if indices is self._last_sample else self._last_occurrences(indices)
            if last is not None:
                indices, values = indices[last], values[last]
        old = self._leaves[indices]
        if self._n_levels > 0:
            # One call for all levels: the ancestor of leaf i at level l is offset_l + (i >> l), [n_levels, b]
            ancestors = np.right_shift(indices, self._anc_shifts)
            ancestors += self._anc_offsets
            deltas = np.empty(ancestors.shape, dtype=np.float64)  # [n_levels, b]
            np.subtract(values, old, out=deltas)
            # Same shape for indices and values: NumPy 2.4's ufunc.at mis-handles broadcast values (wrong sums, crashes)
            np.add.at(self._sums, ancestors.ravel(), deltas.ravel())
        self._leaves[indices] = values

        min_values = values if positive else np.where(values > 0.0, values, np.inf)
        self._min_leaves[indices] = min_values
        if not self._min_stale:
            minimum = self._min_value
            new_min = _min(min_values)
            if new_min < minimum:
                # The leaves not written are all >= the old minimum > new_min
                self._min_value = float(new_min)
                self._min_count = int(np.count_nonzero(min_values == new_min))
            elif minimum < math.inf:
                # Leaves holding the minimum: less the overwritten ones (the indices are unique here), plus the new
                count = self._min_count - np.count_nonzero(old == minimum)
                if new_min == minimum:
                    count += np.count_nonzero(min_values == minimum)
                self._min_count = int(count)
                self._min_stale = count == 0

        if max_value > self.max_value:
            self.max_value = float(max_value)
        self._writes_since_rebuild += len(indices)
        if self._writes_since_rebuild >= self.capacity:
            self._rebuild_sums()

    def _descend(self, values: np.ndarray, top_cumsum: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Leaf index for each prefix sum, without validation.

        :param values: Prefix sums in ``[0, top_cumsum[-1])``, ``float64``, shape ``[b]`` (modified in place)
        :param top_cumsum: Exclusive prefix sums of the top level (``[0, t_0, t_0 + t_1, ...]``), from :meth:`_scan_top`
        :return: Leaf indices and their values, shape ``[b]`` each
        """
        nodes = self._top_cumsum_inclusive.searchsorted(values, side="right")
        values -= top_cumsum[nodes]
        for left_children in self._left_children_top_down:
            left = left_children[nodes]
            go_right = values >= left
            values -= left * go_right
            nodes = nodes + nodes + go_right
        # Rounding (or drift) can push a query past the last positive leaf of its subtree onto an empty one
        leaf_values = self._leaves[nodes]
        if not _min(leaf_values) > 0.0:
            empty = leaf_values <= 0.0
            nodes[empty] = self._fix_empty(nodes[empty])
            leaf_values = self._leaves[nodes]
        return nodes, leaf_values

    def _fix_empty(self, nodes: np.ndarray) -> np.ndarray:
        """Rare path: move each query that landed on an empty leaf to the nearest positive leaf (left first)."""
        positive = np.flatnonzero(self._leaves[: self.capacity] > 0.0)
        if len(positive) == 0:
            raise ValueError("the tree has no positive leaf to sample")
        after = np.searchsorted(positive, nodes)
        before = np.maximum(after - 1, 0)
        return np.where(after > 0, positive[before], positive[np.minimum(after, len(positive) - 1)])

    def _scan_top(self) -> np.ndarray:
        """:return: The exclusive prefix sums of the top level, ``[0, t_0, t_0 + t_1, ..., total]``"""
        th.cumsum(self._top_torch, dim=0, out=self._top_cumsum_torch)
        return self._top_cumsum

    @staticmethod
    def _check_indices(indices: Any, capacity: int) -> np.ndarray:
        indices = np.asarray(indices)
        if indices.dtype.kind not in "iu":
            if indices.size == 0:
                indices = indices.astype(np.int64)
            else:
                raise ValueError(f"indices must be integers, got dtype {indices.dtype}")
        indices = indices.astype(np.int64, copy=False).reshape(-1)
        # Negative indices become huge as uint64: one comparison checks both ends
        if len(indices) > 0 and _max(indices.view(np.uint64)) >= capacity:
            bad = indices[(indices < 0) | (indices >= capacity)][0]
            raise ValueError(f"index {bad} out of range [0, {capacity})")
        return indices

    # ------------------------------------------------------------------ public API

    def update(self, indices: Any, values: Any) -> None:
        """
        Set ``leaf[indices] = values``, in order: for a duplicated index the last value wins.

        :param indices: Leaf indices in ``[0, capacity)``, shape ``[b]`` (or a scalar)
        :param values: Finite non-negative values, shape ``[b]`` or a scalar broadcast to it
        """
        indices = self._check_indices(indices, self.capacity)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(values) == 1 and len(indices) != 1:
            values = np.full(len(indices), values[0])
        if len(values) != len(indices):
            raise ValueError(f"got {len(indices)} indices but {len(values)} values")
        if len(indices) == 0:
            return
        max_value = values.max()
        if not (values.min() >= 0.0 and max_value < np.inf):
            raise ValueError("values must be finite and non-negative")
        self._set(indices, values.copy(), max_value)

    def get(self, indices: Any) -> np.ndarray:
        """
        :param indices: Leaf indices in ``[0, capacity)``
        :return: The leaf values (``float64``), same shape as ``indices``
        """
        shape = np.shape(indices)
        return self._leaves[self._check_indices(indices, self.capacity)].reshape(shape)

    __getitem__ = get

    def find_prefixsum_idx(self, prefix_sums: Any) -> np.ndarray:
        """
        For each ``v``, the leaf ``i`` with ``sum(leaf[:i]) <= v < sum(leaf[:i + 1])``, i.e. the leaf a uniform
        ``v`` in ``[0, total)`` falls in; never an empty (zero) leaf. ``v == total`` gives the last positive leaf.

        :param prefix_sums: Values in ``[0, total]``, shape ``[b]`` (or a scalar)
        :return: Leaf indices (``int64``), same shape as ``prefix_sums``
        """
        shape = np.shape(prefix_sums)
        values = np.array(prefix_sums, dtype=np.float64).reshape(-1)
        if len(values) == 0:
            return np.zeros(shape, dtype=np.int64)
        top_cumsum = self._scan_top()
        total = top_cumsum[-1]
        if not total > 0.0:
            raise ValueError("cannot query an empty tree (total is 0)")
        if not (values.min() >= 0.0 and values.max() <= total):
            raise ValueError(f"prefix sums must lie in [0, total] = [0, {total}]")
        np.minimum(values, math.nextafter(total, 0.0), out=values)
        return self._descend(values, top_cumsum)[0].reshape(shape)

    def sample(self, batch_size: int, random: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """
        Stratified sampling: split ``[0, total)`` into ``batch_size`` equal segments and draw one leaf in each,
        with probability proportional to its value.

        :param batch_size: Number of leaves to draw
        :param random: Uniform numbers in ``[0, 1)``, shape ``[batch_size]``;
            drawn with ``np.random.random`` (the generator SB3 seeds) if ``None``
        :return: Leaf indices (``int64``) sorted by segment, and their values (``float64``), shape ``[batch_size]`` each
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size}")
        top_cumsum = self._scan_top()
        total = float(top_cumsum[-1])
        if not total > 0.0:
            raise ValueError("cannot sample from an empty tree (total is 0)")
        segments = self._float_aranges.get(batch_size)
        if segments is None:
            if len(self._float_aranges) > 16:
                self._float_aranges.clear()
            segments = self._float_aranges[batch_size] = np.arange(batch_size, dtype=np.float64)
        if random is None:
            values = np.random.random(batch_size)  # [batch], in [0, 1)
            values += segments
            values *= total / batch_size
            # Sorted: only the last value can round up to the total
            if values[-1] >= total:
                values[-1] = math.nextafter(total, 0.0)
        else:
            values = np.array(random, dtype=np.float64).reshape(batch_size)
            if not (values.min() >= 0.0 and values.max() <= 1.0):
                raise ValueError("random must hold numbers in [0, 1)")
            values += segments
            values *= total / batch_size
            np.minimum(values, math.nextafter(total, 0.0), out=values)
        nodes, leaf_values = self._descend(values, top_cumsum)
        self._last_sample = nodes
        last = np.empty(batch_size, dtype=bool)  # last occurrence of each index: the next one differs
        last[-1] = True
        np.not_equal(nodes[1:], nodes[:-1], out=last[:-1])
        self._last_sample_last = None if _all(last) else last
        return nodes, leaf_values

    def total(self) -> float:
        """:return: The sum of all leaves"""
        return float(self._scan_top()[-1])

    def min(self) -> float:
        """:return: The smallest positive leaf (``inf`` when there is none)"""
        if self._min_stale:
            self._rescan_min()
        return self._min_value

    def _rebuild_min(self) -> None:
        """Rederive the dense copy of the leaves (``inf`` for empty ones) and the minimum from the leaves."""
        leaves = self._leaves[: self.capacity]
        self._min_leaves[:] = np.where(leaves > 0.0, leaves, np.inf)
        self._rescan_min()

    def _rescan_min(self) -> None:
        """Recompute the minimum and the number of leaves holding it from the leaves (``O(n)``)."""
        self._min_value = float(_min(self._min_leaves))
        self._min_count = int(np.count_nonzero(self._min_leaves == self._min_value)) if self._min_value < math.inf else 0
        self._min_stale = False

    def clear(self) -> None:
        """Set every leaf to 0 and forget the maximum value."""
        self._last_sample = None
        self._sums.fill(0.0)
        self._min_leaves.fill(np.inf)
        self._min_value = math.inf
        self._min_count = 0
        self._min_stale = False
        self.max_value = 0.0
        self._writes_since_rebuild = 0

    def rebuild(self) -> None:
        """Recompute every internal node exactly from the leaves."""
        self._rebuild_min()
        self._rebuild_sums()

    def _rebuild_sums(self) -> None:
        """Recompute the sum nodes exactly from the leaves (bounds the rounding drift of the delta updates)."""
        for level in range(self._n_levels):
            lower = self._sum_levels[level]
            np.add(lower[0::2], lower[1::2], out=self._sum_levels[level + 1])
        self._writes_since_rebuild = 0

    @property
    def leaves(self) -> np.ndarray:
        """A read-only view of the ``capacity`` leaf values."""
        view = self._leaves[: self.capacity]
        view.flags.writeable = False
        return view

    def __len__(self) -> int:
        return self.capacity

    # ------------------------------------------------------------------ persistence

    def state_dict(self) -> dict[str, Any]:
        """:return: A copy of the state (leaf and node arrays, maximum value), enough to restore the tree exactly"""
        return {
            "capacity": self.capacity,
            "max_top": self.max_top,
            "sums": self._sums.copy(),
            "max_value": self.max_value,
            "writes_since_rebuild": self._writes_since_rebuild,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """
        :param state: A dictionary from :meth:`state_dict` of a tree with the same ``capacity`` and ``max_top``
        """
        layout = ("capacity", "max_top")
        if any(state[key] != getattr(self, key) for key in layout):
            raise ValueError(
                "state is for "
                + ", ".join(f"{key}={state[key]}" for key in layout)
                + ", this tree has "
                + ", ".join(f"{key}={getattr(self, key)}" for key in layout)
            )
        if state["sums"].shape != self._sums.shape:
            raise ValueError("state arrays do not match this tree's layout")
        self._sums[:] = state["sums"]
        self._rebuild_min()
        self.max_value = float(state["max_value"])
        self._writes_since_rebuild = int(state["writes_since_rebuild"])

    def __getstate__(self) -> dict[str, Any]:
        # Views and scratch arrays are rebuilt on load (pickling a view would copy it and break the aliasing)
        scratch = {
            "_sum_levels",
            "_left_children",
            "_left_children_top_down",
            "_last_sample",
            "_last_sample_last",
            "_leaves",
            "_top",
            "_top_cumsum",
            "_top_cumsum_inclusive",
            "_top_torch",
            "_top_cumsum_torch",
            "_stamps",
            "_stamp_base",
            "_aranges",
            "_float_aranges",
        }
        return {key: value for key, value in self.__dict__.items() if key not in scratch}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build_scratch()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(capacity={self.capacity}, max_top={self.max_top})"
