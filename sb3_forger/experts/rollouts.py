"""
Recording episodes of a policy (an expert, noisy or not) in a gymnasium environment.
"""

import sys
from collections.abc import Mapping
from typing import Any, Callable, List, Optional

import gymnasium as gym
import numpy as np

from sb3_forger.demonstrations.episode import TRUNCATION_KEY, Episode, ObsType


def _stack_obs(obs_list: List[Any]) -> ObsType:
    if isinstance(obs_list[0], Mapping):
        return {str(key): np.stack([np.asarray(obs[key]) for obs in obs_list]) for key in obs_list[0]}
    return np.stack([np.asarray(obs) for obs in obs_list])


def _is_vectorised(env: Any) -> bool:
    """Whether ``env`` is a gymnasium VectorEnv or a Stable-Baselines3 VecEnv (checked without touching wrappers)."""
    if isinstance(env, gym.vector.VectorEnv):
        return True
    # An SB3 VecEnv can only exist once its module is imported: no need to import (torch-heavy) SB3 here.
    vec_env_module = sys.modules.get("stable_baselines3.common.vec_env.base_vec_env")
    vec_env_class = getattr(vec_env_module, "VecEnv", None)
    return vec_env_class is not None and isinstance(env, vec_env_class)


def collect_episodes(
    env: gym.Env,
    policy: Callable[[Any], Any],
    n_episodes: int,
    seed: Optional[int] = None,
    progress_bar: bool = False,
) -> List[Episode]:
    """
    Record episodes of a policy in a single (non-vectorised) gymnasium environment.

    An episode ends when the environment reports ``terminated`` or ``truncated``. :attr:`Episode.terminated` is
    ``True`` only for a true termination. Each step's info dict is kept (a shallow copy), and the last one gets
    ``"TimeLimit.truncated"`` (``truncated and not terminated``, as in Stable-Baselines3's VecEnvs), so the
    distinction also survives conversion to imitation trajectories. ``Dict`` observations are stored as dicts of
    arrays.

    :param env: A gymnasium environment (not a VecEnv); it must end its episodes (e.g. with a ``TimeLimit``).
    :param policy: Function from one observation to one action, e.g. :class:`sb3_forger.experts.LunarLanderExpert`
        or ``lambda obs: model.predict(obs, deterministic=True)[0]``.
    :param n_episodes: Number of episodes to record.
    :param seed: Seed of the first ``reset`` (later resets continue the environment's random stream) and of the
        action space's sampler.
    :param progress_bar: Whether to show a tqdm progress bar over episodes.
    :return: The recorded episodes.
    """
    if _is_vectorised(env):
        raise TypeError(
            "collect_episodes records from a single gymnasium environment; got a vectorised environment "
            f"({type(env).__name__}): pass one of its sub-environments, or gym.make(env_id)"
        )
    if n_episodes < 0:
        raise ValueError(f"n_episodes must be non-negative, got {n_episodes}")
    if seed is not None:
        env.action_space.seed(seed)
    iterator: Any = range(n_episodes)
    if progress_bar:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc="collecting demonstrations", unit="episode")
    episodes: List[Episode] = []
    for episode_index in iterator:
        obs, _ = env.reset(seed=seed if episode_index == 0 else None)
        obs_list, acts_list, rews_list, infos = [obs], [], [], []
        while True:
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            obs_list.append(obs)
            acts_list.append(np.asarray(action))
            rews_list.append(float(reward))
            info = dict(info)
            done = bool(terminated) or bool(truncated)
            if done:
                info[TRUNCATION_KEY] = bool(truncated) and not bool(terminated)
            infos.append(info)
            if done:
                break
        episodes.append(
            Episode(
                obs=_stack_obs(obs_list),
                acts=np.stack(acts_list),
                rews=np.asarray(rews_list, dtype=np.float32),
                terminated=bool(terminated),
                infos=infos,
            )
        )
    return episodes
