"""The Crafter benchmark's results: per-item counts, their comparisons, deaths, first subgoals."""

import json
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from harness.crafter.constants import ABLATION_ITEM, CRAFTER_EXPERIMENTS, CRAFTER_METHODS, FLAT_METHODS, HIERARCHICAL_METHODS
from harness.crafter.settings import crafter_runs
from sb3_forger.envs.crafter import HEALTH_LOSS_CAUSES
from sb3_forger.experts.crafter import TECH_TREE

# ----------------------------------------------------------------------------------------------------------------
# Aggregation
# ----------------------------------------------------------------------------------------------------------------

DEEP_ITEMS: Tuple[str, ...] = ("make_stone_pickaxe", "collect_iron", "make_iron_pickaxe")
"""The deep items of the target: the hierarchy should obtain them in clearly more episodes than the flat agents."""


def two_proportion_z(k1: int, n1: int, k2: int, n2: int) -> float:
    """
    The pooled two-proportion z statistic of ``k1/n1`` against ``k2/n2`` (0 when both shares are 0 or both 1).

    :param k1: Successes of the first sample.
    :param n1: Size of the first sample.
    :param k2: Successes of the second sample.
    :param n2: Size of the second sample.
    :return: ``(k1/n1 - k2/n2) / sqrt(p (1 - p) (1/n1 + 1/n2))`` with ``p = (k1 + k2) / (n1 + n2)``.
    """
    if n1 < 1 or n2 < 1 or not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"two_proportion_z needs 0 <= k <= n and n >= 1, got {k1}/{n1} and {k2}/{n2}")
    pooled = (k1 + k2) / (n1 + n2)
    variance = pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2)
    if variance <= 0.0:
        return 0.0
    return float((k1 / n1 - k2 / n2) / np.sqrt(variance))


def aggregate_crafter(records: Sequence[Mapping[str, Any]], z_threshold: float = 1.96) -> Dict[str, Any]:
    """
    The tables of the Crafter report, from run records (see :func:`load_crafter_records`).

    :param records: The records.
    :param z_threshold: "Clearly more" means a pooled two-proportion z statistic of at least this (1.96: a two-sided
        5% test).
    :return: ``main`` (one row per method of ``main`` with runs: ``seeds``, ``n_episodes`` summed over its seeds,
        ``success`` summed over seeds, ``crafter_score`` (mean over seeds), ``return_mean``, ``length_mean``,
        ``deaths``, ``death_causes`` and ``death_cause_episodes`` (see :func:`_death_causes`), ``first_step_median``
        (see :func:`median_first_steps`), ``budget``,
        ``train_seconds``, ``eval_seconds``), ``ablation`` (per arm: ``seeds``, per seed ``stone`` / ``n``, totals,
        death causes as in ``main``), ``verdicts`` (per hierarchical method against each flat one: per deep item the
        counts, the z statistic and whether it is clearly more), ``first_subgoals`` (per hierarchy whose chain starts
        with a collected item: ``item``, ``count``, per method ``collected`` = the evaluation episodes that collected
        the item at least ``count`` times and ``n``, and ``train_past_first`` of the ``train_episodes`` recorded at the
        end of its training) and ``settings`` (those of the records).
    """
    by_method: Dict[str, List[Mapping[str, Any]]] = {}
    for record in records:
        by_method.setdefault(record["method"], []).append(record)
    main = []
    for method in CRAFTER_EXPERIMENTS["main"]:
        runs = sorted(by_method.get(method, []), key=lambda r: r["seed"])
        if not runs:
            continue
        success = {item: int(sum(r["success"][item] for r in runs)) for item in TECH_TREE}
        main.append(
            {
                "method": method,
                "label": CRAFTER_METHODS[method],
                "seeds": [int(r["seed"]) for r in runs],
                "n_episodes": int(sum(r["n_episodes"] for r in runs)),
                "success": success,
                "crafter_score": float(np.mean([r["crafter_score"] for r in runs])),
                "return_mean": float(np.mean([r["return_mean"] for r in runs])),
                "length_mean": float(np.mean([r["length_mean"] for r in runs])),
                "deaths": int(sum(r["deaths"] for r in runs)),
                **_death_causes(runs),
                "first_step_median": median_first_steps([e for r in runs for e in r.get("episodes", [])]),
                "budget": int(runs[0]["budget"]),
                "train_seconds": float(sum(r["wall_seconds"]["train"] for r in runs)),
                "eval_seconds": float(sum(r["wall_seconds"]["eval"] for r in runs)),
                "chain": runs[0].get("train", {}).get("chain"),
            }
        )
    ablation = []
    for method in CRAFTER_EXPERIMENTS["ablation"]:
        runs = sorted(by_method.get(method, []), key=lambda r: r["seed"])
        if not runs:
            continue
        per_seed = [
            {"seed": int(r["seed"]), "stone": int(r["success"][ABLATION_ITEM]), "n": int(r["n_episodes"])} for r in runs
        ]
        ablation.append(
            {
                "method": method,
                "label": CRAFTER_METHODS[method],
                "seeds": [row["seed"] for row in per_seed],
                "per_seed": per_seed,
                "stone": int(sum(row["stone"] for row in per_seed)),
                "n_episodes": int(sum(row["n"] for row in per_seed)),
                "wood": int(sum(r["success"]["collect_wood"] for r in runs)),
                "wood_pickaxe": int(sum(r["success"]["make_wood_pickaxe"] for r in runs)),
                **_death_causes(runs),
                "budget": int(runs[0]["budget"]),
            }
        )
    rows = {row["method"]: row for row in main}
    verdicts = []
    for hier in HIERARCHICAL_METHODS:
        if hier not in rows:
            continue
        comparisons = []
        for flat in FLAT_METHODS:
            if flat not in rows:
                continue
            a, b = rows[hier], rows[flat]
            items = []
            for item in DEEP_ITEMS:
                z = two_proportion_z(a["success"][item], a["n_episodes"], b["success"][item], b["n_episodes"])
                items.append(
                    {
                        "item": item,
                        "hier": a["success"][item],
                        "flat": b["success"][item],
                        "z": z,
                        "clearly_more": bool(a["success"][item] > b["success"][item] and z >= z_threshold),
                    }
                )
            comparisons.append({"flat": flat, "items": items, "held": all(i["clearly_more"] for i in items)})
        verdicts.append(
            {
                "hier": hier,
                "comparisons": comparisons,
                "held": bool(len(comparisons) == len(FLAT_METHODS) and all(c["held"] for c in comparisons)),
            }
        )
    settings = sorted({json.dumps(r["spec"]["settings"], sort_keys=True) for r in records})
    return {
        "main": main,
        "ablation": ablation,
        "verdicts": verdicts,
        "first_subgoals": _first_subgoals(by_method, [row["method"] for row in main]),
        "z_threshold": z_threshold,
        "settings": [json.loads(s) for s in settings],
    }


def median_first_steps(episodes: Sequence[Mapping[str, Any]]) -> Optional[Dict[str, Optional[float]]]:
    """
    How soon each tech-tree item came: per item, the median over the episodes that obtained it of the episode step at
    which it first did (``first_step`` of :func:`evaluate_policy_on_pool`), ``None`` for an item no episode obtained.

    :param episodes: Evaluation episodes, pooled over seeds.
    :return: Item -> median step, or ``None`` when the episodes did not record first steps (older run files).
    """
    if not episodes or any("first_step" not in episode for episode in episodes):
        return None
    steps: Dict[str, Optional[float]] = {}
    for item in TECH_TREE:
        firsts = [episode["first_step"][item] for episode in episodes if item in episode["first_step"]]
        steps[item] = float(np.median(firsts)) if firsts else None
    return steps


def _death_causes(runs: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    ``death_causes`` (cause -> deaths, summed over the runs whose episodes recorded causes, ``None`` when none did)
    and ``death_cause_episodes`` (the evaluation episodes of those runs).
    """
    recorded = [r for r in runs if "death_causes" in r]
    if not recorded:
        return {"death_causes": None, "death_cause_episodes": 0}
    return {
        "death_causes": {cause: int(sum(r["death_causes"][cause] for r in recorded)) for cause in HEALTH_LOSS_CAUSES},
        "death_cause_episodes": int(sum(r["n_episodes"] for r in recorded)),
    }


def _first_subgoals(by_method: Mapping[str, Sequence[Mapping[str, Any]]], methods: Sequence[str]) -> List[Dict[str, Any]]:
    """
    Per hierarchical method whose chain starts with a collected item (``item x count``): for every method, the
    evaluation episodes that collected that item at least ``count`` times (an upper bound on the episodes whose
    inventory reached the subgoal, since crafting spends items), and the hierarchy's last training episodes that got
    past its first subgoal.
    """
    rows = []
    for hier in HIERARCHICAL_METHODS:
        runs = by_method.get(hier, [])
        subgoals = runs[0].get("train", {}).get("chain_subgoals") if runs else None
        if not subgoals:
            continue
        item, count = str(subgoals[0]["item"]), int(subgoals[0]["count"])
        achievement = f"collect_{item}"
        collected = {}
        for method in methods:
            episodes = [episode for run in by_method[method] for episode in run.get("episodes", [])]
            if episodes and achievement in episodes[0]["achievements"]:
                hits = sum(episode["achievements"][achievement] >= count for episode in episodes)
                collected[method] = {"episodes": int(hits), "n": len(episodes)}
        if not collected:
            continue
        reached = [int(n) for run in runs for n in run.get("train", {}).get("train_subgoals_reached_last_episodes", [])]
        rows.append(
            {
                "hier": hier,
                "item": item,
                "count": count,
                "collected": collected,
                "train_past_first": sum(n >= 1 for n in reached),
                "train_episodes": len(reached),
            }
        )
    return rows


def missing_runs(records: Sequence[Mapping[str, Any]], methods: Optional[Sequence[str]] = None) -> List[str]:
    """
    The runs of the committed plan (``python benchmarks/crafter_hierarchy.py``: :func:`crafter_runs` with its defaults;
    the smoke plan when every record is a smoke run) that have no record yet.

    :param records: The records.
    :param methods: Only the runs of these methods (default: every method of the plan). A plan kept from before a
        method was added passes the methods it has runs of, so that the newer method is not listed as missing there.
    :return: Their run ids, in run order.
    """
    smoke = bool(records) and all(r.get("grid") == "crafter-smoke" for r in records)
    grid = "crafter-smoke" if smoke else "crafter"
    done = {r["run_id"] for r in records if r.get("grid") == grid}
    return [spec.run_id for spec in crafter_runs(smoke=smoke, methods=methods) if spec.run_id not in done]


def plan_status_lines(missing: Sequence[str], command: str) -> List[str]:
    """
    The lines of a report section that say which runs of a plan are missing and how to run them (or that all ran).

    :param missing: The missing run ids.
    :param command: The command that runs the plan, in markdown.
    :return: The markdown lines, ending with an empty line.
    """
    if missing:
        return [
            f"**Missing runs** ({len(missing)} of the plan): " + ", ".join(f"`{m}`" for m in missing) + ". "
            f"{command} runs them (finished runs are skipped), then `python benchmarks/report.py`.",
            "",
        ]
    return [f"Every run of the plan ({command}) has finished.", ""]
