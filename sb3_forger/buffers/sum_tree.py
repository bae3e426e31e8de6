"""A vectorised sum tree for prioritized experience replay.

Every operation works on a whole batch of indices at once: an update touches one array slice per tree
level and a prefix-sum search descends the tree for all queries together, so the cost of a batch is a
handful of numpy calls per level instead of a Python loop per sample.

The tree is ``branching``-ary (16 by default) rather than binary: with 16 children per node a buffer of
one million transitions is only five levels deep, so a search or an update is five small gathers.
"""

from typing import List

import numpy as np


class SumTree:
    """
    Sum tree over ``capacity`` non-negative priorities.

    Leaf ``i`` holds the priority of item ``i``; every inner node holds the sum of its children, recomputed
    from the children on each update (never accumulated), so float error cannot drift over a long run.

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
        self.levels: List[np.ndarray] = []
        for depth, size in enumerate(sizes):
            # every level is padded to a whole number of sibling groups so children can be gathered as (n, branching)
            padded = size if depth == len(sizes) - 1 else -(-size // self.branching) * self.branching
            self.levels.append(np.zeros(padded, dtype=np.float64))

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
                choice = np.minimum(choice, self.branching - 1 - np.argmax(child_sums[:, ::-1] > 0, axis=1))
            else:
                choice = np.minimum(choice, self.branching - 1)
            below -= child_sums  # exclusive prefix sums: the mass left of each child
            remaining -= below[rows, choice]
            # never step into the padding after the last real node
            nodes = np.minimum(nodes * self.branching + choice, self._last_node[depth])
        return nodes
