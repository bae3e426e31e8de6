"""
Quality tiers: demonstration datasets whose episodes fall in a return band.

ForgER is meant to learn from *imperfect* demonstrations. A tier is a band of episode returns; a dataset of that
tier is built by injecting noise into an expert (:class:`~sb3_forger.experts.noise.NoisyExpert`) and keeping only
the episodes whose return falls inside the band (:func:`collect_in_band`), as the paper did for LunarLander. The
noise level adapts between episodes (more noise after an episode above the band, less after one below), so the same
search serves any band. :func:`collect_demonstrations` builds a dataset of a preset (:mod:`sb3_forger.datasets.presets`)
end to end and stores it with :func:`~sb3_forger.datasets.storage.write_dataset`.
"""

import datetime
import os
from typing import Any, Callable, Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.common.checks import check_range
from sb3_forger.common.json_utils import library_versions
from sb3_forger.common.type_aliases import PathType
from sb3_forger.datasets.presets import QUALITIES, Band, KeepInfoKeys, resolve_env
from sb3_forger.datasets.storage import check_free, choose_format, dataset_paths, read_metadata, write_dataset
from sb3_forger.demonstrations import Episode
from sb3_forger.envs.discretized import make_env
from sb3_forger.experts.noise import NOISE_MODES, NoisyExpert
from sb3_forger.experts.rollouts import collect_episodes

INITIAL_LEVELS = {"high": 0.15, "medium": 0.3, "low": 0.6, None: 0.0}
"""Noise level each tier's search starts from (it then adapts to the band)."""


class BandNotReachedError(ValueError):
    """Raised when not enough episodes fell in the return band within the allowed number of tries."""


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
    check_range("initial_level", initial_level, 0.0, 1.0, "a number in [0, 1] (the noise level the search starts at)")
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
    :param discretize: Name of a nearest-action discretizer (see :func:`sb3_forger.envs.discretize.get_discretizer`):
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

    chosen_fmt = choose_format(fmt, os.fspath(out))
    check_free(dataset_paths(out, chosen_fmt), overwrite)

    environment = make_env(env_id, env_kwargs)
    info_keys = preset.info_keys if preset is not None else None
    try:
        if isinstance(environment.observation_space, spaces.Dict) and chosen_fmt == "imitation":
            chosen_fmt = choose_format(fmt, os.fspath(out), dict_obs=True)
            check_free(dataset_paths(out, chosen_fmt), overwrite)
        if info_keys is not None:
            environment = KeepInfoKeys(environment, info_keys)
        discretizer = None
        if discretize is not None:
            from sb3_forger.envs.discretize import get_discretizer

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
        from sb3_forger.envs.discretize import relabel_episodes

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
