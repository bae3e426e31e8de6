"""Continuous Box2D environments behind a nearest-action discretizer, registered as gymnasium ids."""

from typing import Any, Dict, Tuple

import gymnasium as gym

from sb3_forger.discretize import DiscreteActionWrapper

DISCRETIZED_ENVS: Dict[str, Tuple[str, str]] = {
    "sb3_forger/LunarLanderContinuousDiscretized-v0": ("LunarLanderContinuous", "lunar-lander-4"),
    "sb3_forger/CarRacingDiscretized-v0": ("CarRacing", "car-racing-4"),
}
"""Registered id -> (preset name in :data:`sb3_forger.tiers.ENV_PRESETS`, discretizer name)."""


def make_discretized(preset: str, discretizer: str, **env_kwargs: Any) -> gym.Env:
    """
    Build a preset's continuous environment (whichever version the installed gymnasium registers) and give it the
    discrete action set of ``discretizer``.

    :param preset: Preset name (``"LunarLanderContinuous"``, ``"CarRacing"``).
    :param discretizer: Name of a registered discretizer (see :func:`sb3_forger.discretize.get_discretizer`).
    :param env_kwargs: Extra ``gym.make`` keyword arguments (``render_mode``, ...).
    :return: The wrapped environment (``Discrete(n)`` actions, the time limit of the inner env).
    """
    from sb3_forger.tiers import make_env, resolve_env

    env_id, preset_kwargs, _ = resolve_env(preset)
    return DiscreteActionWrapper(make_env(env_id, {**preset_kwargs, **env_kwargs}), discretizer)


def register_envs() -> None:
    """Register :data:`DISCRETIZED_ENVS` with gymnasium (idempotent)."""
    for env_id, (preset, discretizer) in DISCRETIZED_ENVS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="sb3_forger.envs.discretized:make_discretized",
                kwargs={"preset": preset, "discretizer": discretizer},
            )
