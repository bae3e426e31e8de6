"""The scripted Crafter expert's per-item success rates (:class:`~sb3_forger.experts.crafter.CrafterExpert`)."""

import time
from typing import Any, Dict, Optional

import gymnasium as gym
import numpy as np

from harness.crafter.constants import ENV_ID
from sb3_forger.envs.crafter import TECH_TREE
from sb3_forger.envs.crafter_episodes import evaluate_policy_on_pool
from sb3_forger.experts.crafter import CrafterExpert
from sb3_forger.experts.noise import NoisyExpert


def evaluate_crafter_expert(
    n_episodes: int = 100,
    seed: int = 0,
    env_id: str = ENV_ID,
    max_episode_steps: Optional[int] = None,
    noise: float = 0.0,
    verbose: bool = False,
    **expert_kwargs: Any,
) -> Dict[str, Any]:
    """
    Per-item success of :class:`~sb3_forger.experts.crafter.CrafterExpert`: episode ``i`` is played in the world of
    ``reset(seed=seed + i)``.

    Example (the 100-episode measurement: a few seconds per episode that finds a diamond, world generation ~3 s
    included; an episode without a reachable diamond can run to the 10000-step limit, ~2 min), from the repository
    root (``benchmarks/crafter_expert.py`` runs it one resumable episode at a time)::

        PYTHONPATH=benchmarks python -c "from harness.crafter.expert_evaluation import evaluate_crafter_expert
        print(evaluate_crafter_expert(100, seed=0, verbose=True))"

    :param n_episodes: Number of episodes.
    :param seed: Seed of the first episode's world (the following ones use ``seed + 1``, ...).
    :param env_id: The registered Crafter id.
    :param max_episode_steps: Time limit (default: the registration's, 10000 steps).
    :param noise: Level of :class:`~sb3_forger.experts.noise.NoisyExpert`'s ``"epsilon"`` noise (0: the expert alone).
    :param verbose: Print one line per episode.
    :param expert_kwargs: Passed to :class:`~sb3_forger.experts.crafter.CrafterExpert`.
    :return: ``n_episodes``; ``success`` (achievement of :data:`~sb3_forger.envs.crafter.TECH_TREE` -> number of
        episodes that reached it) and ``success_rate``; ``length_mean``; ``return_mean``; ``deaths`` (episodes that
        ended with health 0); ``seconds``; ``episodes`` (per episode, see
        :func:`~sb3_forger.envs.crafter_episodes.evaluate_policy_on_pool`: ``seed``, ``length``, ``return``, ``died``,
        ``achievements``, ``first_step`` (achievement -> step it first happened), ``health_lost``, ``death_cause`` and
        ``reset_seconds``).
    """
    kwargs: Dict[str, Any] = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
    env = gym.make(env_id, **kwargs)
    expert = CrafterExpert(env, seed=seed, **expert_kwargs)
    policy: Any = expert
    if noise > 0.0:
        policy = NoisyExpert(expert, env.action_space, mode="epsilon", level=noise, seed=seed)

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        return int(policy(obs))

    def start_episode(env: gym.Env) -> None:
        if isinstance(policy, NoisyExpert):
            policy.start_episode()

    def report(episode: Dict[str, Any]) -> None:
        reached = [k for k in TECH_TREE if k in episode["first_step"]]
        print(
            f"episode {episode['seed'] - seed} (seed {episode['seed']}): {episode['length']} steps, return "
            f"{episode['return']:.0f}, died {episode['died']}, last item {reached[-1] if reached else None}, "
            f"{episode['first_step']}",
            flush=True,
        )

    start = time.time()
    try:
        episodes = evaluate_policy_on_pool(
            act, range(seed, seed + n_episodes), start_episode=start_episode, env=env, on_episode=report if verbose else None
        )
    finally:
        env.close()
    success = {k: sum(k in e["first_step"] for e in episodes) for k in TECH_TREE}
    return {
        "n_episodes": n_episodes,
        "success": success,
        "success_rate": {k: v / max(1, n_episodes) for k, v in success.items()},
        "length_mean": float(np.mean([e["length"] for e in episodes])) if episodes else 0.0,
        "return_mean": float(np.mean([e["return"] for e in episodes])) if episodes else 0.0,
        "deaths": sum(e["died"] for e in episodes),
        "seconds": time.time() - start,
        "episodes": episodes,
    }
