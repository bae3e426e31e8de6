"""
Demonstrators that run offline, used to build demonstration datasets.

Every expert is a callable ``obs -> action`` for one (unbatched) observation; :func:`rollout_policy` turns it into
the batched policy callable that ``imitation.data.rollout`` expects, and :func:`evaluate_expert` measures its return.
"""

from typing import Any, Callable, Dict, Optional, Tuple

import gymnasium as gym
import numpy as np

from sb3_forger.experts.car_racing import CarRacingExpert, car_racing_env_id
from sb3_forger.experts.classic_control import AcrobotExpert, CartPoleExpert, MountainCarExpert, ScriptedExpert
from sb3_forger.experts.crafter import CrafterExpert
from sb3_forger.experts.lunar_lander import LunarLanderExpert, lunar_lander_env_id
from sb3_forger.experts.sb3_model import SB3ModelExpert, load_sb3_model

__all__ = [
    "CrafterExpert",
    "AcrobotExpert",
    "CarRacingExpert",
    "car_racing_env_id",
    "CartPoleExpert",
    "LunarLanderExpert",
    "MountainCarExpert",
    "SB3ModelExpert",
    "ScriptedExpert",
    "evaluate_expert",
    "load_sb3_model",
    "lunar_lander_env_id",
    "rollout_policy",
]


def rollout_policy(expert: Callable[[Any], Any]) -> Callable[..., Tuple[np.ndarray, None]]:
    """
    Wrap a single-observation expert as a policy for ``imitation.data.rollout.rollout`` /
    ``generate_trajectories``: a callable ``(observations, states, episode_starts) -> (actions, None)`` over a
    batch of observations (one per sub-environment of the VecEnv).

    :param expert: Callable ``obs -> action``.
    :return: The batched policy.
    """

    def policy(observations: Any, states: Any = None, episode_starts: Optional[np.ndarray] = None) -> Tuple[np.ndarray, None]:
        if isinstance(observations, dict):
            n = len(next(iter(observations.values())))
            batch = [{key: value[i] for key, value in observations.items()} for i in range(n)]
        else:
            batch = list(np.asarray(observations))
        return np.stack([np.asarray(expert(obs)) for obs in batch]), None

    return policy


def evaluate_expert(
    expert: Callable[[Any], Any], env: gym.Env, n_episodes: int = 10, seed: Optional[int] = 0
) -> Dict[str, float]:
    """
    Mean return of an expert, with :func:`sb3_forger.experts.rollouts.collect_episodes`.

    :param expert: Callable ``obs -> action``.
    :param env: A single gymnasium environment.
    :param n_episodes: Number of episodes.
    :param seed: Seed of the first reset (the following resets continue the environment's random stream).
    :return: ``return_mean``, ``return_std``, ``return_min``, ``return_max``, ``length_mean``.
    """
    from sb3_forger.experts.rollouts import collect_episodes

    returns, lengths = [], []
    for episode in collect_episodes(env, expert, n_episodes, seed=seed):
        returns.append(episode.episode_return)
        lengths.append(len(episode))
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "return_min": float(np.min(returns)),
        "return_max": float(np.max(returns)),
        "length_mean": float(np.mean(lengths)),
    }
