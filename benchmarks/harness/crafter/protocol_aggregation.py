"""
The ``protocol`` experiment's results: per method the Crafter score over the training episodes (per seed and their
mean, as crafter's analysis scripts take it), the per-achievement success rates, the evaluation table, a curve of the
score over training, the unfinished runs' partial statistics, and the published scoreboard beside them; and their
markdown for ``benchmarks/report.py``.
"""

import json
import os
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from harness.crafter.aggregation import plan_status_lines
from harness.crafter.constants import (
    CRAFTER_ACHIEVEMENTS,
    CRAFTER_SCOREBOARD,
    CRAFTER_SCOREBOARD_SOURCE,
    ITEM_LABELS,
    PROTOCOL_EXPERIMENT,
    PROTOCOL_METHODS,
)
from harness.crafter.protocol_settings import (
    HIERARCHY_ONLY_SETTINGS,
    PROTOCOL_STANDARD_SETTINGS,
    SURVIVAL_ONLY_SETTINGS,
    protocol_runs,
    unrecorded_settings,
)
from harness.crafter.scores import crafter_score
from harness.crafter.training_episodes import TRAINING_STATS_FORMAT, success_rates
from harness.runner import RUN_FORMAT
from sb3_forger.envs.crafter import DAY_LENGTH, HEALTH_LOSS_CAUSES, NIGHT_DAYLIGHT, NIGHT_STEPS, TECH_TREE, daylight_at_step

__all__ = [
    "aggregate_protocol",
    "death_timing",
    "folder_settings",
    "load_protocol_records",
    "protocol_markdown",
    "score_curve",
]


def load_protocol_records(results_dir: str) -> Tuple[List[Dict[str, Any]], List[Dict[str, Any]]]:
    """
    The ``protocol`` run files under ``<results_dir>/runs``, and the side files of the runs that have none yet.

    :param results_dir: The results folder (``benchmarks/results/crafter-protocol``).
    :return: The finished records and the unfinished runs' side files (training-episode statistics so far), each
        sorted by run id.
    """
    records: Dict[str, Dict[str, Any]] = {}
    partials: Dict[str, Dict[str, Any]] = {}
    for folder, _dirs, files in os.walk(os.path.join(results_dir, "runs")):
        for name in sorted(files):
            if not name.endswith(".json") or name.startswith("."):
                continue
            try:
                with open(os.path.join(folder, name)) as file:
                    record = json.load(file)
            except (OSError, ValueError):
                continue  # a file being replaced, or not JSON: nothing to report from it
            if not isinstance(record, dict) or record.get("spec", {}).get("experiment") != PROTOCOL_EXPERIMENT:
                continue
            if record.get("format") == RUN_FORMAT:
                records[record["run_id"]] = record
            elif record.get("format") == TRAINING_STATS_FORMAT:
                partials[record["run_id"]] = record
    unfinished = [partials[run_id] for run_id in sorted(partials) if run_id not in records]
    return [records[run_id] for run_id in sorted(records)], unfinished


def score_curve(episodes: Mapping[str, Sequence[Any]], budget: int, bins: int) -> List[Optional[float]]:
    """
    The Crafter score of the training episodes that ended in each of ``bins`` equal windows of the budget.

    :param episodes: The columns of a run's training episodes (``end_step`` and ``achievements``).
    :param budget: The run's env steps.
    :param bins: Number of windows.
    :return: Per window, the score of its episodes (``None`` for a window where none ended).
    """
    ends = np.asarray(episodes["end_step"], dtype=np.int64)
    masks = np.asarray(episodes["achievements"], dtype=np.int64)
    edges = np.linspace(0, budget, bins + 1)
    curve: List[Optional[float]] = []
    for low, high in zip(edges[:-1], edges[1:]):
        inside = masks[(ends > low) & (ends <= high)]
        curve.append(crafter_score(success_rates(inside.tolist())) if len(inside) else None)
    return curve


def aggregate_protocol(
    records: Sequence[Mapping[str, Any]], partials: Sequence[Mapping[str, Any]] = (), curve_bins: int = 5
) -> Dict[str, Any]:
    """
    The tables of the protocol's report section.

    :param records: The finished runs (see :func:`load_protocol_records`).
    :param partials: The unfinished runs' side files.
    :param curve_bins: Windows of :func:`score_curve`.
    :return: ``methods``: per method with runs, in :data:`~harness.crafter.constants.PROTOCOL_METHODS` order,
        ``seeds``, ``scores`` (per seed, over its training episodes), ``score_mean`` and ``score_std`` (numpy's, over
        seeds, as crafter's ``print_scores.py``), ``achievement_rates`` (per achievement, the mean over seeds of its
        rate), ``train_episodes`` (summed), ``train_return_mean`` (mean over seeds), ``train_death_causes``
        (summed), ``train_deaths_at_night`` and ``train_death_step_median`` (see :func:`death_timing`),
        ``subgoals_reached`` (a hierarchy's: the chain's subgoals reached when each seed's last recorded training
        episodes ended -> episodes, summed; empty for a flat agent), ``subgoals_window`` (how many of those last
        episodes each seed recorded, the hierarchy's statistics window), ``chain_subgoals`` (its chain's items and counts,
        ``None`` for a flat agent), ``curve`` (the mean over seeds of each window's score, where every seed has one),
        ``eval_success`` (tech-tree item -> evaluation episodes, summed over seeds), ``eval_episodes``, ``eval_deaths``,
        ``eval_score_mean``, ``steps_per_second`` (mean), ``train_hours`` (summed), ``budget`` and ``env_steps`` (per
        seed); ``partial``: per unfinished run ``run_id``, ``method``, ``seed``, ``env_steps``, ``budget``,
        ``n_episodes`` and ``crafter_score`` so far; ``curve_bins``; ``settings`` (see :func:`folder_settings`).
    """
    by_method: Dict[str, List[Mapping[str, Any]]] = {}
    for record in records:
        by_method.setdefault(record["method"], []).append(record)
    methods = []
    for method in PROTOCOL_METHODS:
        runs = sorted(by_method.get(method, []), key=lambda r: int(r["seed"]))
        if not runs:
            continue
        scored = [r for r in runs if r["train"]["crafter_score"] is not None]
        scores = [float(r["train"]["crafter_score"]) for r in scored]
        curves = [score_curve(r["train"]["episodes"], int(r["budget"]), curve_bins) for r in runs]
        curve = [_mean_if_all([c[i] for c in curves]) for i in range(curve_bins)]
        methods.append(
            {
                "method": method,
                "label": PROTOCOL_METHODS[method],
                "seeds": [int(r["seed"]) for r in runs],
                "scores": {int(r["seed"]): float(r["train"]["crafter_score"]) for r in scored},
                "score_mean": float(np.mean(scores)) if scores else None,
                "score_std": float(np.std(scores)) if scores else None,
                "achievement_rates": {
                    name: float(np.mean([r["train"]["achievement_rates"][name] for r in scored])) if scored else None
                    for name in CRAFTER_ACHIEVEMENTS
                },
                "train_episodes": int(sum(r["train"]["n_episodes"] for r in runs)),
                "train_return_mean": float(np.mean([r["train"]["return_mean"] for r in scored])) if scored else None,
                "train_death_causes": {
                    cause: int(sum(r["train"]["death_causes"][cause] for r in runs)) for cause in HEALTH_LOSS_CAUSES
                },
                **death_timing([r["train"]["episodes"] for r in runs]),
                "subgoals_reached": _subgoals_reached(runs),
                "subgoals_window": [len(_last_reached(r)) for r in runs],
                "chain_subgoals": runs[0].get("agent", {}).get("chain_subgoals"),
                "curve": curve,
                "eval_success": {item: int(sum(r["eval"]["success"][item] for r in runs)) for item in TECH_TREE},
                "eval_episodes": int(sum(r["eval"]["n_episodes"] for r in runs)),
                "eval_deaths": int(sum(r["eval"]["deaths"] for r in runs)),
                "eval_score_mean": float(np.mean([r["eval"]["crafter_score"] for r in runs])),
                "steps_per_second": _mean_or_none([r.get("steps_per_second") for r in runs]),
                "train_hours": float(sum(r["wall_seconds"]["train"] for r in runs)) / 3600.0,
                "budget": int(runs[0]["budget"]),
                "env_steps": {int(r["seed"]): int(r["env_steps"]) for r in runs},
                "chain": runs[0].get("agent", {}).get("chain"),
            }
        )
    partial = [
        {
            "run_id": p["run_id"],
            "method": p["spec"]["method"],
            "seed": int(p["spec"]["seed"]),
            "env_steps": int(p["env_steps"]),
            "budget": int(p["budget"]),
            "n_episodes": int(p["n_episodes"]),
            "crafter_score": p["crafter_score"],
        }
        for p in partials
    ]
    return {
        "methods": methods,
        "partial": partial,
        "curve_bins": curve_bins,
        "settings": folder_settings(records),
    }


def folder_settings(records: Sequence[Mapping[str, Any]]) -> List[Dict[str, Any]]:
    """
    The distinct settings of a folder's runs. A run's file leaves out the settings its method does not use (see
    :func:`~harness.crafter.protocol_settings.unrecorded_settings`); they are completed from the runs whose method
    records them, where those all agree: a folder whose hierarchies ran with ``restrict_actions=true`` beside flat
    agents has one setting, with ``restrict_actions``.

    :param records: The finished runs.
    :return: Each distinct setting, sorted by its JSON.
    """
    values: Dict[str, set] = {}
    for record in records:
        settings, unrecorded = record["spec"]["settings"], unrecorded_settings(record["spec"]["method"])
        for name in SURVIVAL_ONLY_SETTINGS + HIERARCHY_ONLY_SETTINGS:
            if name not in unrecorded:  # absent from a run that records it: left out at its default
                values.setdefault(name, set()).add(json.dumps(settings.get(name)))
    agreed = {name: json.loads(next(iter(v))) for name, v in values.items() if len(v) == 1 and "null" not in v}
    distinct = set()
    for record in records:
        settings, unrecorded = record["spec"]["settings"], unrecorded_settings(record["spec"]["method"])
        completed = {name: agreed[name] for name in unrecorded if name in agreed}
        distinct.add(json.dumps({**completed, **settings}, sort_keys=True))
    return [json.loads(s) for s in sorted(distinct)]


def death_timing(logs: Sequence[Mapping[str, Sequence[Any]]]) -> Dict[str, Any]:
    """
    When in the day the training episodes' players died: a death's step is its episode's length (crafter's clock
    starts at each reset), and it came at night when the daylight of that step is below
    :data:`~sb3_forger.envs.crafter.NIGHT_DAYLIGHT`.

    :param logs: The runs' training-episode columns (``length`` and ``death_cause``, ``None`` for a player that lived).
    :return: ``train_deaths_at_night`` (deaths at night, summed over the logs) and ``train_death_step_median`` (the
        median step of death over all of them, ``None`` without deaths).
    """
    steps = np.array(
        [length for log in logs for length, cause in zip(log["length"], log["death_cause"]) if cause is not None],
        dtype=np.int64,
    )
    return {
        "train_deaths_at_night": int(np.sum(daylight_at_step(steps) < NIGHT_DAYLIGHT)),
        "train_death_step_median": float(np.median(steps)) if len(steps) else None,
    }


def _last_reached(run: Mapping[str, Any]) -> List[int]:
    """The subgoals reached at the end of each of the last training episodes a hierarchy run recorded (flat: none)."""
    return [int(n) for n in run.get("agent", {}).get("train_subgoals_reached_last_episodes", [])]


def _subgoals_reached(runs: Sequence[Mapping[str, Any]]) -> Dict[int, int]:
    """Subgoals reached -> training episodes, over the last episodes each hierarchy run recorded (see ``agent``)."""
    reached = [n for r in runs for n in _last_reached(r)]
    return {n: reached.count(n) for n in sorted(set(reached))}


def _mean_if_all(values: Sequence[Optional[float]]) -> Optional[float]:
    """The mean of the values, ``None`` if any is ``None`` (a window where some seed had no episode)."""
    known = [float(v) for v in values if v is not None]
    return float(np.mean(known)) if known and len(known) == len(values) else None


def _mean_or_none(values: Sequence[Optional[float]]) -> Optional[float]:
    known = [float(v) for v in values if v is not None]
    return float(np.mean(known)) if known else None


def _number(value: Optional[float], digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _steps(steps: float) -> str:
    """``1000000`` -> ``1M``, ``200000`` -> ``200k``, ``300`` -> ``300``."""
    for unit, size in (("M", 1_000_000), ("k", 1_000)):
        # only where the short form is exact to one decimal: 250k stays 250k, not 0.25M
        if steps >= size and steps % (size // 10) == 0:
            return f"{steps / size:g}{unit}"
    return f"{steps:g}"


def _changed_settings(settings: Mapping[str, Any]) -> List[str]:
    """``name=value`` for each of a folder's settings that is not the protocol's own (``PROTOCOL_STANDARD_SETTINGS``)."""
    standard = PROTOCOL_STANDARD_SETTINGS.to_dict()
    return [f"{name}={json.dumps(value)}" for name, value in sorted(settings.items()) if standard.get(name) != value]


def _missing(records: Sequence[Mapping[str, Any]]) -> List[str]:
    """The runs of the committed plan (the smoke plan when every record is a smoke run) without a record."""
    smoke = bool(records) and all(r.get("grid") == "crafter-protocol-smoke" for r in records)
    done = {r["run_id"] for r in records}
    return [spec.run_id for spec in protocol_runs(smoke=smoke) if spec.run_id not in done]


def protocol_markdown(results_dir: str) -> str:
    """
    The protocol's section of REPORT.md, from the run files (and side files) of ``results_dir``.

    :param results_dir: The protocol's results folder (``benchmarks/results/crafter-protocol``).
    :return: The markdown (empty when the folder holds neither a run file nor a side file).
    """
    records, partials = load_protocol_records(results_dir)
    if not records and not partials:
        return ""
    tables = aggregate_protocol(records, partials)
    rows = tables["methods"]
    folder = os.path.basename(os.path.normpath(results_dir))
    if folder == "crafter-protocol":
        lines = ["## Crafter: crafter's own evaluation protocol (`benchmarks/crafter_protocol.py`)", ""]
    else:
        lines = [f"## Crafter's own evaluation protocol with other settings (`{folder}`)", ""]
    settings = tables["settings"][0] if len(tables["settings"]) == 1 else None
    if settings is not None:
        lines += [
            f"Each agent trains for {settings['budget']:,} env steps on `{settings['env_id']}` (crafter's own reward, "
            f"episodes of up to {settings['train_max_steps']:,} steps, the symbolic observation) and is measured as "
            "crafter measures it: over **all its training episodes** (an episode still running at the end of the budget "
            "is not counted), the success rate of each of the 22 achievements (the share of the episodes that unlocked "
            "it at least once) and the Crafter score `S = exp(mean_i ln(1 + s_i)) - 1` (rates `s_i` in percent), per "
            "seed, then the mean ± std over seeds. Every agent has the same MLP "
            f"({settings['mlp_depth']} x {settings['mlp_width']} units); the hierarchies and the flat ForgERDQN learn "
            f"from {settings['n_demos']} demonstrations of the noisy scripted expert (epsilon {settings['demo_noise']:g}) "
            f"recorded on `{settings['demo_env_id']}`.",
            "",
        ]
        changed = _changed_settings(settings)
        if changed:
            lines += ["Settings that differ from the protocol's (`--set`): " + ", ".join(f"`{c}`" for c in changed) + ".", ""]
    elif tables["settings"]:
        lines += [f"The run files hold {len(tables['settings'])} different settings: the rows mix them.", ""]
    if rows:
        lines += [
            "| method | seeds | Crafter score (training episodes) | per seed | training episodes | return (crafter's) "
            "| env steps/s |",
            "|:--|--:|--:|:--|--:|--:|--:|",
        ]
        for row in rows:
            per_seed = ", ".join(f"{score:.2f} (seed {seed})" for seed, score in row["scores"].items()) or "–"
            score = "–" if row["score_mean"] is None else f"{row['score_mean']:.2f} ± {row['score_std']:.2f}"
            lines.append(
                f"| {row['label']} (`{row['method']}`) | {len(row['seeds'])} | {score} | {per_seed} | "
                f"{row['train_episodes']:,} | {_number(row['train_return_mean'], 2)} | {_number(row['steps_per_second'], 0)} |"
            )
        lines += ["", "Success rates over the training episodes (percent, mean over seeds):", ""]
        lines += ["| achievement | " + " | ".join(f"`{row['method']}`" for row in rows) + " |"]
        lines += ["|:--|" + "--:|" * len(rows)]
        for name in CRAFTER_ACHIEVEMENTS:
            lines.append(f"| {name} | " + " | ".join(_number(row["achievement_rates"][name]) for row in rows) + " |")
        lines.append("")
        budget = rows[0]["budget"]
        edges = np.linspace(0, budget, tables["curve_bins"] + 1)
        windows = [f"{_steps(low)}–{_steps(high)}" for low, high in zip(edges[:-1], edges[1:])]
        lines += [
            "Crafter score of the training episodes that ended in each window of env steps (mean over seeds):",
            "",
            "| method | " + " | ".join(windows) + " |",
            "|:--|" + "--:|" * len(windows),
        ]
        for row in rows:
            lines.append(f"| `{row['method']}` | " + " | ".join(_number(v, 2) for v in row["curve"]) + " |")
        lines.append("")
        n_pool = settings["eval_episodes"] if settings is not None else "the"
        limit = f", cut at {settings['eval_max_steps']:,} steps" if settings is not None else ""
        lines += [
            f"The benchmark's evaluation table: after training, one episode in each of {n_pool} fixed evaluation worlds"
            f"{limit} on `{settings['eval_env_id'] if settings else 'the eval env'}`, 5% random actions; per item the "
            "evaluation episodes that obtained it, summed over seeds.",
            "",
            "| method | episodes | " + " | ".join(ITEM_LABELS[i] for i in TECH_TREE) + " | deaths | Crafter score (eval) |",
            "|:--|--:|" + "--:|" * (len(TECH_TREE) + 2),
        ]
        for row in rows:
            cells = " | ".join(str(row["eval_success"][item]) for item in TECH_TREE)
            lines.append(
                f"| `{row['method']}` | {row['eval_episodes']} | {cells} | {row['eval_deaths']} | "
                f"{row['eval_score_mean']:.2f} |"
            )
        lines.append("")
        causes = " | ".join(HEALTH_LOSS_CAUSES)
        first, last = NIGHT_STEPS[0], NIGHT_STEPS[-1]
        lines += [
            "Deaths in the training episodes, by cause, and when: those at night (the step's daylight below "
            f"{NIGHT_DAYLIGHT:g}: steps {first} to {last} of each {DAY_LENGTH}-step day, the first night beginning "
            f"at step {first}) and the median step of death:",
            "",
        ]
        lines += [f"| method | {causes} | at night | median step |", "|:--|" + "--:|" * (len(HEALTH_LOSS_CAUSES) + 2)]
        for row in rows:
            deaths = sum(row["train_death_causes"].values())
            at_night = row["train_deaths_at_night"]
            share = f"{at_night} ({100.0 * at_night / deaths:.0f}%)" if deaths else "0"
            lines.append(
                f"| `{row['method']}` | "
                + " | ".join(str(row["train_death_causes"][c]) for c in HEALTH_LOSS_CAUSES)
                + f" | {share} | {_number(row['train_death_step_median'], 0)} |"
            )
        lines.append("")
        hierarchies = [row for row in rows if row["subgoals_reached"]]
        if hierarchies:
            most = max(max(row["subgoals_reached"]) for row in hierarchies)
            subgoals = hierarchies[0]["chain_subgoals"] or []
            chain = ", ".join(f"{i} `{g['item']} x {g['count']}`" for i, g in enumerate(subgoals[: most + 1], start=1))
            windows = sorted({n for row in hierarchies for n in row["subgoals_window"] if n})
            window = str(windows[0]) if len(windows) == 1 else f"{windows[0]} to {windows[-1]}"
            lines += [
                f"How far along its chain each hierarchy was when its last training episodes ended (the last {window} of "
                "each seed, summed over seeds): episodes by the number of the chain's subgoals reached, in order (the "
                f"chain: {chain}):",
                "",
                "| method | " + " | ".join(str(n) for n in range(most + 1)) + " |",
                "|:--|" + "--:|" * (most + 1),
            ]
            for row in hierarchies:
                counts = " | ".join(str(row["subgoals_reached"].get(n, 0)) for n in range(most + 1))
                lines.append(f"| `{row['method']}` | {counts} |")
            lines.append("")
        # the options as each run recorded them: a folder's settings may keep only some of them (survival_vitals)
        recorded = {
            tuple(r["agent"]["survival"])
            for r in records
            if r["spec"]["method"] == "hier-survival" and "survival" in r["agent"]
        }
        for options in sorted(recorded):
            survival = ", ".join(f"`{option}`" for option in options)
            lines += [f"`hier-survival`'s survival options, in priority order: {survival}.", ""]
    if tables["partial"]:
        lines += [
            "Unfinished runs (from their side files of training-episode statistics; no evaluation yet):",
            "",
            "| run | env steps so far | training episodes | Crafter score so far |",
            "|:--|--:|--:|--:|",
        ]
        for p in tables["partial"]:
            lines.append(
                f"| `{p['run_id']}` | {p['env_steps']:,} / {p['budget']:,} | {p['n_episodes']:,} | "
                f"{_number(p['crafter_score'], 2)} |"
            )
        lines.append("")
    lines += [
        f"Crafter's published scoreboard ({CRAFTER_SCOREBOARD_SOURCE}), for reference only: those agents learn from "
        "**pixels**, the runs above from the symbolic observation, which is an easier problem (the agent is told what "
        "each cell holds instead of recognising textures, at night too), so the numbers are not comparable one to one. "
        "The hierarchies and the flat ForgERDQN also learn from an expert's demonstrations, which puts them in the "
        "scoreboard's external-knowledge category rather than beside its reinforcement-learning agents; `dqn` and "
        "`ppo` learn from scratch (the scoreboard's PPO is Stable-Baselines3's PPO with its defaults on pixels, the "
        "`ppo` row here the same with an MLP on the symbolic observation).",
        "",
        "| category | algorithm | score (%) | reward |",
        "|:--|:--|--:|--:|",
    ]
    for category, algorithm, published, published_std, reward, reward_std in CRAFTER_SCOREBOARD:
        reward_text = "–" if reward is None else f"{reward:.1f} ± {reward_std:.1f}"
        lines.append(f"| {category} | {algorithm} | {published:.1f} ± {published_std:.1f} | {reward_text} |")
    lines.append("")
    missing = _missing(records)
    command = "`python benchmarks/crafter_protocol.py`"
    if folder != "crafter-protocol":
        command += f" with this plan's `--set` values and `--results {os.path.relpath(results_dir)}`"
    lines += plan_status_lines(missing, command)
    hours = sum(row["train_hours"] for row in rows)
    lines += [f"Compute: {len(records)} run files, {hours:.1f} h of training in all.", ""]
    return "\n".join(lines)
