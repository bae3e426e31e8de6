"""The compiled buffer kernels against the numpy implementations: bit-identical trees and search results, and the
same n-step windows."""

import contextlib
import copy
import importlib.util
import pickle
import sys
from typing import Any, Iterator, List

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

import sb3_forger.forger
from sb3_forger.forger import PrioritizedTransitionStore, sum_tree
from sb3_forger.forger.sum_tree import SumTree

try:
    from sb3_forger.forger import _kernels
except ImportError:  # pragma: no cover - installs without a compiler
    _kernels = None

pytestmark = pytest.mark.skipif(_kernels is None, reason="the compiled kernels module is not built")

CAPACITIES = [1, 2, 15, 16, 17, 4097]
# 64/65 straddle the widest row of the branch-free search; 200 sums its children with a split pairwise sum
BRANCHINGS = [2, 3, 5, 8, 16, 17, 64, 65, 200]


@contextlib.contextmanager
def backend(kernels: Any) -> Iterator[None]:
    """Run SumTree methods with the given kernels module (None: the numpy implementation)."""
    saved = sum_tree._c
    sum_tree._c = kernels
    try:
        yield
    finally:
        sum_tree._c = saved


class Twins:
    """Two trees of the same shape fed the same operations, one per backend."""

    def __init__(self, capacity: int, branching: int) -> None:
        self.c = SumTree(capacity, branching=branching)
        self.numpy = SumTree(capacity, branching=branching)

    def run(self, method: str, *args: Any) -> List[Any]:
        with backend(_kernels):
            from_c = getattr(self.c, method)(*args)
        with backend(None):
            from_numpy = getattr(self.numpy, method)(*args)
        return [from_c, from_numpy]

    def assert_identical(self) -> None:
        assert len(self.c.levels) == len(self.numpy.levels)
        for depth, (ours, reference) in enumerate(zip(self.c.levels, self.numpy.levels)):
            assert ours.shape == reference.shape and ours.dtype == reference.dtype == np.float64
            # compare bit patterns, so that even 0.0 and -0.0 count as different
            np.testing.assert_array_equal(ours.view(np.uint64), reference.view(np.uint64), err_msg=f"level {depth}")

    def assert_same_find(self, queries: np.ndarray) -> np.ndarray:
        from_c, from_numpy = self.run("find", queries)
        assert from_c.dtype == np.int64 and from_c.shape == from_numpy.shape
        np.testing.assert_array_equal(from_c, from_numpy)
        return from_c


def edge_queries(tree: SumTree) -> np.ndarray:
    """0, the total and the values around it, every prefix-sum boundary and its neighbours, and invalid values."""
    total = tree.total
    boundaries = np.cumsum(tree.levels[0][: tree.capacity])
    near = [np.nextafter(boundaries, -np.inf), boundaries, np.nextafter(boundaries, np.inf)]
    below_total = [total * (1 - k * 2.0**-52) for k in range(1, 5)]
    special = [0.0, -0.0, total, np.nextafter(total, 0.0), np.nextafter(total, np.inf), 1.5 * total, np.inf, -1.0, np.nan]
    return np.concatenate([*near, below_total, special])


priority = st.one_of(
    st.just(0.0),
    st.just(-0.0),
    st.floats(0.0, 1e6),
    st.floats(1e-12, 1e-6),
    st.sampled_from([1.0, 0.1, 1 / 3, 2.0**-40, 2.0**40]),
)


@st.composite
def operations(draw: Any, capacity: int) -> tuple:
    kind = draw(st.sampled_from(["update", "update", "scalar", "range"]))
    if kind == "range":
        start = draw(st.integers(0, capacity))
        stop = draw(st.integers(0, capacity))
        return ("update_range", start, stop, draw(priority))
    # a narrow index range makes duplicates in a batch common
    high = draw(st.sampled_from([capacity - 1, min(capacity - 1, 5)]))
    indices = np.array(draw(st.lists(st.integers(0, high), min_size=0, max_size=80)), dtype=np.int64)
    if kind == "scalar":
        return ("update", indices, draw(priority))
    values = np.array(draw(st.lists(priority, min_size=indices.size, max_size=indices.size)), dtype=np.float64)
    return ("update", indices, values)


@settings(max_examples=150, deadline=None)
@given(
    capacity=st.one_of(st.sampled_from(CAPACITIES), st.integers(1, 300)),
    branching=st.sampled_from(BRANCHINGS),
    data=st.data(),
)
def test_random_update_sequences_give_identical_trees_and_searches(capacity, branching, data):
    twins = Twins(capacity, branching)
    for _ in range(data.draw(st.integers(1, 6))):
        twins.run(*data.draw(operations(capacity)))
        twins.assert_identical()
    fractions = np.array(data.draw(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=64)))
    twins.assert_same_find(fractions * twins.c.total)
    twins.assert_same_find(edge_queries(twins.c))


def gapped_priorities(capacity: int, branching: int, pattern: str, wide: bool) -> np.ndarray:
    rng = np.random.default_rng(capacity * branching)
    # wide: sixteen orders of magnitude, so small leaves vanish in the rounding of the sums above them
    priorities = rng.random(capacity) * 10.0 ** rng.uniform(-8, 8, capacity) if wide else rng.random(capacity) + 0.01
    if pattern == "every_third_empty":
        priorities[::3] = 0.0
    elif pattern == "empty_tail":
        priorities[capacity // 2 + 1 :] = 0.0
    elif pattern == "empty_subtrees":
        for start in range(0, capacity, 3 * branching):
            priorities[start : start + branching] = 0.0
    elif pattern == "first_only":
        priorities[1:] = 0.0
    elif pattern == "last_only":
        priorities[:-1] = 0.0
    return priorities


@pytest.mark.parametrize("wide", [False, True])
@pytest.mark.parametrize("capacity", CAPACITIES)
@pytest.mark.parametrize("branching", [2, 3, 16, 17])
@pytest.mark.parametrize("pattern", ["dense", "every_third_empty", "empty_tail", "empty_subtrees", "first_only", "last_only"])
def test_zero_gaps_and_padded_last_nodes(capacity, branching, pattern, wide):
    twins = Twins(capacity, branching)
    priorities = gapped_priorities(capacity, branching, pattern, wide)
    twins.run("update", np.arange(capacity), priorities)
    twins.assert_identical()
    twins.assert_same_find(edge_queries(twins.c))
    total = twins.c.total
    spread = np.concatenate([np.linspace(0.0, total, 257), [np.nextafter(total, 0.0), 2 * total, np.inf]])
    found = twins.assert_same_find(spread)
    if not wide and total > 0:
        # away from the prefix-sum boundaries, and at or above the total, no query finds an empty leaf
        assert np.all(priorities[found] > 0)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize("invalid", [-1.0, -1e-300, np.inf, np.nan])
def test_invalid_priorities_still_give_identical_results(invalid):
    # nothing rejects these priorities, so both backends must at least agree on what they do with them
    rng = np.random.default_rng(5)
    for branching in (3, 16, 65):
        twins = Twins(300, branching)
        priorities = rng.random(300)
        priorities[rng.integers(0, 300, 20)] = invalid
        priorities[rng.integers(0, 300, 20)] = 0.0
        twins.run("update", np.arange(300), priorities)
        twins.assert_identical()
        total = np.nansum(priorities[np.isfinite(priorities)])
        twins.assert_same_find(np.concatenate([rng.random(200) * total, edge_queries(twins.c)]))


def test_the_careful_second_search_is_exercised_and_matches():
    # a query equal to the total overshoots every real node and first lands on an empty padded leaf
    twins = Twins(40, 16)
    twins.run("update", np.array([3, 17]), np.array([1.0, 2.0]))
    queries = np.array([twins.c.total, 2.9999999, 0.5])
    first_pass = twins.numpy._descend(queries, avoid_empty=False)
    assert twins.numpy.levels[0][first_pass[0]] == 0.0
    np.testing.assert_array_equal(twins.assert_same_find(queries), [17, 17, 3])


def test_all_zero_tree_and_capacity_one():
    for capacity in (1, 2, 17):
        twins = Twins(capacity, 16)
        twins.assert_same_find(np.array([0.0, 1.0, -1.0, np.nan]))
        twins.run("update", np.array([capacity - 1]), 2.5)
        twins.assert_identical()
        np.testing.assert_array_equal(twins.assert_same_find(np.array([0.0, 2.5, 7.0])), capacity - 1)


def test_bulk_update_and_wide_update_range_match():
    rng = np.random.default_rng(3)
    twins = Twins(100_003, 16)
    twins.run("update", np.arange(100_003), rng.random(100_003) ** 0.4)
    twins.assert_identical()
    twins.run("update_range", 17, 99_000, 0.25)
    twins.assert_identical()
    twins.run("update", rng.integers(0, 100_003, 5000), rng.random(5000))
    twins.assert_identical()
    twins.assert_same_find(np.sort(rng.random(3000)) * twins.c.total)


@pytest.mark.parametrize("branching", [7, 8, 9, 64, 129, 200, 1000, 4096])
def test_wide_rows_are_summed_in_numpy_order(branching):
    # sums of many children of very different sizes: any other summation order rounds differently somewhere
    rng = np.random.default_rng(branching)
    twins = Twins(20_000, branching)
    twins.run("update", np.arange(20_000), rng.random(20_000) * 10.0 ** rng.uniform(-6, 6, 20_000))
    twins.assert_identical()
    twins.assert_same_find(rng.random(500) * twins.c.total)


def test_wrapper_conversions_match_the_numpy_path():
    twins = Twins(50, 4)
    twins.run("update", [1, 2, 2, 49], [0.5, 1.0, 3.0, 2.0])  # lists; the duplicate's last value wins
    twins.run("update", np.array([[5, 6], [7, 8]], dtype=np.int32), np.float32(0.75))  # 2-D int32, numpy scalar
    twins.run("update", np.array([10, 11]), np.array([1.5, 2.5], dtype=np.float32))
    twins.run("update", np.array([12, 13, 14]), np.array([4.0]))  # one priority for all
    twins.run("update", np.array([], dtype=np.int64), np.array([]))
    twins.run("update", np.arange(20, 30)[::2], np.arange(10.0)[::2])  # strided inputs
    twins.run("update_range", np.int64(30), np.int64(35), np.float64(0.125))
    twins.run("update_range", 40, 40, 9.0)  # empty range: nothing happens
    twins.assert_identical()
    assert twins.c.levels[0][2] == 3.0
    twins.assert_same_find([0.0, 1.0, 2.0])
    twins.assert_same_find(np.linspace(0, twins.c.total, 24, dtype=np.float32).reshape(4, 6))


class KernelSpy:
    """Stands in for the compiled module: records the name of every kernel called, then calls it."""

    def __init__(self) -> None:
        self.calls: List[str] = []

    def __getattr__(self, name: str) -> Any:
        def call(*args: Any) -> Any:
            self.calls.append(name)
            return getattr(_kernels, name)(*args)

        return call


def test_the_compiled_kernels_are_the_ones_called():
    spy = KernelSpy()
    tree = SumTree(100)
    with backend(spy):
        tree.update(np.array([1, 2]), np.array([1.0, 2.0]))
        tree.update_range(3, 9, 0.5)
        tree.find(np.array([0.5, 2.5]))
    assert spy.calls == ["update", "update_range", "find"]


def test_levels_are_views_of_one_array():
    tree = SumTree(4097, branching=3)
    flat = np.asarray(tree._flat)
    assert sum(level.size for level in tree.levels) == flat.size
    for level in tree.levels:
        assert np.shares_memory(level, flat)
    # nothing but the levels is an ndarray attribute, so summing the nbytes of those counts the tree once
    assert not any(isinstance(value, np.ndarray) for value in vars(tree).values())


# ---------------------------------------------------------------------------- pickling


def assert_consistent(tree: SumTree) -> None:
    """The levels are the storage the kernels write to, and every inner node is numpy's sum of its children."""
    flat = np.asarray(tree._flat)
    for level in tree.levels:
        assert np.shares_memory(level, flat)
    for depth in range(1, len(tree.levels)):
        sums = tree.levels[depth - 1].reshape(-1, tree.branching).sum(axis=1)
        np.testing.assert_array_equal(tree.levels[depth][: sums.size].view(np.uint64), sums.view(np.uint64))


@pytest.mark.parametrize("clone", ["pickle", "deepcopy", "legacy_state"])
def test_pickling_round_trip_keeps_levels_views_of_the_storage(clone):
    rng = np.random.default_rng(0)
    original = SumTree(1000, branching=8)
    with backend(_kernels):
        original.update(np.arange(1000), rng.random(1000))
    if clone == "pickle":
        restored = pickle.loads(pickle.dumps(original))
    elif clone == "deepcopy":
        restored = copy.deepcopy(original)
    else:
        # the state of a tree pickled when every level was an array of its own
        restored = SumTree.__new__(SumTree)
        restored.__setstate__({**original.__getstate__(), "levels": [level.copy() for level in original.levels]})
    for ours, reference in zip(restored.levels, original.levels):
        np.testing.assert_array_equal(ours, reference)
    before = [level.copy() for level in original.levels]
    with backend(_kernels):
        restored.update(np.array([0, 999, 500]), np.array([7.0, 8.0, 9.0]))
        restored.update_range(10, 20, 0.0)
    assert restored.levels[0][999] == 8.0 and restored.levels[0][15] == 0.0
    assert_consistent(restored)
    assert restored.total == pytest.approx(restored.levels[0].sum(), rel=1e-12)
    for ours, reference in zip(original.levels, before):
        np.testing.assert_array_equal(ours, reference)  # the clone does not share storage with the original


def test_pickled_state_keeps_the_separate_levels_format():
    tree = SumTree(33, branching=4)
    state = tree.__getstate__()
    assert set(state) == {"capacity", "branching", "_last_node", "levels"}
    bad = SumTree.__new__(SumTree)
    with pytest.raises(ValueError, match="levels of sizes"):
        bad.__setstate__({**state, "levels": state["levels"][:-1]})


def test_pickled_store_keeps_its_tree_consistent():
    box = spaces.Box(-1e3, 1e3, (1,), dtype=np.float32)
    store = PrioritizedTransitionStore(64, 1, box, n_step=3)

    def add(count: int) -> None:
        for step in range(count):
            frame = {"obs": np.array([[step]], dtype=np.float32)}
            store.add(frame, frame, np.array([0]), np.array([1.0]), np.array([False]), np.array([step % 7 == 6]))

    with backend(_kernels):
        add(20)
        store = pickle.loads(pickle.dumps(store))
        add(10)
        store.update_priorities(np.array([3, 4, 5]), np.array([0.5, -2.0, 3.0]))
    assert_consistent(store.tree)
    assert store.tree.levels[0][4] == pytest.approx((2.0 + store.priority_eps) ** store.alpha)
    assert np.count_nonzero(store.tree.levels[0]) == store.num_transitions()


# ---------------------------------------------------------------------------- bad input


def kernel_args(tree: SumTree) -> tuple:
    return (tree._flat, tree.capacity, tree.branching)


def test_find_rejects_bad_buffers():
    tree = SumTree(10, branching=2)
    values, out = np.zeros(5), np.empty(5, dtype=np.int64)
    with pytest.raises(TypeError, match="float64"):
        _kernels.find(*kernel_args(tree), values.astype(np.float32), out)
    with pytest.raises(TypeError, match="float64"):
        _kernels.find(*kernel_args(tree), values.astype(">f8"), out)
    with pytest.raises(TypeError, match="float64"):
        _kernels.find(*kernel_args(tree), [0.0] * 5, out)
    with pytest.raises(TypeError, match="int64"):
        _kernels.find(*kernel_args(tree), values, out.astype(np.int32))
    with pytest.raises(TypeError, match="int64"):
        _kernels.find(*kernel_args(tree), values, out.astype(np.uint64))
    with pytest.raises(ValueError, match="out has 4 entries for 5 values"):
        _kernels.find(*kernel_args(tree), values, out[:4])
    with pytest.raises(ValueError, match="contiguous"):
        _kernels.find(*kernel_args(tree), np.zeros(10)[::2], out)
    read_only = out.copy()
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        _kernels.find(*kernel_args(tree), values, read_only)
    with pytest.raises(TypeError):
        _kernels.find(tree._flat, 10, 2, values)  # an argument missing
    with pytest.raises(TypeError):
        _kernels.find(tree._flat, 10.0, 2, values, out)


def test_kernels_reject_a_tree_buffer_that_does_not_fit():
    tree = SumTree(10, branching=2)
    flat = np.asarray(tree._flat)
    values, out = np.zeros(3), np.empty(3, dtype=np.int64)
    with pytest.raises(ValueError, match="expected 23 for capacity 10"):
        _kernels.find(flat[:-1], 10, 2, values, out)
    with pytest.raises(ValueError, match="expected"):
        _kernels.find(flat, 11, 2, values, out)
    with pytest.raises(ValueError, match="expected"):
        _kernels.update(flat, 10, 3, np.array([1]), np.array([1.0]))
    with pytest.raises(ValueError, match="capacity must be at least 1"):
        _kernels.update_range(flat, 0, 2, 0, 1, 1.0)
    with pytest.raises(ValueError, match="branching must be at least 2"):
        _kernels.find(flat, 10, 1, values, out)
    with pytest.raises(TypeError, match="float64"):
        _kernels.find(flat.view(np.int64), 10, 2, values, out)
    with pytest.raises(TypeError, match="float64"):
        _kernels.update(bytearray(flat.tobytes()), 10, 2, np.array([1]), np.array([1.0]))
    read_only = flat.copy()
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        _kernels.update(read_only, 10, 2, np.array([1]), np.array([1.0]))
    with pytest.raises(ValueError, match="read-only"):
        _kernels.update_range(read_only, 10, 2, 0, 1, 1.0)
    assert not flat.any()


def test_updates_reject_bad_indices_and_lengths_without_writing():
    tree = SumTree(10, branching=3)
    with backend(_kernels):
        tree.update(np.arange(10), np.arange(1.0, 11.0))
    before = np.asarray(tree._flat).copy()
    with pytest.raises(TypeError, match="int64"):
        _kernels.update(*kernel_args(tree), np.array([1.0, 2.0]), np.array([1.0, 2.0]))
    with pytest.raises(TypeError, match="float64"):
        _kernels.update(*kernel_args(tree), np.array([1, 2]), np.array([1, 2]))
    with pytest.raises(ValueError, match="3 priorities for 2 indices"):
        _kernels.update(*kernel_args(tree), np.array([1, 2]), np.array([1.0, 2.0, 3.0]))
    with backend(_kernels):
        for bad in ([0, 10], [-1], [3, 2**40]):
            with pytest.raises(IndexError, match="out of bounds"):
                tree.update(np.array(bad), 5.0)
        for start, stop in ((-1, 3), (5, 11)):
            with pytest.raises(IndexError, match="out of bounds"):
                tree.update_range(start, stop, 5.0)
        with pytest.raises(ValueError):
            tree.update(np.array([1, 2]), np.array([1.0, 2.0, 3.0]))  # numpy's broadcasting error
    np.testing.assert_array_equal(np.asarray(tree._flat), before)


# ---------------------------------------------------------------------------- backend selection


def load_module_copy(monkeypatch: pytest.MonkeyPatch, choice: Any) -> Any:
    """Execute sum_tree.py afresh under another name with SB3_FORGER_KERNELS set to ``choice``."""
    if choice is None:
        monkeypatch.delenv("SB3_FORGER_KERNELS", raising=False)
    else:
        monkeypatch.setenv("SB3_FORGER_KERNELS", choice)
    spec = importlib.util.spec_from_file_location("sum_tree_backend_probe", sum_tree.__file__)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(("choice", "expected"), [(None, "c"), ("auto", "c"), ("", "c"), ("c", "c"), (" NumPy ", "numpy")])
def test_environment_variable_selects_the_backend(monkeypatch, choice, expected):
    module = load_module_copy(monkeypatch, choice)
    active = module.BACKEND
    assert active == expected
    assert (module._c is None) == (expected == "numpy")


def test_unknown_backend_name_is_an_error(monkeypatch):
    with pytest.raises(ValueError, match="SB3_FORGER_KERNELS"):
        load_module_copy(monkeypatch, "cuda")


def test_fallback_when_the_compiled_module_is_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "sb3_forger.forger._kernels", None)
    monkeypatch.delattr(sb3_forger.forger, "_kernels", raising=False)
    assert load_module_copy(monkeypatch, None).BACKEND == "numpy"
    with pytest.raises(ImportError, match="not built"):
        load_module_copy(monkeypatch, "c")


# ---------------------------------------------------------------------------- n-step windows


def random_store(seed: int, buffer_size: int, n_envs: int, n_step: int, steps: int) -> PrioritizedTransitionStore:
    """A store filled with random episodes (terminations and truncations), wrapped around when steps > size."""
    rng = np.random.default_rng(seed)
    store = PrioritizedTransitionStore(buffer_size, n_envs, spaces.Box(-1e6, 1e6, (2,), np.float32), gamma=0.9, n_step=n_step)
    obs = rng.normal(size=(n_envs, 2)).astype(np.float32)
    for _ in range(steps):
        next_obs = rng.normal(size=(n_envs, 2)).astype(np.float32)
        end = rng.random(n_envs) < 0.2
        terminated = end & (rng.random(n_envs) < 0.5)
        store.add({"obs": obs}, {"obs": next_obs}, rng.integers(4, size=n_envs), rng.normal(size=n_envs), terminated, end)
        # after an episode end the env was reset: the next stored observation is a fresh one
        obs = np.where(end[:, None], rng.normal(size=(n_envs, 2)), next_obs).astype(np.float32)
    return store


def gather_with(kernels: Any, store: PrioritizedTransitionStore, slots: np.ndarray, envs: np.ndarray) -> Any:
    with backend(kernels):
        return store.gather(slots, envs)


@pytest.mark.parametrize(
    ("buffer_size", "n_envs", "n_step", "steps"),
    [(50, 1, 10, 30), (50, 1, 10, 137), (17, 3, 5, 60), (8, 2, 1, 40), (64, 4, 20, 500), (3, 1, 4, 9)],
)
def test_nstep_windows_kernel_matches_numpy(buffer_size, n_envs, n_step, steps):
    for seed in range(5):
        store = random_store(seed, buffer_size, n_envs, n_step, steps)
        flat = np.flatnonzero(store.tree.levels[0][: buffer_size * n_envs] > 0)  # every sampleable transition
        slots, envs = store.split(flat)
        from_c = gather_with(_kernels, store, slots, envs)
        from_numpy = gather_with(None, store, slots, envs)
        for field in ("actions", "nstep_lengths", "margin_weights", "rewards", "discounts", "nstep_discounts"):
            np.testing.assert_array_equal(getattr(from_c, field), getattr(from_numpy, field), err_msg=field)
        # the window return is summed in another order (numpy's dot): equal up to float32 rounding
        np.testing.assert_allclose(from_c.nstep_returns, from_numpy.nstep_returns, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(from_c.observations["obs"], from_numpy.observations["obs"])


def test_nstep_windows_kernel_on_a_hand_built_episode():
    # one env, gamma 0.5, n 3: rewards 1, 2, 4 then a termination at slot 2, then 8, 16 and the write head at 5
    store = PrioritizedTransitionStore(8, 1, spaces.Box(-1e6, 1e6, (1,), np.float32), gamma=0.5, n_step=3)
    steps = [(0, 1, 1.0, False, False), (1, 2, 2.0, False, False), (2, 99, 4.0, True, True), (10, 11, 8.0, False, False)]
    steps.append((11, 12, 16.0, False, False))
    for obs, next_obs, reward, terminated, end in steps:
        store.add({"obs": np.array([[obs]], np.float32)}, {"obs": np.array([[next_obs]], np.float32)}, np.array([0]),
                  np.array([reward]), np.array([terminated]), np.array([end]))  # fmt: skip
    with backend(_kernels):
        batch = store.gather(np.arange(5), np.zeros(5, dtype=np.int64))
    np.testing.assert_allclose(batch.nstep_returns, [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4, 8 + 0.5 * 16, 16])
    np.testing.assert_array_equal(batch.nstep_lengths, [3, 2, 1, 2, 1])
    np.testing.assert_allclose(batch.nstep_discounts, [0, 0, 0, 0.25, 0.5])
    np.testing.assert_allclose(batch.discounts, [0.5, 0.5, 0, 0.5, 0.5])
    # next observations: the saved final observation 99 after the termination; bootstrap observations likewise
    np.testing.assert_array_equal(batch.observations["obs"][1].ravel(), [1, 2, 99, 11, 12])
    np.testing.assert_array_equal(batch.observations["obs"][2].ravel(), [99, 99, 99, 12, 12])


def test_nstep_windows_kernel_rejects_bad_input():
    store = random_store(0, 10, 2, 3, 12)
    n = 4
    args = dict(
        slots=np.array([0, 1, 2, 3]), envs=np.array([0, 1, 0, 1]), targets=np.zeros((4, n), np.float32),
        lengths=np.zeros(n, np.int64), rows=np.zeros(3 * n, np.int64), final_rows=np.zeros(3 * n, np.int64),
    )  # fmt: skip

    def call(**changes: Any) -> None:
        a = {**args, **changes}
        _kernels.nstep_windows(
            store.episode_end, store.terminated, store.rewards, store.final_row, a["slots"], a["envs"], 10, 2, store.pos,
            3, 0.9, store._discount_powers, a["targets"], 0, a["lengths"], a["rows"], a["final_rows"],
        )  # fmt: skip

    call()
    before = args["targets"].copy()
    with pytest.raises(IndexError, match="outside a store"):
        call(slots=np.array([0, 1, 10, 3]), targets=before.copy() + 7)
    with pytest.raises(IndexError, match="outside a store"):
        call(envs=np.array([0, 2, 0, 1]))
    with pytest.raises(ValueError, match="3 \\* 4 rows"):
        call(rows=np.zeros(n, np.int64))
    with pytest.raises(TypeError, match="float32"):
        call(targets=np.zeros((4, n), np.float64))
    with pytest.raises(TypeError, match="int64"):
        call(slots=np.array([0, 1, 2, 3], np.int32))
    # a failed call writes nothing
    bad_targets = np.full((4, n), 7.0, np.float32)
    with pytest.raises(IndexError):
        call(slots=np.array([0, 1, 10, 3]), targets=bad_targets)
    assert (bad_targets == 7.0).all()


def test_the_store_calls_the_compiled_window_kernel():
    spy = KernelSpy()
    store = random_store(1, 20, 1, 4, 15)
    with backend(spy):
        store.gather(np.array([0, 1]), np.array([0, 0]))
    assert spy.calls == ["nstep_windows"]
