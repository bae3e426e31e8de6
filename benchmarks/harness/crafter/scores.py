"""Scores and counts of Crafter episodes: the Crafter score, the items obtained, a run's summary."""

from typing import Any, Dict, Mapping, Sequence

import numpy as np

from harness.crafter.constants import CRAFTER_ACHIEVEMENTS
from sb3_forger.envs.crafter import HEALTH_LOSS_CAUSES
from sb3_forger.experts.crafter import TECH_TREE

# ----------------------------------------------------------------------------------------------------------------
# Scores and counts
# ----------------------------------------------------------------------------------------------------------------


def crafter_score(success_rates: Mapping[str, float]) -> float:
    """
    Crafter's score (Hafner 2021, section 3): ``S = exp(mean_i ln(1 + s_i)) - 1``, where ``s_i`` is the success rate
    **in percent** of each of the 22 achievements (the share of episodes that unlocked it at least once).

    :param success_rates: Achievement -> success rate in percent, for exactly :data:`CRAFTER_ACHIEVEMENTS`.
    :return: The score, in percent (0 when nothing is ever unlocked, 100 when everything always is).
    """
    names = set(success_rates)
    missing, unknown = sorted(set(CRAFTER_ACHIEVEMENTS) - names), sorted(names - set(CRAFTER_ACHIEVEMENTS))
    if missing or unknown:
        raise ValueError(
            f"crafter_score needs a success rate for each of crafter's 22 achievements: missing {missing}, unknown "
            f"{unknown} (pass a rate of 0 for achievements never unlocked)"
        )
    rates = np.array([float(success_rates[name]) for name in CRAFTER_ACHIEVEMENTS])
    if np.any(~np.isfinite(rates)) or np.any(rates < 0) or np.any(rates > 100):
        raise ValueError(f"success rates must be percentages in [0, 100], got {dict(zip(CRAFTER_ACHIEVEMENTS, rates))}")
    return float(np.exp(np.mean(np.log1p(rates))) - 1.0)


def count_items(episodes: Sequence[Mapping[str, Any]], achievements: Sequence[str] = TECH_TREE) -> Dict[str, int]:
    """
    In how many episodes each achievement was unlocked (count > 0 at the episode's end).

    :param episodes: Episode records, each with ``"achievements"``: achievement -> count (crafter's
        ``info["achievements"]`` at the last step). An achievement missing from a record counts 0.
    :param achievements: The achievements to count (default: the tech tree).
    :return: Achievement -> number of episodes.
    """
    counts = dict.fromkeys(achievements, 0)
    for i, episode in enumerate(episodes):
        if "achievements" not in episode:
            raise ValueError(f"episode record {i} has no 'achievements' entry: record info['achievements'] at its end")
        for name in achievements:
            counts[name] += int(episode["achievements"].get(name, 0) > 0)
    return counts


def summarize_episodes(episodes: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    The evaluation summary of a run: per-item counts, the success rates of all 22 achievements and the Crafter score.

    :param episodes: Episode records (see :func:`evaluate_policy_on_pool`).
    :return: ``n_episodes``, ``success`` (tech tree achievement -> episodes), ``achievement_rates`` (achievement ->
        percent), ``crafter_score``, ``return_mean``, ``length_mean``, ``deaths``, and, when the episodes recorded
        them, ``death_causes`` (cause -> deaths) and ``health_lost_mean`` (cause -> health points lost per episode).
    """
    n = len(episodes)
    if n == 0:
        raise ValueError("no evaluation episodes to summarize")
    all_counts = count_items(episodes, CRAFTER_ACHIEVEMENTS)
    rates = {name: 100.0 * count / n for name, count in all_counts.items()}
    summary: Dict[str, Any] = {
        "n_episodes": n,
        "success": count_items(episodes, TECH_TREE),
        "achievement_rates": rates,
        "crafter_score": crafter_score(rates),
        "return_mean": float(np.mean([e["return"] for e in episodes])),
        "length_mean": float(np.mean([e["length"] for e in episodes])),
        "deaths": int(sum(bool(e["died"]) for e in episodes)),
    }
    if all("health_lost" in e for e in episodes):  # run files from before the env reported causes have none
        causes = [e["death_cause"] for e in episodes if e["died"]]
        summary["death_causes"] = {cause: causes.count(cause) for cause in HEALTH_LOSS_CAUSES}
        summary["health_lost_mean"] = {
            cause: float(np.mean([e["health_lost"][cause] for e in episodes])) for cause in HEALTH_LOSS_CAUSES
        }
    return summary
