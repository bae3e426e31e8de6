"""ForgERDQN: loss values, schedules, phases, save/load, SB3 integration, bad input."""

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_forger import ConstantRatio, ForgERDQN, LinearForgetting
from sb3_forger.demonstrations import Episode
from sb3_forger.dqn.policies import no_noise
from sb3_forger.experts.rollouts import collect_episodes
from sb3_forger.forger import ForgERReplaySamples
from sb3_forger.forger.losses import large_margin_loss


def cartpole_controller(obs):
    """Scripted CartPole expert: push towards the side the pole is falling to."""
    return int(obs[2] + 0.5 * obs[3] > 0)


@pytest.fixture(scope="module")
def cartpole_demos():
    return collect_episodes(gym.make("CartPole-v1", max_episode_steps=200), cartpole_controller, 3, seed=0)


def small_model(env="CartPole-v1", **kwargs):
    defaults = dict(learning_starts=0, buffer_size=5000, n_step=3, seed=0, policy_kwargs=dict(net_arch=[32, 32]))
    defaults.update(kwargs)
    return ForgERDQN("MlpPolicy", env, **defaults)


# ---------------------------------------------------------------------------- loss by hand


class TableQ(th.nn.Module):
    """Q(s, .) = table[s] for integer observations: every value of the loss is known in advance."""

    def __init__(self, table):
        super().__init__()
        self.table = th.nn.Parameter(th.tensor(table, dtype=th.float32))

    def forward(self, obs):
        return self.table[obs.long().squeeze(-1)]


def test_loss_terms_match_hand_computation():
    env = gym.make("CartPole-v1")
    model = ForgERDQN(
        "MlpPolicy", env, n_step=2, margin=0.4, lambda_nstep=0.5, lambda_margin=2.0, l2_coef=0.01, margin_normalization="demo"
    )
    online = [[1.0, 2.0], [0.5, 3.0], [4.0, 1.0], [0.0, 0.0]]
    target = [[10.0, 20.0], [30.0, 40.0], [50.0, 60.0], [0.0, 0.0]]
    model.q_net, model.q_net_target = TableQ(online), TableQ(target)

    def obs(*ids):
        return th.tensor(ids, dtype=th.float32).unsqueeze(1)

    batch = ForgERReplaySamples(
        observations=obs(0, 1),
        actions=th.tensor([0, 1]),
        next_observations=obs(1, 2),
        rewards=th.tensor([1.0, -1.0]),
        discounts=th.tensor([0.9, 0.0]),
        nstep_observations=obs(2, 3),
        nstep_returns=th.tensor([2.0, 5.0]),
        nstep_discounts=th.tensor([0.81, 0.0]),
        weights=th.tensor([1.0, 0.5]),
        margin_weights=th.tensor([1.0, 0.0]),
        indices=np.array([0, 0]),
        from_demo=np.array([True, False]),
    )
    loss, terms, td = model.compute_loss(batch)
    # item 0: s'=1, online argmax at s'=1 is action 1 -> target Q(1, 1) = 40 -> y1 = 1 + 0.9 * 40 = 37
    #         s+n=2, online argmax at 2 is action 0 -> target Q(2, 0) = 50 -> yn = 2 + 0.81 * 50 = 42.5
    #         Q(0, 0) = 1 -> td1 = 36, tdn = 41.5
    # item 1: terminal: y1 = -1, yn = 5, Q(1, 1) = 3 -> td1 = -4, tdn = 2
    np.testing.assert_allclose(td.numpy(), [36.0, -4.0])
    td_loss = (1.0 * 36**2 + 0.5 * 16) / 2
    nstep_loss = (1.0 * 41.5**2 + 0.5 * 4) / 2
    # margin on the demo item only: max(1 + 0, 2 + 0.4) - 1 = 1.4, averaged over the one demo sample
    margin_loss = 1.4
    l2_loss = sum(v * v for row in online for v in row)
    assert terms["td_loss"].item() == pytest.approx(td_loss)
    assert terms["nstep_loss"].item() == pytest.approx(nstep_loss)
    assert terms["margin_loss"].item() == pytest.approx(margin_loss)
    assert terms["l2_loss"].item() == pytest.approx(l2_loss)
    assert loss.item() == pytest.approx(td_loss + 0.5 * nstep_loss + 2.0 * margin_loss + 0.01 * l2_loss, rel=1e-6)

    model.margin_normalization = "batch"
    _, terms, _ = model.compute_loss(batch)
    assert terms["margin_loss"].item() == pytest.approx(1.4 / 2)

    # the update differentiates the whole loss, L2 term included
    model.margin_normalization = "demo"
    loss, _, _ = model.compute_loss(batch)
    model.backward(loss)
    fused = model.q_net.table.grad.clone()
    model.q_net.table.grad = None
    td_1 = th.tensor([37.0, -1.0]) - model.q_net.table[[0, 1], [0, 1]]
    td_n = th.tensor([42.5, 5.0]) - model.q_net.table[[0, 1], [0, 1]]
    table = model.q_net.table
    reference = (
        (th.tensor([1.0, 0.5]) * td_1**2).mean()
        + 0.5 * (th.tensor([1.0, 0.5]) * td_n**2).mean()
        + 2.0 * ((table[0] + th.tensor([0.0, 0.4])).max() - table[0, 0])
        + 0.01 * table.pow(2).sum()
    )
    reference.backward()
    assert th.allclose(fused, table.grad)


def test_the_hard_margin_loss_is_zero_when_expert_action_leads_by_the_margin_and_the_default_smooth_one_is_not():
    env = gym.make("CartPole-v1")
    hard = ForgERDQN("MlpPolicy", env, margin=0.4, margin_temperature=0.0)
    default = ForgERDQN("MlpPolicy", env, margin=0.4)
    for model in (hard, default):
        model.q_net = model.q_net_target = TableQ([[1.0, 0.5], [0.0, 0.0]])
    batch = ForgERReplaySamples(
        *(
            [th.zeros(1, 1), th.tensor([0]), th.zeros(1, 1), th.zeros(1), th.zeros(1), th.zeros(1, 1)]
            + [th.zeros(1), th.zeros(1), th.ones(1), th.ones(1), np.array([0]), np.array([True])]
        )
    )
    assert hard.compute_loss(batch)[1]["margin_loss"].item() == pytest.approx(0.0)  # 1.0 >= 0.5 + 0.4
    # the default temperature 0.1: logits [1.0, 0.9] / 0.1, so 0.1 * log(1 + exp(-1)) = 0.1 * 0.3132617
    assert default.margin_temperature == 0.1
    assert default.compute_loss(batch)[1]["margin_loss"].item() == pytest.approx(0.03132617, rel=1e-5)


def _demonstrated_actions_batch(actions):
    n = len(actions)
    zeros = th.zeros(n)
    return ForgERReplaySamples(
        *([th.zeros(n, 1), th.tensor(actions), th.zeros(n, 1), zeros, zeros, th.zeros(n, 1), zeros, zeros, th.ones(n)]
          + [th.ones(n), np.zeros(n, dtype=int), np.ones(n, dtype=bool)])
    )  # fmt: skip


def test_a_margin_temperature_makes_the_margin_loss_a_cross_entropy_with_the_margin():
    env = gym.make("CartPole-v1")
    model = ForgERDQN("MlpPolicy", env, margin=0.4, margin_temperature=0.2, margin_normalization="demo")
    model.q_net = model.q_net_target = TableQ([[1.0, 0.5], [0.0, 0.0]])
    _, terms, _ = model.compute_loss(_demonstrated_actions_batch([0]))
    # logits (Q + margin off the expert's action) / t = [1.0, 0.9] / 0.2: the loss is -t * log softmax(.)[0]
    # = 0.2 * log(1 + exp(-0.5)) = 0.2 * 0.4740770, where the hard max gives 0 (the test above)
    assert terms["margin_loss"].item() == pytest.approx(0.2 * 0.4740770, rel=1e-5)
    with pytest.raises(ValueError, match="margin_temperature"):
        ForgERDQN("MlpPolicy", env, margin_temperature=-0.1)


def test_a_model_saved_before_the_margin_temperature_existed_loads_with_the_hard_max_it_trained_with(tmp_path):
    import json
    import zipfile

    path = tmp_path / "model.zip"
    ForgERDQN("MlpPolicy", gym.make("CartPole-v1")).save(path)
    with zipfile.ZipFile(path) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    assert data.pop("margin_temperature") == 0.1  # today's default is saved ...
    files["data"] = json.dumps(data).encode()  # ... and a file written before the setting existed lacks it
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    assert ForgERDQN.load(path).margin_temperature == 0.0


def test_only_the_smooth_margin_ranks_an_action_demonstrated_less_than_half_the_time_first():
    # one state, its demonstrated actions 0, 1, 2 in shares 0.45, 0.30, 0.25 (a heavily noised demonstrator)
    batch = _demonstrated_actions_batch([0] * 9 + [1] * 6 + [2] * 5)
    n = 20
    # hard max: ties cost the margin, 0.4; action 0 ahead by the margin costs 0.55 * 2 * 0.4 = 0.44 (each of the
    # other actions' samples pays Q(0) + 0.4 - Q(a)), so the loss prefers to rank no action first
    assert large_margin_loss(th.zeros(n, 3), batch, 0.4, "batch").item() == pytest.approx(0.4)
    assert large_margin_loss(th.tensor([[0.4, 0.0, 0.0]]).expand(n, 3), batch, 0.4, "batch").item() == pytest.approx(0.44)

    def fitted(temperature):
        q = th.zeros(3, requires_grad=True)
        optimizer = th.optim.SGD([q], lr=0.1)
        for _ in range(2000):
            loss = large_margin_loss(q.expand(n, 3), batch, 0.4, "batch", temperature)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return q.detach()

    hard, smooth = fitted(0.0), fitted(0.4)
    assert float(hard.max() - hard.min()) < 0.1  # left near the ties
    assert smooth[0] > smooth[1] + 0.15 and smooth[1] > smooth[2]  # the shares' order


# ---------------------------------------------------------------------------- phases and schedules


def test_pretraining_copies_target_every_interval(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, target_update_interval=5, learning_rate=1e-2)

    def same():
        return all(th.equal(a, b) for a, b in zip(model.q_net.parameters(), model.q_net_target.parameters()))

    model.pretrain(4)
    assert not same()
    model.pretrain(1)
    assert same()
    assert model.pretrain_steps_done == 5
    # the agent buffer is untouched by the imitating phase
    assert model.replay_buffer.size() == 0


def _flushing_subnormals():
    return bool((th.tensor([1e-39], dtype=th.float32) * 1.0).item() == 0.0)


@pytest.mark.parametrize("flushing_before", [False, True])
def test_gradient_steps_flush_subnormals_and_restore_the_flag(cartpole_demos, flushing_before):
    # learning rate 0: Adam writes p + 0 back, which keeps a subnormal weight unless the CPU flushes it to zero
    model = small_model(demonstrations=cartpole_demos, learning_rate=0.0, l2_coef=0.0)
    model.learn(20)
    flags_inside = []
    step = model._gradient_step
    model._gradient_step = lambda *args, **kwargs: flags_inside.append(_flushing_subnormals()) or step(*args, **kwargs)
    first_layer = next(model.q_net.parameters())
    th.set_flush_denormal(flushing_before)
    try:
        for run_steps in (lambda: model.train(gradient_steps=2, batch_size=8), lambda: model.pretrain(2)):
            with th.no_grad():
                first_layer[0, 0] = 1e-39
            assert first_layer[0, 0].item() == pytest.approx(1e-39, rel=1e-3) or flushing_before
            run_steps()
            assert first_layer[0, 0].item() == 0.0
            assert _flushing_subnormals() is flushing_before
    finally:
        th.set_flush_denormal(False)
    assert flags_inside == [True] * 4


def test_learn_runs_remaining_pretraining_once_and_counts_episodes(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, pretrain_steps=30, demo_ratio=LinearForgetting(10))
    model.learn(300)
    assert model.pretrain_steps_done == 30
    episodes_after_first = model.num_episodes
    assert episodes_after_first == model._episode_num > 0
    model.learn(200, reset_num_timesteps=True)
    assert model.pretrain_steps_done == 30  # not repeated
    assert model.num_episodes == episodes_after_first + model._episode_num  # SB3 restarted its own count
    assert model.forging_timesteps == 500
    assert model.current_demo_ratio() == pytest.approx(max(0.0, 1.0 - model.num_episodes / 10))


def test_exploration_decays_per_episode(cartpole_demos):
    model = small_model(exploration_initial_eps=0.5, exploration_final_eps=0.05, exploration_decay=0.9)
    model.learn(400)
    assert model.exploration_rate == pytest.approx(max(0.05, 0.5 * 0.9**model.num_episodes))


def test_batches_follow_the_schedule(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, demo_ratio=ConstantRatio(0.25), batch_size=32)
    model.learn(100)
    batch = model.replay_buffer.sample(32, demo_ratio=model.current_demo_ratio())
    assert int(batch.from_demo.sum()) == 8


def test_dqfd_mode_keeps_demonstrations_with_priority_bonus(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, buffer_mode="dqfd")
    model.learn(300)
    assert model.current_demo_ratio() is None
    buffer = model.replay_buffer
    demo_mass, agent_mass = buffer.demo.total_priority, buffer.agent.total_priority
    assert buffer.demo_weight(None) == pytest.approx(demo_mass / (demo_mass + agent_mass))
    # every demonstration priority is at least eps_demo ** alpha
    demo_leaves = buffer.demo.tree.levels[0][: buffer.num_demo_transitions]
    assert demo_leaves.min() >= 1.0**model.prioritized_alpha - 1e-12


def test_logged_keys(cartpole_demos):
    class Collect(KVWriter):
        def __init__(self):
            self.keys = set()

        def write(self, key_values, key_excluded, step=0):
            self.keys |= set(key_values)

        def close(self):
            pass

    writer = Collect()
    model = small_model(demonstrations=cartpole_demos, pretrain_steps=20)
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(400, log_interval=1)
    expected = {f"train/{name}" for name in ("td_loss", "nstep_loss", "margin_loss", "l2_loss", "loss")}
    expected |= {"train/demo_ratio", "train/demo_fraction_sampled", "train/mean_priority_demo", "train/mean_priority_agent"}
    expected |= {"pretrain/td_loss", "pretrain/margin_loss", "pretrain/steps", "rollout/episodes"}
    assert expected <= writer.keys


def test_logged_loss_terms_are_step_means_and_l2_is_measured_on_the_updated_weights(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, l2_coef=0.01)
    model.set_logger(Logger(folder=None, output_formats=[]))
    steps = []
    original = model._gradient_step
    model._gradient_step = lambda *args: steps.append(original(*args)) or steps[-1]  # type: ignore[method-assign]
    model.train(gradient_steps=4, batch_size=16)
    logged = model.logger.name_to_value
    l2 = sum(float((param.detach() ** 2).sum()) for param in model.q_net.parameters())
    assert logged["train/l2_loss"] == pytest.approx(l2, rel=1e-5)
    for name in ("td_loss", "nstep_loss", "margin_loss"):
        assert logged[f"train/{name}"] == pytest.approx(np.mean([float(step[name]) for step in steps]), rel=1e-5)
    unregularised = np.mean([float(step["loss"]) for step in steps])
    assert logged["train/loss"] == pytest.approx(unregularised + 0.01 * l2, rel=1e-5)
    assert "l2_loss" not in steps[0]  # each step leaves the L2 value out


# ---------------------------------------------------------------------------- SB3 integration


def test_save_load_continues_identically(tmp_path, cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, pretrain_steps=20, demo_ratio="linear(30)")
    model.learn(300)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = ForgERDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert loaded.num_episodes == model.num_episodes
    assert loaded.forging_timesteps == model.forging_timesteps
    assert loaded.current_demo_ratio() == model.current_demo_ratio()
    np.testing.assert_array_equal(loaded.replay_buffer.demo.tree.levels[0], model.replay_buffer.demo.tree.levels[0])
    np.testing.assert_array_equal(loaded.replay_buffer.agent.tree.levels[0], model.replay_buffer.agent.tree.levels[0])
    for m in (model, loaded):
        m.set_logger(Logger(folder=None, output_formats=[]))
        m.train(gradient_steps=10, batch_size=32)
    for a, b in zip(model.policy.parameters(), loaded.policy.parameters()):
        assert th.equal(a, b)


def test_zip_carries_demonstrations_once(tmp_path, cartpole_demos):
    import json
    import zipfile

    model = small_model(demonstrations=cartpole_demos)
    model.save(tmp_path / "model")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        saved = set(json.loads(archive.read("data")))
    assert "demonstrations" in saved
    assert "replay_buffer" not in saved
    loaded = ForgERDQN.load(tmp_path / "model", env=gym.make("CartPole-v1"))
    loaded.learn(10)  # demonstrations come back from the zip
    assert loaded.replay_buffer.num_demo_transitions == sum(len(e) for e in cartpole_demos)


def test_checkpoint_callback_saves_both_buffers_and_resume(tmp_path, cartpole_demos):
    model = small_model(demonstrations=cartpole_demos)
    callback = CheckpointCallback(save_freq=200, save_path=str(tmp_path), name_prefix="ck", save_replay_buffer=True)
    model.learn(400, callback=callback)
    resumed = ForgERDQN.load(tmp_path / "ck_400_steps", env=gym.make("CartPole-v1"))
    resumed.load_replay_buffer(tmp_path / "ck_replay_buffer_400_steps")
    # SB3 calls the callback before storing the step's transition: the checkpoint holds 399 of them
    assert resumed.replay_buffer.size() == 399 and model.replay_buffer.size() == 400
    np.testing.assert_array_equal(resumed.replay_buffer.agent.actions[:399], model.replay_buffer.agent.actions[:399])
    assert resumed.replay_buffer.num_demo_transitions == model.replay_buffer.num_demo_transitions
    assert resumed.num_timesteps == resumed.forging_timesteps == 400
    resumed.learn(100, reset_num_timesteps=False)
    assert resumed.num_timesteps == 500 and resumed.forging_timesteps == 500
    resumed.learn(100, reset_num_timesteps=True)
    assert resumed.num_timesteps == 100 and resumed.forging_timesteps == 600


def test_seeded_runs_are_identical(cartpole_demos):
    params = []
    for _ in range(2):
        model = small_model(demonstrations=cartpole_demos, pretrain_steps=10, seed=3)
        model.learn(300)
        params.append(th.nn.utils.parameters_to_vector(model.policy.parameters()))
    assert th.equal(params[0], params[1])


def test_multi_env(cartpole_demos):
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    model = small_model(env, demonstrations=cartpole_demos, target_update_interval=30)
    model.learn(600)
    assert model.forging_timesteps == model.num_timesteps == 600
    assert model.replay_buffer.size() == 200
    assert model.num_episodes == model._episode_num
    batch = model.replay_buffer.sample(64, demo_ratio=0.0)
    assert not batch.from_demo.any()


class DictCartPole(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        box = env.observation_space
        self.observation_space = spaces.Dict(
            {"cart": spaces.Box(box.low[:2], box.high[:2]), "pole": spaces.Box(box.low[2:], box.high[2:])}
        )

    def observation(self, obs):
        return {"cart": obs[:2], "pole": obs[2:]}


def test_dict_observations_with_dict_demonstrations():
    env = DictCartPole(gym.make("CartPole-v1", max_episode_steps=100))
    demos = collect_episodes(env, lambda o: cartpole_controller(np.concatenate([o["cart"], o["pole"]])), 2, seed=0)
    model = ForgERDQN("MultiInputPolicy", env, demonstrations=demos, pretrain_steps=10, learning_starts=0, n_step=3)
    model.learn(200)
    batch = model.replay_buffer.sample(16, demo_ratio=0.5)
    assert set(batch.observations) == {"cart", "pole"}
    assert int(batch.from_demo.sum()) == 8


def test_noisy_dueling_policy_trains_and_reloads(tmp_path):
    model = small_model(policy_kwargs=dict(net_arch=[32], dueling=True, noisy=True))
    before = [p.clone() for p in model.q_net.parameters()]
    model.learn(200)
    assert any(not th.equal(a, b) for a, b in zip(before, model.q_net.parameters()))
    model.save(tmp_path / "noisy")
    loaded = ForgERDQN.load(tmp_path / "noisy")
    obs = th.zeros(4, 4)
    with no_noise(model.policy), no_noise(loaded.policy):
        assert th.allclose(model.q_net(obs), loaded.q_net(obs))


# ---------------------------------------------------------------------------- robustness


def test_priorities_stay_finite_and_positive_through_a_long_run(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos, demo_ratio="constant(0.3)", buffer_size=2000, learning_rate=1e-3)
    model.learn(4000)
    for store in (model.replay_buffer.agent, model.replay_buffer.demo):
        valid = np.flatnonzero(np.arange(store.buffer_size) != store.pos) if store.full else np.arange(store.pos)
        leaves = store.tree.levels[0][valid]
        assert np.all(np.isfinite(leaves)) and np.all(leaves > 0)
        assert math.isfinite(store.tree.total) and store.tree.total == pytest.approx(leaves.sum(), rel=1e-9)


@pytest.mark.slow
def test_learns_cartpole_from_scripted_demonstrations(cartpole_demos):
    """A brief imitating phase on a scripted expert, then a short forging phase: the greedy policy balances."""
    model = small_model(
        demonstrations=cartpole_demos,
        pretrain_steps=1500,
        demo_ratio="linear(30)",
        learning_rate=1e-3,
        target_update_interval=500,
        policy_kwargs=dict(net_arch=[64, 64]),
    )
    model.learn(1000)
    mean_return, _ = evaluate_policy(model, gym.make("CartPole-v1"), n_eval_episodes=5, warn=False)
    assert mean_return >= 400


# ---------------------------------------------------------------------------- bad input


def _episode(obs, acts, rews=None, terminated=True):
    acts = np.asarray(acts)
    return Episode(
        obs=np.asarray(obs, dtype=np.float32),
        acts=acts,
        rews=np.zeros(len(acts)) if rews is None else rews,
        terminated=terminated,
    )


@pytest.mark.parametrize(
    "demonstrations,match",
    [
        ([], "empty"),
        ([_episode(np.zeros((3, 4)), [0, 1, 0])], "T\\+1"),
        ([_episode(np.zeros((3, 5)), [0, 1])], "obs"),
        ([_episode(np.zeros((3, 4)), [0, 1], rews=np.array([0.0, np.nan]))], "rews"),
        ([_episode(np.full((3, 4), np.inf), [0, 1])], "obs"),
        ([_episode(np.zeros((3, 4)), [0.3, 0.7])], "discretiz"),
        ([_episode(np.zeros((3, 4)), [0, 5])], "acts"),
    ],
)
def test_bad_demonstrations_fail_before_training(demonstrations, match):
    with pytest.raises(ValueError, match=match):
        ForgERDQN("MlpPolicy", "CartPole-v1", demonstrations=demonstrations)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(demo_ratio="linaer(50)"), "demo_ratio"),
        (dict(demo_ratio="linear(50"), "demo_ratio"),
        (dict(buffer_mode="dqdf"), "buffer_mode"),
        (dict(n_step=0), "n_step"),
        (dict(margin_normalization="mean"), "margin_normalization"),
        (dict(eps_demo=0.0), "eps_demo"),
        (dict(exploration_decay=1.5), "exploration_decay"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ForgERDQN("MlpPolicy", "CartPole-v1", **kwargs)


def test_set_demonstrations_validates_before_changing_anything(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos)
    before = model.replay_buffer.demo
    with pytest.raises(ValueError, match="T\\+1"):
        model.set_demonstrations([_episode(np.zeros((3, 4)), [0, 1, 0])])
    assert model.replay_buffer.demo is before and model.demonstrations is not None
    model.set_demonstrations(cartpole_demos[:1])
    assert model.replay_buffer.num_demo_transitions == len(cartpole_demos[0])


def test_pretrain_without_demonstrations_is_a_clear_error():
    with pytest.raises(ValueError, match="demonstrations"):
        small_model().pretrain(10)


def test_other_replay_buffer_class_rejected():
    from stable_baselines3.common.buffers import ReplayBuffer

    with pytest.raises(ValueError, match="replay_buffer_class"):
        ForgERDQN("MlpPolicy", "CartPole-v1", replay_buffer_class=ReplayBuffer)


def test_demonstrations_path_round_trip(tmp_path, cartpole_demos):
    from sb3_forger.demonstrations import save_demonstrations_npz

    path = tmp_path / "demos.npz"
    save_demonstrations_npz(cartpole_demos, path)
    model = small_model(demonstrations=str(path))
    assert model.replay_buffer.num_demo_transitions == sum(len(e) for e in cartpole_demos)
    model.save(tmp_path / "m")
    # a path stays a path in the zip (the data is not copied into it)
    assert ForgERDQN.load(tmp_path / "m").demonstrations == str(path)


def test_namespace_demonstrations_are_duck_typed():
    trajectory = SimpleNamespace(
        obs=np.zeros((4, 4), np.float32), acts=np.array([0, 1, 0]), rews=np.ones(3), terminal=True, infos=None
    )
    model = small_model(demonstrations=[trajectory])
    assert model.replay_buffer.num_demo_transitions == 3


@pytest.mark.imitation
def test_imitation_trajectories_and_dataset_folder(tmp_path):
    pytest.importorskip("imitation.data.serialize")
    from imitation.data import rollout, serialize
    from imitation.data.types import TrajectoryWithRew
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: gym.make("CartPole-v1", max_episode_steps=50)])
    venv.seed(0)

    class Scripted:
        def __call__(self, obs, state, episode_start):
            return np.array([cartpole_controller(o) for o in obs]), None

    trajectories = rollout.generate_trajectories(
        Scripted(), venv, rollout.make_sample_until(min_episodes=2), rng=np.random.default_rng(0)
    )
    assert all(isinstance(t, TrajectoryWithRew) for t in trajectories)
    serialize.save(tmp_path / "demos", trajectories)
    n_transitions = sum(len(t.acts) for t in trajectories)
    for source in (trajectories, str(tmp_path / "demos")):
        model = small_model(demonstrations=source, pretrain_steps=5)
        assert model.replay_buffer.num_demo_transitions == n_transitions
        demo = model.replay_buffer.demo
        # the scripted policy balances for the whole 50-step limit: every recording ends in a truncation
        ends = np.flatnonzero(demo.episode_end[:n_transitions, 0])
        assert len(ends) == len(trajectories) and not demo.terminated[ends, 0].any()
        # obs[t] is paired with the action the controller took in it
        obs = demo.observations["obs"][:n_transitions, 0]
        expected = (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)
        np.testing.assert_array_equal(demo.actions[:n_transitions, 0], expected)


class TinyImageEnv(gym.Env):
    """40x40 RGB frames whose brightness is the step count; action 1 pays 1. Episodes last 8 steps."""

    observation_space = spaces.Box(0, 255, (40, 40, 3), dtype=np.uint8)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._frame(), {}

    def _frame(self):
        return np.full((40, 40, 3), 10 * self.t, dtype=np.uint8)

    def step(self, action):
        self.t += 1
        return self._frame(), float(action), False, self.t >= 8, {}


def test_cnn_policy_on_images_stores_uint8_once():
    demos = collect_episodes(TinyImageEnv(), lambda obs: 1, 3, seed=0)
    model = ForgERDQN(
        "CnnPolicy", TinyImageEnv(), demonstrations=demos, pretrain_steps=5, learning_starts=0, buffer_size=200, n_step=3
    )
    model.learn(64)
    agent = model.replay_buffer.agent
    # VecTransposeImage hands the buffer channel-first frames; they are kept as uint8, one per slot
    assert agent.observations["obs"].dtype == np.uint8
    assert agent.observations["obs"].shape == (201, 1, 3, 40, 40)
    batch = model.replay_buffer.sample(8, demo_ratio=0.0)
    # brightness encodes the step: the next observation is one step brighter, within the 8-step episodes
    brightness = batch.observations.float().mean(dim=(1, 2, 3)) / 10
    next_brightness = batch.next_observations.float().mean(dim=(1, 2, 3)) / 10
    assert th.equal(next_brightness, brightness + 1)


def test_set_env_and_parameters_round_trip(cartpole_demos):
    model = small_model(demonstrations=cartpole_demos)
    model.learn(100)
    params = model.get_parameters()
    assert {"policy", "policy.optimizer"} <= set(params)
    other = small_model(demonstrations=cartpole_demos, seed=5)
    other.set_parameters(params)
    obs = th.randn(7, 4)
    assert th.equal(model.q_net(obs), other.q_net(obs))
    model.set_env(make_vec_env("CartPole-v1", n_envs=1, seed=9))
    episodes = model.num_episodes
    model.learn(100, reset_num_timesteps=False)
    assert model.num_timesteps == 200 and model.num_episodes >= episodes


def test_interrupted_saves_keep_the_previous_files(tmp_path, cartpole_demos, monkeypatch):
    import stable_baselines3.common.save_util as save_util

    model = small_model(demonstrations=cartpole_demos)
    model.learn(100)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    saved_model, saved_buffer = (tmp_path / "model.zip").read_bytes(), (tmp_path / "buffer.pkl").read_bytes()
    model.learn(100)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(save_util.pickle, "dump", crash)
    monkeypatch.setattr(save_util.zipfile.ZipFile, "writestr", crash)
    for save in (lambda: model.save(tmp_path / "model"), lambda: model.save_replay_buffer(tmp_path / "buffer")):
        with pytest.raises(KeyboardInterrupt):
            save()
    assert (tmp_path / "model.zip").read_bytes() == saved_model
    assert (tmp_path / "buffer.pkl").read_bytes() == saved_buffer
    assert sorted(p.name for p in tmp_path.iterdir()) == ["buffer.pkl", "model.zip"]  # no partial files left


def test_relative_demonstration_path_is_kept_absolute(tmp_path, monkeypatch, cartpole_demos):
    from sb3_forger.demonstrations import save_demonstrations_npz

    monkeypatch.chdir(tmp_path)
    save_demonstrations_npz(cartpole_demos, "demos.npz")
    model = small_model(demonstrations="demos.npz")
    assert model.demonstrations == str(tmp_path / "demos.npz")
    model.save(tmp_path / "m")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    loaded = ForgERDQN.load(tmp_path / "m", env=gym.make("CartPole-v1"))
    loaded.learn(10)
    assert loaded.replay_buffer.num_demo_transitions == sum(len(e) for e in cartpole_demos)
