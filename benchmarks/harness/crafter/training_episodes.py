"""
The training episodes of a Crafter run, as crafter's protocol counts them: an env wrapper that logs every episode the
agent plays while it trains, the success rates and Crafter score over them, and the side file a run keeps them in.
"""

import json
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, SupportsFloat, Tuple

import gymnasium as gym
import numpy as np

from harness.crafter.constants import CRAFTER_ACHIEVEMENTS
from harness.crafter.scores import crafter_score
from sb3_forger.common.files import write_file_atomically
from sb3_forger.envs.crafter import HEALTH_LOSS_CAUSES
from sb3_forger.envs.crafter_episodes import death_cause

__all__ = [
    "TRAINING_STATS_FORMAT",
    "TrainingEpisodeLog",
    "TrainingEpisodeRecorder",
    "achievement_mask",
    "mask_achievements",
    "success_rates",
    "training_summary",
    "write_training_stats",
]

TRAINING_STATS_FORMAT = "sb3_forger.benchmark.crafter-training-episodes/1"
"""The ``format`` of a run's side file of training-episode statistics (not a run file: readers of runs skip it)."""


def achievement_mask(achievements: Mapping[str, int]) -> int:
    """
    The achievements unlocked at least once, as a bit mask: bit ``i`` is ``CRAFTER_ACHIEVEMENTS[i]``.

    :param achievements: Achievement -> count (crafter's ``info["achievements"]``); names crafter does not count
        are an error, a missing one counts 0.
    :return: The mask, in ``[0, 2**22)``.
    """
    unknown = sorted(set(achievements) - set(CRAFTER_ACHIEVEMENTS))
    if unknown:
        raise ValueError(f"unknown achievements {unknown}: the mask has a bit for each of {list(CRAFTER_ACHIEVEMENTS)}")
    return sum(1 << i for i, name in enumerate(CRAFTER_ACHIEVEMENTS) if achievements.get(name, 0) > 0)


def mask_achievements(mask: int) -> List[str]:
    """The achievements of a mask of :func:`achievement_mask`, in :data:`CRAFTER_ACHIEVEMENTS` order."""
    if not 0 <= int(mask) < 1 << len(CRAFTER_ACHIEVEMENTS):
        raise ValueError(f"mask {mask} has bits beyond crafter's {len(CRAFTER_ACHIEVEMENTS)} achievements")
    return [name for i, name in enumerate(CRAFTER_ACHIEVEMENTS) if int(mask) >> i & 1]


def success_rates(masks: Sequence[int]) -> Dict[str, float]:
    """
    Crafter's success rates: per achievement, the percentage of the episodes that unlocked it at least once.

    :param masks: One :func:`achievement_mask` per episode (at least one episode).
    :return: Achievement -> percent, for each of :data:`CRAFTER_ACHIEVEMENTS`.
    """
    if len(masks) == 0:
        raise ValueError("success rates need at least one episode")
    bits = (np.asarray(masks, dtype=np.int64)[:, None] >> np.arange(len(CRAFTER_ACHIEVEMENTS))) & 1
    return {name: float(100.0 * rate) for name, rate in zip(CRAFTER_ACHIEVEMENTS, bits.mean(axis=0))}


class TrainingEpisodeLog:
    """
    One line per finished training episode, kept as columns (compact for the thousands of episodes of 1M steps):
    ``end_step`` (the run's env steps when it ended), ``length``, ``return`` (crafter's own reward, whatever the agent
    learns from), ``achievements`` (:func:`achievement_mask`) and ``death_cause`` (one of
    :data:`~sb3_forger.envs.crafter.HEALTH_LOSS_CAUSES`, ``None`` when the player lived).
    """

    COLUMNS: Tuple[str, ...] = ("end_step", "length", "return", "achievements", "death_cause")

    def __init__(self) -> None:
        self.columns: Dict[str, List[Any]] = {name: [] for name in self.COLUMNS}

    def __len__(self) -> int:
        return len(self.columns["end_step"])

    def add(self, end_step: int, length: int, episode_return: float, mask: int, cause: Optional[str]) -> None:
        """Append one episode (see the class docstring)."""
        self.columns["end_step"].append(int(end_step))
        self.columns["length"].append(int(length))
        # crafter's rewards are multiples of 0.1: rounding drops float noise, not information
        self.columns["return"].append(round(float(episode_return), 3))
        self.columns["achievements"].append(int(mask))
        self.columns["death_cause"].append(cause)

    def to_dict(self) -> Dict[str, Any]:
        """The columns and the bit order of ``achievements``, as JSON types."""
        return {"achievement_bits": list(CRAFTER_ACHIEVEMENTS), **{name: list(v) for name, v in self.columns.items()}}


class TrainingEpisodeRecorder(gym.Wrapper):
    """
    Log every episode played through this env (an agent's training env) that ends within the run's ``budget`` of
    env steps, as crafter's analysis counts them (``xs <= budget``): an episode still running when the budget is spent,
    or ending after it (PPO collects whole rollouts), is not counted.

    :param env: A Crafter env (its infos have ``achievements``, ``inventory``, ``health_lost`` and ``reward``).
    :param budget: The run's env steps.
    :param interval: Call ``on_interval`` every this many env steps (0: never).
    :param on_interval: Called with the recorder at each ``interval`` within the budget (e.g. to write the side file).
    :param on_first_step: Called with the recorder before its first step (e.g. to time the steps apart from an
        imitating phase that runs before them).
    """

    def __init__(
        self,
        env: gym.Env,
        budget: int,
        interval: int = 0,
        on_interval: Optional[Callable[["TrainingEpisodeRecorder"], None]] = None,
        on_first_step: Optional[Callable[["TrainingEpisodeRecorder"], None]] = None,
    ) -> None:
        super().__init__(env)
        if int(budget) < 1 or int(interval) < 0:
            raise ValueError(f"budget={budget} must be >= 1 and interval={interval} >= 0")
        self.budget = int(budget)
        self.interval = int(interval)
        self.on_interval = on_interval
        self.on_first_step = on_first_step
        self.log = TrainingEpisodeLog()
        self.steps = 0
        self._length = 0
        self._return = 0.0

    def reset(self, **kwargs: Any) -> Tuple[Any, Dict[str, Any]]:
        self._length, self._return = 0, 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, bool, bool, Dict[str, Any]]:
        if self.steps == 0 and self.on_first_step is not None:
            self.on_first_step(self)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        self._length += 1
        self._return += float(info.get("reward", reward))
        if (terminated or truncated) and self.steps <= self.budget:
            died = info["inventory"]["health"] <= 0
            cause = death_cause(info["health_lost"]) if died else None
            self.log.add(self.steps, self._length, self._return, achievement_mask(info["achievements"]), cause)
        if self.interval and self.on_interval is not None and self.steps % self.interval == 0 and self.steps <= self.budget:
            self.on_interval(self)
        return obs, reward, terminated, truncated, info


def training_summary(log: Mapping[str, Sequence[Any]]) -> Dict[str, Any]:
    """
    Crafter's measures over a run's training episodes.

    :param log: The columns of :meth:`TrainingEpisodeLog.to_dict` (or of a stored file).
    :return: ``n_episodes``; ``achievement_rates`` (achievement -> percent of the episodes) and ``crafter_score``
        (:func:`~harness.crafter.scores.crafter_score` of them), both ``None`` without episodes; ``return_mean``,
        ``length_mean`` (``None`` without episodes), ``deaths`` and ``death_causes`` (cause -> deaths).
    """
    masks = list(log["achievements"])
    n = len(masks)
    causes = [cause for cause in log["death_cause"] if cause is not None]
    rates = success_rates(masks) if n else None
    return {
        "n_episodes": n,
        "achievement_rates": rates,
        "crafter_score": crafter_score(rates) if rates is not None else None,
        "return_mean": float(np.mean(log["return"])) if n else None,
        "length_mean": float(np.mean(log["length"])) if n else None,
        "deaths": len(causes),
        "death_causes": {cause: causes.count(cause) for cause in HEALTH_LOSS_CAUSES},
    }


def write_training_stats(path: str, header: Mapping[str, Any], recorder: TrainingEpisodeRecorder, complete: bool) -> None:
    """
    Write (atomically) a run's side file of training-episode statistics: what it has played so far, so that a run
    stopped before its end still leaves the statistics of its first steps.

    :param path: The file (beside the run's file: ``<run>.partial.json``).
    :param header: What identifies the run (``run_id``, ``spec``).
    :param recorder: The run's recorder.
    :param complete: Whether the training is over (the episodes are then the run's final ones).
    """
    columns = recorder.log.to_dict()
    record = {
        "format": TRAINING_STATS_FORMAT,
        **header,
        "complete": bool(complete),
        "env_steps": min(recorder.steps, recorder.budget),
        "budget": recorder.budget,
        **training_summary(columns),
        "episodes": columns,
    }
    text = json.dumps(record)
    write_file_atomically(path, lambda file: file.write(text.encode()))
