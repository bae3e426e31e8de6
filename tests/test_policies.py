import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from sb3_forger.dqn.policies import (
    CnnPolicy,
    DuelingHead,
    ForgERPolicy,
    ForgERQNetwork,
    MlpPolicy,
    MultiInputPolicy,
    NoisyLinear,
    no_noise,
    noisy_layers,
    reset_noise,
    with_fused_adam,
)

OBS_SPACE = spaces.Box(low=-1.0, high=1.0, shape=(6,), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(3)


def constant_schedule(_: float) -> float:
    return 1e-3


def make_q_network(net_arch=(32, 16), **kwargs) -> ForgERQNetwork:
    extractor = FlattenExtractor(OBS_SPACE)
    return ForgERQNetwork(OBS_SPACE, ACTION_SPACE, extractor, extractor.features_dim, net_arch=list(net_arch), **kwargs)


def random_obs(n: int = 8, seed: int = 0) -> th.Tensor:
    generator = th.Generator().manual_seed(seed)
    return th.rand(n, OBS_SPACE.shape[0], generator=generator) * 2 - 1


def f(x: th.Tensor) -> th.Tensor:
    return th.sign(x) * th.sqrt(th.abs(x))


# ---------------------------------------------------------------------------
# Default options: same network as SB3 DQN
# ---------------------------------------------------------------------------


def test_default_network_matches_sb3_qnetwork():
    extractor = FlattenExtractor(OBS_SPACE)
    reference = QNetwork(OBS_SPACE, ACTION_SPACE, extractor, extractor.features_dim, net_arch=[32, 16])
    network = make_q_network()
    assert not noisy_layers(network)
    # Same parameter names and shapes: a strict load must succeed
    network.load_state_dict(reference.state_dict())
    assert [type(m) for m in network.q_net] == [type(m) for m in reference.q_net]
    obs = random_obs(16)
    with th.no_grad():
        assert th.equal(network(obs), reference(obs))
    assert th.equal(network._predict(obs), reference._predict(obs))


def test_default_policy_has_same_initialisation_as_dqn_policy():
    th.manual_seed(3)
    reference = DQNPolicy(OBS_SPACE, ACTION_SPACE, constant_schedule)
    th.manual_seed(3)
    policy = ForgERPolicy(OBS_SPACE, ACTION_SPACE, constant_schedule)
    reference_state, state = reference.state_dict(), policy.state_dict()
    assert list(state) == list(reference_state)
    for key, value in reference_state.items():
        assert th.equal(state[key], value), key


# ---------------------------------------------------------------------------
# Dueling head
# ---------------------------------------------------------------------------


def test_dueling_combination():
    th.manual_seed(0)
    network = make_q_network(dueling=True)
    assert isinstance(network.q_net, DuelingHead)
    value_linears = [m for m in network.q_net.value_net if isinstance(m, nn.Linear)]
    advantage_linears = [m for m in network.q_net.advantage_net if isinstance(m, nn.Linear)]
    assert [m.out_features for m in value_linears] == [32, 16, 1]
    assert [m.out_features for m in advantage_linears] == [32, 16, ACTION_SPACE.n]

    obs = random_obs(16)
    with th.no_grad():
        features = network.extract_features(obs, network.features_extractor)
        value = network.q_net.value_net(features)
        advantage = network.q_net.advantage_net(features)
        q_values = network(obs)
    assert value.shape == (16, 1) and advantage.shape == (16, ACTION_SPACE.n)
    expected = value + advantage - advantage.mean(dim=1, keepdim=True)
    th.testing.assert_close(q_values, expected)
    # Not simply V + A
    assert not th.allclose(q_values, value + advantage)

    # Adding a constant to every advantage leaves Q unchanged
    with th.no_grad():
        advantage_linears[-1].bias.add_(7.5)
        shifted_advantage = network.q_net.advantage_net(features)
        shifted_q_values = network(obs)
    th.testing.assert_close(shifted_advantage, advantage + 7.5)
    th.testing.assert_close(shifted_q_values, q_values)


# ---------------------------------------------------------------------------
# NoisyLinear
# ---------------------------------------------------------------------------


def test_noisy_linear_initialisation():
    th.manual_seed(0)
    layer = NoisyLinear(50, 20, std_init=0.3)
    assert layer.weight_mu.shape == layer.weight_sigma.shape == (20, 50)
    assert layer.bias_mu.shape == layer.bias_sigma.shape == (20,)
    sigma = 0.3 / math.sqrt(50)
    th.testing.assert_close(layer.weight_sigma.detach(), th.full((20, 50), sigma))
    th.testing.assert_close(layer.bias_sigma.detach(), th.full((20,), sigma))
    bound = 1 / math.sqrt(50)
    for mu in (layer.weight_mu, layer.bias_mu):
        assert mu.abs().max() <= bound
        # Spread over the interval, not a constant
        assert mu.abs().max() > 0.8 * bound and mu.std() > 0.3 * bound
    assert NoisyLinear(4, 2).std_init == 0.5
    th.testing.assert_close(NoisyLinear(16, 2).weight_sigma.detach(), th.full((2, 16), 0.5 / 4))

    # reset_parameters restores the initial noise scale
    with th.no_grad():
        layer.weight_sigma.fill_(1.0)
    layer.reset_parameters()
    th.testing.assert_close(layer.weight_sigma.detach(), th.full((20, 50), sigma))


def test_noisy_linear_factorised_noise():
    th.manual_seed(1)
    layer = NoisyLinear(7, 5)
    for _ in range(2):
        assert layer.epsilon_in.shape == (7,) and layer.epsilon_out.shape == (5,)
        th.testing.assert_close(layer.weight_epsilon, th.outer(f(layer.epsilon_out), f(layer.epsilon_in)))
        th.testing.assert_close(layer.bias_epsilon, f(layer.epsilon_out))
        # Rank one, and not the raw Gaussian samples
        assert th.linalg.matrix_rank(layer.weight_epsilon) == 1
        assert not th.allclose(layer.bias_epsilon, layer.epsilon_out)
        layer.reset_noise()


def test_noisy_linear_without_noise_uses_mean_weights():
    th.manual_seed(2)
    layer = NoisyLinear(6, 4)
    x = th.randn(10, 6)
    layer.noise_enabled = False
    for mode in (True, False):
        layer.train(mode)
        with th.no_grad():
            out = layer(x)
            assert th.equal(out, x @ layer.weight_mu.T + layer.bias_mu)
            layer.reset_noise()
            assert th.equal(layer(x), out)


@pytest.mark.parametrize("training", [True, False])
def test_noisy_linear_with_noise(training: bool):
    th.manual_seed(3)
    layer = NoisyLinear(6, 4).train(training)
    x = th.randn(10, 6)

    def expected() -> th.Tensor:
        weight = layer.weight_mu + layer.weight_sigma * layer.weight_epsilon
        bias = layer.bias_mu + layer.bias_sigma * layer.bias_epsilon
        return x @ weight.T + bias

    with th.no_grad():
        first = layer(x)
        th.testing.assert_close(first, expected())
        assert not th.allclose(first, x @ layer.weight_mu.T + layer.bias_mu)
        # Same noise sample until reset_noise() is called
        assert th.equal(layer(x), first)
        layer.reset_noise()
        second = layer(x)
        th.testing.assert_close(second, expected())
        assert not th.allclose(first, second)


def test_noisy_linear_gradients_reach_sigma():
    th.manual_seed(4)
    layer = NoisyLinear(6, 4)
    x = th.randn(10, 6)
    layer(x).sum().backward()
    for name in ("weight_mu", "weight_sigma", "bias_mu", "bias_sigma"):
        assert getattr(layer, name).grad is not None, name
    # d(sum y)/d(W) = column sums of x, scaled elementwise by the noise for sigma
    weight_grad = x.sum(dim=0).expand(4, 6)
    th.testing.assert_close(layer.weight_mu.grad, weight_grad)
    th.testing.assert_close(layer.weight_sigma.grad, weight_grad * layer.weight_epsilon)
    th.testing.assert_close(layer.bias_sigma.grad, 10 * layer.bias_epsilon)
    assert layer.weight_sigma.grad.abs().sum() > 0

    # Without noise the sigma parameters receive no gradient
    layer.zero_grad(set_to_none=True)
    layer.noise_enabled = False
    layer(x).sum().backward()
    assert layer.weight_sigma.grad is None and layer.bias_sigma.grad is None
    assert layer.weight_mu.grad is not None


def test_noisy_linear_state_dict_keeps_noise():
    th.manual_seed(5)
    layer, copy = NoisyLinear(6, 4), NoisyLinear(6, 4)
    x = th.randn(3, 6)
    with th.no_grad():
        assert not th.allclose(layer(x), copy(x))
        copy.load_state_dict(layer.state_dict())
        assert th.equal(layer(x), copy(x))


# ---------------------------------------------------------------------------
# Noisy Q-network and policy
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("dueling", [False, True])
def test_noisy_network_replaces_head_linears(dueling: bool):
    network = make_q_network(dueling=dueling, noisy=True, noisy_std_init=0.2)
    n_heads = 2 if dueling else 1
    assert len(noisy_layers(network)) == n_heads * 3
    assert not [m for m in network.q_net.modules() if isinstance(m, nn.Linear)]
    assert all(layer.std_init == 0.2 for layer in noisy_layers(network))
    assert network(random_obs(5)).shape == (5, ACTION_SPACE.n)


def test_noisy_network_features_extractor_is_not_noisy():
    obs_space = spaces.Box(low=0, high=255, shape=(3, 64, 64), dtype=np.uint8)
    policy = CnnPolicy(obs_space, ACTION_SPACE, constant_schedule, noisy=True)
    assert isinstance(policy.q_net.features_extractor, NatureCNN)
    assert not noisy_layers(policy.q_net.features_extractor)
    assert any(isinstance(m, nn.Linear) for m in policy.q_net.features_extractor.modules())
    # CNN default: no hidden layers, a single noisy layer on top of the extractor
    assert len(noisy_layers(policy.q_net)) == 1


def test_noise_rule_of_network():
    th.manual_seed(6)
    network = make_q_network(dueling=True, noisy=True, noisy_std_init=5.0)
    obs = random_obs(256)
    assert any(layer.noise_enabled for layer in noisy_layers(network))

    with th.no_grad():
        noisy_q = network(obs)
        # Evaluation mode (as used by SB3 for rollouts and the target net) keeps the noise
        network.set_training_mode(False)
        assert th.equal(network(obs), noisy_q)
        with no_noise(network):
            assert not any(layer.noise_enabled for layer in noisy_layers(network))
            mean_q = network(obs)
        assert all(layer.noise_enabled for layer in noisy_layers(network))
        assert not th.allclose(noisy_q, mean_q)

        # a layer switched off for good stays off inside and after no_noise, and ignores new samples
        for layer in noisy_layers(network):
            layer.noise_enabled = False
        with no_noise(network):
            pass
        assert not any(layer.noise_enabled for layer in noisy_layers(network))
        assert th.equal(network(obs), mean_q)
        reset_noise(network)
        assert th.equal(network(obs), mean_q)
        for layer in noisy_layers(network):
            layer.noise_enabled = True
        new_noisy_q = network(obs)
        assert not th.allclose(new_noisy_q, noisy_q)

        # Deterministic prediction: mean weights; stochastic prediction: current noise
        deterministic = network._predict(obs, deterministic=True)
        stochastic = network._predict(obs, deterministic=False)
    assert any(layer.noise_enabled for layer in noisy_layers(network))
    assert th.equal(deterministic, mean_q.argmax(dim=1))
    assert th.equal(stochastic, new_noisy_q.argmax(dim=1))
    assert not th.equal(deterministic, stochastic)


def noise_on(module) -> bool:
    return any(layer.noise_enabled for layer in noisy_layers(module))


def test_policy_builds_forger_networks_and_resets_noise():
    policy = ForgERPolicy(OBS_SPACE, ACTION_SPACE, constant_schedule, net_arch=[16], dueling=True, noisy=True)
    for network in (policy.q_net, policy.q_net_target):
        assert isinstance(network, ForgERQNetwork)
        assert network.dueling and network.noisy and network.noisy_std_init == 0.5
        assert any(layer.noise_enabled for layer in noisy_layers(network))
    assert policy.q_net.features_extractor is not policy.q_net_target.features_extractor
    assert not policy.q_net_target.training
    params = {name for name, _ in policy.named_parameters()}
    assert "q_net.q_net.value_net.0.weight_sigma" in params
    assert "q_net.q_net.advantage_net.2.bias_sigma" in params

    online, target = noisy_layers(policy.q_net)[0], noisy_layers(policy.q_net_target)[0]
    before_online, before_target = online.weight_epsilon.clone(), target.weight_epsilon.clone()
    policy.reset_noise()
    assert not th.equal(online.weight_epsilon, before_online)
    assert not th.equal(target.weight_epsilon, before_target)
    # Independent samples for the two networks
    assert not th.equal(online.weight_epsilon, target.weight_epsilon)

    policy.set_training_mode(False)
    assert noise_on(policy.q_net) and any(layer.noise_enabled for layer in noisy_layers(policy.q_net_target))
    with no_noise(policy):
        assert not noise_on(policy.q_net) and not any(layer.noise_enabled for layer in noisy_layers(policy.q_net_target))
    assert noise_on(policy.q_net) and any(layer.noise_enabled for layer in noisy_layers(policy.q_net_target))

    data = policy._get_constructor_parameters()
    assert data["dueling"] is True and data["noisy"] is True and data["noisy_std_init"] == 0.5
    net_data = policy.q_net._get_constructor_parameters()
    assert net_data["dueling"] is True and net_data["noisy"] is True and net_data["noisy_std_init"] == 0.5


def test_policy_without_noisy_layers_noise_api_is_noop():
    policy = MlpPolicy(OBS_SPACE, ACTION_SPACE, constant_schedule)
    assert MlpPolicy is ForgERPolicy
    assert noisy_layers(policy) == []
    obs = random_obs(4)
    with th.no_grad():
        q_values = policy.q_net(obs)
        policy.reset_noise()
        with no_noise(policy):
            assert th.equal(policy.q_net(obs), q_values)


@pytest.mark.parametrize("options", [{}, {"dueling": True, "noisy": True}])
@pytest.mark.parametrize("kind", ["mlp", "cnn", "dict"])
def test_policies_predict(kind: str, options: dict):
    if kind == "mlp":
        policy_class, obs_space, extractor_class = MlpPolicy, OBS_SPACE, FlattenExtractor
    elif kind == "cnn":
        obs_space = spaces.Box(low=0, high=255, shape=(3, 64, 64), dtype=np.uint8)
        policy_class, extractor_class = CnnPolicy, NatureCNN
    else:
        obs_space = spaces.Dict(
            {
                "image": spaces.Box(low=0, high=255, shape=(3, 64, 64), dtype=np.uint8),
                "vector": spaces.Box(low=-1.0, high=1.0, shape=(5,), dtype=np.float32),
            }
        )
        policy_class, extractor_class = MultiInputPolicy, CombinedExtractor
    action_space = spaces.Discrete(5)
    obs_space.seed(0)
    policy = policy_class(obs_space, action_space, constant_schedule, **options)
    assert isinstance(policy.q_net.features_extractor, extractor_class)
    assert bool(noisy_layers(policy)) == options.get("noisy", False)

    single = obs_space.sample()
    if kind == "dict":
        batch = {key: np.stack([obs_space.sample()[key] for _ in range(7)]) for key in obs_space.spaces}
    else:
        batch = np.stack([obs_space.sample() for _ in range(7)])
    for deterministic in (True, False):
        actions, _ = policy.predict(batch, deterministic=deterministic)
        assert actions.shape == (7,)
        assert all(action_space.contains(int(a)) for a in actions)
        action, _ = policy.predict(single, deterministic=deterministic)
        assert np.shape(action) == ()
        assert action_space.contains(int(action))
        q_values = policy.q_net(policy.obs_to_tensor(batch)[0])
        assert q_values.shape == (7, 5)


# ---------------------------------------------------------------------------
# With SB3's DQN
# ---------------------------------------------------------------------------


def test_sb3_dqn_learns_saves_and_loads(tmp_path):
    env = gym.make("CartPole-v1")
    model = DQN(
        ForgERPolicy,
        env,
        policy_kwargs={"dueling": True, "noisy": True, "net_arch": [32, 32]},
        learning_starts=100,
        train_freq=4,
        target_update_interval=50,
        batch_size=32,
        seed=0,
    )
    initial = {key: value.clone() for key, value in model.policy.state_dict().items()}
    model.learn(total_timesteps=300)
    state = model.policy.state_dict()
    assert not th.equal(state["q_net.q_net.value_net.0.weight_sigma"], initial["q_net.q_net.value_net.0.weight_sigma"])
    assert not th.equal(state["q_net.q_net.advantage_net.0.weight_mu"], initial["q_net.q_net.advantage_net.0.weight_mu"])

    path = tmp_path / "forger_dqn"
    model.save(path)
    loaded = DQN.load(path, device="cpu")
    assert isinstance(loaded.policy, ForgERPolicy)
    assert loaded.policy.dueling and loaded.policy.noisy
    assert isinstance(loaded.policy.q_net.q_net, DuelingHead)
    assert len(noisy_layers(loaded.policy.q_net)) == 6

    rng = np.random.default_rng(0)
    obs = th.as_tensor(rng.uniform(-0.5, 0.5, size=(64, 4)), dtype=th.float32)
    with th.no_grad():
        with no_noise(model.policy), no_noise(loaded.policy):
            mean_q, loaded_mean_q = model.q_net(obs), loaded.q_net(obs)
        noisy_q, loaded_noisy_q = model.q_net(obs), loaded.q_net(obs)
    assert th.equal(mean_q, loaded_mean_q)
    # The noise buffers are saved too
    assert th.equal(noisy_q, loaded_noisy_q)
    assert not th.allclose(mean_q, noisy_q)
    np.testing.assert_array_equal(
        model.predict(obs.numpy(), deterministic=True)[0], loaded.predict(obs.numpy(), deterministic=True)[0]
    )


# ---------------------------------------------------------------------------- optimizer defaults


def test_adam_gets_its_fused_implementation_unless_the_user_chose_one():
    assert with_fused_adam(th.optim.Adam, None) == {"fused": True}
    assert with_fused_adam(th.optim.AdamW, {"eps": 1e-5}) == {"eps": 1e-5, "fused": True}
    assert with_fused_adam(th.optim.Adam, {"fused": False}) == {"fused": False}
    assert with_fused_adam(th.optim.Adam, {"foreach": True}) == {"foreach": True}
    assert with_fused_adam(th.optim.SGD, None) is None
    user_kwargs = {"eps": 1e-5}
    with_fused_adam(th.optim.Adam, user_kwargs)
    assert user_kwargs == {"eps": 1e-5}  # the caller's dict is not modified


def test_the_policy_builds_a_fused_adam_and_it_makes_the_same_update_as_the_default_loop():
    obs_space = spaces.Box(-1, 1, (4,), np.float32)
    policies = [
        ForgERPolicy(obs_space, spaces.Discrete(3), constant_schedule, net_arch=[16], optimizer_kwargs=kwargs)
        for kwargs in (None, {"fused": False})
    ]
    assert policies[0].optimizer.defaults["fused"] is True
    assert not policies[1].optimizer.defaults["fused"]
    policies[1].load_state_dict(policies[0].state_dict())
    obs = random_obs(8)[:, :4]
    for _ in range(3):
        for policy in policies:
            policy.optimizer.zero_grad()
            policy.q_net(obs).pow(2).sum().backward()
            policy.optimizer.step()
    for fused, loop in zip(policies[0].q_net.parameters(), policies[1].q_net.parameters()):
        th.testing.assert_close(fused, loop, rtol=1e-5, atol=1e-6)
    assert not all(th.equal(a, b) for a, b in zip(policies[0].q_net.parameters(), policies[0].q_net_target.parameters()))
