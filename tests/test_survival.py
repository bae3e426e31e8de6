"""Survival options: their conditions, routing on hand-written inventories, the chain file, the demonstrator's
survival segments, and HierarchicalForgER handing control to an option's own model."""

import json
from typing import Any, Dict, List

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from sb3_forger.demonstrations import Episode
from sb3_forger.hierarchy import (
    HierarchicalForgER,
    Subgoal,
    SubgoalChain,
    SurvivalOption,
    slice_survival_demonstrations,
    survival_route,
)

NAMES = ("wood", "health", "drink")


def table(**columns: List[int]) -> np.ndarray:
    """An inventory table with one column per entry of NAMES (absent ones 0)."""
    length = len(next(iter(columns.values())))
    return np.array([columns.get(name, [0] * length) for name in NAMES]).T


# ---------------------------------------------------------------------------------------------------------------
# The option and the routing rule
# ---------------------------------------------------------------------------------------------------------------


def test_option_defaults_and_checks():
    option = SurvivalOption("drink", 3)
    assert (option.until, option.name, option.label) == (3, "drink", "drink")
    assert SurvivalOption("drink", 3.0, 5.0, actions=(5, 5, 1)) == SurvivalOption("drink", 3, 5, actions=(1, 5))
    for kwargs, match in [
        (dict(below=0), "1 <= below <= until"),
        (dict(below=4, until=3), "1 <= below <= until"),
        (dict(below=2.5), "below must be an integer"),
        (dict(below=True), "below must be an integer"),
        (dict(below=2, actions=("do",)), "actions must be integer action ids"),
        (dict(below=2, name=""), "name must be a non-empty string"),
    ]:
        with pytest.raises(ValueError, match=match):
            SurvivalOption("drink", **kwargs)


def test_route_takes_control_below_and_keeps_it_until():
    drink = SurvivalOption("drink", below=3, until=6)
    # rows: drink 2 (takes control), drink 4 held over (keeps it), drink 4 fresh (no), drink 6 held over (gives back)
    inventory = table(health=[9, 9, 9, 9], drink=[2, 4, 4, 6])
    previous = np.array([-1, 0, -1, 0])
    np.testing.assert_array_equal(survival_route(inventory, previous, [drink], NAMES), [0, 0, -1, -1])


def test_route_priority_is_list_order():
    health = SurvivalOption("health", below=3, until=5)
    drink = SurvivalOption("drink", below=3, until=6)
    inventory = table(health=[2, 2, 4, 9], drink=[1, 4, 1, 1])
    # both low: health first; drink held over but health low: health preempts; health held over beats drink's low
    previous = np.array([-1, 1, 0, 0])
    np.testing.assert_array_equal(survival_route(inventory, previous, [health, drink], NAMES), [0, 0, 0, 1])
    # the other order gives drink the first row
    np.testing.assert_array_equal(survival_route(inventory[:1], np.array([-1]), [drink, health], NAMES), [0])


def test_chain_route_indices_number_options_after_the_chain():
    chain = SubgoalChain([Subgoal("wood", 2)], survival=[SurvivalOption("health", 3, 5), SurvivalOption("drink", 2)])
    collected = table(wood=[0, 2, 2, 0])
    inventory = table(wood=[0, 2, 2, 0], health=[9, 9, 2, 4], drink=[9, 9, 9, 1])
    routes = chain.route_indices(collected, inventory, np.array([0, 0, 0, 2]), NAMES)
    # subgoal 0; chain complete (1); health option (1 + 1 + 0); health held over at 4 < 5 beats drink (1 + 1 + 0)
    np.testing.assert_array_equal(routes, [0, 1, 2, 2])
    routes = chain.route_indices(collected[3:], inventory[3:], np.array([0]), NAMES)
    np.testing.assert_array_equal(routes, [3])  # without the hold-over, drink 1 < 2 is the only condition: option 1


# ---------------------------------------------------------------------------------------------------------------
# The chain file
# ---------------------------------------------------------------------------------------------------------------


def test_chain_file_round_trip_and_hand_edits(tmp_path):
    chain = SubgoalChain(
        [Subgoal("wood", 1)],
        action_names={5: "do", 6: "sleep"},
        survival=[SurvivalOption("drink", 3, 6, actions=(5,)), SurvivalOption("health", 4, name="heal")],
    )
    path = tmp_path / "chain.json"
    chain.save(path)
    text = path.read_text()
    assert '{"vital": "drink", "below": 3, "until": 6, "actions": ["do"]}' in text  # one line per option, actions by name
    assert SubgoalChain.load(path, known_items=NAMES) == chain
    edited = json.loads(text)
    edited["survival"][0]["until"] = 8
    path.write_text(json.dumps(edited))
    assert SubgoalChain.load(path).survival[0] == SurvivalOption("drink", 3, 8, actions=(5,))
    # a chain file written before survival options existed has none
    del edited["survival"]
    path.write_text(json.dumps(edited))
    assert SubgoalChain.load(path).survival == ()
    assert "survival heal: health < 4" in str(chain)


@pytest.mark.parametrize(
    "options, match",
    [
        ('[{"vital": "drink"}]', "'vital' and 'below'"),
        ('[{"vital": "drink", "below": 3, "until": 2}]', "1 <= below <= until"),
        ('[{"vital": "drink", "below": 3, "when": 1}]', "unknown fields \\['when'\\]"),
        ('[{"vital": "thirst", "below": 3}]', "unknown inventory entry 'thirst'"),
        ('[{"vital": "wood", "below": 3}]', "an item of the chain's subgoals"),
        ('[{"vital": "drink", "below": 3}, {"vital": "drink", "below": 1}]', "name 'drink' is already used"),
        ('[{"vital": "drink", "below": 3, "name": "wood"}]', "already used by a subgoal's item"),
        ('{"vital": "drink"}', "survival must be a list"),
    ],
)
def test_chain_file_rejects_bad_options(tmp_path, options, match):
    path = tmp_path / "chain.json"
    path.write_text('{"subgoals": [{"item": "wood", "count": 1}], "survival": ' + options + "}")
    with pytest.raises(ValueError, match=match):
        SubgoalChain.load(path, known_items=NAMES)


# ---------------------------------------------------------------------------------------------------------------
# The demonstrator's survival segments
# ---------------------------------------------------------------------------------------------------------------


def demo(drink: List[int], terminated: bool, health: Any = None) -> Episode:
    inventory = table(drink=drink, health=health if health is not None else [9] * len(drink)).astype(np.float32)
    n = len(drink) - 1
    return Episode(obs={"inventory": inventory}, acts=np.arange(n) % 4, rews=np.zeros(n, np.float32), terminated=terminated)


@pytest.mark.parametrize("terminated", [True, False])
def test_survival_segments_are_cut_where_the_vital_recovers(terminated):
    drink = [5, 4, 3, 2, 1, 3, 5, 4, 3, 2, 2, 1, 0]
    chain = SubgoalChain([Subgoal("wood", 1)], survival=[SurvivalOption("drink", below=3, until=5)])
    (segments,) = slice_survival_demonstrations([demo(drink, terminated)], chain, keys=NAMES)
    # steps 3..5 (drink 2, 1, then 3 held over until the step that brings it to 5), steps 9..11 (to the end)
    assert len(segments) == 2
    first, second = segments
    np.testing.assert_array_equal(first.acts, [3, 0, 1])
    np.testing.assert_array_equal(first.obs["inventory"][:, 2], [2, 1, 3, 5])
    np.testing.assert_array_equal(first.rews, [-1.0, 2.0, 2.0])  # the vital's change, losses included
    assert first.terminated  # drink back at 5: the option's success
    np.testing.assert_array_equal(second.acts, [1, 2, 3])
    np.testing.assert_array_equal(second.rews, [0.0, -1.0, -1.0])
    assert second.terminated == terminated  # ran to the demonstration's end: a death stays terminal, else a cut


def test_survival_segments_follow_priority_and_penalty():
    # health (first) takes over from drink at step 2; drink's run ends there as a cut
    drink = [2, 2, 2, 2, 6]
    health = [9, 9, 2, 5, 5]
    chain = SubgoalChain(
        [Subgoal("wood", 1)], survival=[SurvivalOption("health", below=3, until=5), SurvivalOption("drink", below=3)]
    )
    by_health, by_drink = slice_survival_demonstrations(
        [demo(drink, False, health)], chain, keys=NAMES, decrease_penalty={"health": 0.5}
    )
    assert [len(by_health), len(by_drink)] == [1, 2]
    (health_run,), (drink_run, drink_again) = by_health, by_drink
    np.testing.assert_array_equal(drink_run.acts, [0, 1])
    np.testing.assert_array_equal(drink_run.rews, [0.0, -3.5])  # drink unchanged; health lost 7 x 0.5
    assert not drink_run.terminated  # drink still 2: health took over, a cut
    np.testing.assert_array_equal(health_run.acts, [2])
    np.testing.assert_array_equal(health_run.rews, [3.0])
    assert health_run.terminated
    # back from health at step 3 with drink 2 < 3: drink again, and it recovers to 6 >= 3
    np.testing.assert_array_equal(drink_again.acts, [3])
    np.testing.assert_array_equal(drink_again.rews, [4.0])
    assert drink_again.terminated


# ---------------------------------------------------------------------------------------------------------------
# HierarchicalForgER with a survival option
# ---------------------------------------------------------------------------------------------------------------

LEFT, RIGHT, CHOP, DRINK, NOOP = range(5)
ITEMS = ("wood", "drink")
LENGTH = 5
CHAIN = SubgoalChain([Subgoal("wood", 2)], survival=[SurvivalOption("drink", below=2, until=4)])


class ThirstyCorridor(gym.Env):
    """
    Cells 0..LENGTH-1, start at cell 2 with 6 drink. Every step costs 1 drink, except ``DRINK`` (anywhere), which
    gives 2; at 0 drink the episode terminates. ``CHOP`` at the last cell yields a wood.
    """

    def __init__(self) -> None:
        self.observation_space = spaces.Dict(
            {"pos": spaces.Box(0.0, 1.0, (LENGTH,), np.float32), "inventory": spaces.Box(0.0, 9.0, (2,), np.float32)}
        )
        self.action_space = spaces.Discrete(5)

    def _obs(self) -> Dict[str, np.ndarray]:
        return {"pos": np.eye(LENGTH, dtype=np.float32)[self.pos], "inventory": np.array([self.wood, self.drink], np.float32)}

    def reset(self, *, seed: Any = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.pos, self.wood, self.drink = 2, 0, 6
        return self._obs(), {}

    def step(self, action: Any) -> Any:
        action = int(action)
        if action == DRINK:
            self.drink = min(self.drink + 2, 9)
        else:
            self.drink -= 1
        if action == LEFT:
            self.pos = max(self.pos - 1, 0)
        elif action == RIGHT:
            self.pos = min(self.pos + 1, LENGTH - 1)
        elif action == CHOP and self.pos == LENGTH - 1:
            self.wood += 1
        return self._obs(), 0.0, self.drink <= 0, False, {}


SMALL = dict(
    buffer_size=500,
    learning_starts=1000,
    batch_size=8,
    n_step=2,
    train_freq=4,
    target_update_interval=50,
    policy_kwargs=dict(net_arch=[16]),
)


def small_hier(**kwargs: Any) -> HierarchicalForgER:
    return HierarchicalForgER(
        TimeLimit(ThirstyCorridor(), 40), CHAIN, model_kwargs=SMALL, inventory_keys=ITEMS, ignore=("drink",), seed=0, **kwargs
    )


def script(hier: HierarchicalForgER, actions: List[int]) -> List[int]:
    """Make ``hier`` take ``actions`` whoever is in control; returns the list the route of each step is appended to."""
    stream = iter(actions)
    routes: List[int] = []

    def select(route: int) -> Any:
        routes.append(route)
        action = np.array([next(stream)])
        return action, action

    hier._select_action = select  # type: ignore[method-assign]
    return routes


def stored(model: Any) -> Dict[str, list]:
    store = model.replay_buffer.agent
    names = ("actions", "rewards", "terminated", "episode_end")
    return {name: getattr(store, name)[: store.pos, 0].tolist() for name in names}


ACTIONS = [RIGHT, RIGHT, CHOP, NOOP, NOOP, DRINK, DRINK, CHOP, NOOP, NOOP, NOOP, DRINK, DRINK]


def test_survival_option_takes_over_and_each_model_stores_its_own_steps():
    hier = small_hier()
    assert hier.n_models == 2 and hier.n_subgoals == 1
    routes = script(hier, ACTIONS)
    hier.learn(len(ACTIONS))
    # drink 6 -> 5 4 3 2 1: the option (route 1 + 1 + 0 = 2) takes over; 3 < until 4 keeps it; 5 gives it back; the
    # second wood completes the chain (route 1), stored nowhere; drink 1 again: the option, stored again
    assert routes == [0, 0, 0, 0, 0, 2, 2, 0, 1, 1, 1, 2, 2]
    subgoal, option = (stored(model) for model in hier.models)
    assert subgoal["actions"] == [RIGHT, RIGHT, CHOP, NOOP, NOOP, CHOP]
    assert subgoal["rewards"] == [0, 0, 1, 0, 0, 1]
    # interrupted by the option at its fifth step (drink 2 -> 1): that step waits and ends where the subgoal gets
    # control back (wood 1, drink 5 after the two drinks), so its sub-episode goes on; the second wood: terminated
    assert subgoal["episode_end"] == [False, False, False, False, False, True]
    assert subgoal["terminated"] == [False] * 5 + [True]
    inventories = hier.models[0].replay_buffer.agent.observations["inventory"][:6, 0].tolist()
    assert inventories[4] == [1, 2] and inventories[5] == [1, 5]  # the waiting step's state, and its next state
    assert option["actions"] == [DRINK] * 4
    assert option["rewards"] == [2, 2, 2, 2]  # the vital's change
    assert option["terminated"] == option["episode_end"] == [False, True, False, True]
    assert [model.num_episodes for model in hier.models] == [1, 2]
    assert list(hier.models[1].ep_success_buffer) == [True, True]
    assert [info["l"] for info in hier.models[0].ep_info_buffer] == [6]  # one sub-episode of its own six steps


def test_cut_interruption_ends_the_interrupted_sub_episode_as_a_truncation():
    hier = small_hier(interruption="cut")
    script(hier, ACTIONS)
    hier.learn(len(ACTIONS))
    subgoal = stored(hier.models[0])
    assert subgoal["actions"] == [RIGHT, RIGHT, CHOP, NOOP, NOOP, CHOP]
    # the option takes over after the fifth step: a cut there (truncated: its target bootstraps from drink 1)
    assert subgoal["episode_end"] == [False, False, False, False, True, True]
    assert subgoal["terminated"] == [False] * 5 + [True]
    assert [model.num_episodes for model in hier.models] == [2, 2]
    assert [info["l"] for info in hier.models[0].ep_info_buffer] == [5, 1]


def test_interrupted_step_ends_as_the_episode_ends():
    # the option takes over at drink 1, never drinks, and the agent dies of thirst (terminated): the subgoal's waiting
    # step ends there as terminated too, with the final state as its next state
    hier = small_hier()
    actions = [RIGHT, RIGHT, CHOP, NOOP, NOOP, NOOP]
    routes = script(hier, actions)
    hier.learn(len(actions))
    assert routes == [0, 0, 0, 0, 0, 2]
    subgoal, option = (stored(model) for model in hier.models)
    assert subgoal["actions"] == [RIGHT, RIGHT, CHOP, NOOP, NOOP]
    assert subgoal["episode_end"] == subgoal["terminated"] == [False] * 4 + [True]
    assert option["episode_end"] == option["terminated"] == [True]
    assert [model.num_episodes for model in hier.models] == [1, 1]
    assert not hier._interrupted


def test_interrupted_step_ends_where_its_goal_is_met_while_it_waits():
    # the option, in control at drink 1, drinks (3), chops the second wood (drink 2: the subgoal's target is met while
    # the subgoal waits) and drinks again (4: back at until); the subgoal's waiting step ends at the chop, terminated
    hier = small_hier()
    actions = [RIGHT, RIGHT, CHOP, NOOP, NOOP, DRINK, CHOP, DRINK]
    routes = script(hier, actions)
    hier.learn(len(actions))
    assert routes == [0, 0, 0, 0, 0, 2, 2, 2]
    subgoal, option = (stored(model) for model in hier.models)
    assert subgoal["actions"] == [RIGHT, RIGHT, CHOP, NOOP, NOOP] and subgoal["rewards"] == [0, 0, 1, 0, 0]
    assert subgoal["episode_end"] == subgoal["terminated"] == [False] * 4 + [True]
    assert list(hier.models[0].ep_success_buffer) == [True]
    assert option["actions"] == [DRINK, CHOP, DRINK] and option["terminated"] == [False, False, True]
    assert not hier._interrupted


def test_interruption_setting_is_checked_and_saved(tmp_path):
    with pytest.raises(ValueError, match="interruption='skip' must be one of 'resume', 'cut'"):
        small_hier(interruption="skip")
    hier = small_hier(interruption="cut")
    hier.save(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier", env=TimeLimit(ThirstyCorridor(), 40))
    assert loaded.interruption == "cut"
    loaded.interruption = "resume"
    assert loaded.interruption == "resume"


def test_predict_routing_keeps_the_option_until_the_vital_recovers():
    hier = small_hier()
    routes = script(hier, ACTIONS)
    observations: List[Dict[str, np.ndarray]] = []

    class Record:
        def __call__(self, local_vars: Dict[str, Any], global_vars: Dict[str, Any]) -> bool:
            observations.append({key: value.copy() for key, value in local_vars["new_obs"].items()})
            return True

    hier.learn(len(ACTIONS), callback=Record())
    env = ThirstyCorridor()
    first, _ = env.reset()
    state = None
    replayed = []
    for obs, start in zip([{k: v[None] for k, v in first.items()}, *observations[:-1]], [True] + [False] * 12):
        indices, state = hier.route(obs, state, episode_start=np.array([start]))
        replayed.append(int(indices[0]))
    assert replayed == routes
    # without the state's last route, drink 3 after the option would not keep it
    assert hier.route(observations[5])[0].tolist() == [0]
    assert hier.route(observations[5], (state[0], state[1], np.array([2])))[0].tolist() == [2]


def survival_demos() -> List[Episode]:
    inventory = np.array([[0, 6], [0, 5], [0, 4], [0, 3], [0, 2], [0, 1], [0, 3], [0, 5], [0, 4]], np.float32)
    pos = np.eye(LENGTH, dtype=np.float32)[[2, 3, 4, 4, 4, 4, 4, 4, 4]]
    acts = np.array([RIGHT, RIGHT, NOOP, NOOP, NOOP, DRINK, DRINK, CHOP])
    return [Episode(obs={"pos": pos, "inventory": inventory}, acts=acts, rews=np.zeros(8, np.float32), terminated=False)]


def test_survival_model_imitates_its_segments_and_survives_save_load(tmp_path):
    hier = small_hier(demonstrations=survival_demos(), augmentation=False)
    (segment,) = hier.survival_demonstrations[0]
    np.testing.assert_array_equal(segment.acts, [DRINK, DRINK])  # drink 1 (< 2), then 3 (< 4): until 5
    np.testing.assert_array_equal(segment.rews, [2.0, 2.0])
    assert hier.models[1].replay_buffer.demo.num_transitions() == 2
    path = tmp_path / "hier"
    hier.save(path)
    assert sorted(p.name for p in path.glob("*.zip")) == ["subgoal_0.zip", "survival_0.zip"]
    loaded = HierarchicalForgER.load(path, env=TimeLimit(ThirstyCorridor(), 40))
    assert loaded.chain == CHAIN and loaded.n_models == 2
    assert loaded.models[1].replay_buffer.demo.num_transitions() == 2
    obs = {"pos": np.eye(LENGTH, dtype=np.float32)[[4]], "inventory": np.array([[1.0, 1.0]], np.float32)}
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], hier.predict(obs, deterministic=True)[0])
    assert loaded.route(obs)[0].tolist() == [2]


def test_subgoal_kwargs_by_option_name_and_checks():
    hier = small_hier(subgoal_kwargs={"drink": {"learning_rate": 0.5}})
    assert hier.models[1].learning_rate == 0.5 and hier.models[0].learning_rate != 0.5
    with pytest.raises(ValueError, match="no demonstration segment"):
        small_hier(subgoal_kwargs={1: {"pretrain_steps": 5}})
    with pytest.raises(ValueError, match="not a model index"):
        small_hier(subgoal_kwargs={2: {}})
