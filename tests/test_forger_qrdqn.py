"""ForgERQRDQN: the per-sample quantile loss, loss values by hand, the phases, save/load and bad input."""

from typing import Callable, List

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_forger import ForgERDQN, LinearForgetting
from sb3_forger.demonstrations import Episode
from sb3_forger.forger import ForgERReplaySamples
from sb3_forger.forger.losses import quantile_huber_loss_per_sample
from sb3_forger.qrdqn import ForgERQRDQN


def cartpole_controller(obs: np.ndarray) -> int:
    """Scripted CartPole expert: push towards the side the pole is falling to."""
    return int(obs[2] + 0.5 * obs[3] > 0)


def roll_out(env: gym.Env, controller: Callable[[np.ndarray], int], n_episodes: int, seed: int) -> List[Episode]:
    episodes = []
    for index in range(n_episodes):
        obs, _ = env.reset(seed=seed + index)
        observations, actions, rewards = [obs], [], []
        terminated = truncated = False
        while not (terminated or truncated):
            action = controller(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            observations.append(obs)
            actions.append(action)
            rewards.append(reward)
        episodes.append(
            Episode(
                obs=np.array(observations, dtype=np.float32),
                acts=np.array(actions, dtype=np.int64),
                rews=np.array(rewards, dtype=np.float32),
                terminated=terminated,
            )
        )
    return episodes


@pytest.fixture(scope="module")
def cartpole_demos() -> List[Episode]:
    return roll_out(gym.make("CartPole-v1", max_episode_steps=200), cartpole_controller, 3, seed=0)


def small_model(env="CartPole-v1", **kwargs) -> ForgERQRDQN:
    defaults = dict(
        learning_starts=0, buffer_size=5000, n_step=3, seed=0, policy_kwargs=dict(net_arch=[32, 32], n_quantiles=10)
    )
    defaults.update(kwargs)
    return ForgERQRDQN("MlpPolicy", env, **defaults)


# ---------------------------------------------------------------------------- the per-sample quantile Huber loss


def test_per_sample_quantile_huber_loss_by_hand():
    current = th.tensor([[0.0, 2.0], [1.0, 1.0]])
    target = th.tensor([[1.0, 0.5], [3.0, 1.0]])
    # tau = (0.25, 0.75); rho(u) = |tau - 1{u < 0}| * huber(u), summed over the estimates, averaged over the targets
    # sample 0: target 1:   0.25 * 0.5 (u=1)     + 0.25 * 0.5 (u=-1)    = 0.25
    #           target 0.5: 0.25 * 0.125 (u=0.5) + 0.25 * 1.0 (u=-1.5)  = 0.28125  -> mean 0.265625
    # sample 1: target 3:   0.25 * 1.5 (u=2)     + 0.75 * 1.5 (u=2)     = 1.5
    #           target 1:   0 (u=0)                                     = 0        -> mean 0.75
    np.testing.assert_allclose(quantile_huber_loss_per_sample(current, target).numpy(), [0.265625, 0.75])


def test_per_sample_quantile_huber_loss_mean_is_sb3_contribs():
    generator = th.Generator().manual_seed(0)
    current = th.randn(16, 7, generator=generator) * 2
    target = th.randn(16, 7, generator=generator) * 2
    per_sample = quantile_huber_loss_per_sample(current, target)
    assert per_sample.shape == (16,)
    expected = quantile_huber_loss(current, target, sum_over_quantiles=True)
    assert per_sample.mean().item() == pytest.approx(expected.item(), rel=1e-6)
    for i in range(16):  # and each sample alone
        alone = quantile_huber_loss(current[i : i + 1], target[i : i + 1], sum_over_quantiles=True)
        assert per_sample[i].item() == pytest.approx(alone.item(), rel=1e-6)
    # (2, batch, n) targets broadcast against (batch, n) estimates: the 1-step and n-step rows in one call
    both = quantile_huber_loss_per_sample(current, th.stack([target, target + 1]))
    np.testing.assert_allclose(both[1].numpy(), quantile_huber_loss_per_sample(current, target + 1).numpy(), rtol=1e-6)


# ---------------------------------------------------------------------------- compute_loss by hand


class TableQuantiles(th.nn.Module):
    """quantiles(s) = table[s], (n_quantiles, n_actions) per integer observation: the loss is known in advance."""

    def __init__(self, table):
        super().__init__()
        self.table = th.nn.Parameter(th.tensor(table, dtype=th.float32))

    def forward(self, obs):
        return self.table[obs.long().squeeze(-1)]


def rho_sum(current: List[float], targets: List[float]) -> float:
    """QR-DQN's loss of one sample, written out with Python scalars."""
    n = len(current)
    total = 0.0
    for y in targets:
        for i, theta in enumerate(current):
            u = y - theta
            huber = abs(u) - 0.5 if abs(u) > 1 else 0.5 * u * u
            total += abs((i + 0.5) / n - (1.0 if u < 0 else 0.0)) * huber
    return total / len(targets)


# online[s][quantile][action]: means over quantiles s0: (1, 1), s1: (1, 2), s2: (4, 1); at s0 the margin on the
# means (0.4) differs from the margin on either quantile alone (1.4 and 0)
ONLINE = [[[0.0, 1.0], [2.0, 1.0]], [[1.0, 0.0], [1.0, 4.0]], [[3.0, 0.0], [5.0, 2.0]], [[0.0, 0.0], [0.0, 0.0]]]
# the target net's own means prefer action 0 at s1 and action 1 at s2: double Q must not follow them
TARGET = [[[0.0, 0.0], [0.0, 0.0]], [[100.0, 30.0], [200.0, 50.0]], [[-1.0, 7.0], [1.0, 9.0]], [[0.0, 0.0], [0.0, 0.0]]]


def hand_batch() -> ForgERReplaySamples:
    def obs(*ids):
        return th.tensor(ids, dtype=th.float32).unsqueeze(1)

    return ForgERReplaySamples(
        observations=obs(0, 1),
        actions=th.tensor([0, 1]),
        next_observations=obs(1, 2),
        rewards=th.tensor([1.0, -1.0]),
        discounts=th.tensor([0.5, 0.0]),
        nstep_observations=obs(2, 3),
        nstep_returns=th.tensor([2.0, 3.0]),
        nstep_discounts=th.tensor([0.25, 0.0]),
        weights=th.tensor([1.0, 0.5]),
        margin_weights=th.tensor([1.0, 0.0]),
        indices=np.array([0, 0]),
        from_demo=np.array([True, False]),
    )


def hand_model(**kwargs) -> ForgERQRDQN:
    model = ForgERQRDQN("MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=dict(n_quantiles=2), **kwargs)
    model.quantile_net, model.quantile_net_target = TableQuantiles(ONLINE), TableQuantiles(TARGET)
    return model


def test_loss_terms_match_hand_computation():
    model = hand_model(n_step=2, margin=0.4, lambda_nstep=0.5, lambda_margin=2.0, l2_coef=0.01, margin_normalization="demo")
    loss, terms, td = model.compute_loss(hand_batch())
    # item 0: online picks action 1 at s'=1 -> target quantiles (30, 50) -> y1 = 1 + 0.5 * (30, 50) = (16, 26)
    #         online picks action 0 at s+n=2 -> target quantiles (-1, 1) -> yn = 2 + 0.25 * (-1, 1) = (1.75, 2.25)
    #         current quantiles of (s0, a0): (0, 2)
    # item 1: terminal: y1 = (-1, -1), yn = (3, 3); current quantiles of (s1, a1): (0, 4)
    td_loss = (1.0 * rho_sum([0, 2], [16, 26]) + 0.5 * rho_sum([0, 4], [-1, -1])) / 2
    nstep_loss = (1.0 * rho_sum([0, 2], [1.75, 2.25]) + 0.5 * rho_sum([0, 4], [3, 3])) / 2
    # margin on the demo item only, on the means (1, 1) at s0, with the default smooth max at temperature 0.1:
    # 0.1 * log(exp(1 / 0.1) + exp(1.4 / 0.1)) - 1 = 0.4 + 0.1 * log(1 + exp(-4)) (the hard max gives 0.4),
    # counted once per quantile (2 of them)
    margin_loss = 2 * (0.4 + 0.1 * 0.01814993)
    l2_loss = float(np.sum(np.square(ONLINE)))
    assert terms["td_loss"].item() == pytest.approx(td_loss, rel=1e-6)
    assert terms["nstep_loss"].item() == pytest.approx(nstep_loss, rel=1e-6)
    assert terms["margin_loss"].item() == pytest.approx(margin_loss, rel=1e-6)
    assert terms["l2_loss"].item() == pytest.approx(l2_loss)
    total = td_loss + 0.5 * nstep_loss + 2.0 * margin_loss + 0.01 * l2_loss
    assert loss.item() == pytest.approx(total, rel=1e-6) and terms["loss"].item() == pytest.approx(total, rel=1e-6)
    # priorities: 1-step TD errors of the means, 21 - 1 and -1 - 2
    np.testing.assert_allclose(td.numpy(), [20.0, -3.0])
    assert not td.requires_grad and all(not value.requires_grad for value in terms.values())

    model.margin_normalization = "batch"
    _, terms, _ = model.compute_loss(hand_batch())
    assert terms["margin_loss"].item() == pytest.approx(margin_loss / 2, rel=1e-6)
    model.margin_per_quantile = False
    _, terms, _ = model.compute_loss(hand_batch())
    assert terms["margin_loss"].item() == pytest.approx(margin_loss / 4, rel=1e-6)
    _, terms, _ = model.compute_loss(hand_batch(), include_l2=False)
    assert "l2_loss" not in terms


def test_loss_gradient_matches_sb3_contribs_loss_per_sample():
    model = hand_model(n_step=2, lambda_nstep=0.5, lambda_margin=2.0, l2_coef=0.01, margin_normalization="demo")
    loss, _, _ = model.compute_loss(hand_batch())
    model.backward(loss)
    table = model.quantile_net.table
    fused = table.grad.clone()
    table.grad = None
    # the same loss from sb3-contrib's quantile_huber_loss, one sample at a time, and autograd through all of it
    current = [table[0, :, 0], table[1, :, 1]]
    targets_1 = [th.tensor([16.0, 26.0]), th.tensor([-1.0, -1.0])]
    targets_n = [th.tensor([1.75, 2.25]), th.tensor([3.0, 3.0])]
    weights = [1.0, 0.5]

    def weighted(targets):
        losses = [w * quantile_huber_loss(c[None], t[None]) for w, c, t in zip(weights, current, targets)]
        return sum(losses) / 2

    means_s0 = table[0].mean(dim=0)
    reference = (
        weighted(targets_1)
        + 0.5 * weighted(targets_n)
        + 2.0 * 2 * (0.1 * th.logsumexp((means_s0 + th.tensor([0.0, 0.4])) / 0.1, dim=0) - means_s0[0])
        + 0.01 * table.pow(2).sum()
    )
    reference.backward()
    assert th.allclose(fused, table.grad, atol=1e-6)


def margin_gradient(model) -> th.Tensor:
    """The margin term's gradient on the online table: the loss's gradient less that of the loss without it."""
    gradients, lambda_margin = [], model.lambda_margin
    for model.lambda_margin in (lambda_margin, 0.0):
        model.quantile_net.table.grad = None
        loss, _, _ = model.compute_loss(hand_batch(), include_l2=False)
        loss.backward()
        gradients.append(model.quantile_net.table.grad.clone())
    model.lambda_margin = lambda_margin
    return gradients[0] - gradients[1]


@pytest.mark.parametrize("n_quantiles", [2, 4])
def test_the_margin_pulls_each_quantile_as_forger_dqns_margin_pulls_its_q_value(n_quantiles):
    # at s0 the demonstrated action 0 and action 1 have equal means, so DQfD's hard max with margin 0.4 picks action
    # 1 and ForgERDQN's margin loss Q(s0, 1) + 0.4 - Q(s0, 0) has gradient -1 on Q(s0, 0) and +1 on Q(s0, 1)
    # (one demo item, "demo" normalization, importance weight 1)
    online = [[[1.0, 1.0]] * n_quantiles] + [[[0.0, 0.0]] * n_quantiles] * 3
    model = ForgERQRDQN(
        "MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=dict(n_quantiles=n_quantiles), margin_temperature=0.0,
        margin_normalization="demo",
    )  # fmt: skip
    model.quantile_net, model.quantile_net_target = TableQuantiles(online), TableQuantiles(np.zeros((4, n_quantiles, 2)))
    expected = th.zeros(4, n_quantiles, 2)
    expected[0, :, 0], expected[0, :, 1] = -1.0, 1.0
    assert th.allclose(margin_gradient(model), expected)
    # counted once, the pull on each quantile is 1 / n_quantiles of it
    model.margin_per_quantile = False
    assert th.allclose(margin_gradient(model), expected / n_quantiles)


def test_a_model_saved_before_margin_per_quantile_existed_loads_with_the_margin_counted_once(tmp_path):
    import json
    import zipfile

    path = tmp_path / "model.zip"
    small_model().save(path)
    assert ForgERQRDQN.load(path).margin_per_quantile is True
    with zipfile.ZipFile(path) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    del data["margin_per_quantile"]  # a file written before the setting existed lacks it
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    assert ForgERQRDQN.load(path).margin_per_quantile is False


def test_margin_per_quantile_must_be_a_bool():
    with pytest.raises(ValueError, match="margin_per_quantile must be True or False"):
        small_model(margin_per_quantile="yes")


# ---------------------------------------------------------------------------- QR-DQN's parts kept


def test_optimizer_eps_is_qrdqns_unless_an_optimizer_is_given():
    model = small_model(batch_size=64)
    assert model.policy.optimizer.defaults["eps"] == pytest.approx(0.01 / 64)
    model = small_model(policy_kwargs=dict(n_quantiles=10, optimizer_class=th.optim.Adam))
    assert model.policy.optimizer.defaults["eps"] == pytest.approx(1e-8)  # Adam's own default


def test_qrdqn_updates_the_target_then_forger_decays_epsilon_per_episode():
    model = small_model(target_update_interval=5, exploration_initial_eps=0.5, exploration_final_eps=0.05)
    model.set_logger(Logger(folder=None, output_formats=[]))
    assert [cls.__name__ for cls in type(model).__mro__[:3]] == ["ForgERQRDQN", "ForgERMixin", "QRDQN"]

    def same():
        return all(th.equal(a, b) for a, b in zip(model.quantile_net.parameters(), model.quantile_net_target.parameters()))

    with th.no_grad():
        next(model.quantile_net.parameters()).add_(1.0)
    model._episode_num = 7
    for _ in range(4):
        model._on_step()
        assert not same()
    model._on_step()  # QRDQN._on_step: the 5th env step copies the target
    assert same()
    # the mixin's decay replaces QRDQN's linear schedule (which would still be near 0.5 at the start)
    assert model.exploration_rate == pytest.approx(0.5 * 0.99**7)
    assert model.logger.name_to_value["rollout/exploration_rate"] == pytest.approx(0.5 * 0.99**7)


def test_max_grad_norm_none_means_no_clipping_and_still_trains(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, max_grad_norm=None, learning_rate=1e-3)
    assert model.max_grad_norm is None
    before = th.nn.utils.parameters_to_vector(model.quantile_net.parameters()).clone()
    model.pretrain(3)
    assert not th.equal(before, th.nn.utils.parameters_to_vector(model.quantile_net.parameters()))


# ---------------------------------------------------------------------------- phases


def velocity_controller(obs: np.ndarray) -> int:
    """Scripted CartPole policy: push the way the pole is turning (balances for about 150 steps)."""
    return int(obs[3] > 0)


@pytest.mark.parametrize("seed", [0, 1])
def test_pretraining_imitates_the_demonstrated_actions(seed):
    # the velocity rule rather than cartpole_controller: that expert holds the pole so close to its decision boundary
    # that most of its states are a hair's breadth from the other action, and imitating it takes far more steps
    demos = roll_out(gym.make("CartPole-v1", max_episode_steps=200), velocity_controller, 3, seed=10)
    model = small_model(demonstrations=demos, learning_rate=3e-3, target_update_interval=100, seed=seed)
    states = np.concatenate([episode.obs[:-1] for episode in demos])
    actions = np.concatenate([episode.acts for episode in demos])
    before = float(np.mean(model.predict(states, deterministic=True)[0] == actions))
    model.pretrain(400)
    agreement = float(np.mean(model.predict(states, deterministic=True)[0] == actions))
    assert model.pretrain_steps_done == 400
    assert agreement >= 0.9 and agreement > before
    # the agent buffer is untouched by the imitating phase
    assert model.replay_buffer.size() == 0


class CollectKeys(KVWriter):
    def __init__(self):
        self.keys = set()

    def write(self, key_values, key_excluded, step=0):
        self.keys |= set(key_values)

    def close(self):
        pass


def test_learn_runs_both_phases_and_logs(cartpole_demos):
    writer = CollectKeys()
    model = small_model(demonstrations=cartpole_demos, pretrain_steps=20, demo_ratio=LinearForgetting(10))
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(300, log_interval=1)
    assert model.pretrain_steps_done == 20
    assert model.num_episodes == model._episode_num > 0
    assert model.replay_buffer.size() == 300
    assert model.current_demo_ratio() == pytest.approx(max(0.0, 1.0 - model.num_episodes / 10))
    expected = {f"train/{name}" for name in ("td_loss", "nstep_loss", "margin_loss", "l2_loss", "loss")}
    expected |= {"train/demo_ratio", "train/demo_fraction_sampled", "train/mean_priority_demo", "train/beta"}
    expected |= {"pretrain/td_loss", "pretrain/margin_loss", "pretrain/steps", "rollout/episodes"}
    assert expected <= writer.keys
    model.learn(100, reset_num_timesteps=True)
    assert model.pretrain_steps_done == 20  # not repeated
    assert model.forging_timesteps == 400


def test_dqfd_mode(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, buffer_mode="dqfd")
    model.learn(300)
    assert model.current_demo_ratio() is None
    buffer = model.replay_buffer
    demo_mass, agent_mass = buffer.demo.total_priority, buffer.agent.total_priority
    assert model.logger.name_to_value["train/demo_ratio"] == pytest.approx(demo_mass / (demo_mass + agent_mass))
    demo_leaves = buffer.demo.tree.levels[0][: buffer.num_demo_transitions]
    assert demo_leaves.min() >= 1.0**model.prioritized_alpha - 1e-12  # eps_demo's bonus keeps them


class DictCartPole(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        box = env.observation_space
        self.observation_space = spaces.Dict(
            {"cart": spaces.Box(box.low[:2], box.high[:2]), "pole": spaces.Box(box.low[2:], box.high[2:])}
        )

    def observation(self, obs):
        return {"cart": obs[:2], "pole": obs[2:]}


def test_dict_observations():
    env = DictCartPole(gym.make("CartPole-v1", max_episode_steps=100))
    demos = [
        Episode(obs={"cart": e.obs[:, :2], "pole": e.obs[:, 2:]}, acts=e.acts, rews=e.rews, terminated=e.terminated)
        for e in roll_out(gym.make("CartPole-v1", max_episode_steps=100), cartpole_controller, 2, seed=0)
    ]
    kwargs = dict(pretrain_steps=10, learning_starts=0, n_step=3, policy_kwargs=dict(n_quantiles=5))
    model = ForgERQRDQN("MultiInputPolicy", env, demonstrations=demos, **kwargs)
    model.learn(100)
    assert model.pretrain_steps_done == 10 and model.replay_buffer.size() == 100


# ---------------------------------------------------------------------------- save / load


def test_save_load_continues_identically(tmp_path, cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, pretrain_steps=20, demo_ratio="linear(30)", batch_size=16)
    model.learn(300)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = ForgERQRDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert type(loaded.demo_ratio) is type(model.demo_ratio)
    assert loaded.num_episodes == model.num_episodes and loaded.forging_timesteps == model.forging_timesteps
    assert loaded.pretrain_steps_done == 20
    assert loaded.current_demo_ratio() == model.current_demo_ratio()
    assert loaded.n_quantiles == 10
    assert loaded.policy.optimizer.defaults["eps"] == pytest.approx(0.01 / 16)
    np.testing.assert_array_equal(loaded.replay_buffer.agent.tree.levels[0], model.replay_buffer.agent.tree.levels[0])
    for m in (model, loaded):
        m.set_logger(Logger(folder=None, output_formats=[]))
        m.train(gradient_steps=10, batch_size=16)
    for a, b in zip(model.policy.parameters(), loaded.policy.parameters()):
        assert th.equal(a, b)
    # a loaded model gets its demonstrations back from the zip and does not repeat the imitating phase
    loaded = ForgERQRDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    loaded.learn(10)
    assert loaded.pretrain_steps_done == 20
    assert loaded.replay_buffer.num_demo_transitions == sum(len(e) for e in cartpole_demos)


# ---------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_step=0),
        dict(n_steps=3),
        dict(demo_ratio="linaer(50)"),
        dict(buffer_mode="dqdf"),
        dict(margin_normalization="mean"),
        dict(eps_demo=0.0),
        dict(exploration_decay=1.5),
        dict(optimize_memory_usage=True),
        dict(replay_buffer_class=ReplayBuffer),
    ],
)
def test_bad_arguments_raise_the_same_value_errors_as_forger_dqn(kwargs):
    with pytest.raises(ValueError) as dqn_error:
        ForgERDQN("MlpPolicy", "CartPole-v1", **kwargs)
    with pytest.raises(ValueError) as qrdqn_error:
        ForgERQRDQN("MlpPolicy", "CartPole-v1", **kwargs)
    # the same message, naming the learner it came from
    assert str(qrdqn_error.value) == str(dqn_error.value).replace("ForgERDQN", "ForgERQRDQN")
    assert next(iter(kwargs)) in str(qrdqn_error.value)


def test_pretrain_without_demonstrations_is_a_clear_error():
    with pytest.raises(ValueError, match="demonstrations"):
        small_model().pretrain(10)


def test_no_clipping_still_checks_the_gradient_norm_also_after_load(tmp_path, cartpole_demos):
    # QR-DQN's max_grad_norm=None means no clipping; the divergence check still measures the norm, so it must not fail
    model = small_model(demonstrations=cartpole_demos, max_grad_norm=None)
    model.pretrain(3)
    model.save(tmp_path / "model")
    loaded = ForgERQRDQN.load(tmp_path / "model", max_grad_norm=None)
    loaded.set_demonstrations(cartpole_demos)
    before = [param.detach().clone() for param in loaded.quantile_net.parameters()]
    loaded.pretrain(3)
    assert any(not th.equal(old, new) for old, new in zip(before, loaded.quantile_net.parameters()))


# ---------------------------------------------------------------------------- learning


@pytest.mark.slow
def test_learns_cartpole_from_demonstrations_better_than_from_scratch(cartpole_demos):
    """A brief imitating phase on a scripted expert, then a short forging phase, against the same budget alone."""
    returns = {}
    for name, demos, pretrain_steps in (("forger", cartpole_demos, 1500), ("scratch", None, 0)):
        model = small_model(
            demonstrations=demos,
            pretrain_steps=pretrain_steps,
            demo_ratio="linear(30)",
            learning_rate=1e-3,
            target_update_interval=500,
            policy_kwargs=dict(net_arch=[64, 64], n_quantiles=10),
        )
        model.learn(1000)
        returns[name], _ = evaluate_policy(model, gym.make("CartPole-v1"), n_eval_episodes=5, warn=False)
    assert returns["forger"] >= 400
    assert returns["forger"] > 2 * returns["scratch"]


def test_both_learners_take_every_forger_setting_with_the_same_default():
    import inspect

    from sb3_forger.forger.learner import FORGER_DEFAULTS

    for learner in (ForgERDQN, ForgERQRDQN):
        parameters = inspect.signature(learner.__init__).parameters
        assert {name: parameters[name].default for name in FORGER_DEFAULTS} == FORGER_DEFAULTS, learner.__name__
