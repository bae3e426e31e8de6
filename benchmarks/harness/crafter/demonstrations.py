"""The Crafter benchmark's demonstrations, recorded once into the data folder."""

import os
import time
from typing import Any, Callable

import gymnasium as gym

from harness.crafter.constants import ENV_ID
from harness.crafter.scores import count_items
from harness.crafter.settings import CrafterSettings

# ----------------------------------------------------------------------------------------------------------------
# Demonstrations
# ----------------------------------------------------------------------------------------------------------------


def _demo_file_name(settings: CrafterSettings) -> str:
    return (
        f"crafter-benchmark-eps{settings.demo_noise:g}-n{settings.n_demos}-seed{settings.demo_first_seed}"
        f"-T{settings.demo_max_steps}.npz"
    )


def demonstrator_actor(env: gym.Env, settings: CrafterSettings, seed: int) -> Any:
    from sb3_forger.experts.crafter import CrafterExpert
    from sb3_forger.experts.noise import NoisyExpert

    return NoisyExpert(CrafterExpert(env, seed=seed), env.action_space, mode="epsilon", level=settings.demo_noise, seed=seed)


def ensure_crafter_demonstrations(settings: CrafterSettings, data_dir: str, log: Callable[[str], None] = print) -> str:
    """
    The path of the demonstrations of ``settings``, recorded first if the file does not exist yet.

    ``n_demos`` episodes of :class:`~sb3_forger.experts.crafter.CrafterExpert` under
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
    env = gym.make(ENV_ID, max_episode_steps=settings.demo_max_steps)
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
