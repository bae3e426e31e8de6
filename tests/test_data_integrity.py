"""What reaches ForgERDQN's buffers and weights: transitions across learn() calls, non-finite values, bad arguments,
replay buffers saved by another model."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_forger import ForgERDQN
from sb3_forger.demonstrations import Episode
from sb3_forger.forger.transition_store import DivergenceError


class CountingEnv(gym.Env):
    """Observation t / 30 at step t; truncated at t = 30; reward t. Every transition is known in advance."""

    observation_space = spaces.Box(0.0, 2.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, bad_step=None, bad_value=np.nan, bad_field="reward"):
        self.t = 0
        self.bad_step, self.bad_value, self.bad_field = bad_step, bad_value, bad_field
        self.steps = 0

    def _obs(self):
        return np.array([self.t / 30], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.steps += 1
        reward = float(self.t)
        obs = self._obs()
        if self.steps == self.bad_step:
            if self.bad_field == "reward":
                reward = self.bad_value
            else:
                obs = np.array([self.bad_value], np.float32)
        return obs, reward, False, self.t >= 30, {}


def stored_transitions(model):
    """(obs, next obs, n-step bootstrap obs) of every stored agent transition, read back through the buffer."""
    store = model.replay_buffer.agent
    slots = np.arange(store.num_transitions())
    batch = store.gather(slots, np.zeros_like(slots))
    return batch, store


def test_a_second_learn_ends_the_interrupted_episode_as_a_truncation():
    model = ForgERDQN(
        "MlpPolicy", CountingEnv(), learning_starts=0, buffer_size=1000, n_step=5, gamma=0.5, train_freq=1, seed=0,
        policy_kwargs=dict(net_arch=[8]),
    )  # fmt: skip
    model.learn(45)
    model.learn(45)  # resets the env at t = 15 of the second episode
    batch, store = stored_transitions(model)
    assert store.num_transitions() == 90
    obs, next_obs, nstep_obs = (batch.observations["obs"][i, :, 0] * 30 for i in range(3))
    # the env's own sequence: every transition goes from t to t + 1, except across an episode end, and no
    # transition's next observation is a reset observation (0) unless it came from t = 29 -> 30 (stored as 30)
    np.testing.assert_allclose(next_obs, obs + 1, atol=1e-4)
    # slot 44 is t = 14 -> 15 of the interrupted episode: it ends there, truncated, bootstrapping from 15
    assert store.episode_end[44, 0] and not store.terminated[44, 0]
    np.testing.assert_allclose(obs[42:48], [12, 13, 14, 0, 1, 2], atol=1e-4)
    # n-step windows stop at that end: from t = 12 the window is 12, 13, 14 (3 rewards), bootstrapping from 15
    assert batch.nstep_lengths[42] == 3
    assert nstep_obs[42] == pytest.approx(15, abs=1e-4)
    assert batch.nstep_discounts[42] == pytest.approx(0.5**3)
    assert batch.nstep_returns[42] == pytest.approx(13 + 0.5 * 14 + 0.25 * 15)
    # windows never run from one episode into another: episodes fill slots [0, 30), [30, 45) (interrupted),
    # [45, 75), and [75, 90) runs up to the write head; a window from slot i holds min(5, end - i) rewards
    ends = np.repeat([30, 45, 75, 90], [30, 15, 30, 15])
    np.testing.assert_allclose(nstep_obs, obs + np.minimum(5, ends - np.arange(90)), atol=1e-4)


def test_learn_without_reset_keeps_the_episode_running():
    model = ForgERDQN("MlpPolicy", CountingEnv(), learning_starts=0, buffer_size=1000, n_step=2, train_freq=1, seed=0)
    model.learn(40)
    model.learn(20, reset_num_timesteps=False)  # the env is not reset: the episode goes on
    batch, store = stored_transitions(model)
    obs, next_obs = batch.observations["obs"][0, :, 0] * 30, batch.observations["obs"][1, :, 0] * 30
    np.testing.assert_allclose(next_obs, obs + 1, atol=1e-4)
    assert not store.episode_end[39, 0]


def test_optimize_memory_usage_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="optimize_memory_usage=True is not supported.*stores every observation once"):
        ForgERDQN("MlpPolicy", "CartPole-v1", optimize_memory_usage=True)


@pytest.mark.parametrize("field", ["reward", "observation"])
def test_a_non_finite_env_value_is_refused_when_added_and_the_weights_are_untouched(field):
    env = CountingEnv(bad_step=37, bad_value=np.nan, bad_field=field)
    model = ForgERDQN(
        "MlpPolicy", env, learning_starts=0, buffer_size=1000, n_step=2, seed=0, policy_kwargs=dict(net_arch=[8])
    )
    with pytest.raises(
        ValueError, match=rf"non-finite {'reward' if field == 'reward' else 'next observation'}.*env 0 at its step 37"
    ):
        model.learn(100)
    # nothing non-finite was stored and the network is finite
    store = model.replay_buffer.agent
    assert store.num_transitions() == 36
    assert all(th.isfinite(p).all() for p in model.q_net.parameters())


def test_a_non_finite_loss_raises_before_the_optimizer_step_and_keeps_the_weights():
    demos = [Episode(np.zeros((11, 4), np.float32), np.zeros(10, int), np.ones(10, np.float32), True)]
    model = ForgERDQN(
        "MlpPolicy", "CartPole-v1", demonstrations=demos, learning_starts=0, n_step=2, policy_kwargs=dict(net_arch=[8])
    )
    model.pretrain(2)
    before = [p.detach().clone() for p in model.q_net.parameters()]
    # an overflowing reward inside the buffer (as from data written past validation): the TD loss becomes inf
    model.replay_buffer.demo.rewards[:10] = np.float32(3e38)
    model.reward_scale = 10.0
    with pytest.raises(DivergenceError, match=r"Non-finite td_loss.*weights are unchanged"):
        model.pretrain(1)
    for old, new in zip(before, model.q_net.parameters()):
        assert th.equal(old, new)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(lambda_nstep=math.nan), "lambda_nstep"),
        (dict(lambda_margin=-1.0), "lambda_margin"),
        (dict(l2_coef=-1.0), "l2_coef"),
        (dict(gamma=1.5), "gamma"),
        (dict(gamma=-0.1), "gamma"),
        (dict(target_update_interval=0), "target_update_interval"),
        (dict(batch_size=0), "batch_size"),
        (dict(n_step=10**9), "n_step"),
        (dict(buffer_size=0), "buffer_size"),
        (dict(reward_scale=0.0), "reward_scale"),
        (dict(reward_scale="max"), "reward_scale"),
        (dict(importance_weights="per"), "importance_weights"),
        (dict(prioritized_beta_timesteps=0), "prioritized_beta_timesteps"),
    ],
)
def test_meaningless_arguments_are_refused_before_any_work(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}="):
        ForgERDQN("MlpPolicy", "CartPole-v1", **kwargs)


def test_buffer_size_zero_names_the_value_given():
    with pytest.raises(ValueError, match=r"buffer_size=0 is invalid"):
        ForgERDQN("MlpPolicy", "CartPole-v1", buffer_size=0)


def test_a_replay_buffer_from_a_model_with_other_envs_is_refused_at_load(tmp_path):
    four = ForgERDQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4), learning_starts=0, buffer_size=400, n_step=2)
    four.learn(40)
    four.save_replay_buffer(tmp_path / "buffer")
    one = ForgERDQN("MlpPolicy", "CartPole-v1", learning_starts=0, buffer_size=400, n_step=2)
    own = one.replay_buffer
    with pytest.raises(ValueError, match=r"saved with n_envs=4 and this model has n_envs=1"):
        one.load_replay_buffer(tmp_path / "buffer")
    assert one.replay_buffer is own
    one.learn(20)  # the model still works with its own buffer
