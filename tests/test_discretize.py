import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_forger.demonstrations import Episode
from sb3_forger.envs.discretize import (
    CAR_RACING_ACTIONS,
    DiscreteActionWrapper,
    FrameSkipDiscretizer,
    NearestActionDiscretizer,
    get_discretizer,
    relabel_episode,
    relabel_episodes,
)

LL_BOX = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
CAR_BOX = spaces.Box(np.array([-1.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]), dtype=np.float64)


def _box2d_available() -> bool:
    try:
        import Box2D  # noqa: F401
    except ImportError:
        return False
    return True


def test_lunar_lander_nearest_action_hand_worked():
    discretizer = get_discretizer("lunar-lander-4", LL_BOX)
    actions = np.array([[0.1, 0.0], [-0.1, 0.0], [-1.0, -0.6], [-1.0, 0.4], [0.5, 0.9], [-0.5, 0.8]])
    index, dist = discretizer.map(actions)
    # main > 0 fires the main engine, |lateral| > 0.5 a side engine: the env's own thresholds
    assert index.tolist() == [2, 0, 1, 0, 2, 3]
    # distances are in units of the range (2 per dimension): (0.1, 0) -> (1, 0) is 0.9 / 2
    np.testing.assert_allclose(dist[:4], [0.45, 0.45, 0.2, 0.2])
    np.testing.assert_allclose(dist[4], np.hypot(0.25, 0.45))
    assert discretizer(np.array([0.7, 0.0])) == 2


def test_car_racing_nearest_action_hand_worked():
    discretizer = get_discretizer("car-racing-5", CAR_BOX)
    actions = np.array(
        [[0.0, 0.0, 0.0], [-0.9, 0.3, 0.0], [0.5, 0.0, 0.1], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.2, 0.15, 0.0]]
    )
    index, _ = discretizer.map(actions)
    assert index.tolist() == [0, 1, 2, 3, 4, 3]
    np.testing.assert_array_equal(discretizer.continuous_action(4), CAR_RACING_ACTIONS[4])


def test_metric_is_scaled_by_the_action_range():
    table = [[0.0, 0.0], [2.0, 1.0]]
    box = spaces.Box(np.array([-10.0, 0.0]), np.array([10.0, 1.0]), dtype=np.float64)
    action = np.array([[5.0, 0.4]])
    # plain Euclidean: 5.02 vs 3.06 -> 1; divided by the ranges (20, 1): 0.472 vs 0.618 -> 0
    assert NearestActionDiscretizer(table).map(action)[0].tolist() == [1]
    assert NearestActionDiscretizer(table, box).map(action)[0].tolist() == [0]
    assert NearestActionDiscretizer(table, box, normalize=False).map(action)[0].tolist() == [1]


def test_ties_go_to_the_lowest_index():
    discretizer = NearestActionDiscretizer([[-1.0], [1.0]])
    assert discretizer.map(np.array([[0.0]]))[0].tolist() == [0]


def test_discretizer_must_match_the_action_space():
    with pytest.raises(ValueError, match="Unknown discretizer"):
        get_discretizer("nope", LL_BOX)
    with pytest.raises(ValueError, match="3-dimensional actions"):
        get_discretizer("car-racing-5", LL_BOX)
    with pytest.raises(ValueError, match="continuous"):
        get_discretizer("lunar-lander-4", spaces.Discrete(4))
    with pytest.raises(ValueError, match="outside the action space"):
        NearestActionDiscretizer([[2.0, 0.0]], LL_BOX)
    with pytest.raises(ValueError, match="shape"):
        get_discretizer("lunar-lander-4", LL_BOX).map(np.zeros((3, 3)))


def test_discrete_action_wrapper_on_a_continuous_env():
    env = DiscreteActionWrapper(gym.make("MountainCarContinuous-v0"), [[-1.0], [0.0], [1.0]])
    assert env.action_space == spaces.Discrete(3)
    np.testing.assert_array_equal(env.action(2), np.array([1.0], dtype=np.float32))
    env.reset(seed=0)
    env.step(2)
    with pytest.raises(ValueError, match="1-dimensional"):
        DiscreteActionWrapper(gym.make("MountainCarContinuous-v0"), "lunar-lander-4")


@pytest.mark.skipif(not _box2d_available(), reason="Box2D is not installed")
def test_lunar_lander_wrapper_is_the_discrete_env():
    from sb3_forger.experts import lunar_lander_env_id

    wrapped = DiscreteActionWrapper(gym.make(lunar_lander_env_id(), continuous=True), "lunar-lander-4")
    discrete = gym.make(lunar_lander_env_id())
    obs_w, _ = wrapped.reset(seed=3)
    obs_d, _ = discrete.reset(seed=3)
    actions = np.random.default_rng(0).integers(4, size=60)
    for action in actions:
        obs_w, rew_w, term_w, _, _ = wrapped.step(int(action))
        obs_d, rew_d, term_d, _, _ = discrete.step(int(action))
        np.testing.assert_allclose(obs_w, obs_d, atol=1e-5)
        assert rew_w == pytest.approx(rew_d, abs=1e-4) and term_w == term_d
        if term_d:
            break


def test_relabel_keeps_alignment_and_reports_the_loss():
    obs = np.arange(4 * 8, dtype=np.float32).reshape(4, 8)
    acts = np.array([[1.0, 0.0], [-1.0, -1.0], [-0.2, 0.7]], dtype=np.float32)
    episode = Episode(
        obs=obs, acts=acts, rews=np.array([1.0, 2.0, 3.0], np.float32), terminated=True, infos=[{}, {}, {"a": 1}]
    )
    discretizer = get_discretizer("lunar-lander-4", LL_BOX)
    relabelled, dist = relabel_episode(episode, discretizer)
    assert relabelled.acts.tolist() == [2, 1, 3] and relabelled.acts.dtype == np.int64
    assert relabelled.obs is obs and relabelled.rews.tolist() == [1.0, 2.0, 3.0] and relabelled.terminated
    assert relabelled.infos[-1] == {"a": 1}
    np.testing.assert_allclose(dist, [0.0, 0.0, np.hypot(0.4, 0.15)])
    episodes, stats = relabel_episodes([episode, episode], discretizer)
    assert len(episodes) == 2 and stats.n_transitions == 6
    assert stats.counts == [0, 2, 2, 2]
    assert stats.mean_distance == pytest.approx(np.hypot(0.4, 0.15) / 3)
    assert stats.max_distance == pytest.approx(np.hypot(0.4, 0.15))
    assert stats.exact_fraction == pytest.approx(2 / 3)


def _minerl_like_actions():
    # 10 frames: windows [0, 4), [4, 8), [8, 10)
    return {
        "camera": np.array(
            [[2, 0], [2, 1], [1, 0], [0, 0], [0, 1], [0, 0], [1, 0], [0, 0], [0, -4], [0, -3]], dtype=np.float32
        ),
        "attack": np.array([1, 1, 0, 0, 1, 1, 1, 0, 1, 0]),
        "jump": np.array([0, 0, 0, 0, 0, 1, 0, 0, 0, 0]),
        "forward": np.array([0, 0, 1, 1, 1, 1, 1, 0, 0, 0]),
        "back": np.zeros(10, dtype=np.int64),
        "left": np.zeros(10, dtype=np.int64),
        "right": np.zeros(10, dtype=np.int64),
        "place": np.array(["none", "dirt", "dirt", "none", "none", "none", "none", "none", "none", "none"]),
    }


def test_frame_skip_aggregation_hand_worked():
    discretizer = FrameSkipDiscretizer(k=4, camera_threshold=5.0)
    aggregated, starts = discretizer.aggregate(_minerl_like_actions())
    assert starts.tolist() == [0, 4, 8]
    np.testing.assert_allclose(aggregated["camera"], [[5, 1], [1, 1], [0, -7]])  # summed
    assert aggregated["attack"].tolist() == [1, 1, 1]  # window 0 and 2 are ties: the first value seen wins
    assert aggregated["jump"].tolist() == [0, 0, 0]
    assert aggregated["forward"].tolist() == [0, 1, 0]
    assert aggregated["place"].tolist() == ["none", "none", "none"]  # tie "none"/"dirt": first seen


def test_frame_skip_priority_hand_worked():
    discretizer = FrameSkipDiscretizer(k=4, camera_threshold=5.0)
    result = discretizer.map(_minerl_like_actions())
    # window 0: camera pitch +5 reaches the threshold -> "camera +10 pitch" (entry 4) beats attack
    # window 1: camera below threshold, no jump, forward pressed -> "forward" (entry 1) beats attack
    # window 2: camera yaw -7 -> "camera -10 yaw" (entry 5)
    assert result.acts.tolist() == [4, 1, 5]
    np.testing.assert_allclose(result.camera_error, [np.hypot(5, 1), np.hypot(1, 1), 3.0])
    # window 0 loses attack (1 of 7 keys) ; window 1 loses attack; window 2 loses attack
    np.testing.assert_allclose(result.key_mismatch, [1 / 7, 1 / 7, 1 / 7])
    assert result.stats()["n_windows"] == 3


def test_frame_skip_jump_attack_and_default():
    discretizer = FrameSkipDiscretizer(k=2, camera_threshold=5.0)
    actions = {
        "camera": np.zeros((6, 2)),
        "jump": np.array([1, 1, 0, 0, 0, 0]),
        "forward": np.array([1, 1, 0, 0, 0, 0]),
        "attack": np.array([1, 1, 1, 1, 0, 0]),
    }
    # jump beats movement and attack -> forward+jump (entry 2); attack alone -> 0; nothing -> default (attack, 0)
    assert discretizer.map(actions).acts.tolist() == [2, 0, 0]
    no_attack_table = [{"forward": 1}, {"jump": 1}, {"camera": (0.0, 10.0)}]
    assert FrameSkipDiscretizer(no_attack_table, k=2, default=0).map(actions).acts.tolist() == [1, 0, 0]


def test_frame_skip_relabel_keeps_alignment():
    discretizer = FrameSkipDiscretizer(k=4)
    obs = np.arange(11, dtype=np.float32)[:, None]
    rews = np.arange(10, dtype=np.float32)
    episode, result = discretizer.relabel(obs, _minerl_like_actions(), rews, terminated=True)
    assert episode.obs[:, 0].tolist() == [0, 4, 8, 10]  # window starts, then the final observation
    assert episode.acts.tolist() == result.acts.tolist()
    assert episode.rews.tolist() == [0 + 1 + 2 + 3, 4 + 5 + 6 + 7, 8 + 9]
    with pytest.raises(ValueError, match="expected one reward per frame"):
        discretizer.relabel(obs, _minerl_like_actions(), rews[:9], terminated=True)
    with pytest.raises(ValueError, match="obs has 10 entries"):
        discretizer.relabel(obs[:10], _minerl_like_actions(), rews, terminated=True)


def test_frame_skip_bad_input():
    with pytest.raises(ValueError, match="k must be"):
        FrameSkipDiscretizer(k=0)
    with pytest.raises(ValueError, match="same number of frames"):
        FrameSkipDiscretizer().map({"camera": np.zeros((4, 2)), "attack": np.zeros(3)})
    with pytest.raises(ValueError, match="shape"):
        FrameSkipDiscretizer().map({"camera": np.zeros((4, 3))})
