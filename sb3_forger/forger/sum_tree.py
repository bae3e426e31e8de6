"""A vectorised sum tree for prioritized experience replay.

Every operation works on a whole batch of indices at once: an update touches one array slice per tree
level and a prefix-sum search descends the tree for all queries together, so the cost of a batch is a
handful of numpy calls per level instead of a Python loop per sample.

The tree is ``branching``-ary (16 by default) rather than binary: with 16 children per node a buffer of
one million transitions is only five levels deep, so a search or an update is five small gathers.

Two backends implement the same operations on the same arrays:

* ``"c"``: the compiled kernels of :mod:`sb3_forger.forger._kernels` (built by ``pip install``), one call
  per operation whatever the batch size;
* ``"numpy"``: the vectorised numpy code of this module, the reference and the fallback when the compiled
  module is not available.

Both give the same trees and search results bit for bit (the kernels sum children in numpy's pairwise order
and search with numpy's arithmetic). On invalid input they can differ: the compiled backend raises
``IndexError`` for leaf indices outside ``[0, capacity)``, where numpy indexing wraps negative ones.

:data:`BACKEND` says which one is active, for the sum tree and for the n-step window reader of
:meth:`sb3_forger.forger.PrioritizedTransitionStore.gather`, which uses the same compiled module. The environment
variable ``SB3_FORGER_KERNELS`` (read once, at import) chooses: ``numpy`` forces the numpy backend, ``c``
requires the compiled one (``ImportError`` when it is missing), unset or ``auto`` takes the compiled one when it
imports.
"""

import os
from typing import Any, Dict, List

import numpy as np

_CHOICE = os.environ.get("SB3_FORGER_KERNELS", "auto").strip().lower() or "auto"
if _CHOICE not in ("auto", "c", "numpy"):
    raise ValueError(f"SB3_FORGER_KERNELS must be 'auto', 'c' or 'numpy', got {_CHOICE!r}")
_c: Any = None
if _CHOICE != "numpy":
    try:
        from sb3_forger.forger import _kernels as _c  # type: ignore[attr-defined,no-redef]
    except ImportError as error:
        if _CHOICE == "c":
            raise ImportError(
                "SB3_FORGER_KERNELS=c, but the compiled module sb3_forger.forger._kernels is not built: "
                "reinstall with a C compiler available (pip install -e .)"
            ) from error
        _c = None

#: The active backend: ``"c"`` (compiled kernels) or ``"numpy"``.
BACKEND = "numpy" if _c is None else "c"


class SumTree:
    """
    Sum tree over ``capacity`` non-negative priorities.

    Leaf ``i`` holds the priority of item ``i``; every inner node holds the sum of its children, recomputed
    from the children on each update (never accumulated), so float error cannot drift over a long run.

    All levels live in one contiguous float64 array (leaves first, root last); ``levels`` are views into it.

    :param capacity: Number of leaves (items).
    :param branching: Number of children per inner node.
    """

    def __init__(self, capacity: int, branching: int = 16) -> None:
        if capacity < 1:
            raise ValueError(f"SumTree capacity must be at least 1, got {capacity}")
        if branching < 2:
            raise ValueError(f"SumTree branching must be at least 2, got {branching}")
        self.capacity = int(capacity)
        self.branching = int(branching)
        # levels[0] are the leaves, levels[-1] is the root (a single node)
        sizes = [self.capacity]
        while sizes[-1] > 1:
            sizes.append(-(-sizes[-1] // self.branching))
        # index of the last real (unpadded) node of each level
        self._last_node = [size - 1 for size in sizes]
        self._attach(np.zeros(sum(self._padded_sizes()), dtype=np.float64))

    def _padded_sizes(self) -> List[int]:
        # every level but the root is padded to a whole number of sibling groups so children can be gathered
        # as (n, branching)
        padded = [-(-(last + 1) // self.branching) * self.branching for last in self._last_node[:-1]]
        return [*padded, 1]

    def _attach(self, flat: np.ndarray) -> None:
        """Make ``flat`` (all levels back to back) the storage of the tree and ``levels`` views into it."""
        self.levels: List[np.ndarray] = []
        start = 0
        for size in self._padded_sizes():
            self.levels.append(flat[start : start + size])
            start += size
        # kept as a memoryview, not an ndarray, so code that sums the nbytes of a tree's arrays counts the
        # storage once, through ``levels``
        self._flat = memoryview(flat)  # type: ignore[arg-type]

    def __getstate__(self) -> Dict[str, Any]:
        # the pickled state is the same as that of trees with separate level arrays: the levels are pickled as
        # arrays of their own, and __setstate__ packs them into one array again
        state = self.__dict__.copy()
        del state["_flat"]
        return state

    def __setstate__(self, state: Dict[str, Any]) -> None:
        state = dict(state)
        levels = state.pop("levels")
        self.__dict__.update(state)
        sizes = self._padded_sizes()
        if [np.size(level) for level in levels] != sizes:
            raise ValueError(f"SumTree state has levels of sizes {[np.size(level) for level in levels]}, expected {sizes}")
        self._attach(np.concatenate([np.asarray(level, dtype=np.float64).ravel() for level in levels]))

    @property
    def total(self) -> float:
        """Sum of all priorities."""
        return float(self.levels[-1][0])

    def __getitem__(self, indices: np.ndarray) -> np.ndarray:
        return self.levels[0][indices]

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """
        Set the priorities of ``indices`` (duplicates allowed: the last value wins).

        :param indices: Leaf indices, shape (batch,).
        :param priorities: Non-negative finite priorities, shape (batch,) or a scalar.
        """
        indices = np.asarray(indices, dtype=np.int64).ravel()
        if indices.size == 0:
            return
        if _c is not None:
            values = np.asarray(priorities, dtype=np.float64)
            if values.ndim == 0 or values.shape == indices.shape:
                _c.update(self._flat, self.capacity, self.branching, indices, values.ravel())
                return
        # other shapes get numpy's broadcasting rules (and its errors)
        self._update_numpy(indices, priorities)

    def _update_numpy(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        indices = np.asarray(indices, dtype=np.int64).ravel()
        if indices.size == 0:
            return
        self.levels[0][indices] = priorities
        nodes = indices
        for depth in range(1, len(self.levels)):
            # duplicate parents are harmless: each is recomputed from the same children
            nodes = nodes // self.branching
            self.levels[depth][nodes] = self.levels[depth - 1].reshape(-1, self.branching)[nodes].sum(axis=1)

    def update_range(self, start: int, stop: int, priority: float) -> None:
        """
        Set leaves ``start:stop`` to the same priority and rebuild only the affected nodes.

        :param start: First leaf index.
        :param stop: One past the last leaf index.
        :param priority: The priority to write.
        """
        if _c is not None and np.ndim(priority) == 0:
            _c.update_range(self._flat, self.capacity, self.branching, start, stop, priority)
        else:
            self._update_range_numpy(start, stop, priority)

    def _update_range_numpy(self, start: int, stop: int, priority: float) -> None:
        if stop <= start:
            return
        self.levels[0][start:stop] = priority
        lo, hi = start, stop
        for depth in range(1, len(self.levels)):
            lo, hi = lo // self.branching, -(-hi // self.branching)
            below = self.levels[depth - 1]
            self.levels[depth][lo:hi] = (
                below[lo * self.branching : hi * self.branching].reshape(-1, self.branching).sum(axis=1)
            )

    def find(self, values: np.ndarray) -> np.ndarray:
        """
        Prefix-sum search: for each value ``v`` in ``[0, total)``, the leaf ``i`` with
        ``sum(p[:i]) <= v < sum(p[:i + 1])``. Only leaves with a positive priority are ever returned.

        :param values: Query values, shape (batch,).
        :return: Leaf indices, shape (batch,).
        """
        values = np.asarray(values, dtype=np.float64).ravel()
        if _c is None:
            return self._find_numpy(values)
        nodes = np.empty(values.shape[0], dtype=np.int64)
        _c.find(self._flat, self.capacity, self.branching, values, nodes)
        return nodes

    def _find_numpy(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64).ravel()
        nodes = self._descend(values, avoid_empty=False)
        empty = self.levels[0][nodes] <= 0.0
        if empty.any():
            # float rounding pushed a query past the last non-empty child of a node: search those again, carefully
            nodes[empty] = self._descend(values[empty], avoid_empty=True)
        return nodes

    def _descend(self, values: np.ndarray, avoid_empty: bool) -> np.ndarray:
        remaining = values.copy()
        nodes = np.zeros(remaining.shape[0], dtype=np.int64)
        rows = np.arange(remaining.shape[0])
        for depth in range(len(self.levels) - 2, -1, -1):
            child_sums = self.levels[depth].reshape(-1, self.branching)[nodes]
            below = np.cumsum(child_sums, axis=1)
            choice = (below <= remaining[:, None]).sum(axis=1)
            if avoid_empty:
                # only children with mass: rounding can leave the query just outside them on either side
                positive = child_sums > 0
                first = np.argmax(positive, axis=1)
                last = self.branching - 1 - np.argmax(positive[:, ::-1], axis=1)
                choice = np.clip(choice, first, last)
            else:
                choice = np.minimum(choice, self.branching - 1)
            below -= child_sums  # exclusive prefix sums: the mass left of each child
            remaining -= below[rows, choice]
            if avoid_empty:
                np.maximum(remaining, 0.0, out=remaining)
            # never step into the padding after the last real node
            nodes = np.minimum(nodes * self.branching + choice, self._last_node[depth])
        return nodes
