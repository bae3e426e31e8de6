"""
Playing Crafter episodes in seeded worlds and recording what each one unlocked, what took the player's health and
what killed it: the episode loop shared by the scripted expert's measurement and the benchmark's evaluation pool
(both in the Crafter benchmark, ``benchmarks/harness/crafter/``: ``evaluate_crafter_expert`` in
``expert_evaluation.py``, the trained agents' evaluation in ``training.py``).
"""

import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import gymnasium as gym
import numpy as np

from sb3_forger.envs.crafter import HEALTH_LOSS_CAUSES, TECH_TREE

__all__ = ["death_cause", "evaluate_policy_on_pool"]


def evaluate_policy_on_pool(
    act: Callable[[Dict[str, np.ndarray], bool], int],
    seeds: Sequence[int],
    max_episode_steps: Optional[int] = None,
    start_episode: Optional[Callable[[gym.Env], None]] = None,
    env: Optional[gym.Env] = None,
    env_id: str = "sb3_forger/CrafterObtainDiamond-v0",
    on_episode: Optional[Callable[[Dict[str, Any]], None]] = None,
) -> List[Dict[str, Any]]:
    """
    Play one episode in each world of ``seeds`` and record what it unlocked.

    :param act: ``act(obs, episode_start) -> action``.
    :param seeds: World seeds, one episode each (``reset(seed=s)``).
    :param max_episode_steps: Time limit of each episode, given to the env this function makes (default: the
        registration's).
    :param start_episode: Called with the env after each reset (e.g. to reset a noisy expert).
    :param env: The env to play in, with its own time limit (default ``gym.make(env_id, max_episode_steps=...)``,
        closed after).
    :param env_id: The registered Crafter id of the default env.
    :param on_episode: Called with each episode's record as soon as the episode ends (e.g. to print progress).
    :return: Per episode: ``seed``, ``length``, ``return``, ``died``, ``achievements`` (the counts at its end),
        ``first_step`` (tech tree achievement -> step it first happened), ``health_lost`` (cause -> health points it
        took over the episode, the env's ``info["health_lost"]`` summed), ``death_cause`` (see :func:`death_cause`;
        ``None`` when the player lived) and ``reset_seconds`` (the time the world took to build).
    """
    own_env = env is None
    if env is None:
        limit: Dict[str, Any] = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
        env = gym.make(env_id, **limit)
    records = []
    try:
        for seed in seeds:
            reset_start = time.time()
            obs, info = env.reset(seed=int(seed))
            reset_seconds = time.time() - reset_start
            if start_episode is not None:
                start_episode(env)
            first_step: Dict[str, int] = {}
            health_lost = dict.fromkeys(HEALTH_LOSS_CAUSES, 0)
            total, length, done, episode_start = 0.0, 0, False, True
            while not done:
                obs, reward, terminated, truncated, info = env.step(act(obs, episode_start))
                episode_start = False
                total += float(reward)
                length += 1
                done = bool(terminated or truncated)
                for name in TECH_TREE:
                    if name not in first_step and info["achievements"][name] > 0:
                        first_step[name] = length
                for cause, points in info["health_lost"].items():
                    health_lost[cause] += int(points)
            died = bool(info["inventory"]["health"] <= 0)
            records.append(
                {
                    "seed": int(seed),
                    "length": length,
                    "return": total,
                    "died": died,
                    "achievements": {k: int(v) for k, v in info["achievements"].items()},
                    "first_step": first_step,
                    "health_lost": health_lost,
                    "death_cause": death_cause(info["health_lost"]) if died else None,
                    "reset_seconds": reset_seconds,
                }
            )
            if on_episode is not None:
                on_episode(records[-1])
    finally:
        if own_env:
            env.close()
    return records


def death_cause(last_step_lost: Mapping[str, int]) -> str:
    """
    What took the player's last health point, from the ``info["health_lost"]`` of the step it died in.

    Within a crafter step the player's own update comes first (its move, so lava, then the needs tick), the hits of
    zombies and arrows after it: a death step with lava is a lava death, one with hits a death by hits (they came
    last), and one with neither a death by needs.

    :param last_step_lost: Cause (:data:`~sb3_forger.envs.crafter.HEALTH_LOSS_CAUSES`) -> points lost in that step.
    :return: One of the causes.
    """
    for cause in ("lava", "attack_asleep", "attack", "needs"):
        if last_step_lost.get(cause, 0) > 0:
            return cause
    raise ValueError(f"the player died in a step that lost no health ({dict(last_step_lost)}): pass that step's info")
