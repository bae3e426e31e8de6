"""sb3_forger.hierarchy.sb3_adapter: each method against values computed here, and against SB3's own learn()."""

import ast
import pathlib
from typing import Any, Dict, List, Optional

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import DQN, TD3
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecTransposeImage

import sb3_forger.hierarchy.hierarchical_forger as hierarchical_forger_module
from sb3_forger import ForgERDQN
from sb3_forger.demonstrations import Episode
from sb3_forger.hierarchy.sb3_adapter import (
    SB3OffPolicyAdapter,
    SubgoalLogger,
    SubgoalVecEnv,
    episode_end_info,
    wrap_env,
)

N_CELLS = 4
MAX_STEPS = 6
LEFT, RIGHT, STAY = range(3)


class Line(gym.Env):
    """
    Cells 0..N_CELLS-1, start at 1; reaching the last cell terminates with reward 1, stepping left of cell 0 terminates
    with reward -1. Box actions: > 5 is right, else left.
    """

    def __init__(self, continuous: bool = False) -> None:
        self.continuous = continuous
        self.observation_space = spaces.Box(0.0, 1.0, (N_CELLS,), np.float32)
        self.action_space: spaces.Space = spaces.Box(0.0, 10.0, (1,), np.float32) if continuous else spaces.Discrete(3)
        self.pos = 0

    def reset(self, *, seed: Any = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.pos = 1
        return cell(self.pos), {}

    def step(self, action: Any) -> Any:
        if self.continuous:
            move = 1 if float(np.asarray(action).ravel()[0]) > 5 else -1
        else:
            move = {LEFT: -1, RIGHT: 1, STAY: 0}[int(action)]
        if self.pos + move < 0:
            return cell(self.pos), -1.0, True, False, {}
        self.pos = min(self.pos + move, N_CELLS - 1)
        terminated = self.pos == N_CELLS - 1
        return cell(self.pos), float(terminated), terminated, False, {}

    def describe(self, prefix: str) -> str:
        return f"{prefix}{self.pos}"


def cell(pos: int) -> np.ndarray:
    return np.eye(N_CELLS, dtype=np.float32)[pos]


def batched(pos: int) -> np.ndarray:
    return cell(pos)[None]


def make_env(continuous: bool = False) -> gym.Env:
    return TimeLimit(Line(continuous), MAX_STEPS)


SMALL: Dict[str, Any] = dict(
    buffer_size=100,
    learning_starts=0,
    batch_size=4,
    train_freq=1,
    gradient_steps=1,
    policy_kwargs=dict(net_arch=[8]),
    seed=0,
)


class Driven:
    """A real (wrapped) env and one model built on a SubgoalVecEnv whose reset returns ``self.obs``."""

    def __init__(self, model_class: Any = DQN, continuous: bool = False, with_real_env: bool = True, **kwargs: Any) -> None:
        self.real: Optional[VecEnv] = wrap_env(make_env(continuous), 0) if with_real_env else None
        space_env = self.real if self.real is not None else wrap_env(make_env(continuous), 0)
        self.obs: Optional[np.ndarray] = None
        self.sub_env = SubgoalVecEnv(
            0, space_env.observation_space, space_env.action_space, current_obs=lambda: self.obs, real_env=lambda: self.real
        )
        self.model = model_class("MlpPolicy", self.sub_env, **{**SMALL, **kwargs})
        self.adapter = SB3OffPolicyAdapter(self.model)

    def start(self, obs: np.ndarray, total_timesteps: int = 100, **kwargs: Any) -> None:
        self.obs = obs
        options = {**dict(reset_num_timesteps=True, tb_log_name="run", progress_bar=False, progress_remaining=1.0), **kwargs}
        self.adapter.start_learning(total_timesteps, **options)


class Capture(KVWriter):
    def __init__(self) -> None:
        self.dumps: List[Dict[str, Any]] = []

    def write(self, key_values: Dict[str, Any], key_excluded: Dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))


# ---------------------------------------------------------------------------------------------------------------
# The hierarchy's own module touches no private member of anything but itself
# ---------------------------------------------------------------------------------------------------------------


def test_the_hierarchy_uses_no_private_member_of_another_object():
    source = pathlib.Path(hierarchical_forger_module.__file__).read_text(encoding="utf-8")
    private = [
        (node.lineno, ast.unparse(node))
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.Attribute)
        and node.attr.startswith("_")
        and not node.attr.startswith("__")
        and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
    ]
    assert private == []


# ---------------------------------------------------------------------------------------------------------------
# wrap_env, SubgoalVecEnv, SubgoalLogger, episode_end_info
# ---------------------------------------------------------------------------------------------------------------


def test_wrap_env_wraps_as_a_model_does():
    venv = wrap_env(make_env(), 0)
    assert isinstance(venv, DummyVecEnv) and venv.num_envs == 1
    assert venv.env_is_wrapped(Monitor) == [True]
    assert wrap_env(venv, 0) is venv  # a VecEnv is kept as it is
    assert isinstance(wrap_env("CartPole-v1", 0), DummyVecEnv)  # made from its id
    # channel-last images are transposed, as the models see them
    image = make_env()
    image.observation_space = spaces.Box(0, 255, (16, 16, 3), np.uint8)
    transposed = wrap_env(image, 0)
    assert isinstance(transposed, VecTransposeImage) and transposed.observation_space.shape == (3, 16, 16)


@pytest.mark.filterwarnings("ignore:.*to get variables from other wrappers")  # gymnasium 0.29 forwarding attributes
def test_subgoal_vec_env_resets_to_the_callers_observation_and_never_steps():
    real = wrap_env(make_env(), 0)
    current: Dict[str, Any] = {"obs": None}
    env = SubgoalVecEnv(3, real.observation_space, real.action_space, lambda: current["obs"], lambda: real)
    assert env.num_envs == 1 and env.observation_space == real.observation_space and env.action_space == real.action_space
    with pytest.raises(RuntimeError, match="subgoal 3's environment has no current observation"):
        env.reset()
    current["obs"] = batched(2)
    obs = env.reset()
    np.testing.assert_array_equal(obs, batched(2))
    assert obs is not current["obs"]  # a copy: SB3 keeps what reset returns
    with pytest.raises(RuntimeError, match="subgoal 3's model cannot step"):
        env.step(np.array([RIGHT]))
    assert env.seed(5) == [None]
    env.close()  # the real environment stays open
    np.testing.assert_array_equal(real.reset(), batched(1))
    # attribute queries go to the real environment
    assert env.get_attr("continuous") == [False]
    env.set_attr("custom_flag", 7)
    assert real.get_attr("custom_flag") == [7]
    assert env.env_method("describe", "at ") == ["at 1"]
    assert env.env_is_wrapped(Monitor) == [True]

    alone = SubgoalVecEnv(1, real.observation_space, real.action_space, lambda: None, lambda: None)
    assert alone.get_attr("render_mode") == [None] and alone.env_is_wrapped(Monitor) == [False]
    alone.set_attr("custom_flag", 1)  # nowhere to set it: ignored
    with pytest.raises(AttributeError, match="no real environment"):
        alone.get_attr("continuous")
    with pytest.raises(AttributeError, match="no real environment"):
        alone.env_method("reset")


def test_subgoal_logger_prefixes_every_key_into_the_parent():
    capture = Capture()
    parent = Logger(folder=None, output_formats=[capture])
    parent.set_level(10)  # not the default, so that the child's level is seen to be the parent's
    child = SubgoalLogger(parent, "subgoal_1/")
    assert child.level == 10 and child.get_dir() == parent.get_dir()
    child.record("train/loss", 0.5)
    child.record_mean("train/q", 1.0)
    child.record_mean("train/q", 3.0)
    parent.record("hier/own", 1)
    child.dump(step=3)
    child.close()  # the parent stays usable
    parent.record("hier/own", 2)
    parent.dump()
    assert capture.dumps == [{"subgoal_1/train/loss": 0.5, "subgoal_1/train/q": 2.0, "hier/own": 1}, {"hier/own": 2}]


def test_episode_end_info_has_the_keys_sb3_reads():
    final = cell(3)
    info = episode_end_info(final, truncated=True, success=False, episode_return=2.5, episode_length=4, elapsed=1.23456789)
    assert info == {
        "terminal_observation": final,
        "TimeLimit.truncated": True,
        "is_success": False,
        "episode": {"r": 2.5, "l": 4, "t": 1.234568},
    }
    assert info["terminal_observation"] is final
    assert episode_end_info(final, np.bool_(False), np.bool_(True), 0.0, 1, 0.0)["is_success"] is True


# ---------------------------------------------------------------------------------------------------------------
# start_learning, begin_sub_episode
# ---------------------------------------------------------------------------------------------------------------


def test_start_learning_sets_the_counters_the_way_the_hierarchy_expects():
    capture = Capture()
    driven = Driven(train_freq=4)
    driven.adapter.log_to(Logger(folder=None, output_formats=[capture]), "subgoal_0/")
    model, adapter = driven.model, driven.adapter
    model.num_timesteps, model._episode_num = 7, 3
    driven.start(batched(1), total_timesteps=50, progress_remaining=0.25)
    assert model.num_timesteps == 0 and model._episode_num == 0
    assert (model._total_timesteps, model._num_timesteps_at_start) == (50, 0)
    assert len(model.ep_info_buffer) == 0 and len(model.ep_success_buffer) == 0
    # its environment was reset: to a copy of the caller's current observation
    np.testing.assert_array_equal(model._last_obs, batched(1))
    assert model._last_obs is not driven.obs
    assert model._current_progress_remaining == 0.25
    assert model.policy.training is False
    # its logger writes into the caller's, prefixed
    model.logger.record("train/x", 1.0)
    model.logger.dump()
    assert capture.dumps == [{"subgoal_0/train/x": 1.0}]

    # one step stored, then a learn(reset_num_timesteps=False): the counts go on
    action, buffer_action = adapter.choose_action(batched(1))
    adapter.store_transition(buffer_action, batched(2), 0.0, False, {}, 0.2)
    adapter.record_episode_info({"episode": {"r": 1.0, "l": 1, "t": 0.0}}, False)
    kept = model._last_obs
    driven.start(batched(0), total_timesteps=50, reset_num_timesteps=False, progress_remaining=0.5)
    assert model.num_timesteps == 1 and (model._total_timesteps, model._num_timesteps_at_start) == (51, 1)
    assert len(model.ep_info_buffer) == 1
    assert model._last_obs is kept  # not reset: the running episode goes on
    # the steps collected towards train_freq are the adapter's, across learn() calls
    assert (adapter.rollout_steps, adapter.rollout_episodes) == (1, 0)

    driven.start(batched(0), total_timesteps=50, reset_num_timesteps=True)
    assert model.num_timesteps == 0 and len(model.ep_info_buffer) == 0
    np.testing.assert_array_equal(model._last_obs, batched(0))
    assert adapter.rollout_steps == 1


def line_demonstrations() -> List[Episode]:
    obs = np.stack([cell(pos) for pos in range(N_CELLS)])
    return [Episode(obs=obs, acts=np.full(N_CELLS - 1, RIGHT), rews=np.array([0, 0, 1], np.float32), terminated=True)]


def test_start_learning_runs_forgers_imitating_phase_once():
    driven = Driven(ForgERDQN, demonstrations=line_demonstrations(), pretrain_steps=5, n_step=2)
    assert driven.model.pretrain_steps_done == 0
    driven.start(batched(0))
    assert driven.model.pretrain_steps_done == 5 and driven.model.policy.training is False
    driven.start(batched(0))
    assert driven.model.pretrain_steps_done == 5


def test_begin_sub_episode_sets_where_the_next_transition_starts():
    driven = Driven()
    driven.start(batched(0))
    obs = batched(2)
    driven.adapter.begin_sub_episode(obs)
    model = driven.model
    assert model._last_obs is obs and model._last_original_obs is obs
    np.testing.assert_array_equal(model._last_episode_starts, [True])
    driven.adapter.store_transition(np.array([RIGHT]), batched(3), 1.0, False, {}, 1.0)
    np.testing.assert_array_equal(model.replay_buffer.observations[0], batched(2))


# ---------------------------------------------------------------------------------------------------------------
# choose_action
# ---------------------------------------------------------------------------------------------------------------


def test_choose_action_is_greedy_at_exploration_rate_zero():
    driven = Driven(learning_starts=0)
    driven.start(batched(0))
    model, adapter = driven.model, driven.adapter
    model.exploration_rate = 0.0
    for pos in range(N_CELLS):
        obs = batched(pos)
        action, buffer_action = adapter.choose_action(obs)
        np.testing.assert_array_equal(action, model.predict(obs, deterministic=True)[0])
        np.testing.assert_array_equal(buffer_action, action)
        assert action.shape == (1,)
        assert model._last_obs is obs  # the next stored transition starts at obs

    model.exploration_rate = 1.0  # all random: the greedy action cannot be all there is
    greedy = model.predict(batched(0), deterministic=True)[0][0]
    actions = [int(adapter.choose_action(batched(0))[0][0]) for _ in range(60)]
    assert set(actions) == {LEFT, RIGHT, STAY} and actions.count(greedy) < 60


def test_choose_action_samples_uniformly_during_the_warm_up():
    driven = Driven(learning_starts=3)
    driven.start(batched(0))
    model, adapter = driven.model, driven.adapter
    model.action_space.seed(11)
    expected = [int(model.action_space.sample()) for _ in range(3)]
    model.action_space.seed(11)
    chosen = []
    for _ in range(3):
        action, buffer_action = adapter.choose_action(batched(0))
        chosen.append(int(action[0]))
        adapter.store_transition(buffer_action, batched(0), 0.0, False, {}, 1.0)
    assert chosen == expected and len(set(expected)) > 1
    assert model.num_timesteps == 3  # warm-up over: from now on the policy's action, greedy at exploration rate 0
    model.exploration_rate = 0.0
    greedy = model.predict(batched(0), deterministic=True)[0]
    for _ in range(5):
        np.testing.assert_array_equal(adapter.choose_action(batched(0))[0], greedy)


def test_choose_action_scales_box_actions_for_the_buffer():
    driven = Driven(TD3, continuous=True, learning_starts=5, train_freq=1)
    driven.start(batched(0))
    low, high = 0.0, 10.0
    for learning_starts in (5, 0):  # warm-up (random), then the actor's action
        driven.model.learning_starts = learning_starts
        action, buffer_action = driven.adapter.choose_action(batched(1))
        assert action.shape == buffer_action.shape == (1, 1)
        assert low <= float(action[0, 0]) <= high and -1.0 <= float(buffer_action[0, 0]) <= 1.0
        np.testing.assert_allclose(buffer_action, 2.0 * (action - low) / (high - low) - 1.0, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(action, driven.model.predict(batched(1), deterministic=True)[0], rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------------------------------------------------------
# store_transition, record_episode_info
# ---------------------------------------------------------------------------------------------------------------


def test_store_transition_writes_exactly_the_given_transition():
    driven = Driven(exploration_fraction=0.5, exploration_initial_eps=1.0, exploration_final_eps=0.1)
    driven.start(batched(0))
    model, adapter, buffer = driven.model, driven.adapter, driven.model.replay_buffer
    assert buffer.handle_timeout_termination

    adapter.begin_sub_episode(batched(0))
    adapter.store_transition(np.array([RIGHT]), batched(1), 0.5, False, {}, 0.9)
    assert buffer.pos == 1 and model.num_timesteps == 1
    np.testing.assert_array_equal(buffer.observations[0], batched(0))
    np.testing.assert_array_equal(buffer.next_observations[0], batched(1))
    assert (buffer.actions[0, 0, 0], buffer.rewards[0, 0], buffer.dones[0, 0], buffer.timeouts[0, 0]) == (RIGHT, 0.5, 0, 0)
    np.testing.assert_array_equal(model._last_obs, batched(1))
    # _on_step ran with the given progress: linear from 1.0 to 0.1 over the first half, 10% of the way
    assert model._current_progress_remaining == 0.9 and model._n_calls == 1
    assert model.exploration_rate == pytest.approx(1.0 + (0.1 - 1.0) * (1.0 - 0.9) / 0.5)
    assert (model._episode_num, adapter.rollout_steps, adapter.rollout_episodes) == (0, 1, 0)
    assert len(model.ep_info_buffer) == 0

    # a time limit: the next observation stored is the final one, not the reset one; done, and a timeout
    truncated = episode_end_info(cell(2), truncated=True, success=False, episode_return=0.5, episode_length=2, elapsed=0.1)
    adapter.store_transition(np.array([RIGHT]), batched(0), 0.0, True, truncated, 0.8)
    np.testing.assert_array_equal(buffer.observations[1], batched(1))
    np.testing.assert_array_equal(buffer.next_observations[1], batched(2))
    assert (buffer.dones[1, 0], buffer.timeouts[1, 0]) == (1, 1)
    assert (model.num_timesteps, model._episode_num, adapter.rollout_steps, adapter.rollout_episodes) == (2, 1, 2, 1)
    assert list(model.ep_info_buffer) == [{"r": 0.5, "l": 2, "t": 0.1}] and list(model.ep_success_buffer) == [False]
    np.testing.assert_array_equal(model._last_obs, batched(0))  # the next episode starts at the reset observation

    # a true terminal: done, no timeout
    reached = episode_end_info(cell(3), truncated=False, success=True, episode_return=1.0, episode_length=1, elapsed=0.2)
    adapter.store_transition(np.array([STAY]), batched(0), 1.0, True, reached, 0.7)
    np.testing.assert_array_equal(buffer.observations[2], batched(0))
    np.testing.assert_array_equal(buffer.next_observations[2], batched(3))
    assert (buffer.actions[2, 0, 0], buffer.rewards[2, 0], buffer.dones[2, 0], buffer.timeouts[2, 0]) == (STAY, 1.0, 1, 0)
    assert list(model.ep_success_buffer) == [False, True] and model._episode_num == 2 and model._n_calls == 3
    # SB3's sampling bootstraps from the truncated step only
    samples = buffer._get_samples(np.array([1, 2]))
    assert samples.dones.flatten().tolist() == [0.0, 1.0]


def test_store_transition_sets_forgers_flags_and_episode_count():
    driven = Driven(ForgERDQN, n_step=2, gamma=0.9, exploration_decay=0.5, exploration_initial_eps=0.8)
    driven.start(batched(0))
    model, adapter = driven.model, driven.adapter
    adapter.begin_sub_episode(batched(0))
    adapter.store_transition(np.array([RIGHT]), batched(1), 0.0, False, {}, 1.0)
    truncated = episode_end_info(cell(2), truncated=True, success=False, episode_return=0.0, episode_length=2, elapsed=0.0)
    adapter.store_transition(np.array([RIGHT]), batched(0), 0.0, True, truncated, 1.0)
    assert adapter.episodes == model.num_episodes == 1
    # ForgER's per-episode decay (in _on_step) sees an episode once it is counted, after the step that ends it
    assert model.exploration_rate == pytest.approx(0.8)
    reached = episode_end_info(cell(3), truncated=False, success=True, episode_return=1.0, episode_length=1, elapsed=0.0)
    adapter.store_transition(np.array([STAY]), batched(0), 1.0, True, reached, 1.0)
    assert model.exploration_rate == pytest.approx(0.8 * 0.5)
    store = model.replay_buffer.agent
    assert store.pos == 3 and adapter.episodes == 2
    assert store.actions[:3, 0].tolist() == [RIGHT, RIGHT, STAY] and store.rewards[:3, 0].tolist() == [0.0, 0.0, 1.0]
    assert store.terminated[:3, 0].tolist() == [False, False, True]
    assert store.episode_end[:3, 0].tolist() == [False, True, True]
    batch = store.gather(np.array([1, 2]), np.array([0, 0]))
    # the stored next observations are the final ones; a truncation bootstraps (gamma), a terminal does not
    np.testing.assert_array_equal(batch.observations["obs"][1], np.stack([cell(2), cell(3)]))
    np.testing.assert_allclose(batch.discounts, [0.9, 0.0])


def test_record_episode_info_fills_the_models_statistics():
    driven = Driven()
    driven.start(batched(0))
    model, adapter = driven.model, driven.adapter
    adapter.record_episode_info({}, False)
    adapter.record_episode_info({"is_success": True}, False)  # a success counts at an episode end only
    assert len(model.ep_info_buffer) == 0 and len(model.ep_success_buffer) == 0
    adapter.record_episode_info({"episode": {"r": 3.0, "l": 4, "t": 0.0}, "is_success": True}, True)
    assert list(model.ep_info_buffer) == [{"r": 3.0, "l": 4, "t": 0.0}] and list(model.ep_success_buffer) == [True]
    assert model.num_timesteps == 0 and model.replay_buffer.pos == 0  # statistics only


def test_episodes_is_forgers_count_over_learn_calls_else_sb3s():
    for model_class, kwargs in ((DQN, {}), (ForgERDQN, dict(n_step=2))):
        driven = Driven(model_class, **kwargs)
        driven.start(batched(0))
        end = episode_end_info(cell(1), truncated=True, success=False, episode_return=0.0, episode_length=1, elapsed=0.0)
        driven.adapter.store_transition(np.array([RIGHT]), batched(0), 0.0, True, end, 1.0)
        assert driven.adapter.episodes == 1
        driven.start(batched(0), reset_num_timesteps=True)
        # SB3 restarts _episode_num at every learn(reset_num_timesteps=True); ForgER keeps counting
        assert driven.adapter.episodes == (1 if model_class is ForgERDQN else 0)


# ---------------------------------------------------------------------------------------------------------------
# train_if_due
# ---------------------------------------------------------------------------------------------------------------


TRAIN_CASES = {
    # kwargs, episode end after each step, the gradient steps expected after each step (0: no training)
    "every 3 steps": (dict(train_freq=3, gradient_steps=2), [False] * 7, [0, 0, 2, 0, 0, 2, 0]),
    "after learning_starts": (dict(train_freq=2, learning_starts=4), [False] * 8, [0, 0, 0, 0, 0, 1, 0, 1]),
    "every 2 episodes, as many as collected": (
        dict(train_freq=(2, "episode"), gradient_steps=-1),
        [False, False, True, False, True, True, False, True],
        [0, 0, 0, 0, 5, 0, 0, 3],
    ),
    "gradient_steps 0": (dict(train_freq=1, gradient_steps=0), [False] * 3, [0, 0, 0]),
}


@pytest.mark.parametrize("case", list(TRAIN_CASES))
def test_train_if_due_trains_exactly_when_train_freq_says(case):
    kwargs, ends, expected = TRAIN_CASES[case]
    driven = Driven(**kwargs)
    driven.start(batched(0))
    model, adapter = driven.model, driven.adapter
    calls: List[Dict[str, int]] = []
    train = model.train

    def recording_train(gradient_steps: int, batch_size: int = 100) -> None:
        calls.append(dict(gradient_steps=gradient_steps, batch_size=batch_size))
        assert model.policy.training is False  # the adapter does not leave it in training mode between steps
        train(gradient_steps=gradient_steps, batch_size=batch_size)
        assert model.policy.training is True

    model.train = recording_train  # type: ignore[method-assign]
    steps_per_train = []
    for end in ends:
        info = episode_end_info(cell(1), False, False, 0.0, 1, 0.0) if end else {}
        adapter.store_transition(np.array([STAY]), batched(0), 0.0, end, info, 1.0)
        before = len(calls)
        trained = adapter.train_if_due()
        assert trained == (len(calls) > before)
        steps_per_train.append(calls[-1]["gradient_steps"] if trained else 0)
        assert model.policy.training is False
    assert steps_per_train == expected
    assert all(call["batch_size"] == SMALL["batch_size"] for call in calls)
    assert model._n_updates == sum(expected)


def test_train_if_due_restarts_the_count_when_due_even_without_training():
    driven = Driven(train_freq=2, learning_starts=10)
    driven.start(batched(0))
    adapter = driven.adapter
    for _ in range(2):
        adapter.store_transition(np.array([STAY]), batched(0), 0.0, False, {}, 1.0)
    assert adapter.rollout_steps == 2
    assert adapter.train_if_due() is False and adapter.rollout_steps == 0  # due, but still within learning_starts
    adapter.store_transition(np.array([STAY]), batched(0), 0.0, False, {}, 1.0)
    assert adapter.train_if_due() is False and adapter.rollout_steps == 1  # not due


# ---------------------------------------------------------------------------------------------------------------
# Together: the adapter replays SB3's own learn()
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [dict(train_freq=4, learning_starts=8), dict(train_freq=(1, "episode"), gradient_steps=-1, learning_starts=5)],
    ids=["steps", "episodes"],
)
def test_driving_a_model_step_by_step_matches_its_own_learn(kwargs):
    settings = dict(exploration_fraction=1.0, target_update_interval=7, **kwargs)
    total = 60
    own = DQN("MlpPolicy", make_env(), **{**SMALL, **settings})
    own.learn(total)

    # the same model (same seed) driven through the adapter on another copy of the env: SB3's collect_rollouts
    # order, with the progress computed from the model's own steps as SB3 does
    driven = Driven(**settings)
    assert driven.real is not None
    obs = driven.real.reset()
    driven.start(obs, total_timesteps=total)
    model, adapter = driven.model, driven.adapter
    while model.num_timesteps < own.num_timesteps:
        action, buffer_action = adapter.choose_action(obs)
        obs, rewards, dones, infos = driven.real.step(action)
        progress = 1.0 - (model.num_timesteps + 1) / total
        adapter.store_transition(buffer_action, obs, float(rewards[0]), bool(dones[0]), infos[0], progress)
        adapter.train_if_due()

    assert model.num_timesteps == own.num_timesteps
    assert (model._episode_num, model._n_updates, model._n_calls) == (own._episode_num, own._n_updates, own._n_calls)
    assert model._n_updates > 0 and own._episode_num > 2
    assert model.exploration_rate == own.exploration_rate
    ends = own.replay_buffer.dones[: own.replay_buffer.pos, 0]
    assert 0 < own.replay_buffer.timeouts[: own.replay_buffer.pos, 0].sum() < ends.sum()  # both kinds of ends
    n = own.replay_buffer.pos
    assert model.replay_buffer.pos == n
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(model.replay_buffer, name)[:n], getattr(own.replay_buffer, name)[:n], name)
    assert [(e["r"], e["l"]) for e in model.ep_info_buffer] == [(e["r"], e["l"]) for e in own.ep_info_buffer]
    for mine, theirs in zip(model.policy.state_dict().values(), own.policy.state_dict().values()):
        np.testing.assert_array_equal(mine.cpu().numpy(), theirs.cpu().numpy())
