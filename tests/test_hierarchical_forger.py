"""HierarchicalForgER: routing, what each subgoal's buffer holds, augmentation, save/load, callbacks, learning."""

import os
from typing import Any, Dict, Iterator, List

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_forger import ForgERDQN, ForgERQRDQN
from sb3_forger.demonstrations import Episode
from sb3_forger.experts.rollouts import collect_episodes
from sb3_forger.hierarchy import Subgoal, SubgoalChain, SurvivalOption
from sb3_forger.hierarchy.hierarchical_forger import HierarchicalForgER

ITEMS = ("wood", "plank")
LEFT, RIGHT, CHOP, CRAFT, NOOP = range(5)
LENGTH = 5
CHAIN = SubgoalChain([Subgoal("wood", 2), Subgoal("plank", 1)])
# crafting consumes wood: after the first plank the inventory holds less wood than the first target
CONSUMING_CHAIN = SubgoalChain([Subgoal("wood", 2), Subgoal("plank", 2)])


class Corridor(gym.Env):
    """
    Cells 0..LENGTH-1, start at cell 1 (or 1..LENGTH-2 at random). ``CHOP`` at the last cell yields a wood; ``CRAFT``
    at cell 1 (the table) turns one wood into a plank (env reward +1); ``LEFT`` at cell 0 falls into lava
    (terminated).
    """

    def __init__(self, random_start: bool = False, pos_key: str = "pos") -> None:
        self.random_start = random_start
        self.pos_key = pos_key
        self.observation_space = spaces.Dict(
            {
                pos_key: spaces.Box(0.0, 1.0, (LENGTH,), np.float32),
                "inventory": spaces.Box(0.0, 9.0, (len(ITEMS),), np.float32),
            }
        )
        self.action_space = spaces.Discrete(5)

    def _obs(self) -> Dict[str, np.ndarray]:
        pos = np.zeros(LENGTH, dtype=np.float32)
        pos[self.pos] = 1.0
        return {self.pos_key: pos, "inventory": np.array([self.wood, self.plank], dtype=np.float32)}

    def reset(self, *, seed: Any = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.pos = int(self.np_random.integers(1, LENGTH - 1)) if self.random_start else 1
        self.wood = self.plank = 0
        return self._obs(), {}

    def step(self, action: Any) -> Any:
        action, reward, terminated = int(action), 0.0, False
        if action == LEFT:
            terminated = self.pos == 0
            self.pos = max(self.pos - 1, 0)
        elif action == RIGHT:
            self.pos = min(self.pos + 1, LENGTH - 1)
        elif action == CHOP and self.pos == LENGTH - 1:
            self.wood = min(self.wood + 1, 9)
        elif action == CRAFT and self.pos == 1 and self.wood >= 1:
            self.wood, self.plank, reward = self.wood - 1, self.plank + 1, 1.0
        return self._obs(), reward, terminated, False, {}


def make_env(max_steps: int = 30, **kwargs: Any) -> gym.Env:
    return TimeLimit(Corridor(**kwargs), max_steps)


def expert(obs: Dict[str, np.ndarray]) -> int:
    """Chops 2 wood, walks back to the table and crafts 1 plank (CHAIN)."""
    pos = int(np.argmax(obs["pos"]))
    wood, plank = obs["inventory"]
    if plank >= 1:
        return NOOP
    if wood + plank < 2:  # wood collected so far: each plank consumed one
        return RIGHT if pos < LENGTH - 1 else CHOP
    return LEFT if pos > 1 else CRAFT


@pytest.fixture(scope="module")
def demos() -> List[Episode]:
    return collect_episodes(make_env(12, random_start=True), expert, 8, seed=0)


SMALL = dict(
    buffer_size=500,
    learning_starts=1000,  # no training unless a test asks for it
    batch_size=16,
    n_step=2,
    train_freq=4,
    target_update_interval=50,
    learning_rate=1e-3,
    policy_kwargs=dict(net_arch=[32]),
)


def small_hier(env: Any = None, chain: Any = CHAIN, demonstrations: Any = None, **kwargs: Any) -> HierarchicalForgER:
    model_kwargs = {**SMALL, **kwargs.pop("model_kwargs", {})}
    return HierarchicalForgER(
        env if env is not None else make_env(),
        chain,
        demonstrations=demonstrations,
        model_kwargs=model_kwargs,
        inventory_keys=ITEMS,
        ignore=(),
        seed=0,
        **kwargs,
    )


def script(hier: HierarchicalForgER, actions: List[int]) -> None:
    """Make the hierarchy take ``actions`` in order, whichever subgoal is active (the rest of learn() unchanged)."""
    stream: Iterator[int] = iter(actions)

    def select(index: int) -> Any:
        action = np.array([next(stream)])
        return action, action

    hier._select_action = select  # type: ignore[method-assign]


class Recorder(BaseCallback):
    def __init__(self, stop_at: int = -1) -> None:
        super().__init__()
        self.stop_at = stop_at
        self.steps: List[Dict[str, Any]] = []
        self.started = self.ended = 0

    def _on_training_start(self) -> None:
        self.started += 1

    def _on_training_end(self) -> None:
        self.ended += 1

    def _on_step(self) -> bool:
        self.steps.append(
            dict(
                num_timesteps=self.num_timesteps,
                active=self.locals["active_subgoal"],
                next=self.locals["next_subgoal"],
                pseudo_reward=self.locals["pseudo_reward"],
                new_obs={key: value.copy() for key, value in self.locals["new_obs"].items()},
                done=bool(self.locals["dones"][0]),
            )
        )
        return self.num_timesteps != self.stop_at


class Capture(KVWriter):
    def __init__(self) -> None:
        self.dumps: List[Dict[str, Any]] = []

    def write(self, key_values: Dict[str, Any], key_excluded: Dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))


def agent_arrays(model: ForgERDQN) -> Dict[str, np.ndarray]:
    store = model.replay_buffer.agent
    n = store.pos
    return {name: getattr(store, name)[:n, 0].copy() for name in ("actions", "rewards", "terminated", "episode_end")}


# ---------------------------------------------------------------------------------------------------------------
# Routing, pseudo-rewards, sub-episode flags
# ---------------------------------------------------------------------------------------------------------------


def test_routing_by_collected_counts_and_what_each_buffer_holds():
    hier = small_hier(chain=CONSUMING_CHAIN)
    walk = [RIGHT] * (LENGTH - 2)
    back = [LEFT] * (LENGTH - 2)
    actions = walk + [CHOP, CHOP] + back + [CRAFT, CRAFT] + [NOOP, NOOP]
    script(hier, actions)
    recorder = Recorder()
    hier.learn(len(actions), callback=recorder)

    n0 = len(walk) + 2
    active = [step["active"] for step in recorder.steps]
    # subgoal 0 acts up to and including the step of the 2nd wood; the first CRAFT leaves 1 wood (< 2) but collected
    # counts keep subgoal 1 active; after the 2nd plank the chain is complete (index 2)
    assert active == [0] * n0 + [1] * n0 + [2, 2]
    assert CONSUMING_CHAIN.active_index({"wood": 1, "plank": 1}) == 0  # what raw-inventory routing would have done

    first, second = (agent_arrays(model) for model in hier.models)
    np.testing.assert_array_equal(first["actions"], walk + [CHOP, CHOP])
    np.testing.assert_array_equal(first["rewards"], [0.0] * len(walk) + [1.0, 1.0])
    np.testing.assert_array_equal(first["terminated"], [False] * (n0 - 1) + [True])
    np.testing.assert_array_equal(first["episode_end"], [False] * (n0 - 1) + [True])
    # subgoal 1: a wood chopped during its turn would pay 0; planks pay +1 each, and reaching 2 ends it
    np.testing.assert_array_equal(second["actions"], back + [CRAFT, CRAFT])
    np.testing.assert_array_equal(second["rewards"], [0.0] * len(back) + [1.0, 1.0])
    np.testing.assert_array_equal(second["terminated"], [False] * (n0 - 1) + [True])
    # the 2 steps after the chain is complete are stored nowhere
    assert [model.num_timesteps for model in hier.models] == [n0, n0]
    assert [model.num_episodes for model in hier.models] == [1, 1]
    # the stored final observation of subgoal 0's sub-episode is the one in which the 2nd wood was obtained
    batch = hier.models[0].replay_buffer.agent.gather(np.array([n0 - 1]), np.array([0]))
    np.testing.assert_array_equal(batch.observations["inventory"][1, 0], [2.0, 0.0])

    # predict-time routing with the state reproduces the training-time routing, consumption included
    state, routed = None, []
    obs = {"pos": np.eye(LENGTH, dtype=np.float32)[[1]], "inventory": np.zeros((1, len(ITEMS)), np.float32)}
    indices, state = hier.route(obs, state, episode_start=np.array([True]))
    routed.append(int(indices[0]))
    for step in recorder.steps[:-1]:
        indices, state = hier.route(step["new_obs"], state, episode_start=np.array([step["done"]]))
        routed.append(int(indices[0]))
    assert routed == active
    # without a state, an inventory of 1 wood + 1 plank routes back to subgoal 0: that is why predict keeps one
    assert hier.route({"inventory": np.array([1.0, 1.0]), "pos": np.zeros(LENGTH)})[0].tolist() == [0]


def test_env_episode_end_flags_and_sub_episodes_feed_each_demo_ratio():
    max_steps = 12
    hier = small_hier(env=make_env(max_steps), chain=CONSUMING_CHAIN, model_kwargs=dict(demo_ratio="linear(4)"))
    walk = [RIGHT] * (LENGTH - 2)
    episode_a = walk + [CHOP, CHOP] + [LEFT] * (LENGTH - 1) + [LEFT]  # reach wood x 2, then fall into the lava
    episode_b = [LEFT, LEFT]  # lava at once, during subgoal 0
    episode_c = [NOOP] * max_steps  # time limit during subgoal 0
    actions = episode_a + episode_b + episode_c
    script(hier, actions)
    hier.learn(len(actions))

    first, second = (agent_arrays(model) for model in hier.models)
    ends = np.flatnonzero(first["episode_end"]).tolist()
    n0 = len(walk) + 2
    assert ends == [n0 - 1, n0 + 1, n0 + 1 + max_steps]
    # reached and death are terminal; the time limit is a truncation (bootstrapped)
    assert first["terminated"][ends].tolist() == [True, True, False]
    assert first["terminated"].sum() == 2
    assert second["terminated"].tolist() == [False] * (LENGTH - 1) + [True]  # died during subgoal 1
    assert second["rewards"].sum() == 0.0
    # each sub-episode is one episode of its model: 3 for subgoal 0, 1 for subgoal 1
    assert [model.num_episodes for model in hier.models] == [3, 1]
    assert hier.models[0].current_demo_ratio() == pytest.approx(1.0 - 3 / 4)
    assert hier.models[1].current_demo_ratio() == pytest.approx(1.0 - 1 / 4)
    assert hier._episode_num == 3
    assert list(hier.subgoals_reached_buffer) == [1, 0, 0]
    # the per-subgoal episode statistics are the sub-episodes' pseudo-returns and successes
    assert [info["r"] for info in hier.models[0].ep_info_buffer] == [2.0, 0.0, 0.0]
    assert list(hier.models[0].ep_success_buffer) == [True, False, False]


def test_decrease_penalty_is_subtracted_from_the_active_subgoals_pseudo_reward():
    # crafting a plank consumes a wood: with 0.5 per wood lost, each plank pays 1 - 0.5
    hier = small_hier(chain=CONSUMING_CHAIN, decrease_penalty={"wood": 0.5})
    walk, back = [RIGHT] * (LENGTH - 2), [LEFT] * (LENGTH - 2)
    actions = walk + [CHOP, CHOP] + back + [CRAFT, CRAFT] + [NOOP]
    script(hier, actions)
    recorder = Recorder()
    hier.learn(len(actions), callback=recorder)
    first, second = (agent_arrays(model) for model in hier.models)
    np.testing.assert_array_equal(first["rewards"], [0.0] * len(walk) + [1.0, 1.0])
    np.testing.assert_array_equal(second["rewards"], [0.0] * len(back) + [0.5, 0.5])
    assert [step["pseudo_reward"] for step in recorder.steps][-3:] == [0.5, 0.5, 0.0]  # chain complete: no subgoal
    assert [info["r"] for info in hier.models[1].ep_info_buffer] == [1.0]


# ---------------------------------------------------------------------------------------------------------------
# Demonstrations and task-specific augmentation
# ---------------------------------------------------------------------------------------------------------------


def test_augmentation_really_zeroes_reward_and_margin(demos):
    hier = small_hier(demonstrations=demos, model_kwargs=dict(pretrain_steps=20))
    own = [sum(len(segment) for segment in segments) for segments in hier.subgoal_demonstrations]
    assert all(own)
    # the other subgoal's data carries real pseudo-rewards, so zeros below are not a coincidence
    assert sum(segment.rews.sum() for segment in hier.subgoal_demonstrations[1]) > 0
    for i, model in enumerate(hier.models):
        store = model.replay_buffer.demo
        n_own, n_extra = own[i], own[1 - i]
        assert store.num_transitions() == n_own + n_extra
        rewards, margin = store.rewards[: n_own + n_extra, 0], store.margin_weight[: n_own + n_extra, 0]
        terminated, ends = store.terminated[: n_own + n_extra, 0], store.episode_end[: n_own + n_extra, 0]
        np.testing.assert_array_equal(rewards[:n_own], np.concatenate([s.rews for s in hier.subgoal_demonstrations[i]]))
        assert np.all(margin[:n_own] == 1.0)
        assert np.all(rewards[n_own:] == 0.0) and np.all(margin[n_own:] == 0.0)
        # the other subgoal's segment ends are cuts for this one, not terminals
        assert not terminated[n_own:].any() and ends[n_own:].sum() == len(hier.subgoal_demonstrations[1 - i])
        # and so is every sampled batch: extra items have no reward, no n-step return and no margin loss
        batch = model.replay_buffer.sample(256, demo_ratio=1.0)
        extra = (batch.margin_weights == 0).cpu().numpy()
        assert extra.any() and (~extra).any()
        assert np.all(batch.rewards.cpu().numpy()[extra] == 0.0)
        assert np.all(batch.nstep_returns.cpu().numpy()[extra] == 0.0)

    hier.learn(4)  # runs the imitating phase first
    for i, model in enumerate(hier.models):
        assert model.pretrain_steps_done == 20
        store = model.replay_buffer.demo
        # forging keeps the subgoal's own segments only, with the priorities the imitating phase gave them
        assert store.num_transitions() == own[i]
        assert np.all(store.margin_weight[: own[i], 0] == 1.0)
        priorities = store.priorities(np.arange(own[i]))
        assert priorities.min() < priorities.max()


def test_each_model_resolves_the_auto_reward_scale_from_its_own_segments(demos, tmp_path):
    # worked by hand: the wood segments end with the expert's two CHOPs at the last cell, rewards (..., 1, 1), so the
    # largest discounted return-to-go is 1 + gamma (at the first CHOP); the plank segment's one reward gives 1. The
    # other subgoal's segments (augmentation, reward 0) do not enter the scale.
    gamma = 0.9
    hier = small_hier(demonstrations=demos, model_kwargs=dict(pretrain_steps=5, gamma=gamma))
    for segment in hier.subgoal_demonstrations[0]:
        np.testing.assert_array_equal(segment.rews[-2:], [1.0, 1.0])
    assert hier.models[0].effective_reward_scale == pytest.approx(1.0 / (1.0 + gamma))
    assert hier.models[1].effective_reward_scale == pytest.approx(1.0)
    hier.learn(4)  # the imitating phase ran and the extra data left the store: the scale stays
    assert hier.models[0].effective_reward_scale == pytest.approx(1.0 / (1.0 + gamma))
    hier.save(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier", env=make_env())
    assert loaded.models[0].effective_reward_scale == pytest.approx(1.0 / (1.0 + gamma))


def test_augmentation_keeps_the_decrease_penalty_of_the_other_subgoals_data(demos):
    hier = small_hier(demonstrations=demos, decrease_penalty={"wood": 0.5}, model_kwargs=dict(pretrain_steps=20))
    chop_segments, craft_segments = hier.subgoal_demonstrations
    # the expert's plank segment: walk back, then one CRAFT that turns a wood into the plank (+1 - 0.5)
    for segment in craft_segments:
        assert segment.acts[-1] == CRAFT
        np.testing.assert_array_equal(segment.rews, [0.0] * (len(segment) - 1) + [0.5])
    n_chop = sum(len(segment) for segment in chop_segments)
    store = hier.models[0].replay_buffer.demo
    extra = store.rewards[n_chop : store.num_transitions(), 0]
    # subgoal 0 sees the plank segments without their item reward, but with the wood they consume
    np.testing.assert_array_equal(extra, np.concatenate([[0.0] * (len(s) - 1) + [-0.5] for s in craft_segments]))
    assert np.all(store.margin_weight[n_chop : store.num_transitions(), 0] == 0.0)
    # chopping loses nothing: subgoal 1's extra data is all zeros
    store = hier.models[1].replay_buffer.demo
    n_craft = sum(len(segment) for segment in craft_segments)
    assert np.all(store.rewards[n_craft : store.num_transitions(), 0] == 0.0)


def cell(pos: int, wood: int = 0, plank: int = 0) -> Dict[str, np.ndarray]:
    return {"pos": np.eye(LENGTH, dtype=np.float32)[pos], "inventory": np.array([wood, plank], dtype=np.float32)}


def fragment(cells: List[Dict[str, np.ndarray]], acts: List[int], rews: List[float], terminated: bool) -> Episode:
    obs = {key: np.stack([c[key] for c in cells]) for key in cells[0]}
    return Episode(obs=obs, acts=np.array(acts), rews=np.array(rews, np.float32), terminated=terminated)


def shared_fragments() -> List[Episode]:
    """Two hand-made pieces of play: walking into the lava (a death), and crafting a plank out of one of two wood."""
    lava = fragment([cell(1), cell(0), cell(0)], [LEFT, LEFT], [7.0, 7.0], terminated=True)
    craft = fragment([cell(1, wood=2), cell(1, wood=1, plank=1)], [CRAFT], [1.0], terminated=False)
    return [lava, craft]


def test_shared_demonstrations_are_every_subgoals_own_with_item_reward_zero(demos):
    hier = small_hier(
        demonstrations=demos,
        shared_demonstrations=shared_fragments(),
        decrease_penalty={"wood": 0.5},
        model_kwargs=dict(pretrain_steps=20),
    )
    for i, model in enumerate(hier.models):
        store = model.replay_buffer.demo
        n_own = sum(len(segment) for segment in hier.subgoal_demonstrations[i])
        n_extra = sum(len(segment) for segment in hier.subgoal_demonstrations[1 - i])
        assert store.num_transitions() == n_own + 3 + n_extra
        shared = slice(n_own, n_own + 3)
        np.testing.assert_array_equal(store.actions[shared, 0].ravel(), [LEFT, LEFT, CRAFT])
        # the env's rewards and the plank gained are gone for both subgoals; the wood the craft consumed costs 0.5
        np.testing.assert_array_equal(store.rewards[shared, 0], [0.0, 0.0, -0.5])
        # the death stays terminal for every subgoal, the craft fragment ends as a cut
        np.testing.assert_array_equal(store.terminated[shared, 0], [False, True, False])
        np.testing.assert_array_equal(store.episode_end[shared, 0], [False, True, True])
        assert np.all(store.margin_weight[: n_own + 3, 0] == 1.0) and np.all(store.margin_weight[n_own + 3 :, 0] == 0.0)

    hier.learn(4)  # the imitating phase ends: the augmentation data goes, the shared data stays
    for i, model in enumerate(hier.models):
        store = model.replay_buffer.demo
        n_own = sum(len(segment) for segment in hier.subgoal_demonstrations[i])
        assert store.num_transitions() == n_own + 3
        np.testing.assert_array_equal(store.rewards[n_own : n_own + 3, 0], [0.0, 0.0, -0.5])
        assert np.all(store.margin_weight[: n_own + 3, 0] == 1.0)


@pytest.mark.parametrize("as_path", [False, True])
def test_save_load_keeps_the_shared_demonstrations(tmp_path, demos, as_path):
    from sb3_forger.demonstrations import save_demonstrations_npz

    shared: Any = shared_fragments()
    if as_path:
        shared = tmp_path / "fights.npz"
        save_demonstrations_npz(shared_fragments(), shared)
    hier = small_hier(demonstrations=demos, shared_demonstrations=shared, model_kwargs=dict(pretrain_steps=20))
    hier.save(tmp_path / "hier")
    # a path stays a path; in-memory data is saved in the folder
    assert ("shared_demonstrations.npz" in os.listdir(tmp_path / "hier")) is not as_path
    # a path outside the folder is read only on request (tests/test_hierarchy_io.py checks the refusal)
    loaded = HierarchicalForgER.load(tmp_path / "hier", env=make_env(), allow_external_demonstrations=as_path)
    if as_path:
        assert loaded.shared_demonstrations == str(shared)
    else:  # the fragments as given, with the env's rewards: the item-free relabelling is redone on load
        assert [list(episode.rews) for episode in loaded.shared_demonstrations] == [[7.0, 7.0], [1.0]]
    for i, model in enumerate(loaded.models):
        n_own = sum(len(segment) for segment in loaded.subgoal_demonstrations[i])
        store = model.replay_buffer.demo
        np.testing.assert_array_equal(store.actions[n_own : n_own + 3, 0].ravel(), [LEFT, LEFT, CRAFT])
        np.testing.assert_array_equal(store.terminated[n_own : n_own + 3, 0], [False, True, False])


@pytest.mark.parametrize("augmentation, pretrain_steps", [(False, 20), (True, 0)])
def test_no_extra_data_without_augmentation_or_imitating_phase(demos, augmentation, pretrain_steps):
    hier = small_hier(demonstrations=demos, augmentation=augmentation, model_kwargs=dict(pretrain_steps=pretrain_steps))
    for i, model in enumerate(hier.models):
        store = model.replay_buffer.demo
        assert store.num_transitions() == sum(len(segment) for segment in hier.subgoal_demonstrations[i])
        assert np.all(store.margin_weight[: store.num_transitions(), 0] == 1.0)


# ---------------------------------------------------------------------------------------------------------------
# Bad input: clear errors before any model is built
# ---------------------------------------------------------------------------------------------------------------


class CountingForgER(ForgERDQN):
    built = 0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        CountingForgER.built += 1
        super().__init__(*args, **kwargs)


def no_inventory_demos() -> List[Episode]:
    obs = {"pos": np.eye(LENGTH, dtype=np.float32)[[1, 2]]}
    return [Episode(obs=obs, acts=np.array([RIGHT]), rews=np.zeros(1, np.float32), terminated=False)]


BAD_INPUTS = {
    "no inventories": (dict(demonstrations=no_inventory_demos()), "has no inventories"),
    "unknown item": (dict(chain=SubgoalChain([Subgoal("stone", 1)])), "inventory lacks: \\['stone'\\]"),
    "empty chain": (dict(chain=SubgoalChain([])), "chain is empty"),
    "extract without demos": (dict(chain="extract"), "needs demonstrations"),
    "missing chain file": (dict(chain="no_such_chain.json"), "is not a file"),
    "two envs": (dict(env=DummyVecEnv([make_env, make_env])), "VecEnv with 2"),
    "no dict obs": (dict(env=gym.make("CartPole-v1")), "must be a Dict"),
    "inventory width": (dict(inventory_keys=("wood",)), "inventory_keys names 1 items"),
    "ignored item": (dict(ignore=("plank",)), "ignored items \\['plank'\\]"),
    "bad index": (dict(subgoal_kwargs={5: {}}), "not a model index"),
    "bad item": (dict(subgoal_kwargs={"stone": {}}), "neither an item of the chain"),
    "demos in kwargs": (dict(model_kwargs=dict(demonstrations=[])), "may not set 'demonstrations'"),
    "pretrain without demos": (dict(model_kwargs=dict(pretrain_steps=5)), "no demonstration segment"),
    # any ForgER learner has an imitating phase, not only ForgERDQN
    "qr-dqn pretrain without demos": (
        dict(subgoal_kwargs={1: dict(model_class=ForgERQRDQN, pretrain_steps=5)}),
        "model 1 \\(plank x 1\\) has pretrain_steps=5 but no demonstration segment",
    ),
    "not off-policy": (dict(model_class=dict), "not a Stable-Baselines3 off-policy"),
    "bad given model": (dict(subgoal_kwargs={0: {"model": "no_such_model.zip"}}), "no saved model"),
    "unknown penalised entry": (dict(decrease_penalty={"health": 0.1}), "'health', which is not an inventory entry"),
    "negative penalty": (dict(decrease_penalty={"wood": -1}), "must be a finite number >= 0"),
    "shared data without inventories": (
        dict(shared_demonstrations=no_inventory_demos()),
        "shared_demonstrations\\[0\\] has no inventories",
    ),
    "misaligned shared data": (
        dict(shared_demonstrations=[fragment([cell(1), cell(2)], [RIGHT, RIGHT], [0.0, 0.0], terminated=False)]),
        "shared_demonstrations\\[0\\].obs\\['pos'\\] has 2 entries for 2 actions",
    ),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_inputs_raise_before_any_model_is_built(case):
    overrides, match = BAD_INPUTS[case]
    kwargs: Dict[str, Any] = dict(
        env=make_env(), chain=CHAIN, model_class=CountingForgER, model_kwargs=dict(SMALL), inventory_keys=ITEMS, ignore=()
    )
    kwargs.update(overrides)
    if "model_kwargs" in overrides:
        kwargs["model_kwargs"] = {**SMALL, **overrides["model_kwargs"]}
    CountingForgER.built = 0
    with pytest.raises(ValueError, match=match):
        HierarchicalForgER(**kwargs)
    assert CountingForgER.built == 0


# ---------------------------------------------------------------------------------------------------------------
# Callbacks and logging
# ---------------------------------------------------------------------------------------------------------------


def test_callbacks_see_every_step_and_can_stop_training():
    hier = small_hier(env=make_env(10))
    recorder = Recorder()
    hier.learn(25, callback=[recorder])
    assert [step["num_timesteps"] for step in recorder.steps] == list(range(1, 26))
    assert recorder.started == recorder.ended == 1
    assert recorder.model is hier and recorder.training_env is hier.get_env()
    assert recorder.locals["total_timesteps"] == 25

    stopper = Recorder(stop_at=7)
    hier.learn(25, callback=stopper)
    assert hier.num_timesteps == 7 and len(stopper.steps) == 7


def test_logs_per_subgoal_and_hierarchy_keys(demos):
    capture = Capture()
    hier = small_hier(
        env=make_env(10),
        demonstrations=demos,
        model_kwargs=dict(pretrain_steps=10, learning_starts=0, train_freq=1, demo_ratio="linear(10)"),
    )
    hier.set_logger(Logger(folder=None, output_formats=[capture]))
    hier.learn(40, log_interval=1)
    forging = [dump for dump in capture.dumps if "hier/subgoals_reached" in dump]
    assert len(forging) == 4  # one per episode of 10 steps
    keys = set().union(*forging)
    for key in ("rollout/ep_rew_mean", "hier/active_subgoal", "hier/reached_0", "subgoal_0/train/loss"):
        assert key in keys, key
    assert any("subgoal_0/pretrain/loss" in dump for dump in capture.dumps)  # the imitating phase, by subgoal
    ratios = [dump["subgoal_0/train/demo_ratio"] for dump in forging if "subgoal_0/train/demo_ratio" in dump]
    assert ratios and all(0.0 <= ratio <= 1.0 for ratio in ratios) and ratios == sorted(ratios, reverse=True)


# ---------------------------------------------------------------------------------------------------------------
# Given models, other model classes
# ---------------------------------------------------------------------------------------------------------------


def test_given_models_and_per_subgoal_model_class(tmp_path, demos):
    pretrained = ForgERDQN("MultiInputPolicy", make_env(), **SMALL)
    pretrained.save(tmp_path / "log_policy.zip")
    hier = small_hier(
        demonstrations=demos,
        model_kwargs=dict(pretrain_steps=5),
        subgoal_kwargs={"wood": {"model": str(tmp_path / "log_policy.zip")}},
    )
    assert hier._given == [True, False]
    assert hier.models[0].replay_buffer.demo is None  # a given model is used as it is: no segments, no imitating
    hier.set_subgoal_model(1, pretrained)
    assert hier.models[1] is pretrained and pretrained.get_env() is hier._subgoal_envs[1]
    hier.learn(12)
    assert sum(model.num_timesteps for model in hier.models) > 0

    wrong = ForgERDQN("MultiInputPolicy", make_env(pos_key="cell"), **SMALL)
    with pytest.raises(ValueError):
        hier.set_subgoal_model(0, wrong)
    with pytest.raises(RuntimeError, match="cannot step"):
        hier.models[0].learn(5)

    plain = {key: value for key, value in SMALL.items() if key != "n_step"}
    mixed = HierarchicalForgER(
        make_env(),
        CHAIN,
        model_kwargs=dict(plain, learning_starts=0),
        subgoal_kwargs={1: {"model_class": DQN}},
        inventory_keys=ITEMS,
        ignore=(),
        seed=0,
    )
    assert type(mixed.models[0]) is ForgERDQN and type(mixed.models[1]) is DQN
    mixed.learn(20)


# ---------------------------------------------------------------------------------------------------------------
# Save / load
# ---------------------------------------------------------------------------------------------------------------


def counters(hier: HierarchicalForgER) -> List[Any]:
    per_model = [
        (m.num_timesteps, m._episode_num, m.num_episodes, m.pretrain_steps_done, m._n_updates, m._n_calls, m.exploration_rate)
        for m in hier.models
    ]
    return [hier.num_timesteps, hier._episode_num, list(hier.subgoals_reached_buffer), per_model]


def test_save_load_round_trip(tmp_path, demos):
    folder = tmp_path / "hier"
    pending = small_hier(demonstrations=demos, model_kwargs=dict(pretrain_steps=20))
    pending.save(folder)
    assert sorted(os.listdir(folder)) == [
        "chain.json",
        "demonstrations.npz",
        "hierarchy.json",
        "subgoal_0.zip",
        "subgoal_1.zip",
    ]
    # saved before the imitating phase: the loaded hierarchy still holds the augmentation data for it
    reloaded = HierarchicalForgER.load(folder, env=make_env())
    assert reloaded._demo_has_extra == [True, True]
    assert reloaded.chain == CHAIN

    hier = small_hier(env=make_env(10), demonstrations=demos, model_kwargs=dict(pretrain_steps=20, learning_starts=5))
    hier.learn(30)
    hier.save(folder)  # replaces the earlier save
    assert sorted(os.listdir(tmp_path)) == ["hier"]  # no temporary or backup folder left behind
    loaded = HierarchicalForgER.load(folder, env=make_env(10))
    assert counters(loaded) == counters(hier)
    assert loaded._demo_has_extra == [False, False]
    assert [m.replay_buffer.demo.num_transitions() for m in loaded.models] == [
        m.replay_buffer.demo.num_transitions() for m in hier.models
    ]

    observations = {key: np.concatenate([ep.obs[key] for ep in demos]) for key in demos[0].obs}
    expected, state = hier.predict(observations, deterministic=True)
    actual, loaded_state = loaded.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actual, expected)
    np.testing.assert_array_equal(loaded_state[0], state[0])

    loaded.learn(10, reset_num_timesteps=False)
    assert loaded.num_timesteps == hier.num_timesteps + 10
    assert [m.pretrain_steps_done for m in loaded.models] == [20, 20]  # the imitating phase ran once

    no_env = HierarchicalForgER.load(folder)
    np.testing.assert_array_equal(no_env.predict(observations, deterministic=True)[0], expected)
    with pytest.raises(ValueError, match="no environment"):
        no_env.learn(5)


def test_save_load_keeps_the_decrease_penalty(tmp_path, demos):
    hier = small_hier(demonstrations=demos, decrease_penalty={"wood": 0.5}, model_kwargs=dict(pretrain_steps=20))
    hier.save(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier", env=make_env())
    assert loaded.decrease_penalty == {"wood": 0.5}
    # the reloaded demonstrations are sliced with it again, and the augmentation data keeps it
    for before, after in zip(hier.subgoal_demonstrations, loaded.subgoal_demonstrations):
        np.testing.assert_array_equal(np.concatenate([s.rews for s in after]), np.concatenate([s.rews for s in before]))
    assert min(np.concatenate([s.rews for s in loaded._extra_demonstrations(0)])) == -0.5


# ---------------------------------------------------------------------------------------------------------------
# End to end
# ---------------------------------------------------------------------------------------------------------------


def chain_success_rate(policy: Any, episodes: int, seed: int) -> float:
    env = make_env(20, random_start=True)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    successes = 0
    for _ in range(episodes):
        obs, _ = env.reset()
        state, start = None, True
        for _ in range(20):
            action, state = policy(obs, state, start)
            start = False
            obs, _, terminated, truncated, _ = env.step(action)
            if obs["inventory"][1] >= 1:
                successes += 1
                break
            if terminated or truncated:
                break
    return successes / episodes


def test_learns_the_chain_from_demonstrations(demos):
    hier = HierarchicalForgER(
        make_env(20, random_start=True),
        "extract",
        demonstrations=demos,
        model_kwargs=dict(SMALL, pretrain_steps=300, learning_starts=100, demo_ratio="linear(20)", n_step=3),
        inventory_keys=ITEMS,
        ignore=(),
        seed=0,
    )
    assert hier.chain == CHAIN  # extracted: wood x 2, then plank x 1
    hier.learn(200)
    greedy = chain_success_rate(lambda o, s, start: hier.predict(o, s, np.array([start]), deterministic=True), 10, seed=1)
    random = chain_success_rate(lambda o, s, start: (np.random.randint(5), None), 50, seed=1)
    assert greedy >= 0.9 and random <= 0.1, (greedy, random)


def test_crafter_smoke():
    pytest.importorskip("crafter")
    env = gym.make("sb3_forger/CrafterObtainDiamond-v0")
    hier = HierarchicalForgER(
        env,
        SubgoalChain([Subgoal("wood", 1), Subgoal("sapling", 1)]),
        model_kwargs=dict(
            buffer_size=64, learning_starts=8, batch_size=4, n_step=2, train_freq=8, policy_kwargs=dict(net_arch=[8])
        ),
        seed=0,
    )
    assert hier.models[0].observation_space["pov"].shape == (3, 64, 64)  # channel-first, as SB3 transposes it
    hier.learn(24)
    assert hier.models[0].num_timesteps > 0 and hier.num_timesteps == 24
    obs, _ = gym.make("sb3_forger/CrafterObtainDiamond-v0").reset(seed=0)  # raw, channel-last observation
    action, state = hier.predict(obs)
    assert 0 <= int(action) < 17 and state[0].shape == (1, 16)


def test_inventory_keys_default_to_what_the_env_declares():
    # without inventory_keys the env must declare its items; Corridor does not
    with pytest.raises(ValueError, match="inventory_keys=None and the env declares no `inventory_keys`"):
        HierarchicalForgER(make_env(), CHAIN)

    class DeclaringCorridor(Corridor):
        inventory_keys = ITEMS
        non_subgoal_items = frozenset({"plank"})

    declared = HierarchicalForgER(TimeLimit(DeclaringCorridor(), 30), SubgoalChain([Subgoal("wood", 2)]))
    assert (declared.inventory_keys, declared.ignore) == (list(ITEMS), ["plank"])
    # an explicit argument wins over the declaration
    explicit = HierarchicalForgER(TimeLimit(DeclaringCorridor(), 30), CHAIN, inventory_keys=ITEMS, ignore=())
    assert explicit.ignore == []


def test_crafter_env_declares_its_items_and_vitals():
    from sb3_forger.envs.crafter import INVENTORY_KEYS, CrafterEnv
    from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS, CRAFTER_VITALS

    assert CrafterEnv.inventory_keys == CRAFTER_ITEMS == INVENTORY_KEYS
    assert CrafterEnv.non_subgoal_items == CRAFTER_VITALS == {"health", "food", "drink", "energy"}


# ---------------------------------------------------------------------------------------------------------------
# Action restriction
# ---------------------------------------------------------------------------------------------------------------

RESTRICTED_CHAIN = SubgoalChain([Subgoal("wood", 2), Subgoal("plank", 1, actions=(CRAFT,))], action_names={CRAFT: "craft"})


def test_chain_gives_each_model_the_actions_the_env_executes():
    chain = SubgoalChain(
        [Subgoal("wood", 2), Subgoal("plank", 1, actions=(CRAFT,))],
        action_names={CRAFT: "craft", LEFT: "place"},
        survival=[SurvivalOption("wood", below=1, actions=(LEFT,), name="keep")],
    )
    # worked by hand: each model keeps its own listed actions; the chain's other named actions become NOOP (4)
    np.testing.assert_array_equal(chain.executed_actions(0, 5, NOOP), [NOOP, RIGHT, CHOP, NOOP, NOOP])
    np.testing.assert_array_equal(chain.executed_actions(1, 5, NOOP), [NOOP, RIGHT, CHOP, CRAFT, NOOP])
    np.testing.assert_array_equal(chain.executed_actions(2, 5, NOOP), [LEFT, RIGHT, CHOP, NOOP, NOOP])
    with pytest.raises(ValueError, match="model index 3"):
        chain.executed_actions(3, 5, NOOP)


@pytest.mark.parametrize("restrict", [False, True])
def test_restricted_actions_are_executed_as_noop_and_stored_as_chosen(restrict, tmp_path):
    hier = small_hier(chain=RESTRICTED_CHAIN, restrict_actions=restrict, noop_action=NOOP)
    walk = [RIGHT] * (LENGTH - 2)
    back = [LEFT] * (LENGTH - 2)
    # one wood, back to the table and CRAFT while the wood subgoal (which lists no action) is in control
    actions = walk + [CHOP] + back + [CRAFT]
    script(hier, actions)
    recorder = Recorder()
    hier.learn(len(actions), callback=recorder)
    inventory = recorder.steps[-1]["new_obs"]["inventory"][0]
    # restricted: the CRAFT did nothing (no plank, the wood kept); unrestricted: it turned the wood into a plank
    np.testing.assert_array_equal(inventory, [1, 0] if restrict else [0, 1])
    assert all(step["active"] == 0 for step in recorder.steps)  # the plank subgoal never got control
    # the wood model's buffer holds the action it chose either way
    np.testing.assert_array_equal(agent_arrays(hier.models[0])["actions"], actions)
    # predict() restricts the same way; the setting survives save/load
    at_table = {"pos": np.eye(LENGTH, dtype=np.float32)[1], "inventory": np.array([1.0, 0.0], dtype=np.float32)}
    hier.models[0].predict = lambda obs, deterministic=False: (np.full(len(obs["pos"]), CRAFT), None)
    action, _ = hier.predict(at_table, deterministic=True)
    assert int(action) == (NOOP if restrict else CRAFT)
    hier.save(tmp_path / "hier")
    loaded = HierarchicalForgER.load(tmp_path / "hier")
    assert loaded.restrict_actions is restrict and loaded.noop_action == NOOP
    loaded.models[0].predict = hier.models[0].predict
    assert int(loaded.predict(at_table, deterministic=True)[0]) == (NOOP if restrict else CRAFT)
    loaded.set_action_restriction(not restrict, noop_action=NOOP)  # switched on a loaded hierarchy
    assert int(loaded.predict(at_table, deterministic=True)[0]) == (CRAFT if restrict else NOOP)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(chain=CHAIN), "names no craft or place actions"),
        (dict(noop_action=CRAFT), "noop_action=3 is one of the chain's craft/place actions"),
        (dict(noop_action=7), "noop_action=7 is invalid"),
        (dict(restrict_actions="yes"), "restrict_actions='yes' must be True or False"),
    ],
)
def test_bad_restriction_settings_raise_before_any_model_is_built(overrides, match):
    kwargs: Dict[str, Any] = dict(chain=RESTRICTED_CHAIN, restrict_actions=True, model_class=CountingForgER)
    kwargs.update(overrides)
    built = CountingForgER.built
    with pytest.raises(ValueError, match=match):
        small_hier(**kwargs)
    assert CountingForgER.built == built
