"""
The gymnasium ids of this package, registered with string entry points by ``import sb3_forger``, so that no
environment module (nor Box2D or crafter) is imported before ``gym.make``.
"""

from typing import Any, Dict, Optional, Tuple

import gymnasium as gym

_LUNAR_LANDER_IDS = ("LunarLander-v3", "LunarLander-v2")
_CAR_RACING_IDS = ("CarRacing-v3", "CarRacing-v2")
#: Every gymnasium id this package registers: id -> (entry point, keyword arguments, ``max_episode_steps``). Entry
#: points are strings, so no environment module (nor Box2D or crafter) is imported before ``gym.make``.
#: The discretized ids drive a continuous environment through the 4 actions of a nearest-action discretizer (see
#: :mod:`sb3_forger.envs.discretize`); the Crafter ids are :class:`sb3_forger.envs.crafter.CrafterEnv` with an
#: ObtainDiamond-like reward or Crafter's own (``pip install crafter``), each also with a symbolic observation instead
#: of pixels (:class:`sb3_forger.envs.crafter_symbolic.CrafterSymbolicEnv`, the ``CrafterSymbolic`` ids).
GYM_IDS: Dict[str, Tuple[str, Dict[str, Any], Optional[int]]] = {
    "sb3_forger/LunarLanderContinuousDiscretized-v0": (
        "sb3_forger.envs.discretized:make_discretized",
        {"env_ids": _LUNAR_LANDER_IDS, "discretizer": "lunar-lander-4", "env_kwargs": {"continuous": True}},
        None,
    ),
    "sb3_forger/CarRacingDiscretized-v0": (
        "sb3_forger.envs.discretized:make_discretized",
        {"env_ids": _CAR_RACING_IDS, "discretizer": "car-racing-4", "env_kwargs": {}},
        None,
    ),
    "sb3_forger/CrafterObtainDiamond-v0": (
        "sb3_forger.envs.crafter:CrafterEnv",
        {"reward": "obtain_diamond", "terminate_on_diamond": True},
        10_000,
    ),
    "sb3_forger/Crafter-v0": (
        "sb3_forger.envs.crafter:CrafterEnv",
        {"reward": "crafter", "terminate_on_diamond": False},
        10_000,
    ),
    "sb3_forger/CrafterSymbolicObtainDiamond-v0": (
        "sb3_forger.envs.crafter_symbolic:CrafterSymbolicEnv",
        {"reward": "obtain_diamond", "terminate_on_diamond": True},
        10_000,
    ),
    "sb3_forger/CrafterSymbolic-v0": (
        "sb3_forger.envs.crafter_symbolic:CrafterSymbolicEnv",
        {"reward": "crafter", "terminate_on_diamond": False},
        10_000,
    ),
}


def register_envs() -> None:
    """Register :data:`GYM_IDS` with gymnasium (idempotent; runs when ``sb3_forger`` is imported)."""
    for env_id, (entry_point, kwargs, max_episode_steps) in GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry_point, kwargs=dict(kwargs), max_episode_steps=max_episode_steps)
