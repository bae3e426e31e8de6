"""Sum tree, n-step storage and the demonstration/agent mixture, against hand computations."""

from types import SimpleNamespace

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_forger.forger import ForgERReplayBuffer, PrioritizedTransitionStore, SumTree

# ---------------------------------------------------------------------------- sum tree


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 700),
    branching=st.sampled_from([2, 3, 16]),
    data=st.data(),
)
def test_sum_tree_invariants_and_search(capacity, branching, data):
    tree = SumTree(capacity, branching=branching)
    priorities = np.zeros(capacity)
    for _ in range(data.draw(st.integers(1, 4))):
        idx = np.array(data.draw(st.lists(st.integers(0, capacity - 1), min_size=1, max_size=50)))
        values = np.array(data.draw(st.lists(st.floats(0, 100, allow_subnormal=False), min_size=len(idx), max_size=len(idx))))
        tree.update(idx, values)
        # numpy fancy assignment: the last write of a duplicate index wins, as in the tree
        priorities[idx] = values
    # every inner node is the sum of its children
    for depth in range(1, len(tree.levels)):
        below = tree.levels[depth - 1]
        sums = below.reshape(-1, branching).sum(axis=1) if below.size > 1 else below
        np.testing.assert_allclose(tree.levels[depth][: sums.size], sums, rtol=1e-12, atol=1e-9)
    assert tree.total == pytest.approx(priorities.sum(), rel=1e-12, abs=1e-9)
    if priorities.sum() > 0:
        queries = np.linspace(0, tree.total, 97, endpoint=False)
        found = tree.find(queries)
        expected = np.searchsorted(np.cumsum(priorities), queries, side="right")
        assert np.all(priorities[found] > 0)
        np.testing.assert_array_equal(found, np.minimum(expected, capacity - 1))


def test_sum_tree_update_range_matches_pointwise():
    a, b = SumTree(100), SumTree(100)
    a.update_range(10, 57, 2.5)
    b.update(np.arange(10, 57), np.full(47, 2.5))
    for la, lb in zip(a.levels, b.levels):
        np.testing.assert_array_equal(la, lb)
    assert a.total == pytest.approx(47 * 2.5)


def test_sum_tree_query_at_the_top_lands_on_the_last_nonempty_leaf():
    tree = SumTree(40, branching=16)
    tree.update(np.array([3, 17]), np.array([1.0, 2.0]))
    # a query equal to the total (what float rounding can produce) must not land on an empty leaf
    np.testing.assert_array_equal(tree.find(np.array([tree.total, 2.9999999, 0.5])), [17, 17, 3])


@pytest.mark.parametrize("empty_every_third", [0, 2])
def test_sum_tree_query_on_a_prefix_boundary_never_returns_an_empty_leaf(empty_every_third):
    priorities = np.where(np.arange(17) % 3 == empty_every_third, 0.0, np.linspace(0.1, 1.7, 17))
    tree = SumTree(17, branching=3)
    tree.update(np.arange(17), priorities)
    boundaries = np.cumsum(priorities)[:-1]
    found = tree.find(boundaries)
    assert np.all(priorities[found] > 0)
    # a query at the end of leaf i's mass is either side of the boundary after rounding: the last leaf with mass
    # up to i, or the next one
    for i, leaf in enumerate(found):
        before = np.flatnonzero(priorities[: i + 1] > 0)[-1:].tolist()
        after = (np.flatnonzero(priorities[i + 1 :] > 0)[:1] + i + 1).tolist()
        assert leaf in before + after


def test_sum_tree_sampling_distribution():
    rng = np.random.default_rng(0)
    priorities = np.array([1.0, 0.0, 3.0, 6.0, 0.0, 10.0])
    tree = SumTree(len(priorities))
    tree.update(np.arange(6), priorities)
    draws = tree.find(rng.random(200_000) * tree.total)
    freq = np.bincount(draws, minlength=6) / draws.size
    np.testing.assert_allclose(freq, priorities / priorities.sum(), atol=0.005)
    assert freq[1] == 0 and freq[4] == 0


# ---------------------------------------------------------------------------- n-step storage

BOX = spaces.Box(-1e3, 1e3, (1,), dtype=np.float32)


def _fill(store, steps):
    """steps: list of (obs, next_obs, action, reward, terminated, truncated) for a single env."""
    for obs, next_obs, action, reward, term, trunc in steps:
        store.add(
            {"obs": np.array([[obs]], dtype=np.float32)},
            {"obs": np.array([[next_obs]], dtype=np.float32)},
            np.array([action]),
            np.array([reward]),
            terminated=np.array([term]),
            episode_end=np.array([term or trunc]),
        )


def test_n_step_targets_by_hand_with_truncation_termination_and_write_head():
    gamma = 0.5
    store = PrioritizedTransitionStore(16, 1, BOX, gamma=gamma, n_step=3)
    # episode A: obs 0,1,2, truncated after the third step (final obs 100)
    # episode B: obs 10,11, terminated after the second step (final obs 200)
    # episode C: obs 20,21,22,23 still running; 24 is the pending next observation at the write head
    _fill(
        store,
        [
            (0, 1, 0, 1.0, False, False),
            (1, 2, 1, 2.0, False, False),
            (2, 100, 0, 4.0, False, True),
            (10, 11, 1, 8.0, False, False),
            (11, 200, 0, 16.0, True, False),
            (20, 21, 1, 1.0, False, False),
            (21, 22, 0, 1.0, False, False),
            (22, 23, 1, 1.0, False, False),
            (23, 24, 0, 1.0, False, False),
        ],
    )
    slots = np.arange(9)
    envs = np.zeros(9, dtype=np.int64)
    n = store.gather(slots, envs)
    expected_returns = [
        1 + 0.5 * 2 + 0.25 * 4,  # A0: full window, ends exactly at the truncation
        2 + 0.5 * 4,  # A1: cut by the truncation
        4,  # A2
        8 + 0.5 * 16,  # B0: cut by the termination
        16,  # B1
        1 + 0.5 + 0.25,  # C0
        1 + 0.5 + 0.25,  # C1
        1 + 0.5,  # C2: cut by the write head
        1,  # C3: newest transition
    ]
    np.testing.assert_allclose(n.nstep_returns, expected_returns)
    np.testing.assert_array_equal(n.nstep_lengths, [3, 2, 1, 2, 1, 3, 3, 2, 1])
    # truncation bootstraps (gamma ** k), termination does not
    np.testing.assert_allclose(n.nstep_discounts, [0.125, 0.25, 0.5, 0, 0, 0.125, 0.125, 0.25, 0.5])
    np.testing.assert_array_equal(n.observations["obs"][2].ravel(), [100, 100, 100, 200, 200, 23, 24, 24, 24])

    one = store.gather(slots, envs)
    np.testing.assert_allclose(one.rewards, [1, 2, 4, 8, 16, 1, 1, 1, 1])
    np.testing.assert_allclose(one.discounts, [0.5, 0.5, 0.5, 0.5, 0, 0.5, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(one.observations["obs"][1].ravel(), [1, 2, 100, 11, 200, 21, 22, 23, 24])


def test_ring_wraparound_invalidates_oldest_and_head_slot():
    store = PrioritizedTransitionStore(4, 1, BOX, gamma=1.0, n_step=5)
    _fill(store, [(t, t + 1, 0, float(t), False, False) for t in range(6)])
    # 4 slots: the head slot holds obs 6 (pending), transitions 3, 4, 5 are the sampleable ones
    assert store.num_transitions() == 3
    assert store.pos == 2
    head = store.pos
    assert store.tree[np.array([head])][0] == 0.0
    valid = [s for s in range(4) if s != head]
    np.testing.assert_array_equal(store.observations["obs"][valid, 0, 0], [4, 5, 3])
    n = store.gather(np.array(valid), np.zeros(3, dtype=np.int64))
    # windows stop at the write head: 4+5, 5, 3+4+5 (gamma=1), never wrapping into old data
    np.testing.assert_allclose(n.nstep_returns, [9, 5, 12])
    np.testing.assert_array_equal(n.observations["obs"][2].ravel(), [6, 6, 6])
    # sampling never returns the head slot
    draws = store.sample_indices(np.linspace(0, 1, 1000, endpoint=False))
    assert head not in set(draws.tolist())


def test_windows_stay_inside_one_env():
    store = PrioritizedTransitionStore(8, 2, BOX, gamma=1.0, n_step=4)
    for t in range(3):
        done = np.array([t == 1, False])
        store.add(
            {"obs": np.array([[t], [10 + t]], dtype=np.float32)},
            {"obs": np.array([[50 if t == 1 else t + 1], [10 + t + 1]], dtype=np.float32)},
            np.array([0, 1]),
            np.array([1.0, 10.0]),
            terminated=done,
            episode_end=done,
        )
    slots = np.array([0, 0, 2, 2])
    envs = np.array([0, 1, 0, 1])
    n = store.gather(slots, envs)
    np.testing.assert_allclose(n.nstep_returns, [2, 30, 1, 10])
    np.testing.assert_allclose(n.nstep_discounts, [0, 1, 1, 1])
    np.testing.assert_array_equal(n.observations["obs"][2].ravel(), [50, 13, 3, 13])


def test_final_observation_table_grows_and_survives_overwrites():
    store = PrioritizedTransitionStore(40, 1, BOX, gamma=1.0, n_step=1)
    # 1-step episodes: every transition is an episode end, 100 of them through a 40-slot ring
    _fill(store, [(t, 1000 + t, 0, 0.0, False, True) for t in range(100)])
    slots = np.array([s for s in range(40) if s != store.pos])
    one = store.gather(slots, np.zeros(slots.size, dtype=np.int64))
    np.testing.assert_array_equal(one.observations["obs"][1].ravel(), store.observations["obs"][slots, 0, 0] + 1000)


def test_demonstration_episodes_are_stored_aligned():
    store = PrioritizedTransitionStore(12, 1, BOX, gamma=1.0, n_step=10)
    episodes = [
        SimpleNamespace(
            obs=np.arange(4, dtype=np.float32)[:, None], acts=np.array([0, 1, 0]), rews=np.ones(3), terminated=True
        ),
        SimpleNamespace(
            obs=np.arange(10, 13, dtype=np.float32)[:, None], acts=np.array([1, 1]), rews=np.ones(2), terminated=False
        ),
    ]
    store.add_episodes(episodes)
    assert store.num_transitions() == 5
    slots = np.arange(5)
    envs = np.zeros(5, dtype=np.int64)
    np.testing.assert_array_equal(store.gather(slots, envs).observations["obs"][0].ravel(), [0, 1, 2, 10, 11])
    np.testing.assert_array_equal(store.actions[slots, 0], [0, 1, 0, 1, 1])
    n = store.gather(slots, envs)
    np.testing.assert_allclose(n.nstep_returns, [3, 2, 1, 2, 1])
    np.testing.assert_allclose(n.nstep_discounts, [0, 0, 0, 1, 1])  # the second recording was cut: bootstrap
    np.testing.assert_array_equal(n.observations["obs"][2].ravel(), [3, 3, 3, 12, 12])
    assert np.all(store.margin_weight[slots, 0] == 1.0)


def test_bytes_per_image_transition_close_to_one_observation():
    image = spaces.Box(0, 255, (64, 64, 3), dtype=np.uint8)
    store = PrioritizedTransitionStore(5000, 1, image)
    stored = sum(arr.nbytes for arr in store.observations.values()) + store.actions.nbytes + store.rewards.nbytes
    stored += store.terminated.nbytes + store.episode_end.nbytes + store.margin_weight.nbytes + store.final_row.nbytes
    stored += sum(level.nbytes for level in store.tree.levels)
    assert stored / 5000 <= 1.1 * 64 * 64 * 3


# ---------------------------------------------------------------------------- mixture


def _mixed_buffer(demo_priorities, agent_priorities, alpha=1.0, importance_weights="buffer"):
    buffer = ForgERReplayBuffer(
        100,
        BOX,
        spaces.Discrete(2),
        device="cpu",
        n_step=2,
        gamma=0.9,
        alpha=alpha,
        seed=0,
        importance_weights=importance_weights,
    )
    n_demo = len(demo_priorities)
    episode = SimpleNamespace(
        obs=np.arange(n_demo + 1, dtype=np.float32)[:, None],
        acts=np.zeros(n_demo, int),
        rews=np.zeros(n_demo),
        terminated=True,
    )
    buffer.set_demonstrations([episode])
    for t in range(len(agent_priorities)):
        buffer.add(np.array([[100.0 + t]]), np.array([[101.0 + t]]), np.array([1]), np.array([0.5]), np.array([False]), [{}])
    buffer.demo.tree.update(np.arange(n_demo), np.asarray(demo_priorities, dtype=float))
    buffer.agent.tree.update(np.arange(len(agent_priorities)), np.asarray(agent_priorities, dtype=float))
    return buffer


@pytest.mark.parametrize("demo_ratio,expected_demo", [(0.25, 8), (0.5, 16), (1.0, 32), (0.0, 0)])
def test_demo_share_per_batch_is_exact(demo_ratio, expected_demo):
    buffer = _mixed_buffer([1, 1, 1], [1, 1, 1, 1])
    for _ in range(5):
        batch = buffer.sample(32, demo_ratio=demo_ratio)
        assert int(batch.from_demo.sum()) == expected_demo
        # demo items carry demo observations (0..2), agent items agent observations (100..)
        obs = batch.observations.numpy().ravel()
        assert np.all(obs[batch.from_demo] < 3) and np.all(obs[~batch.from_demo] >= 100)
        np.testing.assert_array_equal(batch.margin_weights.numpy(), batch.from_demo.astype(np.float32))


def test_mixture_importance_weights_use_the_mixture_probability():
    demo_p = [1.0, 3.0]
    agent_p = [2.0, 2.0, 4.0]
    buffer = _mixed_buffer(demo_p, agent_p, importance_weights="mixture")
    beta = 0.5
    batch = buffer.sample(64, demo_ratio=0.25, beta=beta)
    # hand computation: P(demo i) = 0.25 * p_i / 4, P(agent j) = 0.75 * p_j / 8
    prob_demo = {0: 0.25 * 1 / 4, 1: 0.25 * 3 / 4}
    prob_agent = {0: 0.75 * 2 / 8, 1: 0.75 * 2 / 8, 2: 0.75 * 4 / 8}
    probs = np.array(
        [(prob_demo if demo else prob_agent)[int(i)] for i, demo in zip(batch.indices, batch.from_demo)], dtype=np.float64
    )
    expected = probs**-beta / (probs**-beta).max()
    np.testing.assert_allclose(batch.weights.numpy(), expected, rtol=1e-6)
    # the smallest mixture probability (demo item 0: 1/16) gets weight 1
    assert set(np.round(expected, 6)) >= {1.0}


def test_buffer_importance_weights_correct_each_store_for_its_own_priorities():
    buffer = _mixed_buffer([1.0, 3.0], [2.0, 2.0, 4.0])
    beta = 0.5
    batch = buffer.sample(64, demo_ratio=0.25, beta=beta)
    # hand computation: N_b * p_i / sum_b p, demo (N 2, mass 4): 0.5, 1.5; agent (N 3, mass 8): 0.75, 0.75, 1.5
    inverse = {True: {0: 0.5, 1: 1.5}, False: {0: 0.75, 1: 0.75, 2: 1.5}}
    values = np.array([inverse[bool(demo)][int(i)] for i, demo in zip(batch.indices, batch.from_demo)])
    # the largest weight is demo item 0's 0.5 ** -0.5
    np.testing.assert_allclose(batch.weights.numpy(), values**-beta / 0.5**-beta, rtol=1e-6)


def test_dqfd_mixture_follows_priority_mass():
    buffer = _mixed_buffer([1.0, 1.0], [3.0, 3.0])  # demo mass 2 of 8 in total
    assert buffer.demo_weight(None) == pytest.approx(0.25)
    batch = buffer.sample(40, demo_ratio=None, beta=1.0)
    assert int(batch.from_demo.sum()) == 10
    # one buffer: P(i) = p_i / 8 for every item, so demo items get weight 1 and agent items (1/3) ** 1
    np.testing.assert_allclose(batch.weights.numpy(), np.where(batch.from_demo, 1.0, 1.0 / 3.0), rtol=1e-6)


def test_priority_update_touches_only_sampled_items_with_their_eps():
    buffer = _mixed_buffer([1.0] * 5, [1.0] * 40, alpha=0.5)
    before_demo, before_agent = buffer.demo.tree.levels[0].copy(), buffer.agent.tree.levels[0].copy()
    batch = buffer.sample(8, demo_ratio=0.5)
    td = np.linspace(-2, 2, 8)
    buffer.update_priorities(batch, td)
    after_demo, after_agent = buffer.demo.tree.levels[0], buffer.agent.tree.levels[0]
    demo_idx, agent_idx = batch.indices[batch.from_demo], batch.indices[~batch.from_demo]
    untouched_demo = np.setdiff1d(np.arange(5), demo_idx)
    untouched_agent = np.setdiff1d(np.arange(40), agent_idx)
    np.testing.assert_array_equal(after_demo[untouched_demo], before_demo[untouched_demo])
    np.testing.assert_array_equal(after_agent[untouched_agent], before_agent[untouched_agent])
    # the last write wins for an item drawn twice
    last = {}
    for i, demo, err in zip(batch.indices, batch.from_demo, td):
        last[(bool(demo), int(i))] = (abs(err) + (1.0 if demo else 1e-4)) ** 0.5
    for (demo, i), value in last.items():
        assert (after_demo if demo else after_agent)[i] == pytest.approx(value)


def test_agent_only_and_demo_only_fallbacks():
    buffer = ForgERReplayBuffer(10, BOX, spaces.Discrete(2), device="cpu", n_step=1, seed=0)
    with pytest.raises(RuntimeError, match="neither demonstrations nor agent"):
        buffer.sample(4, demo_ratio=0.5)
    buffer.add(np.array([[1.0]]), np.array([[2.0]]), np.array([0]), np.array([1.0]), np.array([False]), [{}])
    assert not buffer.sample(4, demo_ratio=0.9).from_demo.any()  # no demonstrations: everything from the agent
    episode = SimpleNamespace(obs=np.zeros((3, 1), np.float32), acts=np.zeros(2, int), rews=np.zeros(2), terminated=True)
    empty = ForgERReplayBuffer(10, BOX, spaces.Discrete(2), device="cpu", n_step=1, seed=0)
    empty.set_demonstrations([episode])
    assert empty.sample(4, demo_ratio=0.0).from_demo.all()  # no agent data yet: everything from demonstrations


def test_truncation_flag_read_from_infos():
    buffer = ForgERReplayBuffer(10, BOX, spaces.Discrete(2), device="cpu", n_step=3, gamma=0.5, seed=0)
    buffer.add(
        np.array([[0.0]]), np.array([[9.0]]), np.array([0]), np.array([1.0]), np.array([True]), [{"TimeLimit.truncated": True}]
    )
    buffer.add(np.array([[1.0]]), np.array([[8.0]]), np.array([0]), np.array([1.0]), np.array([True]), [{}])
    targets = buffer.agent.gather(np.array([0, 1]), np.array([0, 0]))
    np.testing.assert_allclose(targets.discounts, [0.5, 0.0])
    np.testing.assert_array_equal(targets.observations["obs"][1].ravel(), [9.0, 8.0])


def test_dict_observations_round_trip():
    space = spaces.Dict({"pos": spaces.Box(-10, 10, (2,), np.float32), "inv": spaces.Box(0, 64, (3,), np.int64)})
    buffer = ForgERReplayBuffer(10, space, spaces.Discrete(3), device="cpu", n_step=2, seed=0)
    for t in range(3):
        obs = {"pos": np.full((1, 2), t, np.float32), "inv": np.full((1, 3), t, np.int64)}
        nxt = {"pos": np.full((1, 2), t + 1, np.float32), "inv": np.full((1, 3), t + 1, np.int64)}
        buffer.add(obs, nxt, np.array([t]), np.array([1.0]), np.array([False]), [{}])
    batch = buffer.sample(16, demo_ratio=0.0)
    pos = batch.observations["pos"].numpy()[:, 0]
    np.testing.assert_array_equal(batch.next_observations["inv"].numpy()[:, 0], pos + 1)
    np.testing.assert_array_equal(batch.actions.numpy(), pos)
    np.testing.assert_array_equal(batch.nstep_observations["pos"].numpy()[:, 0], np.minimum(pos + 2, 3))
