"""
Quality tiers: demonstration datasets whose episodes fall in a return band, and their metadata.

ForgER is meant to learn from *imperfect* demonstrations. A tier is a band of episode returns; a dataset of that
tier is built by injecting noise into an expert (:class:`NoisyExpert`) and keeping only the episodes whose return
falls inside the band (:func:`collect_in_band`), as the paper did for LunarLander. The noise level adapts between
episodes (more noise after an episode above the band, less after one below), so the same search serves any band.

:data:`ENV_PRESETS` gives each supported environment its expert and its three bands (``high``, ``medium``, ``low``);
:func:`collect_demonstrations` builds a dataset end to end and :func:`write_dataset` stores it atomically with its
metadata (``metadata.json`` inside an imitation dataset folder, ``<name>.json`` beside a ``.npz``).
"""

import dataclasses
import datetime
import importlib.util
import json
import os
import re
import shutil
import tempfile
import warnings
from typing import Any, Callable, Dict, List, Optional, Sequence, SupportsFloat, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.common.json_utils import library_versions, to_jsonable
from sb3_forger.common.type_aliases import PathType
from sb3_forger.demonstrations import TRUNCATION_KEY, Episode, demonstrations_summary, save_demonstrations_npz
from sb3_forger.experts.rollouts import collect_episodes

__all__ = [
    "CRAFTER_BANDS",
    "ENV_PRESETS",
    "NOISE_MODES",
    "QUALITIES",
    "BandNotReachedError",
    "EnvPreset",
    "KeepInfoKeys",
    "NoisyExpert",
    "collect_demonstrations",
    "collect_in_band",
    "dataset_paths",
    "episodes_to_trajectories",
    "make_env",
    "read_metadata",
    "resolve_env",
    "write_dataset",
]

QUALITIES = ("high", "medium", "low")
NOISE_MODES = ("epsilon", "perturb", "broken")
METADATA_FILE = "metadata.json"
METADATA_FORMAT = "sb3_forger.demonstrations.metadata/1"
OWN_NAMESPACE = "sb3_forger/"
INITIAL_LEVELS = {"high": 0.15, "medium": 0.3, "low": 0.6, None: 0.0}
"""Noise level each tier's search starts from (it then adapts to the band)."""

Band = Tuple[float, float]


class BandNotReachedError(ValueError):
    """Raised when not enough episodes fell in the return band within the allowed number of tries."""


# ----------------------------------------------------------------------------------------------------------------
# Noise
# ----------------------------------------------------------------------------------------------------------------


class NoisyExpert:
    """
    An expert with injected noise of adjustable strength ``level`` in ``[0, 1]`` (0: the expert itself).

    - ``"epsilon"``: with probability ``level`` a uniformly random action replaces the expert's;
    - ``"perturb"``: ``Box`` actions get Gaussian noise of standard deviation ``level * (high - low) / 2``
      (clipped to the bounds); ``Discrete`` actions become *sticky*: with probability ``level`` the previous
      action is repeated instead of the expert's;
    - ``"broken"``: with probability ``level`` an episode is broken: from a step drawn uniformly in
      ``[0, max_episode_steps / 2)`` to its end, the expert is replaced by uniformly random actions.

    Call :meth:`start_episode` before each episode (:func:`collect_in_band` does).

    :param expert: Callable ``obs -> action`` (noiseless).
    :param action_space: The environment's action space (random actions are drawn from it).
    :param mode: One of :data:`NOISE_MODES`.
    :param level: Noise strength in ``[0, 1]``.
    :param max_episode_steps: Episode length limit, used by ``"broken"``.
    :param seed: Seed of the noise.
    """

    def __init__(
        self,
        expert: Callable[[Any], Any],
        action_space: gym.Space,
        mode: str = "epsilon",
        level: float = 0.0,
        max_episode_steps: int = 1000,
        seed: Optional[int] = None,
    ) -> None:
        if mode not in NOISE_MODES:
            raise ValueError(f"Unknown noise mode {mode!r}: choose one of {', '.join(NOISE_MODES)}")
        if mode == "perturb" and not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"noise 'perturb' needs a Box or Discrete action space, got {action_space}")
        self.expert = expert
        self.action_space = action_space
        self.mode = mode
        self.level = float(level)
        self.max_episode_steps = int(max_episode_steps)
        self.rng = np.random.default_rng(seed)
        self.action_space.seed(int(self.rng.integers(2**31)))
        self._step = 0
        self._break_at: Optional[int] = None
        self._previous: Any = None

    def start_episode(self) -> None:
        """Reset the per-episode state (and draw whether / when a ``"broken"`` episode breaks)."""
        self._step = 0
        self._previous = None
        self._break_at = None
        if self.mode == "broken" and self.rng.random() < self.level:
            self._break_at = int(self.rng.integers(max(1, self.max_episode_steps // 2)))

    @property
    def broken(self) -> bool:
        """Whether the current episode is a broken one."""
        return self._break_at is not None

    def __call__(self, obs: Any) -> Any:
        action = self.expert(obs)
        if self.mode == "epsilon":
            if self.rng.random() < self.level:
                action = self.action_space.sample()
        elif self.mode == "perturb":
            if isinstance(self.action_space, spaces.Box):
                low, high = self.action_space.low, self.action_space.high
                noise = self.rng.normal(size=low.shape) * self.level * (high - low) / 2.0
                action = np.clip(np.asarray(action, dtype=np.float64) + noise, low, high).astype(self.action_space.dtype)
            elif self._previous is not None and self.rng.random() < self.level:
                action = self._previous
        elif self._break_at is not None and self._step >= self._break_at:
            action = self.action_space.sample()
        self._step += 1
        self._previous = action
        if isinstance(self.action_space, spaces.Discrete):
            return int(np.asarray(action).reshape(-1)[0])
        return action


def collect_in_band(
    env: gym.Env,
    expert: Callable[[Any], Any],
    n_episodes: int,
    band: Optional[Band] = None,
    noise: str = "epsilon",
    initial_level: float = 0.0,
    max_tries: Optional[int] = None,
    seed: Optional[int] = None,
    step: float = 0.1,
    jitter: float = 0.05,
    progress_bar: bool = False,
) -> Tuple[List[Episode], Dict[str, Any]]:
    """
    Record episodes of a noisy expert and keep those whose return falls in ``band`` (bounds included).

    The noise level starts at ``initial_level``; after each episode it rises by ``step`` if the return was above
    the band and falls by ``step`` if it was below (clipped to ``[0, 1]``); each episode uses the current level
    plus a uniform jitter of ``+- jitter``, which diversifies the kept episodes. With ``band=None`` every episode
    is kept at ``initial_level``. The episode return is the one the expert's own actions obtained in ``env``.

    :param env: A single gymnasium environment (with a time limit).
    :param expert: Noiseless callable ``obs -> action``.
    :param n_episodes: Number of episodes to keep.
    :param band: ``(low, high)`` return band, or ``None``.
    :param noise: Noise mode (see :class:`NoisyExpert`).
    :param initial_level: Starting noise level in ``[0, 1]``.
    :param max_tries: Most episodes to record before giving up (default ``max(20, 20 * n_episodes)``).
    :param seed: Seed of the first reset, of the noise and of the action space.
    :param step: Adaptation step of the noise level.
    :param jitter: Half-width of the per-episode jitter of the level.
    :param progress_bar: Whether to show a tqdm progress bar over kept episodes.
    :return: The kept episodes and a report (``tries``, ``levels`` used by the kept episodes, ``n_broken``,
        ``returns_seen`` summary).
    :raises BandNotReachedError: If fewer than ``n_episodes`` fell in the band after ``max_tries`` episodes.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be at least 1, got {n_episodes}")
    if band is not None:
        low, high = float(band[0]), float(band[1])
        if not low <= high:
            raise ValueError(f"return band {band}: the lower bound must not exceed the upper bound")
    if not 0.0 <= float(initial_level) <= 1.0:
        raise ValueError(f"initial_level must be in [0, 1], got {initial_level}")
    max_tries = max(20, 20 * n_episodes) if max_tries is None else int(max_tries)
    if max_tries < n_episodes:
        raise ValueError(f"max_tries={max_tries} is smaller than n_episodes={n_episodes}")
    rng = np.random.default_rng(seed)
    max_steps = getattr(env.spec, "max_episode_steps", None) or 1000
    noisy = NoisyExpert(expert, env.action_space, noise, initial_level, max_steps, seed=int(rng.integers(2**31)))
    level = float(initial_level)
    kept: List[Episode] = []
    levels: List[float] = []
    returns_seen: List[float] = []
    n_broken = 0
    bar: Any = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes, desc="episodes in band" if band else "episodes", unit="episode")
    try:
        for attempt in range(max_tries):
            used = level if band is None else float(np.clip(level + rng.uniform(-jitter, jitter), 0.0, 1.0))
            noisy.level = used
            noisy.start_episode()
            episode = collect_episodes(env, noisy, 1, seed=seed if attempt == 0 else None)[0]
            episode_return = episode.episode_return
            returns_seen.append(episode_return)
            if band is None or low <= episode_return <= high:
                kept.append(episode)
                levels.append(used)
                n_broken += int(noisy.broken)
                if bar is not None:
                    bar.update(1)
                if len(kept) == n_episodes:
                    break
            elif episode_return > high:
                level = min(1.0, level + step)
            else:
                level = max(0.0, level - step)
            if bar is not None:
                bar.set_postfix(tries=attempt + 1, level=f"{level:.2f}")
    finally:
        if bar is not None:
            bar.close()
    seen = np.asarray(returns_seen)
    report = {
        "tries": len(returns_seen),
        "levels": levels,
        "n_broken": n_broken,
        "returns_seen": {
            "mean": float(seen.mean()),
            "min": float(seen.min()),
            "max": float(seen.max()),
        },
    }
    if len(kept) < n_episodes:
        raise BandNotReachedError(
            f"only {len(kept)} of {n_episodes} episodes fell in the return band [{low:g}, {high:g}] after {max_tries} "
            f"tries (returns seen: min {seen.min():.1f}, mean {seen.mean():.1f}, max {seen.max():.1f}; noise "
            f"{noise!r}, final level {level:.2f}); widen the band, try another --noise, or raise --max-tries"
        )
    return kept, report


# ----------------------------------------------------------------------------------------------------------------
# Environment presets
# ----------------------------------------------------------------------------------------------------------------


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
"""Return bands of ``sb3_forger/CrafterObtainDiamond-v0`` (see :data:`sb3_forger.envs.crafter.OBTAIN_DIAMOND_REWARDS`):
high 287..799, medium 47..159, low 1..31."""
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
)
ENV_PRESETS: Dict[str, EnvPreset] = {preset.name: preset for preset in _PRESETS}
"""Supported environments by base name (``CartPole``, ``MountainCar``, ``Acrobot``, ``LunarLander``,
``LunarLanderContinuous``, ``CarRacing``, ``CrafterObtainDiamond``). Other registered ids work with a saved model as
the expert (``--expert``) and an explicit return band."""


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
    if preset is not None:
        for env_id in preset.env_ids:
            if env_id in gym.registry:
                return env_id, dict(preset.env_kwargs), preset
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


def make_env(env_id: str, env_kwargs: Optional[Dict[str, Any]] = None) -> gym.Env:
    """
    ``gym.make`` with a clear message when an optional dependency (Box2D) is missing.

    :param env_id: Registered id.
    :param env_kwargs: Keyword arguments.
    :return: The environment.
    """
    try:
        return gym.make(env_id, **(env_kwargs or {}))
    except gym.error.DependencyNotInstalled as err:
        raise ImportError(f"{env_id} needs an optional dependency ({err}): pip install sb3-forger[box2d]") from err


# ----------------------------------------------------------------------------------------------------------------
# Dataset files and metadata
# ----------------------------------------------------------------------------------------------------------------


def _imitation_available() -> bool:
    if importlib.util.find_spec("imitation") is None:
        return False
    try:
        import imitation.data.serialize  # noqa: F401
    except ImportError:
        return False
    return True


def dataset_paths(out: PathType, fmt: str) -> Tuple[str, str]:
    """
    Where a dataset and its metadata go.

    :param out: Requested output path (a ``.npz`` suffix is added for ``fmt="npz"`` when missing).
    :param fmt: ``"imitation"`` or ``"npz"``.
    :return: ``(dataset path, metadata path)``: ``(out, out/metadata.json)`` for imitation,
        ``(out.npz, out.json)`` for npz.
    """
    out = os.fspath(out)
    if fmt == "imitation":
        if out.endswith(".npz"):
            raise ValueError(f"{out!r}: the imitation format writes a folder; drop the .npz suffix or use format 'npz'")
        return out, os.path.join(out, METADATA_FILE)
    if fmt == "npz":
        data = out if out.endswith(".npz") else out + ".npz"
        return data, data[: -len(".npz")] + ".json"
    raise ValueError(f"Unknown dataset format {fmt!r}: choose 'imitation' or 'npz'")


def _choose_format(fmt: str, out: str, dict_obs: bool = False) -> str:
    """The storage format of ``fmt`` (``"auto"`` resolved) for a dataset at ``out`` (with ``Dict`` observations?)."""
    if dict_obs:
        if fmt == "imitation":
            raise ValueError(
                "format 'imitation' cannot store Dict observations (imitation's dataset serialisation rejects DictObs): "
                "use format 'npz' (--format npz) instead"
            )
        if fmt == "auto":
            return "npz"
    if fmt == "auto":
        if os.fspath(out).endswith(".npz"):
            return "npz"
        if _imitation_available():
            return "imitation"
        warnings.warn(
            "imitation is not installed (or imitation.data.serialize fails to import): writing the dataset in "
            "sb3_forger's .npz format instead (pip install sb3-forger[demos] for the imitation format)",
            stacklevel=3,
        )
        return "npz"
    if fmt == "imitation" and not _imitation_available():
        raise ImportError(
            "format 'imitation' needs the imitation package (pip install sb3-forger[demos]); use format 'npz' "
            "(sb3_forger's own .npz format, readable without imitation) instead"
        )
    return fmt


def episodes_to_trajectories(episodes: Sequence[Episode]) -> List[Any]:
    """
    Convert episodes to imitation ``TrajectoryWithRew``.

    The infos are kept (the last one carries ``"TimeLimit.truncated"``): imitation's ``terminal`` is ``True``
    for any ended episode, truncated or not, and the info is what tells them apart on load.

    :param episodes: Episodes (ended, as recorded by :func:`~sb3_forger.experts.rollouts.collect_episodes`).
    :return: The trajectories.
    """
    from imitation.data.types import DictObs, TrajectoryWithRew

    trajectories = []
    for episode in episodes:
        infos = list(episode.infos) if episode.infos is not None else [{} for _ in range(len(episode))]
        if infos and TRUNCATION_KEY not in infos[-1]:
            infos[-1] = {**infos[-1], TRUNCATION_KEY: not episode.terminated}
        obs = DictObs(episode.obs) if isinstance(episode.obs, dict) else episode.obs
        trajectories.append(
            TrajectoryWithRew(
                obs=obs, acts=episode.acts, infos=np.array(infos, dtype=object), terminal=True, rews=episode.rews
            )
        )
    return trajectories


def _remove(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    elif os.path.lexists(path):
        os.remove(path)


def write_dataset(
    episodes: Sequence[Episode],
    out: PathType,
    metadata: Optional[Dict[str, Any]] = None,
    fmt: str = "auto",
    overwrite: bool = False,
) -> Tuple[str, str]:
    """
    Write a dataset and its metadata atomically.

    ``fmt="imitation"`` writes ``imitation.data.serialize.save``'s folder at ``out`` with ``metadata.json`` inside;
    ``fmt="npz"`` writes :func:`~sb3_forger.demonstrations.save_demonstrations_npz`'s file ``out.npz`` (with infos)
    and ``out.json`` beside it; ``"auto"`` picks imitation when it is installed and npz otherwise (with a warning),
    and npz for ``Dict`` observations, which imitation's format cannot store (``"imitation"`` raises a ``ValueError``
    for them). Everything is first built in a temporary path next to the target and moved into place at the end, so a failure
    writes nothing partial. The metadata gets ``format``, ``storage`` and the dataset summary added.

    :param episodes: The episodes.
    :param out: Output path.
    :param metadata: Extra metadata (JSON-serialisable once numpy values are converted).
    :param fmt: ``"auto"``, ``"imitation"`` or ``"npz"``.
    :param overwrite: Whether to replace an existing dataset.
    :return: ``(dataset path, metadata path)``.
    """
    if not episodes:
        raise ValueError("no episodes to write")
    fmt = _choose_format(fmt, os.fspath(out), dict_obs=isinstance(episodes[0].obs, dict))
    data_path, meta_path = dataset_paths(out, fmt)
    existing = [path for path in (data_path, meta_path) if os.path.lexists(path)]
    if existing and not overwrite:
        raise FileExistsError(
            f"{existing[0]!r} already exists: choose another output path or pass overwrite=True (--overwrite)"
        )
    meta = dict(metadata or {})
    meta.update(_summary_metadata(episodes))
    meta["format"] = METADATA_FORMAT
    meta["storage"] = fmt
    text = json.dumps(to_jsonable(meta), indent=2, sort_keys=True)
    parent = os.path.dirname(os.path.abspath(data_path))
    os.makedirs(parent, exist_ok=True)
    tmp_dir = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(data_path)}.", suffix=".tmp")
    try:
        if fmt == "imitation":
            from imitation.data import serialize

            built = os.path.join(tmp_dir, "dataset")
            _quiet_save(serialize, built, episodes_to_trajectories(episodes))
            with open(os.path.join(built, METADATA_FILE), "w") as file:
                file.write(text + "\n")
            if overwrite:
                for path in existing:
                    _remove(path)
            os.replace(built, data_path)
        else:
            built = os.path.join(tmp_dir, "dataset.npz")
            save_demonstrations_npz(episodes, built, include_infos=all(ep.infos is not None for ep in episodes))
            built_meta = os.path.join(tmp_dir, "metadata.json")
            with open(built_meta, "w") as file:
                file.write(text + "\n")
            os.replace(built, data_path)
            os.replace(built_meta, meta_path)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return data_path, meta_path


def _quiet_save(serialize: Any, path: str, trajectories: List[Any]) -> None:
    """``serialize.save`` without HuggingFace datasets' per-save progress bars."""
    import datasets

    enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    try:
        serialize.save(path, trajectories)
    finally:
        if enabled:
            datasets.enable_progress_bars()


def _summary_metadata(episodes: Sequence[Episode]) -> Dict[str, Any]:
    summary = demonstrations_summary(episodes)
    returns = [episode.episode_return for episode in episodes]
    return {
        "n_episodes": int(summary["n_episodes"]),
        "n_transitions": int(summary["n_transitions"]),
        "n_terminated": int(summary["n_terminated"]),
        "n_truncated": int(summary["n_episodes"] - summary["n_terminated"]),
        "length_mean": summary["length_mean"],
        "return_mean": summary["return_mean"],
        "return_std": summary["return_std"],
        "return_min": summary["return_min"],
        "return_max": summary["return_max"],
        "episode_returns": returns,
    }


def read_metadata(path: PathType) -> Dict[str, Any]:
    """
    The metadata of a dataset written by :func:`write_dataset`.

    :param path: The dataset folder, the ``.npz`` file, or the metadata JSON itself.
    :return: The metadata dict.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        meta_path = os.path.join(path, METADATA_FILE)
    elif path.endswith(".json"):
        meta_path = path
    else:
        meta_path = (path[: -len(".npz")] if path.endswith(".npz") else path) + ".json"
    if not os.path.isfile(meta_path):
        raise FileNotFoundError(f"No metadata for {path!r} (looked for {meta_path!r})")
    with open(meta_path) as file:
        return json.load(file)


# ----------------------------------------------------------------------------------------------------------------
# End to end
# ----------------------------------------------------------------------------------------------------------------


def _check_free(paths: Sequence[str], overwrite: bool) -> None:
    """Raise ``FileExistsError`` if one of ``paths`` exists and ``overwrite`` is off."""
    for path in paths:
        if os.path.lexists(path) and not overwrite:
            raise FileExistsError(f"{path!r} already exists: choose another output path or pass --overwrite")


def collect_demonstrations(
    env: str,
    out: PathType,
    n_episodes: int,
    quality: Optional[str] = None,
    return_range: Optional[Band] = None,
    noise: str = "epsilon",
    expert: Optional[str] = None,
    expert_algo: Optional[str] = None,
    discretize: Optional[str] = None,
    seed: Optional[int] = 0,
    max_tries: Optional[int] = None,
    fmt: str = "auto",
    overwrite: bool = False,
    progress_bar: bool = False,
) -> Tuple[str, Dict[str, Any]]:
    """
    Build a demonstration dataset of one quality tier and write it with its metadata.

    Everything that can be checked before collecting is (environment, expert, discretizer against the action
    space, output path); nothing is written unless the whole dataset was collected. A preset with ``info_keys``
    records only those info entries (Crafter: the inventories, achievements and death flag).

    :param env: Environment id (see :func:`resolve_env`).
    :param out: Output path (see :func:`write_dataset`).
    :param n_episodes: Number of episodes in the dataset.
    :param quality: ``"high"``, ``"medium"`` or ``"low"``: the preset's band and starting noise level.
    :param return_range: An explicit ``(low, high)`` band instead (with ``quality`` too, only the starting noise
        level comes from ``quality``).
    :param noise: Noise mode (see :class:`NoisyExpert`).
    :param expert: Path of a saved Stable-Baselines3 model (``.zip``) to use instead of the scripted expert.
    :param expert_algo: Its algorithm (guessed when omitted).
    :param discretize: Name of a nearest-action discretizer (see :func:`sb3_forger.discretize.get_discretizer`):
        the recorded actions become its discrete indices; the return band still applies to the returns of the
        expert's continuous actions.
    :param seed: Seed of the first reset and of the noise.
    :param max_tries: Most episodes to record (see :func:`collect_in_band`).
    :param fmt: ``"auto"``, ``"imitation"`` or ``"npz"`` (see :func:`write_dataset`; ``Dict`` observations such
        as Crafter's need npz, which ``"auto"`` picks for them).
    :param overwrite: Whether to replace an existing dataset.
    :param progress_bar: Whether to show a progress bar.
    :return: The dataset path and its metadata.
    """
    if quality is not None and quality not in QUALITIES:
        raise ValueError(f"Unknown quality {quality!r}: choose one of {', '.join(QUALITIES)}")
    if noise not in NOISE_MODES:
        raise ValueError(f"Unknown noise mode {noise!r}: choose one of {', '.join(NOISE_MODES)}")
    env_id, env_kwargs, preset = resolve_env(env)
    band: Optional[Band] = None
    if return_range is not None:
        band = (float(return_range[0]), float(return_range[1]))
        if not band[0] <= band[1]:
            raise ValueError(f"return range {return_range}: LO must not exceed HI")
    elif quality is not None:
        if preset is None:
            raise ValueError(f"{env_id} has no preset quality bands: give an explicit return range (--return-range LO HI)")
        band = preset.bands[quality]
    if expert is None and preset is None:
        raise ValueError(
            f"There is no scripted expert for {env_id}: pass a saved Stable-Baselines3 model (--expert model.zip)"
        )

    chosen_fmt = _choose_format(fmt, os.fspath(out))
    _check_free(dataset_paths(out, chosen_fmt), overwrite)

    environment = make_env(env_id, env_kwargs)
    info_keys = preset.info_keys if preset is not None else None
    try:
        if isinstance(environment.observation_space, spaces.Dict) and chosen_fmt == "imitation":
            chosen_fmt = _choose_format(fmt, os.fspath(out), dict_obs=True)
            _check_free(dataset_paths(out, chosen_fmt), overwrite)
        if info_keys is not None:
            environment = KeepInfoKeys(environment, info_keys)
        discretizer = None
        if discretize is not None:
            from sb3_forger.discretize import get_discretizer

            discretizer = get_discretizer(discretize, environment.action_space)
        if expert is not None:
            from sb3_forger.experts import SB3ModelExpert

            policy: Any = SB3ModelExpert(expert, algo=expert_algo)
            if policy.action_space != environment.action_space:
                raise ValueError(
                    f"the model {expert!r} acts in {policy.action_space} but {env_id} has the action space "
                    f"{environment.action_space}"
                )
            expert_name = f"SB3ModelExpert({os.path.basename(os.fspath(expert))}, {type(policy.model).__name__})"
        else:
            assert preset is not None
            policy = preset.expert(environment, seed)
            expert_name = repr(policy)
        initial_level = INITIAL_LEVELS[quality] if band is not None else 0.0
        episodes, report = collect_in_band(
            environment,
            policy,
            n_episodes,
            band=band,
            noise=noise,
            initial_level=initial_level,
            max_tries=max_tries,
            seed=seed,
            progress_bar=progress_bar,
        )
    finally:
        environment.close()

    discretizer_meta: Optional[Dict[str, Any]] = None
    if discretizer is not None:
        from sb3_forger.discretize import relabel_episodes

        episodes, stats = relabel_episodes(episodes, discretizer)
        discretizer_meta = {
            "name": discretizer.name,
            "n_actions": discretizer.n,
            "actions": discretizer.actions.tolist(),
            "metric": "Euclidean distance with each dimension divided by the action space's range",
            **stats.to_dict(),
        }
    levels = np.asarray(report["levels"], dtype=np.float64)
    metadata: Dict[str, Any] = {
        "env_id": env_id,
        "env_requested": env,
        "env_kwargs": env_kwargs,
        "info_keys": list(info_keys) if info_keys is not None else None,
        "expert": expert_name,
        "noise": {
            "mode": noise,
            "initial_level": initial_level,
            "level_mean": float(levels.mean()),
            "level_min": float(levels.min()),
            "level_max": float(levels.max()),
            "n_broken": report["n_broken"],
        },
        "tier": quality if return_range is None else ("custom" if quality is None else f"custom ({quality} noise start)"),
        "return_band": list(band) if band is not None else None,
        "return_band_note": "returns of the executed expert actions in the environment, before any discretization",
        "tries": report["tries"],
        "returns_seen": report["returns_seen"],
        "discretizer": discretizer_meta,
        "seed": seed,
        "versions": library_versions(),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    data_path, _ = write_dataset(episodes, out, metadata, fmt=chosen_fmt, overwrite=overwrite)
    return data_path, read_metadata(data_path)
