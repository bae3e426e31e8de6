import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("Box2D")

from sb3_forger.experts.car_racing import CarRacingExpert, car_racing_env_id  # noqa: E402

N_STEPS = 300


def _drive(expert_factory, seed=0, blank_pixels=False):
    """Run one seeded episode of ``N_STEPS`` steps; return (return, tiles visited, actions)."""
    env = gym.make(car_racing_env_id(), max_episode_steps=N_STEPS)
    expert = expert_factory(env)
    obs, _ = env.reset(seed=seed)
    total, actions = 0.0, []
    for _ in range(N_STEPS):
        action = expert(np.zeros_like(obs) if blank_pixels else obs)
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        if terminated or truncated:
            break
    tiles = env.unwrapped.tile_visited_count
    env.close()
    return total, tiles, np.array(actions)


@pytest.fixture(scope="module")
def expert_run():
    return _drive(lambda env: CarRacingExpert(env))


def test_car_racing_expert_makes_fast_progress(expert_run):
    total, tiles, actions = expert_run
    # Measured on seed 0 (319 tiles, gymnasium 0.29.1): 106 tiles and a return of 302.3 after 300 steps, against
    # 8 tiles and -4.9 for uniformly random actions (epsilon=1).
    assert tiles >= 80
    assert total >= 230.0
    assert actions.shape == (N_STEPS, 3) and actions.dtype == np.float32
    low, high = np.array([-1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    assert np.all(actions >= low) and np.all(actions <= high)


def test_car_racing_expert_ignores_the_pixels(expert_run):
    total, tiles, actions = _drive(lambda env: CarRacingExpert(env), blank_pixels=True)
    assert tiles == expert_run[1]
    np.testing.assert_array_equal(actions, expert_run[2])


def test_car_racing_expert_epsilon_one_is_much_worse(expert_run):
    total, tiles, actions = _drive(lambda env: CarRacingExpert(env, epsilon=1.0, seed=0))
    assert tiles <= 30 and tiles <= expert_run[1] / 3
    assert total <= 100.0 and total <= expert_run[0] - 150.0
    assert np.ptp(actions[:, 0]) > 1.5


def test_car_racing_expert_rejects_bad_arguments():
    env = gym.make(car_racing_env_id())
    with pytest.raises(ValueError, match="epsilon"):
        CarRacingExpert(env, epsilon=1.5)
    with pytest.raises(ValueError, match="continuous"):
        CarRacingExpert(gym.make(car_racing_env_id(), continuous=False))
    with pytest.raises(TypeError, match="CarRacing"):
        CarRacingExpert(gym.make("CartPole-v1"))
