"""
Environment presets: each supported environment with its scripted expert and its three return bands (``high``,
``medium``, ``low``), and the resolution of an environment name to a registered id.
"""

import dataclasses
import re
from typing import Any, Callable, Dict, Optional, Sequence, SupportsFloat, Tuple

import gymnasium as gym

from sb3_forger.envs.discretized import first_registered

QUALITIES = ("high", "medium", "low")
OWN_NAMESPACE = "sb3_forger/"
Band = Tuple[float, float]


def _classic(cls_name: str) -> Callable[[gym.Env, Optional[int]], Any]:
    def factory(env: gym.Env, seed: Optional[int]) -> Any:
        from sb3_forger.experts import classic_control

        return getattr(classic_control, cls_name)(seed=seed)

    return factory


def _lunar_lander(env: gym.Env, seed: Optional[int]) -> Any:
    from sb3_forger.experts import LunarLanderExpert

    return LunarLanderExpert(env, seed=seed)


def _car_racing(env: gym.Env, seed: Optional[int]) -> Any:
    from sb3_forger.experts import CarRacingExpert

    return CarRacingExpert(env, seed=seed)


def _crafter(env: gym.Env, seed: Optional[int]) -> Any:
    from sb3_forger.experts.crafter import CrafterExpert

    return CrafterExpert(env, seed=seed)


@dataclasses.dataclass(frozen=True)
class EnvPreset:
    """
    A supported environment: how to build it, its scripted expert and its return bands.

    :param name: Base name (``"LunarLander"``); the user may give it with any version suffix.
    :param env_ids: Registered ids to try, newest first (gymnasium 1.x renamed several ``-v2`` to ``-v3``).
    :param env_kwargs: Keyword arguments of ``gym.make``.
    :param expert: Factory ``(env, seed) -> expert``.
    :param bands: Return band of each quality.
    :param discretizer: Name of the matching nearest-action discretizer, if the actions are continuous.
    :param info_keys: The info entries recorded in the datasets (``None``: all of them). ``"TimeLimit.truncated"``
        is always kept. Used to leave out large per-step entries, such as Crafter's 64x64 ``semantic`` map.
    """

    name: str
    env_ids: Tuple[str, ...]
    env_kwargs: Dict[str, Any]
    expert: Callable[[gym.Env, Optional[int]], Any]
    bands: Dict[str, Band]
    discretizer: Optional[str] = None
    info_keys: Optional[Tuple[str, ...]] = None


def _obtain_diamond_return(achievements: Sequence[str]) -> float:
    """The ``sb3_forger/CrafterObtainDiamond-v0`` return of an episode that unlocked ``achievements``."""
    from sb3_forger.envs.crafter import OBTAIN_DIAMOND_REWARDS

    return float(sum(OBTAIN_DIAMOND_REWARDS[name] for name in achievements))


_CRAFTER_WOOD = ("collect_wood", "place_table", "make_wood_pickaxe", "collect_stone", "collect_coal")
"""What can be had with wood tools alone (stone and coal need the wood pickaxe)."""
_CRAFTER_STONE = _CRAFTER_WOOD + ("make_stone_pickaxe", "place_furnace", "collect_iron")
"""Everything short of the iron pickaxe (iron needs the stone pickaxe)."""
_CRAFTER_IRON = _CRAFTER_STONE + ("make_iron_pickaxe",)
CRAFTER_MAX_RECORD_STEPS = 3000
"""Time limit of the recorded Crafter demonstrations (the registered ids allow 10000 steps): the noise-free expert
needs about 300 steps for the diamond, and a dataset of 64x64x3 frames stays moderate."""
CRAFTER_BANDS: Dict[str, Band] = {
    # The ObtainDiamond reward pays each achievement once and every item needs the ones before it, so an episode's
    # return is a sum along the tech tree. The bands cover every such sum but 0, and tell the levels apart (nothing
    # reachable lies strictly between 31 and 47, or between 159 and 287).
    # high: the iron pickaxe (287), or also the diamond (799)
    "high": (_obtain_diamond_return(_CRAFTER_IRON), _obtain_diamond_return(_CRAFTER_IRON + ("collect_diamond",))),
    # medium: a stone pickaxe or a furnace (47 = wood to stone plus either one), up to everything short of the iron
    # pickaxe (159)
    "medium": (_obtain_diamond_return(_CRAFTER_WOOD[:4] + ("make_stone_pickaxe",)), _obtain_diamond_return(_CRAFTER_STONE)),
    # low: wood at least (1), at most the stone and coal a wood pickaxe mines (31)
    "low": (_obtain_diamond_return(_CRAFTER_WOOD[:1]), _obtain_diamond_return(_CRAFTER_WOOD)),
}
"""Return bands of ``sb3_forger/CrafterObtainDiamond-v0`` and ``sb3_forger/CrafterSymbolicObtainDiamond-v0`` (see
:data:`sb3_forger.envs.crafter.OBTAIN_DIAMOND_REWARDS`): high 287..799, medium 47..159, low 1..31."""
CRAFTER_INFO_KEYS = ("inventory", "achievements", "discount")
"""Info entries kept in Crafter datasets: the inventories the hierarchy reads, the achievements and the death flag
(crafter's ``semantic`` map and ``player_pos`` are left out)."""


_LUNAR_BANDS = {"high": (100.0, 200.0), "medium": (0.0, 100.0), "low": (-100.0, 0.0)}
_PRESETS = (
    EnvPreset(
        "CartPole",
        ("CartPole-v1",),
        {},
        _classic("CartPoleExpert"),
        {"high": (400.0, 500.0), "medium": (200.0, 400.0), "low": (50.0, 200.0)},
    ),
    EnvPreset(
        "MountainCar",
        ("MountainCar-v0",),
        {},
        _classic("MountainCarExpert"),
        {"high": (-130.0, -80.0), "medium": (-170.0, -130.0), "low": (-200.0, -170.0)},
    ),
    EnvPreset(
        "Acrobot",
        ("Acrobot-v1",),
        {},
        _classic("AcrobotExpert"),
        {"high": (-100.0, -60.0), "medium": (-200.0, -100.0), "low": (-400.0, -200.0)},
    ),
    EnvPreset("LunarLander", ("LunarLander-v3", "LunarLander-v2"), {}, _lunar_lander, _LUNAR_BANDS),
    EnvPreset(
        "LunarLanderContinuous",
        ("LunarLander-v3", "LunarLander-v2"),
        {"continuous": True},
        _lunar_lander,
        _LUNAR_BANDS,
        discretizer="lunar-lander-4",
    ),
    # the noise-free expert scores above 900, so even the high tier is imperfect
    EnvPreset(
        "CarRacing",
        ("CarRacing-v3", "CarRacing-v2"),
        {},
        _car_racing,
        {"high": (700.0, 900.0), "medium": (350.0, 700.0), "low": (0.0, 350.0)},
        discretizer="car-racing-5",
    ),
    EnvPreset(
        "CrafterObtainDiamond",
        ("sb3_forger/CrafterObtainDiamond-v0",),
        {"max_episode_steps": CRAFTER_MAX_RECORD_STEPS},
        _crafter,
        CRAFTER_BANDS,
        info_keys=CRAFTER_INFO_KEYS,
    ),
    # the same worlds, rewards and expert (which reads the world, not the observation), with symbolic observations
    EnvPreset(
        "CrafterSymbolicObtainDiamond",
        ("sb3_forger/CrafterSymbolicObtainDiamond-v0",),
        {"max_episode_steps": CRAFTER_MAX_RECORD_STEPS},
        _crafter,
        CRAFTER_BANDS,
        info_keys=CRAFTER_INFO_KEYS,
    ),
)
ENV_PRESETS: Dict[str, EnvPreset] = {preset.name: preset for preset in _PRESETS}
"""Supported environments by base name (``CartPole``, ``MountainCar``, ``Acrobot``, ``LunarLander``,
``LunarLanderContinuous``, ``CarRacing``, ``CrafterObtainDiamond``, ``CrafterSymbolicObtainDiamond``). Other
registered ids work with a saved model as the expert (``--expert``) and an explicit return band."""


def resolve_env(env: str) -> Tuple[str, Dict[str, Any], Optional[EnvPreset]]:
    """
    Resolve an environment name to a registered id, its ``gym.make`` kwargs and its preset.

    ``LunarLander-v2`` and ``LunarLander-v3`` both resolve to whichever the installed gymnasium registers;
    ``LunarLanderContinuous-v2`` becomes LunarLander with ``continuous=True``. This package's own ids may be given
    with or without their namespace (``sb3_forger/CrafterObtainDiamond-v0`` or ``CrafterObtainDiamond-v0``). Ids
    without a preset are returned as they are, if registered.

    :param env: An environment id.
    :return: ``(env_id, env_kwargs, preset or None)``.
    :raises ValueError: If the environment is unknown.
    """
    base = re.sub(r"-v\d+$", "", env)
    if base.startswith(OWN_NAMESPACE):
        base = base[len(OWN_NAMESPACE) :]
    preset = ENV_PRESETS.get(base)
    if preset is not None and any(env_id in gym.registry for env_id in preset.env_ids):
        return first_registered(preset.env_ids), dict(preset.env_kwargs), preset
    if env in gym.registry:
        return env, {}, None
    known = ", ".join(f"{p.name}-v{p.env_ids[-1].rsplit('-v', 1)[1]}" for p in _PRESETS)
    raise ValueError(f"Unknown environment {env!r}: not registered in gymnasium {gym.__version__}; presets: {known}")


class KeepInfoKeys(gym.Wrapper):
    """
    Keep only some entries of the ``reset`` and ``step`` infos.

    :param env: The environment.
    :param keys: The entries to keep (the others are dropped; missing ones are not added).
    """

    def __init__(self, env: gym.Env, keys: Sequence[str]) -> None:
        super().__init__(env)
        self.keys = tuple(str(key) for key in keys)

    def _keep(self, info: Dict[str, Any]) -> Dict[str, Any]:
        return {key: info[key] for key in self.keys if key in info}

    def reset(self, **kwargs: Any) -> Tuple[Any, Dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return obs, self._keep(info)

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, bool, bool, Dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._keep(info)
