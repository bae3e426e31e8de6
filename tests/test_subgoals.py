"""
Subgoal extraction, chains and demo slicing on tiny hand-written inventories.

Every expected value below was worked out by hand from the inventories written in the test, not from the code.
Crafter action ids used: 5 do, 8 place_table, 11 make_wood_pickaxe, 12 make_stone_pickaxe.
"""

import json
from typing import Dict, List, Optional, Sequence

import numpy as np
import pytest

from sb3_forger.demonstrations import Episode
from sb3_forger.hierarchy import (
    GainEvent,
    Subgoal,
    SubgoalChain,
    build_subgoal_graph,
    collected_counts,
    decrease_penalties,
    decrease_weights,
    extract_chain,
    gain_events,
    inventories,
    slice_demonstrations,
    trajectory_subgoals,
)
from sb3_forger.hierarchy.crafter import CRAFTER_CRAFT_ACTIONS, CRAFTER_VITALS

DO, PLACE_TABLE, MAKE_WOOD_PICKAXE, MAKE_STONE_PICKAXE = 5, 8, 11, 12


def info_episode(after: Sequence[Dict[str, int]], acts: Optional[Sequence[int]] = None) -> Episode:
    """Episode whose infos[t]['inventory'] is after[t]; obs[t] = t so that slices are easy to read."""
    n = len(after)
    acts = [DO] * n if acts is None else list(acts)
    infos = [{"inventory": dict(inventory)} for inventory in after]
    return Episode(
        obs=np.arange(n + 1, dtype=np.float32), acts=np.array(acts), rews=np.zeros(n), terminated=False, infos=infos
    )


def obs_episode(rows: Sequence[Sequence[int]], acts: Sequence[int]) -> Episode:
    """Episode with a dict observation: 'inventory' (rows, T+1) and 't' (the time step)."""
    rows = np.array(rows)
    n = len(acts)
    obs = {"inventory": rows, "t": np.arange(n + 1)}
    return Episode(obs=obs, acts=np.array(acts), rews=np.full(n, 7.0), terminated=False)


def sequence(*runs: str) -> List[Dict[str, int]]:
    """One step per listed item, each gaining 1 of it (the inventories after each step)."""
    inventory: Dict[str, int] = {}
    after = []
    for item in runs:
        inventory[item] = inventory.get(item, 0) + 1
        after.append(dict(inventory))
    return after


# ----------------------------------------------------------------------------------------------------------------
# Inventories
# ----------------------------------------------------------------------------------------------------------------


def test_inventories_from_infos_row0_empty_or_initial():
    episode = info_episode([{"wood": 1}, {"wood": 1, "stone": 2}])
    counts, names = inventories(episode)
    assert names == ["wood", "stone"]  # first-appearance order
    np.testing.assert_array_equal(counts, [[0, 0], [1, 0], [1, 2]])  # row 0: empty inventory, missing items 0
    counts, names = inventories(episode, keys=["stone", "coal"], initial={"stone": 1})
    assert names == ["stone", "coal"]
    np.testing.assert_array_equal(counts, [[1, 0], [0, 0], [2, 0]])
    assert counts.dtype == np.int64


def test_inventories_from_obs_vector_is_exact():
    episode = obs_episode([[9, 0], [9, 1], [8, 1]], acts=[0, 0])
    counts, names = inventories(episode, keys=["health", "wood"])
    assert names == ["health", "wood"]
    np.testing.assert_array_equal(counts, [[9, 0], [9, 1], [8, 1]])


def test_collected_counts_ignore_consumption():
    counts = np.array([[0], [2], [1], [1], [3]])
    # gains +2, -1 (not counted), 0, +2
    np.testing.assert_array_equal(collected_counts(counts), [[0], [2], [2], [2], [4]])


def test_no_inventory_is_a_value_error_naming_the_fix():
    plain = Episode(obs=np.zeros(3), acts=np.zeros(2, dtype=np.int64), rews=np.zeros(2), terminated=True)
    with pytest.raises(ValueError, match=r"infos\[t\]\['inventory'\]"):
        inventories(plain)
    missing = Episode(obs=np.zeros(3), acts=np.zeros(2), rews=np.zeros(2), terminated=True, infos=[{"inventory": {}}, {}])
    with pytest.raises(ValueError, match=r"infos\[1\] has no 'inventory'"):
        inventories(missing)
    vector = obs_episode([[0], [1], [1]], acts=[0, 0])
    with pytest.raises(ValueError, match="pass keys="):
        inventories(vector)
    with pytest.raises(ValueError, match=r"expected \(3, 2\)"):
        inventories(vector, keys=["wood", "stone"])
    with pytest.raises(ValueError, match=r"demonstrations\[1\]"):
        extract_chain([info_episode(sequence("wood")), plain])


# ----------------------------------------------------------------------------------------------------------------
# Extraction per trajectory
# ----------------------------------------------------------------------------------------------------------------


def test_consecutive_gains_merge_and_interruptions():
    after = [
        {"wood": 1},  # 0: wood +1
        {"wood": 1},  # 1: nothing
        {"wood": 2, "sapling": 1},  # 2: wood +1, sapling +1 (ignored: does not interrupt the wood run)
        {"wood": 1, "sapling": 1},  # 3: wood -1 (consumed: not a gain, does not interrupt)
        {"wood": 2, "sapling": 1},  # 4: wood +1
        {"wood": 2, "sapling": 1, "stone": 1},  # 5: stone +1 interrupts
        {"wood": 3, "sapling": 1, "stone": 1},  # 6: wood +1: a second wood run
    ]
    runs = trajectory_subgoals(info_episode(after), ignore={"sapling"})
    assert [(r.item, r.occurrence, r.amount, r.start_step, r.end_step) for r in runs] == [
        ("wood", 1, 3, 0, 4),
        ("stone", 1, 1, 5, 5),
        ("wood", 2, 1, 6, 6),
    ]
    # cumulative targets: 3 wood after the first run; 3 + 1 = 4 collected after the second (the inventory holds 3)
    assert [r.target for r in runs] == [3, 1, 4]
    counts, names = inventories(info_episode(after))
    assert gain_events(counts, names, ignore={"sapling"})[:2] == [GainEvent("wood", 1, 0), GainEvent("wood", 1, 2)]
    # without the ignore set, the sapling gain at step 2 splits the wood run
    items = [r.item for r in trajectory_subgoals(info_episode(after))]
    assert items == ["wood", "sapling", "wood", "stone", "wood"]


def test_same_step_gains_extend_the_open_run_first_then_by_name():
    # step 0 wood; step 1 wood and stone at once; step 2 stone: the open wood run takes step 1's wood first
    runs = trajectory_subgoals(info_episode([{"wood": 1}, {"wood": 2, "stone": 1}, {"wood": 2, "stone": 2}]))
    assert [(r.item, r.amount) for r in runs] == [("wood", 2), ("stone", 2)]
    # no open run: alphabetical, coal before wood
    runs = trajectory_subgoals(info_episode([{}, {"wood": 1, "coal": 3}]))
    assert [(r.item, r.amount, r.start_step) for r in runs] == [("coal", 3, 1), ("wood", 1, 1)]


def crafting_episode() -> Episode:
    acts = [DO, DO, PLACE_TABLE, MAKE_STONE_PICKAXE, MAKE_WOOD_PICKAXE, DO, PLACE_TABLE]
    after = [
        {"health": 9, "wood": 1},  # 0 do: wood +1
        {"health": 8, "wood": 2},  # 1 do: wood +1 (health falls, ignored)
        {"health": 8, "wood": 1},  # 2 place_table: wood -1, nothing gained -> serves the next subgoal
        {"health": 9, "wood": 1},  # 3 make_stone_pickaxe fails (health +1 is ignored): not attached
        {"health": 9, "wood": 0, "wood_pickaxe": 1},  # 4 make_wood_pickaxe: gains the pickaxe
        {"health": 9, "wood": 1, "wood_pickaxe": 1},  # 5 do: wood +1
        {"health": 9, "wood": 0, "wood_pickaxe": 1},  # 6 place_table with no later subgoal: dropped
    ]
    return info_episode(after, acts)


def test_craft_and_place_actions_are_attached():
    runs = trajectory_subgoals(crafting_episode(), ignore=CRAFTER_VITALS, craft_actions=CRAFTER_CRAFT_ACTIONS)
    assert [(r.item, r.craft_actions, r.place_actions) for r in runs] == [
        ("wood", (), ()),
        ("wood_pickaxe", (MAKE_WOOD_PICKAXE,), (PLACE_TABLE,)),
        ("wood", (), ()),
    ]
    assert runs[1].actions == (PLACE_TABLE, MAKE_WOOD_PICKAXE)
    assert [r.target for r in runs] == [2, 1, 3]  # the second wood run: 2 + 1 collected
    chain = extract_chain([crafting_episode()], ignore=CRAFTER_VITALS, craft_actions=CRAFTER_CRAFT_ACTIONS)
    assert chain.subgoals == (Subgoal("wood", 2), Subgoal("wood_pickaxe", 1, (8, 11)), Subgoal("wood", 3))
    assert str(chain) == "1. wood x 2\n2. wood_pickaxe x 1  [actions: place_table, make_wood_pickaxe]\n3. wood x 3"


def test_continuous_actions_cannot_be_matched_to_craft_ids():
    episode = info_episode(sequence("wood"))
    episode.acts = np.array([[0.5, 0.1]])
    with pytest.raises(ValueError, match="discrete actions"):
        trajectory_subgoals(episode, craft_actions=[8])


# ----------------------------------------------------------------------------------------------------------------
# Graph and chain
# ----------------------------------------------------------------------------------------------------------------


def test_graph_edges_and_cycle_broken_at_the_lightest_edges():
    # A and C: wood, stone, coal; B: wood, coal, stone. stone->coal weighs 2, coal->stone 1: a 2-cycle
    episodes = [info_episode(sequence(*order)) for order in (("wood", "stone", "coal"), ("wood", "coal", "stone"))]
    episodes.append(info_episode(sequence("wood", "stone", "coal")))
    graph = build_subgoal_graph(episodes)
    w, s, c = ("wood", 1), ("stone", 1), ("coal", 1)
    assert graph.edges == {(w, s): 2, (s, c): 2, (w, c): 1, (c, s): 1}
    assert graph.starts == {w: 3}
    assert graph.support == {w: 3, s: 3, c: 3}
    order, dropped = graph.order()
    # after wood: stone waits on coal with weight 1, coal on stone with weight 2 -> stone first, coal->stone dropped
    assert order == [w, s, c]
    assert dropped == [(c, s, 1)]
    assert extract_chain(episodes).items == ["wood", "stone", "coal"]


def test_tie_break_by_support_then_mean_first_step_then_name():
    # support: after wood, stone (2 trajectories) beats coal (1), though coal comes earlier in its trajectory
    episodes = [
        info_episode(sequence("wood", "wood", "wood", "stone")),
        info_episode(sequence("wood", "wood", "wood", "stone")),
        info_episode(sequence("wood", "coal")),
    ]
    assert extract_chain(episodes).items == ["wood", "stone", "coal"]
    # equal weights both ways (a 1-1 cycle), equal support: the earlier mean first step wins
    # stone first gained at steps 1 and 4 (mean 2.5), coal at 2 and 1 (mean 1.5) -> coal first
    a = info_episode(sequence("wood", "stone", "coal"))
    b = info_episode(sequence("wood", "coal", "wood", "wood", "stone"))  # wood#2 in between, only in b
    graph = build_subgoal_graph([a, b])
    assert graph.mean_first_step[("stone", 1)] == 2.5 and graph.mean_first_step[("coal", 1)] == 1.5
    # then stone waits on wood#2 (weight 1) while wood#2's only predecessor, coal, is placed: wood#2, then stone
    assert graph.order()[0] == [("wood", 1), ("coal", 1), ("wood", 2), ("stone", 1)]
    # everything equal: alphabetical
    a = info_episode(sequence("wood", "stone", "coal"))
    b = info_episode(sequence("wood", "coal", "stone"))
    assert extract_chain([a, b]).items == ["wood", "coal", "stone"]


def test_repeated_item_gets_cumulative_targets_from_per_run_amounts():
    # A: wood x2, pickaxe, wood x3 more; B: wood x4, pickaxe, wood x1 more
    a = info_episode(sequence("wood", "wood", "wood_pickaxe", "wood", "wood", "wood"))
    b = info_episode(sequence("wood", "wood", "wood", "wood", "wood_pickaxe", "wood"))
    graph = build_subgoal_graph([a, b])
    assert graph.amounts == {("wood", 1): [2, 4], ("wood_pickaxe", 1): [1, 1], ("wood", 2): [3, 1]}
    # lower median of [2, 4] is 2, of [3, 1] is 1 -> wood x 2 then wood x 3 (2 + 1)
    assert [(g.item, g.count) for g in extract_chain([a, b])] == [("wood", 2), ("wood_pickaxe", 1), ("wood", 3)]
    # max: 4, then 4 + 3; min: 2, then 2 + 1
    assert [g.count for g in extract_chain([a, b], count_reduce="max")] == [4, 1, 7]
    assert [g.count for g in extract_chain([a, b], count_reduce="min")] == [2, 1, 3]
    with pytest.raises(ValueError, match="count_reduce"):
        extract_chain([a, b], count_reduce="mean")


def test_median_of_three_and_starting_inventory():
    episodes = [info_episode(sequence(*["wood"] * n)) for n in (3, 5, 4)]
    assert extract_chain(episodes)[0] == Subgoal("wood", 4)
    # a starting inventory of 2 wood (in the obs vector): target 2 + 1 gained
    episode = obs_episode([[2], [3]], acts=[DO])
    assert extract_chain([episode], keys=["wood"])[0] == Subgoal("wood", 3)


def test_min_trajectories_drops_rare_nodes_and_carries_place_actions():
    acts = [DO, PLACE_TABLE, DO, MAKE_WOOD_PICKAXE]
    rare = info_episode(
        [{"wood": 1}, {"wood": 0}, {"wood": 0, "sapling": 1}, {"wood": 0, "sapling": 1, "wood_pickaxe": 1}], acts
    )
    usual = info_episode([{"wood": 1}, {"wood": 0}, {"wood": 0}, {"wood": 0, "wood_pickaxe": 1}], acts)
    assert [r.place_actions for r in trajectory_subgoals(rare, craft_actions=[8, 11])] == [(), (8,), ()]
    graph = build_subgoal_graph([rare, usual], craft_actions=[8, 11], min_trajectories=2)
    assert graph.nodes == [("wood", 1), ("wood_pickaxe", 1)]
    assert graph.edges == {(("wood", 1), ("wood_pickaxe", 1)): 2}
    assert graph.actions[("wood_pickaxe", 1)] == (8, 11)
    with pytest.raises(ValueError, match="no subgoal"):
        extract_chain([rare], ignore={"wood", "sapling", "wood_pickaxe"})


# ----------------------------------------------------------------------------------------------------------------
# Chain: routing, files, validation
# ----------------------------------------------------------------------------------------------------------------


def test_active_index_routes_by_cumulative_targets():
    chain = SubgoalChain([Subgoal("wood", 1), Subgoal("stone", 1), Subgoal("wood", 3)])
    assert chain.active_index({}) == 0
    assert chain.active_index({"wood": 1}) == 1
    assert chain.active_index({"wood": 2, "stone": 1}) == 2  # 2 wood meet "wood x 1" but not "wood x 3"
    assert chain.active_index({"wood": 3, "stone": 1, "coal": 5}) == 3  # all met: len(chain)
    assert chain.active_index({"wood": 3}) == 1  # the first unmet one, even if a later one is met
    assert chain.active_index(np.array([1, 3]), names=["stone", "wood"]) == 3
    rows = np.array([[0, 0], [1, 0], [1, 1], [2, 1], [3, 1]])
    np.testing.assert_array_equal(chain.active_indices(rows, ["wood", "stone"]), [0, 1, 2, 2, 3])
    with pytest.raises(ValueError, match="names"):
        chain.active_index(np.array([1, 3]))


def test_save_hand_edit_load(tmp_path):
    chain = SubgoalChain(
        [Subgoal("wood", 2), Subgoal("wood_pickaxe", 1, (11, 8)), Subgoal("stone", 1)],
        action_names={8: "place_table", 11: "make_wood_pickaxe"},
    )
    path = tmp_path / "chain.json"
    chain.save(path)
    text = path.read_text()
    lines = text.splitlines()
    # one line per subgoal, actions by name, in id order
    assert '    {"item": "wood_pickaxe", "count": 1, "actions": ["place_table", "make_wood_pickaxe"]},' in lines
    assert SubgoalChain.load(path) == chain
    # ForgER++: collect 3 wood instead of 2, a named stone step, an extra subgoal with an action given by id
    text = text.replace('"item": "wood", "count": 2', '"item": "wood", "count": 3')
    text = text.replace(
        '"item": "stone", "count": 1, "actions": []', '"item": "stone", "count": 2, "actions": [], "name": "rocks"'
    )
    text = text.replace('"name": "rocks"}', '"name": "rocks"},\n    {"item": "stone_pickaxe", "count": 1, "actions": [12]}')
    path.write_text(text)
    edited = SubgoalChain.load(path, known_items=["wood", "stone", "wood_pickaxe", "stone_pickaxe"])
    assert edited.subgoals == (
        Subgoal("wood", 3),
        Subgoal("wood_pickaxe", 1, (8, 11)),
        Subgoal("stone", 2, name="rocks"),
        Subgoal("stone_pickaxe", 1, (12,)),
    )
    assert str(edited).splitlines()[2:] == ["3. rocks (stone x 2)", "4. stone_pickaxe x 1  [actions: 12]"]
    assert json.loads(text)["action_names"] == {"8": "place_table", "11": "make_wood_pickaxe"}


@pytest.mark.parametrize(
    "subgoals, match",
    [
        ('{"item": "wood", "count": 0, "actions": []}', "non-positive count"),
        ('{"item": "wod", "count": 1, "actions": []}', "unknown item 'wod'"),
        ('{"item": "wood", "count": 1, "actions": ["craft_table"]}', "unknown action 'craft_table'"),
        ('{"item": "wood", "count": 1.5, "actions": []}', "count must be an integer"),
        ('{"item": "wood", "cnt": 1}', "'item' and 'count'"),
        ('{"item": "wood", "count": 3}, {"item": "wood", "count": 2}', "counts are cumulative"),
        ("", "empty"),
        ('{"item": "wood", "count": 1},', "not valid JSON"),
    ],
)
def test_load_rejects_bad_edits(tmp_path, subgoals, match):
    path = tmp_path / "chain.json"
    path.write_text(
        '{"format": "sb3_forger.subgoal_chain/1", "action_names": {"8": "place_table"}, "subgoals": [' + subgoals + "]}"
    )
    with pytest.raises(ValueError, match=match):
        SubgoalChain.load(path, known_items=["wood", "stone"])


def test_validate_direct():
    with pytest.raises(ValueError, match="empty"):
        SubgoalChain([]).validate()
    with pytest.raises(ValueError, match="subgoal 2 names the unknown item 'diamond'"):
        SubgoalChain([Subgoal("wood", 1), Subgoal("diamond", 1)]).validate(["wood"])
    with pytest.raises(ValueError, match="non-positive"):
        SubgoalChain([Subgoal("wood", -1)]).validate()
    SubgoalChain([Subgoal("wood", 1), Subgoal("stone", 1), Subgoal("wood", 2)]).validate(["wood", "stone"])


# ----------------------------------------------------------------------------------------------------------------
# Demo slicing
# ----------------------------------------------------------------------------------------------------------------


def test_slice_boundaries_rewards_and_terminals():
    chain = SubgoalChain([Subgoal("wood", 2), Subgoal("stone", 1), Subgoal("wood", 3)])
    rows = [
        [0, 0],  # obs 0
        [1, 0],  # step 0: wood +1
        [1, 0],  # step 1
        [2, 0],  # step 2: wood +1 -> 2 wood: subgoal 1 ends here
        [2, 0],  # step 3
        [1, 1],  # step 4: stone +1 (a wood consumed) -> subgoal 2 ends here
        [2, 1],  # step 5: wood +1 -> 3 collected (2 in the inventory) -> subgoal 3 ends here
        [3, 1],  # step 6: after the chain: unused
    ]
    episode = obs_episode(rows, acts=[10, 11, 12, 13, 14, 15, 16])
    segments = slice_demonstrations([episode], chain, keys=["wood", "stone"])
    assert [len(s) for s in segments] == [1, 1, 1]
    first, second, third = (s[0] for s in segments)
    np.testing.assert_array_equal(first.obs["t"], [0, 1, 2, 3])  # final next observation included
    np.testing.assert_array_equal(first.obs["inventory"], [[0, 0], [1, 0], [1, 0], [2, 0]])
    np.testing.assert_array_equal(first.acts, [10, 11, 12])  # the yielding step 2 included
    np.testing.assert_array_equal(first.rews, [1, 0, 1])
    np.testing.assert_array_equal(second.obs["t"], [3, 4, 5])
    np.testing.assert_array_equal(second.acts, [13, 14])
    np.testing.assert_array_equal(second.rews, [0, 1])  # the wood lost at step 4 is no reward for stone
    np.testing.assert_array_equal(third.obs["t"], [5, 6])
    np.testing.assert_array_equal(third.acts, [15])
    np.testing.assert_array_equal(third.rews, [1])
    assert first.rews.dtype == np.float32
    assert all(s[0].terminated for s in segments)


def test_slice_multi_unit_gain_and_infos():
    chain = SubgoalChain([Subgoal("wood", 3)])
    episode = info_episode([{"wood": 1}, {"wood": 3}, {"wood": 4}])  # +1, +2 (overshoot is rewarded too), +1
    (segment,) = slice_demonstrations([episode], chain)[0]
    np.testing.assert_array_equal(segment.obs, [0, 1, 2])
    np.testing.assert_array_equal(segment.rews, [1, 2])
    assert segment.infos == [{"inventory": {"wood": 1}}, {"inventory": {"wood": 3}}]


def test_slice_unreached_subgoal_stops_the_trajectory():
    chain = SubgoalChain([Subgoal("wood", 2), Subgoal("stone", 1), Subgoal("wood", 3)])
    # wood, wood, nothing, wood: stone never comes, so the third wood is not used for "wood x 3"
    episode = info_episode(
        [{"wood": 1, "stone": 0}, {"wood": 2, "stone": 0}, {"wood": 2, "stone": 0}, {"wood": 3, "stone": 0}]
    )
    segments = slice_demonstrations([episode], chain)
    assert [len(s) for s in segments] == [1, 0, 0]
    np.testing.assert_array_equal(segments[0][0].obs, [0, 1, 2])


def test_slice_out_of_order_subgoal_gets_no_segment():
    chain = SubgoalChain([Subgoal("wood", 1), Subgoal("stone", 1), Subgoal("coal", 1)])
    # wood at step 0, coal at step 1 (before its turn), stone at step 3
    after = [{"wood": 1}, {"wood": 1, "coal": 1}, {"wood": 1, "coal": 1}, {"wood": 1, "coal": 1, "stone": 1}, {}]
    segments = slice_demonstrations([info_episode(after, acts=[0, 1, 2, 3, 4])], chain)
    assert [len(s) for s in segments] == [1, 1, 0]
    np.testing.assert_array_equal(segments[0][0].acts, [0])
    np.testing.assert_array_equal(segments[1][0].acts, [1, 2, 3])
    np.testing.assert_array_equal(segments[1][0].rews, [0, 0, 1])  # the coal gain is no reward for stone
    np.testing.assert_array_equal(segments[1][0].obs, [1, 2, 3, 4])


def test_slice_checks_the_chain_against_the_demonstrations():
    episode = info_episode(sequence("wood"))
    with pytest.raises(ValueError, match="unknown item 'diamond'"):
        slice_demonstrations([episode], SubgoalChain([Subgoal("diamond", 1)]))
    with pytest.raises(ValueError, match="empty"):
        slice_demonstrations([episode], SubgoalChain([]))


def test_decrease_penalties_weigh_each_entry_by_what_it_lost():
    # columns: health, wood; health 9 -> 7 (hit) -> 7 -> 8 (regen) -> 0 (death); wood 0 -> 2 -> 1 (crafted) -> 1 -> 1
    counts = np.array([[9, 0], [7, 2], [7, 1], [8, 1], [0, 1]])
    weights = decrease_weights({"health": 0.1, "wood": 0.5}, ["health", "wood"])
    np.testing.assert_array_equal(weights, [0.1, 0.5])
    penalties = decrease_penalties(counts, weights)
    assert penalties.dtype == np.float32
    # gains (wood +2, health +1) are never negative penalties
    np.testing.assert_allclose(penalties, [0.2, 0.5, 0.0, 0.8], rtol=1e-6)
    np.testing.assert_array_equal(decrease_penalties(counts, decrease_weights(None, ["health", "wood"])), [0, 0, 0, 0])


@pytest.mark.parametrize(
    "penalty, match",
    [
        ({"mana": 0.1}, "'mana', which is not an inventory entry"),
        ({"health": -0.1}, r"decrease_penalty\['health'\]=-0.1 must be a finite number >= 0"),
        ({"health": float("nan")}, "must be a finite number"),
        ({"health": True}, "must be a finite number"),
        (0.1, "must map inventory entries to penalties"),
    ],
)
def test_decrease_weights_reject_bad_penalties(penalty, match):
    with pytest.raises(ValueError, match=match):
        decrease_weights(penalty, ["health", "wood"])


def test_slice_subtracts_the_decrease_penalty_from_every_segment():
    chain = SubgoalChain([Subgoal("wood", 1), Subgoal("stone", 1)])
    rows = [  # health, wood, stone
        [9, 0, 0],  # obs 0
        [7, 0, 0],  # step 0: hit, -2 health
        [7, 1, 0],  # step 1: wood -> subgoal 1 ends here
        [4, 1, 0],  # step 2: hit, -3 health
        [5, 1, 1],  # step 3: stone (and +1 health) -> subgoal 2 ends here
    ]
    episode = obs_episode(rows, acts=[0, 1, 2, 3])
    first, second = (s[0] for s in slice_demonstrations([episode], chain, keys=["health", "wood", "stone"]))
    np.testing.assert_array_equal(first.rews, [0, 1])
    np.testing.assert_array_equal(second.rews, [0, 1])
    penalised = slice_demonstrations([episode], chain, keys=["health", "wood", "stone"], decrease_penalty={"health": 0.1})
    first, second = (s[0] for s in penalised)
    np.testing.assert_allclose(first.rews, [-0.2, 1.0], rtol=1e-6)
    np.testing.assert_allclose(second.rews, [-0.3, 1.0], rtol=1e-6)
    with pytest.raises(ValueError, match="'mana', which is not an inventory entry"):
        slice_demonstrations([episode], chain, keys=["health", "wood", "stone"], decrease_penalty={"mana": 1.0})
