"""The Crafter benchmark's demonstrations, recorded once into the data folder."""

import dataclasses
import os
import time
from typing import Any, Callable, List, Optional, Sequence

import gymnasium as gym
import numpy as np

from harness.crafter.constants import ENV_ID
from harness.crafter.scores import count_items
from harness.crafter.settings import CrafterSettings
from sb3_forger.envs.crafter import INVENTORY_KEYS

# ----------------------------------------------------------------------------------------------------------------
# Demonstrations
# ----------------------------------------------------------------------------------------------------------------


def _demo_file_name(settings: CrafterSettings) -> str:
    # the pixel env keeps the name its files were recorded under; any other env is named in the file
    env = "" if settings.demo_env_id == ENV_ID else "-" + settings.demo_env_id.split("/")[-1]
    return (
        f"crafter-benchmark{env}-eps{settings.demo_noise:g}-n{settings.n_demos}-seed{settings.demo_first_seed}"
        f"-T{settings.demo_max_steps}.npz"
    )


def demonstrator_actor(env: gym.Env, settings: CrafterSettings, seed: int) -> Any:
    from sb3_forger.experts.crafter import CrafterExpert
    from sb3_forger.experts.noise import NoisyExpert

    return NoisyExpert(CrafterExpert(env, seed=seed), env.action_space, mode="epsilon", level=settings.demo_noise, seed=seed)


def ensure_crafter_demonstrations(settings: CrafterSettings, data_dir: str, log: Callable[[str], None] = print) -> str:
    """
    The path of the demonstrations of ``settings``, recorded first if the file does not exist yet.

    ``n_demos`` episodes on ``demo_env_id`` of :class:`~sb3_forger.experts.crafter.CrafterExpert` under
    :class:`~sb3_forger.experts.noise.NoisyExpert` epsilon noise (``demo_noise``), the first in the world of
    ``reset(seed=demo_first_seed)``, each cut at ``demo_max_steps``. The infos are kept with the inventory and the
    achievements only. The file name holds the settings, and it is written atomically, so a recording interrupted
    half-way leaves no file and a finished one is never recorded again.

    :param settings: The settings.
    :param data_dir: Folder of the file.
    :param log: Where a progress line goes.
    :return: The ``.npz`` path.
    """
    from sb3_forger.demonstrations import save_demonstrations_npz
    from sb3_forger.experts.rollouts import collect_episodes

    path = os.path.join(data_dir, _demo_file_name(settings))
    if os.path.isfile(path):
        return path
    os.makedirs(data_dir, exist_ok=True)
    start = time.time()
    env = gym.make(settings.demo_env_id, max_episode_steps=settings.demo_max_steps)
    demonstrator = demonstrator_actor(env, settings, settings.demo_first_seed)
    episodes, final = [], []
    for i in range(settings.n_demos):
        demonstrator.start_episode()
        seed = settings.demo_first_seed + i
        episode = collect_episodes(env, demonstrator, 1, seed=seed)[0]
        episode.infos = [
            {
                "inventory": dict(info["inventory"]),
                "achievements": dict(info["achievements"]),
                **({"TimeLimit.truncated": info["TimeLimit.truncated"]} if "TimeLimit.truncated" in info else {}),
            }
            for info in episode.infos or []
        ]
        episodes.append(episode)
        final.append({"achievements": episode.infos[-1]["achievements"]})
    env.close()
    save_demonstrations_npz(episodes, path, include_infos=True)
    reached = count_items(final)
    log(f"recorded {len(episodes)} Crafter demonstrations in {time.time() - start:.0f} s -> {path}; items: {reached}")
    return path


# ----------------------------------------------------------------------------------------------------------------
# Crafter's own reward in demonstrations recorded with another
# ----------------------------------------------------------------------------------------------------------------


def crafter_rewards(episode: Any) -> np.ndarray:
    """
    Crafter's own reward at each step of a demonstration, from its infos: ``(health_{t+1} - health_t) / 10``, plus 1
    at each step that unlocks an achievement for the first time in the episode (one or more: crafter pays 1 per
    step, ``crafter.Env.step``).

    :param episode: An :class:`~sb3_forger.demonstrations.Episode` recorded from a Crafter env with its infos
        (``inventory`` and ``achievements`` after each step, as :func:`ensure_crafter_demonstrations` keeps them) and a
        ``Dict`` observation with the ``inventory`` vector, whose first row gives the health before the first step.
    :return: float32 rewards, one per step.
    """
    infos = episode.infos
    if infos is None or len(infos) != len(episode) or any("inventory" not in i or "achievements" not in i for i in infos):
        raise ValueError(
            "crafter_rewards needs each step's info with 'inventory' and 'achievements' (record the demonstrations "
            "from a Crafter env and save them with include_infos=True)"
        )
    if not isinstance(episode.obs, dict) or "inventory" not in episode.obs:
        raise ValueError("crafter_rewards reads the health before the first step from obs['inventory']: a Dict observation")
    health = np.array(
        [float(episode.obs["inventory"][0][INVENTORY_KEYS.index("health")])] + [float(i["inventory"]["health"]) for i in infos]
    )
    rewards = np.diff(health) / 10.0
    # a new world starts with every achievement at 0, and counts never go down: "first time" is "up from 0"
    unlocked_before: set = set()
    for t, info in enumerate(infos):
        unlocked = {name for name, count in info["achievements"].items() if count > 0}
        if unlocked - unlocked_before:
            rewards[t] += 1.0
        unlocked_before |= unlocked
    return rewards.astype(np.float32)


def with_crafter_rewards(episodes: Sequence[Any]) -> List[Any]:
    """
    Demonstrations recorded on an ObtainDiamond env, as if recorded on the same env with crafter's own reward
    (``sb3_forger/CrafterSymbolic-v0``, ``sb3_forger/Crafter-v0``): rewards from :func:`crafter_rewards`, and
    ``terminated`` only when the player died, since that env does not end the episode at the diamond (an episode cut
    there ends as a cut).

    :param episodes: The demonstrations.
    :return: New :class:`~sb3_forger.demonstrations.Episode` s (the observations and infos shared with the input).
    """
    relabelled = []
    for episode in episodes:
        last: Optional[dict] = episode.infos[-1] if episode.infos else None
        died = bool(last is not None and last["inventory"]["health"] <= 0)
        relabelled.append(
            dataclasses.replace(episode, rews=crafter_rewards(episode), terminated=bool(episode.terminated and died))
        )
    return relabelled
