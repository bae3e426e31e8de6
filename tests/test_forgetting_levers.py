"""ForgER's two levers: the forgetting schedule sets the demonstrations' share of the loss, and the margin's pull
does not depend on the reward scale. Also beta's annealing across learn() calls, the agent buffer's capacity with
several envs and VecNormalize on n-step returns."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_forger import ForgERDQN
from sb3_forger.demonstrations import Episode
from sb3_forger.experts.rollouts import collect_episodes
from sb3_forger.forger import ForgERReplayBuffer
from sb3_forger.forger.learner import demonstration_reward_scale

BOX = spaces.Box(-1e6, 1e6, (1,), np.float32)


def filled_buffer(n_demo, n_agent, importance_weights, demo_priorities=None, seed=0):
    buffer = ForgERReplayBuffer(
        n_agent + 10,
        BOX,
        spaces.Discrete(2),
        device="cpu",
        n_step=1,
        alpha=1.0,
        seed=seed,
        importance_weights=importance_weights,
    )
    demo = SimpleNamespace(
        obs=np.zeros((n_demo + 1, 1), np.float32), acts=np.zeros(n_demo, int), rews=np.zeros(n_demo), terminated=True
    )
    buffer.set_demonstrations([demo])
    # agent transitions written in blocks straight into the store (the same arrays add() fills)
    store = buffer.agent
    store.rewards[:n_agent, 0] = 0.0
    store.tree.update_range(0, n_agent, 1.0)
    store.pos = n_agent
    if demo_priorities is not None:
        buffer.demo.tree.update(np.arange(n_demo), demo_priorities)
    return buffer


def demo_share_of_weight(buffer, demo_ratio, beta, batch_size=4096, batches=1):
    shares = []
    for _ in range(batches):
        batch = buffer.sample(batch_size, demo_ratio=demo_ratio, beta=beta)
        weights = batch.weights.numpy().astype(np.float64)
        shares.append(weights[batch.from_demo].sum() / weights.sum())
    return float(np.mean(shares))


@pytest.mark.parametrize("w", [0.9, 0.5, 0.2])
def test_buffer_weights_make_the_schedule_the_demonstrations_share_of_the_td_loss(w):
    # 300 demonstration and 5,000 agent transitions, uniform priorities: every weight is 1, so the share is w exactly
    buffer = filled_buffer(300, 5000, "buffer")
    assert demo_share_of_weight(buffer, w, beta=1.0) == pytest.approx(w, abs=1e-3)


@pytest.mark.parametrize("w", [0.9, 0.5, 0.2])
def test_buffer_weights_follow_the_schedule_with_uneven_priorities(w):
    # priorities 1..4 inside the demonstrations: at beta = 1 the correction makes each store's expected weight equal
    rng = np.random.default_rng(0)
    buffer = filled_buffer(300, 5000, "buffer", demo_priorities=rng.integers(1, 5, 300).astype(float))
    assert demo_share_of_weight(buffer, w, beta=1.0, batches=20) == pytest.approx(w, abs=0.03)


@pytest.mark.parametrize(("beta", "w"), [(1.0, 0.9), (1.0, 0.5), (1.0, 0.2), (0.6, 0.9), (0.6, 0.5), (0.6, 0.2)])
def test_mixture_weights_cancel_the_schedule_as_measured(beta, w):
    n_demo, n_agent = 3000, 50000
    buffer = filled_buffer(n_demo, n_agent, "mixture")
    # by hand: weight of a demo item (N * w / N_d) ** -beta, of an agent item (N * (1 - w) / N_a) ** -beta
    n = n_demo + n_agent
    demo_weight, agent_weight = (n * w / n_demo) ** -beta, (n * (1 - w) / n_agent) ** -beta
    expected = w * demo_weight / (w * demo_weight + (1 - w) * agent_weight)
    assert demo_share_of_weight(buffer, w, beta) == pytest.approx(expected, abs=2e-3)
    # the measured table: 0.057 for every w at beta 1; 0.309, 0.156, 0.095 at beta 0.6
    table = {(1.0, 0.9): 0.057, (1.0, 0.5): 0.057, (1.0, 0.2): 0.057, (0.6, 0.9): 0.309, (0.6, 0.5): 0.156, (0.6, 0.2): 0.095}
    assert expected == pytest.approx(table[(beta, w)], abs=1e-3)


def identical_demo_model(**kwargs):
    # one demonstration transition repeated: every demo item has the same margin gap
    obs = np.tile(np.array([0.1, 0.0, 0.05, 0.0], np.float32), (201, 1))
    episode = Episode(obs=obs, acts=np.zeros(200, int), rews=np.ones(200, np.float32), terminated=False)
    model = ForgERDQN(
        "MlpPolicy", "CartPole-v1", demonstrations=[episode], learning_starts=0, buffer_size=1000, n_step=1, seed=0,
        policy_kwargs=dict(net_arch=[8]), **kwargs,
    )  # fmt: skip
    for t in range(300):
        agent_obs = np.array([[0.0, 0.1 * (t % 7), 0.0, 0.0]], np.float32)
        model.replay_buffer.add(agent_obs, agent_obs, np.array([1]), np.array([1.0]), np.array([False]), [{}])
    return model, obs[0]


@pytest.mark.parametrize("temperature", [0.0, 0.1])
@pytest.mark.parametrize("normalization", ["batch", "demo"])
def test_batch_margin_is_proportional_to_the_demo_share(normalization, temperature):
    model, demo_obs = identical_demo_model(margin_normalization=normalization, margin_temperature=temperature)
    with th.no_grad():
        q = model.q_net(th.as_tensor(demo_obs[None]))[0]
    logits = q + th.tensor([0.0, model.margin])  # Q + l(a_E, .), a_E = 0
    top = th.max(logits) if temperature == 0 else temperature * th.logsumexp(logits / temperature, dim=0)
    gap = float(top - q[0])  # the hard or the smooth max of Q + l, less Q(a_E)
    for w in (0.9, 0.5, 0.2, 0.0):
        batch = model.replay_buffer.sample(64, demo_ratio=w, beta=1.0)
        _, terms, _ = model.compute_loss(batch)
        n_demo = int(batch.from_demo.sum())
        assert abs(n_demo - w * 64) < 1  # stratified sampling: the share rounded to whole items
        expected = (n_demo / 64 if normalization == "batch" else float(n_demo > 0)) * gap
        assert terms["margin_loss"].item() == pytest.approx(expected, rel=1e-4, abs=1e-7)


def test_defaults_are_buffer_weights_batch_margin_and_auto_reward_scale():
    model = ForgERDQN("MlpPolicy", "CartPole-v1", learning_starts=0)
    assert (model.importance_weights, model.margin_normalization, model.reward_scale) == ("buffer", "batch", "auto")
    assert model.replay_buffer.importance_weights == "buffer"
    assert model.effective_reward_scale == 1.0  # no demonstrations


# ---------------------------------------------------------------------------- the reward scale


def test_auto_reward_scale_by_hand():
    # gamma 0.5: rewards (1, 1) -> returns-to-go (1.5, 1); rewards (2, -4) -> (0, -4); the largest |G| is 4
    episodes = [SimpleNamespace(rews=np.array([1.0, 1.0])), SimpleNamespace(rews=np.array([2.0, -4.0]))]
    assert demonstration_reward_scale(episodes, 0.5) == pytest.approx(1 / 4)
    assert demonstration_reward_scale(episodes[:1], 0.5) == pytest.approx(1 / 1.5)
    assert demonstration_reward_scale([SimpleNamespace(rews=np.zeros(5))], 0.99) == 1.0
    # a long episode: the recursion does not underflow where gamma ** t would
    assert demonstration_reward_scale([SimpleNamespace(rews=np.ones(200_000))], 0.99) == pytest.approx(1 / 100, rel=1e-3)


class ScaledReward(gym.RewardWrapper):
    def __init__(self, env, factor):
        super().__init__(env)
        self.factor = factor

    def reward(self, reward):
        return reward * self.factor


def test_auto_reward_scale_makes_training_independent_of_the_reward_scale():
    demos = collect_episodes(gym.make("CartPole-v1", max_episode_steps=60), lambda o: int(o[2] + 0.5 * o[3] > 0), 3, seed=0)
    parameters = []
    for factor in (1.0, 250.0):
        scaled = [Episode(e.obs, e.acts, np.asarray(e.rews) * factor, e.terminated, e.infos) for e in demos]
        env = ScaledReward(gym.make("CartPole-v1"), factor)
        model = ForgERDQN(
            "MlpPolicy", env, demonstrations=scaled, learning_starts=0, buffer_size=2000, n_step=3, batch_size=16, seed=0,
            pretrain_steps=30, train_freq=4, policy_kwargs=dict(net_arch=[16]),
        )  # fmt: skip
        assert model.effective_reward_scale * factor == pytest.approx(demonstration_reward_scale(demos, 0.99))
        model.learn(120)
        parameters.append(th.cat([p.detach().flatten() for p in model.q_net.parameters()]))
    # the same scaled rewards reach the loss, so the same updates happen (up to float32 rounding of the scale)
    th.testing.assert_close(parameters[0], parameters[1], rtol=1e-3, atol=1e-4)


# ---------------------------------------------------------------------------- beta


def test_beta_anneals_over_the_whole_forging_across_learn_calls_and_save_load(tmp_path):
    model = ForgERDQN(
        "MlpPolicy", "CartPole-v1", learning_starts=0, buffer_size=1000, n_step=2, seed=0, prioritized_beta0=0.5,
        prioritized_beta_timesteps=400, policy_kwargs=dict(net_arch=[8]),
    )  # fmt: skip
    assert model.current_beta() == pytest.approx(0.5)
    model.learn(100)
    assert model.current_beta() == pytest.approx(0.5 + 0.5 * 100 / 400)
    model.learn(100)  # reset_num_timesteps=True: SB3 restarts num_timesteps, beta goes on
    assert model.current_beta() == pytest.approx(0.5 + 0.5 * 200 / 400)
    model.save(tmp_path / "model")
    loaded = ForgERDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    assert loaded.current_beta() == pytest.approx(0.75)
    loaded.learn(100)
    assert loaded.current_beta() == pytest.approx(0.875)
    loaded.learn(300)
    assert loaded.current_beta() == 1.0


def test_beta_horizon_defaults_to_the_first_learn_call():
    model = ForgERDQN("MlpPolicy", "CartPole-v1", learning_starts=0, buffer_size=1000, n_step=2, prioritized_beta0=0.4)
    model.learn(200)
    assert model.current_beta() == 1.0
    model.learn(200)  # the second call does not start again from beta0
    assert model.current_beta() == 1.0


# ---------------------------------------------------------------------------- capacity and VecNormalize


def test_agent_buffer_holds_buffer_size_transitions_over_all_envs():
    buffer = ForgERReplayBuffer(100, BOX, spaces.Discrete(2), device="cpu", n_envs=4, n_step=1)
    for t in range(200):
        obs = np.full((4, 1), t, np.float32)
        buffer.add(obs, obs + 1, np.zeros(4, int), np.zeros(4), np.zeros(4, bool), [{}] * 4)
    # SB3's meaning: 100 transitions in all, 25 per env (the write head's slot holds the pending observation)
    assert buffer.agent.num_transitions() == 100
    assert buffer.size() == 25


def test_vec_normalize_normalizes_each_reward_before_the_nstep_sum():
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), norm_obs=False, clip_reward=10.0, gamma=0.99)
    # the return statistics left at their start: variance 1, so each reward of 5 stays 5 (not clipped)
    buffer = ForgERReplayBuffer(100, BOX, spaces.Discrete(2), device="cpu", n_step=10, gamma=0.99)
    for t in range(40):
        obs = np.array([[float(t)]], np.float32)
        buffer.add(obs, obs + 1, np.array([0]), np.array([5.0]), np.array([False]), [{}])
    batch = buffer.sample(8, env=venv, demo_ratio=0.0, beta=1.0)
    full = np.isclose(batch.nstep_discounts.numpy(), 0.99**10)
    per_reward = 5.0 / np.sqrt(1.0 + venv.epsilon)
    expected = per_reward * sum(0.99**j for j in range(10))  # 47.81, where normalizing the sum clipped it to 10
    np.testing.assert_allclose(batch.nstep_returns.numpy()[full], expected, rtol=1e-5)
    np.testing.assert_allclose(batch.rewards.numpy(), per_reward, rtol=1e-6)
    assert full.sum() > 0


def test_several_envs_fill_the_agent_buffer_to_its_total_size():
    model = ForgERDQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=4), learning_starts=0, buffer_size=400, n_step=2)
    model.learn(2000)
    assert model.replay_buffer.agent.num_transitions() == 400


# ---------------------------------------------------------------------------- the imitating phase imitates


@pytest.mark.slow
def test_the_imitating_phase_agrees_with_the_demonstrations_as_often_as_bc_within_a_point():
    # the quickstart's demonstrations and settings (benchmarks/imitation_agreement.py); BC there is an independent
    # cross-entropy learner with the same network, optimizer, batch size and number of gradient steps
    from benchmark_scripts import load_benchmark_script

    script = load_benchmark_script("imitation_agreement")
    env_id = script.lunar_lander_env_id()
    episodes = script.quickstart_demonstrations(env_id)
    forger, bc = [], []
    for seed in (0, 1):
        bc.append(script.agreement(script.train_bc(episodes, 4, 5000, seed), episodes))
        model = ForgERDQN("MlpPolicy", env_id, demonstrations=episodes, seed=seed, **script.QUICKSTART)
        model.pretrain(5000)
        forger.append(script.agreement(lambda obs, model=model: model.predict(obs, deterministic=True)[0], episodes))
    # both sit at the same ceiling (a fifth of the demonstrated actions are random): measured 79.3% against BC's 79.1%
    # on the default stack, 80.2% against 80.4% on the newest (gymnasium 1.x's LunarLander gives other episodes). With
    # reward_scale=1.0, the paper's unscaled loss, the TD terms drown the margin: 55% (measured)
    assert np.mean(forger) >= np.mean(bc) - 0.01
