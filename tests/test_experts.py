import gymnasium as gym
import numpy as np
import pytest

from sb3_forger.experts import (
    AcrobotExpert,
    CartPoleExpert,
    MountainCarExpert,
    SB3ModelExpert,
    evaluate_expert,
    load_sb3_model,
    rollout_policy,
)


def _box2d_available() -> bool:
    try:
        import Box2D  # noqa: F401
    except ImportError:
        return False
    return True


needs_box2d = pytest.mark.skipif(not _box2d_available(), reason="Box2D is not installed")


@pytest.mark.parametrize(
    "expert_cls, n_episodes, tolerance",
    [(CartPoleExpert, 2, 0.0), (MountainCarExpert, 10, 15.0), (AcrobotExpert, 10, 20.0)],
)
def test_scripted_expert_reaches_its_documented_return(expert_cls, n_episodes, tolerance):
    stats = evaluate_expert(expert_cls(), gym.make(expert_cls.ENV_ID), n_episodes=n_episodes, seed=0)
    assert stats["return_mean"] >= expert_cls.MEAN_RETURN - tolerance
    if expert_cls is CartPoleExpert:
        assert stats["return_min"] == 500.0


def test_scripted_expert_epsilon_noise():
    with pytest.raises(ValueError, match="epsilon"):
        CartPoleExpert(epsilon=1.5)
    obs = np.array([0.0, 0.0, 0.05, 0.0])
    assert CartPoleExpert()(obs) == 1
    random_expert = CartPoleExpert(epsilon=1.0, seed=0)
    actions = [random_expert(obs) for _ in range(200)]
    assert set(actions) == {0, 1}


@needs_box2d
def test_lunar_lander_continuous_expert_return():
    from sb3_forger.experts import LunarLanderExpert, lunar_lander_env_id

    env = gym.make(lunar_lander_env_id(), continuous=True)
    stats = evaluate_expert(LunarLanderExpert(env), env, n_episodes=2, seed=0)
    assert stats["return_mean"] > 200


@pytest.mark.imitation
def test_scripted_expert_works_with_imitation_rollout():
    rollout = pytest.importorskip("imitation.data.rollout")
    from imitation.data.wrappers import RolloutInfoWrapper
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: RolloutInfoWrapper(gym.make("MountainCar-v0"))] * 2)
    venv.seed(0)
    rng = np.random.default_rng(0)
    trajectories = rollout.rollout(
        rollout_policy(MountainCarExpert()), venv, rollout.make_min_episodes(2), rng=rng, exclude_infos=False
    )
    assert len(trajectories) >= 2
    for trajectory in trajectories:
        assert len(trajectory.obs) == len(trajectory.acts) + 1
        assert -200 <= trajectory.rews.sum() <= -80


def test_rollout_policy_is_batched():
    policy = rollout_policy(CartPoleExpert())
    obs = np.array([[0.0, 0.0, 0.05, 0.0], [0.0, 0.0, -0.05, 0.0]])
    actions, state = policy(obs, None, np.array([True, True]))
    assert actions.tolist() == [1, 0] and state is None


def test_sb3_model_expert_from_saved_zip(tmp_path):
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", "CartPole-v1", learning_starts=0, policy_kwargs=dict(net_arch=[8]), seed=0)
    path = tmp_path / "dqn_cartpole.zip"
    model.save(path)
    expert = SB3ModelExpert(str(path), seed=0)
    assert type(expert.model).__name__ == "DQN"  # guessed from the stored policy class
    obs = np.zeros(4, dtype=np.float32)
    action = expert(obs)
    assert isinstance(action, int) and action == int(model.predict(obs, deterministic=True)[0])
    stats = evaluate_expert(expert, gym.make("CartPole-v1"), n_episodes=1, seed=0)
    assert stats["return_mean"] > 0
    assert type(load_sb3_model(path, algo="DQN")).__name__ == "DQN"


def test_sb3_model_expert_bad_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="No saved model"):
        SB3ModelExpert(str(tmp_path / "missing.zip"))
    not_a_zip = tmp_path / "bad.zip"
    not_a_zip.write_text("hello")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model"):
        SB3ModelExpert(str(not_a_zip))
