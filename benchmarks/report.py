"""
Turn the benchmark's run files into tables, plots, a JSON summary and ``REPORT.md``.

Usage::

    python benchmarks/report.py [--results benchmarks/results/paper] [--out benchmarks] [--reps 2000] [--seed 0]
        [--earlier-results benchmarks/results/paper-loss1] [--ablation-results benchmarks/results/ablation]
        [--learners-results benchmarks/results/learners]
        [--crafter-results benchmarks/results/crafter [benchmarks/results/crafter-200k ...]]
        [--protocol-results benchmarks/results/crafter-protocol [...]]

Reads every run file under ``<results>/runs`` (see :func:`harness.aggregate.load_runs`) and under
``<earlier-results>/runs``, the runs of the ForgER family made with the earlier loss (default: ``<results>-loss1``
beside ``--results``). Each cell (experiment, env, demos, method) is reported from one loss only: its runs of the
current loss as soon as one exists, else its runs of the earlier loss (see
:func:`harness.aggregate.select_cells`); every row says which. ``--ablation-results`` (default: the
``ablation`` folder beside ``--results``) holds the ablation of the loss's two changes on the LunarLander tiers, and
``--learners-results`` (default: the ``learners`` folder beside it) the second learner's grid, ForgERQRDQN against
QR-DQN from scratch (set beside the paper grid's ForgERDQN and DQN runs of the same cells). It writes

- ``<results>/tables.md``: one table per (experiment, env, demos) group, methods as rows;
- ``<results>/summary.json``: every aggregated number (per-cell IQMs and intervals of both scores, mean curves
  with their bands, the claims and their verdicts, the protocol read from the runs);
- ``<results>/plots/*.png``: the learning curves, one per group;
- ``<out>/REPORT.md``: intro, the loss versions (whether the current-loss ForgER separates from its baselines, the
  ablation of the loss's changes), per experiment its tables, imitating-phase tables, plots and claim sentences,
  the second learner's tables and plots (``<learners-results>/plots/*.png``), and the seeds of every cell;
  then, for each folder of ``--crafter-results`` that holds Crafter runs (see ``benchmarks/crafter_hierarchy.py``;
  default: the ``crafter`` folder beside ``--results``, then the other ``crafter-*`` folders there, plans run with
  other settings, but ``crafter-smoke``), a Crafter section: per-item success table, Crafter score, augmentation
  ablation, the verdict on the target, the missing runs, and ``<folder>/plots/crafter_items.png``;
  then, for each folder of ``--protocol-results`` with runs or side files of crafter's own protocol (see
  ``benchmarks/crafter_protocol.py``; default: the ``crafter-protocol`` folder beside ``--results``, then the other
  ``crafter-protocol-*`` folders but ``crafter-protocol-smoke``), its section (:func:`protocol_section`).

``REPORT.md`` is regenerated from scratch every time, so each number in it comes from the run files; the one
hand-written part is the block between ``<!-- notes:start -->`` and ``<!-- notes:end -->``, which is carried over
from the existing file (a placeholder is written the first time).
"""

import argparse
import datetime
import json
import math
import os
import sys
from collections import Counter, defaultdict
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np
from harness.aggregate import (
    CURRENT_LOSS_VERSION,
    DEFAULT_CONFIDENCE,
    DEFAULT_REPS,
    DEFAULT_SEED,
    EXPERIMENT_ORDER,
    FORGER_FAMILY,
    METRICS,
    MIN_SEEDS_TO_DECIDE,
    NO_FORGER_LOSS,
    ablation_sentences,
    ablation_table,
    aggregate_curve,
    bootstrap_backend,
    cell_table,
    evaluate_claims,
    format_agreement,
    format_interval,
    group_keys,
    group_runs,
    group_title,
    imitation_rows,
    learner_runs,
    learner_sentences,
    load_runs,
    margin_comparison,
    markdown_group_table,
    markdown_imitation_table,
    method_sort_key,
    paper_claims,
    select_cells,
    separation_statements,
)
from harness.crafter import (
    DEEP_ITEMS,
    EDITED_CHAIN_PATH,
    EVALUATION_ONLY,
    FIGHT_WINDOW,
    HEALTH_PENALTY,
    ITEM_LABELS,
    aggregate_crafter,
    load_crafter_records,
    missing_runs,
    protocol_markdown,
    two_proportion_z,
)
from harness.crafter.aggregation import plan_status_lines
from harness.plots import plot_all, plot_item_success

from sb3_forger.common.files import write_file_atomically
from sb3_forger.experts.crafter import TECH_TREE

SUMMARY_FORMAT = "sb3_forger.benchmark.summary/1"
NOTES_START, NOTES_END = "<!-- notes:start -->", "<!-- notes:end -->"
DEFAULT_NOTES = (
    f"{NOTES_START}\n_Hand-written notes: everything between the two markers is kept when `benchmarks/report.py` "
    f"regenerates this file; everything else is overwritten._\n{NOTES_END}"
)
EXPERIMENT_TITLES = {
    "tiers": "Demonstration quality tiers (LunarLander)",
    "discretization": "Continuous control through discretization",
    "classic": "Classic control",
    "smoke": "Smoke test",
}


def _clean(value: Any) -> Any:
    """Replace non-finite floats (not valid JSON) by ``None``, recursively; numpy scalars become Python numbers."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _experiments(runs: Sequence[Mapping[str, Any]], claim_results: Sequence[Any] = ()) -> List[str]:
    """Experiments with runs or claims: the paper's first, in its order, then the others alphabetically."""
    names = {r["experiment"] for r in runs} | {c.claim.experiment for c in claim_results}
    return sorted(names, key=lambda e: (EXPERIMENT_ORDER.index(e) if e in EXPERIMENT_ORDER else len(EXPERIMENT_ORDER), e))


def _recorded(run: Mapping[str, Any], key: str) -> Any:
    """A protocol setting of a run: top-level, else in its ``spec`` (the runner stores the cell there)."""
    spec = run.get("spec")
    return run.get(key, spec.get(key) if isinstance(spec, dict) else None)


def _protocol(runs: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """
    What was run, read from the runs: per experiment its budgets, envs, demos, methods and evaluation protocol.

    The evaluation interval is the runs' ``eval_freq`` when they record it (top-level or in ``spec``), else the most
    common gap between consecutive evaluation points (the last gap may be shorter: training ends between two
    evaluations); episodes per point are the runs' ``eval_episodes``, else the lengths of the points' ``returns``.

    :param runs: Runs.
    :return: Experiment name to its description.
    """
    out: Dict[str, Dict[str, Any]] = {}
    for experiment in _experiments(runs):
        chosen = [r for r in runs if r["experiment"] == experiment]
        online = [r for r in chosen if not r.get("offline")]
        gaps: Counter = Counter()
        for run in online:
            steps = np.array([p["timesteps"] for p in run["curve"]], dtype=np.int64)
            gaps.update(int(g) for g in np.diff(steps) if g > 0)
        recorded_freq = sorted({v for v in (_recorded(r, "eval_freq") for r in online) if isinstance(v, int)})
        recorded_eps = sorted({v for v in (_recorded(r, "eval_episodes") for r in chosen) if isinstance(v, int)})
        episodes = sorted({len(p.get("returns", [])) for r in chosen for p in r["curve"] if p.get("returns")})
        out[experiment] = {
            "n_runs": len(chosen),
            "budgets": sorted({int(r["budget"]) for r in online if isinstance(r.get("budget"), (int, float))}),
            "envs": sorted({r["env"] for r in chosen}),
            "demos": sorted({r["demos"] for r in chosen if r.get("demos")}),
            "methods": sorted({r["method"] for r in chosen}, key=method_sort_key),
            "offline_methods": sorted({r["method"] for r in chosen if r.get("offline")}, key=method_sort_key),
            "eval_every": recorded_freq or ([gaps.most_common(1)[0][0]] if gaps else []),
            "eval_every_source": "eval_freq" if recorded_freq else "curve spacing",
            "eval_episodes": recorded_eps or episodes,
            "points_per_curve": sorted({len(r["curve"]) for r in online}),
            "seeds": sorted({r["seed"] for r in chosen}),
            "wall_hours": float(sum(float(r.get("wall_seconds") or 0.0) for r in chosen) / 3600.0),
            "grids": sorted({str(r.get("grid")) for r in chosen if r.get("grid")}),
        }
    return out


def _configs(runs: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """Per experiment, env and method the distinct configs, so hyperparameters are in the summary too."""
    out: Dict[str, List[Optional[Dict[str, Any]]]] = defaultdict(list)
    for run in runs:
        key = f"{run['experiment']}/{run['env']}/{run['method']}"
        if run.get("config") not in out[key]:
            out[key].append(run.get("config"))
    return dict(sorted(out.items()))


def _join(values: Sequence[Any]) -> str:
    return ", ".join(f"`{v}`" if isinstance(v, str) else f"{v:,}" for v in values) if values else "n/a"


def _intro(
    results: str,
    runs: Sequence[Mapping[str, Any]],
    protocol: Mapping[str, Any],
    backend: str,
    reps: int,
    earlier_results: Optional[str] = None,
) -> str:
    finished = sorted(str(r["finished_at"]) for r in runs if r.get("finished_at"))
    grids = sorted({str(r.get("grid")) for r in runs if r.get("grid")})
    from_earlier = sum(r.get("_source") == earlier_results for r in runs) if earlier_results else 0
    sources = f"`{results}`"
    if from_earlier:
        sources = (
            f"{len(runs) - from_earlier} from `{results}` and {from_earlier} run with the earlier loss from "
            f"`{earlier_results}`"
        )
    lines = [
        "# ForgER benchmark report",
        "",
        "<!-- Generated by benchmarks/report.py from the run files; edit only the notes block below. -->",
        "",
        f"{len(runs)} runs: {sources} (grid: {_join(grids)}; last run finished {finished[-1] if finished else 'n/a'}).",
        "",
        "## What was run",
        "",
        "| experiment | envs | demos | methods | env-step budget | evaluation | seeds | compute |",
        "|---|---|---|---|---|---|---|---|",
    ]
    if not protocol:
        lines.append("| no runs yet | | | | | | | |")
    for experiment, p in protocol.items():
        every = ", ".join(f"{v:,}" for v in p["eval_every"]) or "n/a"
        episodes = ", ".join(str(v) for v in p["eval_episodes"]) or "n/a"
        points = ", ".join(str(v) for v in p["points_per_curve"]) or "n/a"
        evaluation = f"every {every} steps ({p['eval_every_source']}), {episodes} episodes per point, {points} points"
        offline = f" ({_join(p['offline_methods'])} offline)" if p["offline_methods"] else ""
        lines.append(
            f"| {experiment} | {_join(p['envs'])} | {_join(p['demos'])} | {_join(p['methods'])}{offline} | "
            f"{_join(p['budgets'])} | {evaluation} | {len(p['seeds'])} ({_join(p['seeds'])}) | {p['wall_hours']:.1f} h |"
        )
    lines += [
        "",
        "Each evaluation point is the mean return of its evaluation episodes. A method's *final return* is that of its "
        "last point, its *mean over the curve* the average of all its points (area under the learning curve divided by "
        "the number of points: higher means it learned faster). Offline methods never act in the environment: their "
        "curve is one point, drawn as a dotted line.",
        "",
        f"Every cell (experiment, env, demos, method) is summarised over its seeds by the interquartile mean (IQM, "
        f"25% trimmed mean) with a {DEFAULT_CONFIDENCE:.0%} percentile bootstrap confidence interval over seeds "
        f'({reps:,} resamples, {backend} implementation). A claim "A beats B" *held* if A\'s whole interval lies above '
        "B's, is *reversed* if it lies wholly below, and is *not resolved* if the intervals overlap; against the "
        "demonstrations' mean return, A's interval is compared with that number. Non-overlapping 95% intervals are a "
        'stricter test than a 5% significance test, so "not resolved" is not evidence of no difference. A claim is '
        f"decided only when both sides have at least {MIN_SEEDS_TO_DECIDE} seeds; with fewer it is *not decided* and "
        "its sentence gives the point estimates. DQN and ForgERDQN without demonstrations (`forger-no-demos`) learn "
        "without demonstrations and appear in every tier of their env.",
        "",
    ]
    return "\n".join(lines)


def _seed_table(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = [
        "## Seeds per cell",
        "",
        "| experiment | env | demos | method | loss | seeds | n |",
        "|---|---|---|---|---|---|---:|",
    ]
    for row in rows:
        seeds = ", ".join(str(s) for s in row["seeds"])
        lines.append(
            f"| {row['experiment']} | {row['env']} | {row['demos'] or '—'} | `{row['method']}` | {row['loss']} | {seeds} | "
            f"{row['n_seeds']} |"
        )
    return "\n".join(lines) + "\n"


def _loss_counts(rows: Sequence[Mapping[str, Any]]) -> Dict[str, int]:
    """How many ForgER-family cells were run with each loss version (``v<k>``) and with the current one."""
    family = [row for row in rows if row["method"] in FORGER_FAMILY]
    by_version = Counter(f"v{row['loss_version']}" for row in family)
    return {"forger_family_cells": len(family), "current": by_version[f"v{CURRENT_LOSS_VERSION}"], **by_version}


IMITATION_INTRO = (
    "Each group's *imitating phase* table sets the ForgER family (DQfD included) beside BC on the same "
    "demonstrations, as means over seeds: the *agreement after imitation* is the share of the demonstrations' steps "
    "at which the greedy policy takes the demonstrated action, measured at the curve's first point (after the "
    "ForgER family's imitating phase, after BC's training), and the *greedy return at the first point* is that "
    "point's mean evaluation return. *not measured*: the runs do not record the agreement (runs of the earlier "
    "loss, BC runs made before it was recorded)."
)


def _ablation_lines(
    rows: Sequence[Mapping[str, Any]], earlier_results: Optional[str], ablation_results: Optional[str]
) -> List[str]:
    """The ablation table of the loss's two changes and, per tier, what each change did."""
    lines = [
        "### Ablation of the two changes (LunarLander tiers)",
        "",
        "Four arms on each tier: *neither* change (the loss of version 1: `forger-neither-fix` of the ablation grid"
        + (f" in `{ablation_results}`" if ablation_results else "")
        + "; in a tier where it has no runs yet, the paper grid's `forger` runs of the earlier loss"
        + (f" from `{earlier_results}`" if earlier_results else "")
        + "), the *imitation fix only* (`forger-imitation-fix`: rewards scaled so that the demonstrator's discounted "
        "returns lie in [-1, 1] and the smooth margin, mixture weights, margin over demonstration items), the "
        "*weights fix only* (`forger-weights-fix`: per-buffer importance weights and the batch-normalized margin, "
        "unscaled rewards, the hard-max margin) and "
        "*both* (the paper grid's `forger` with the current loss). The final return is given as the IQM with its "
        f"{DEFAULT_CONFIDENCE:.0%} bootstrap interval, as everywhere in this report, and as the plain mean over seeds; "
        "the *runs* column says which method and folder each arm's runs come from.",
        "",
        "| tier | arm | runs | loss | seeds | final return IQM [95% CI] | mean final return | agreement after imitation |",
        "|---|---|---|---|---:|---|---:|---:|",
    ]
    for row in rows:
        tier = row["demos"].rsplit("-", 1)[-1]
        if row["n_seeds"] == 0:
            lines.append(
                f"| {tier} | {row['arm_label']} | `{row['method']}` | — | 0 | not run yet | not run yet | not run yet |"
            )
            continue
        lines.append(
            f"| {tier} | {row['arm_label']} | `{row['method']}` in `{row['source']}` | {row['loss']} | {row['n_seeds']} | "
            f"{format_interval(row)} | {row['mean']:.1f} | {format_agreement(row)} |"
        )
    lines.append("")
    groups: Dict[Any, List[Mapping[str, Any]]] = defaultdict(list)
    for row in rows:
        groups[(row["experiment"], row["env"], row["demos"])].append(row)
    for group, group_rows in groups.items():
        lines += [f"What each change did, {group_title(group)}:", ""]
        lines += [f"- {sentence}" for sentence in ablation_sentences(group_rows)] + [""]
    return lines


def _margin_lines(rows: Sequence[Mapping[str, Any]], hard_results: Optional[str]) -> List[str]:
    """The table of :func:`harness.aggregate.margin_comparison`: the smooth margin against the hard max."""
    lines = [
        "### The smooth margin against the hard max (LunarLander tiers)",
        "",
        "`forger` and `dqfd` with DQfD's hard max (loss v2"
        + (f", their run files kept in `{hard_results}`" if hard_results else ", no run files given")
        + ") and with the smooth margin (loss v3, the current default), everything else equal. *Agreement* is the "
        "agreement after imitation and *first point* the greedy return right after the imitating phase, means over "
        "seeds; the last column compares the final-return intervals by the claims' rule.",
        "",
        "| tier | method | hard max: seeds | final return IQM [95% CI] | agreement | first point "
        "| smooth: seeds | final return IQM [95% CI] | agreement | first point | smooth against hard |",
        "|---|---|---:|---|---:|---:|---:|---|---:|---:|---|",
    ]

    def cells(row: Optional[Mapping[str, Any]]) -> str:
        if row is None:
            return "0 | not run yet | — | —"
        return f"{row['n_seeds']} | {format_interval(row)} | {format_agreement(row)} | {row['first_return']:.1f}"

    for row in rows:
        tier = row["demos"].rsplit("-", 1)[-1]
        lines.append(
            f"| {tier} | `{row['method']}` | {cells(row['hard'])} | {cells(row['smooth'])} | "
            f"{row['comparison'] or 'not compared yet'} |"
        )
    return lines + [""]


def _loss_section(
    earlier_results: Optional[str],
    ablation_results: Optional[str],
    counts: Mapping[str, int],
    separation: Sequence[Mapping[str, Any]],
    ablation_rows: Sequence[Mapping[str, Any]],
    margin_rows: Sequence[Mapping[str, Any]] = (),
    hard_results: Optional[str] = None,
) -> List[str]:
    """The section on the loss versions: what the loss column means, the separation statements, the ablation, the
    smooth margin against the hard max."""
    earlier = f" The v1 run files are in `{earlier_results}`." if earlier_results else ""
    lines = [
        "## Loss versions",
        "",
        "ForgERDQN's loss changed twice. In loss version 2, rewards are scaled so that the demonstrator's discounted "
        'returns lie in [-1, 1] (`reward_scale="auto"`, which lets the large-margin loss imitate), the '
        "prioritized-replay correction is made per buffer, so that the forgetting schedule's share is the "
        'demonstrations\' share of the loss (`importance_weights="buffer"`), and the margin loss is averaged over the '
        'batch (`margin_normalization="batch"`). In version 3 the margin loss takes a smooth max '
        "(`margin_temperature=0.1`), which ranks the most demonstrated action first also where it is demonstrated "
        "less than half the time (see `docs/loss.md`). The *loss* column of every table says which loss a cell was "
        "run with: **v3 (importance weights, margin normalization, reward scale, margin temperature)** is the current "
        "loss with those settings; **v2 (importance weights, margin normalization, reward scale)** the same with "
        "DQfD's hard max; **v1** the first loss (importance weights of the mixture, margin loss averaged over the "
        "demonstration items, unscaled rewards)."
        + earlier
        + " A cell never mixes seeds of two losses: it shows its runs of the newest loss as soon as one exists, its "
        f"runs of an earlier loss until then. {NO_FORGER_LOSS} marks methods that do not train with ForgER's loss (BC, "
        "SQIL, GAIL, DQN): they were not rerun for it and are reported as they are. The claims' sentences mark the "
        "cells of an earlier loss.",
        "",
        f"Of the {counts['forger_family_cells']} ForgER-family cells, "
        + ", ".join(f"{counts.get(f'v{v}', 0)} were run with loss v{v}" for v in range(CURRENT_LOSS_VERSION, 0, -1))
        + f" (v{CURRENT_LOSS_VERSION} is the current loss).",
        "",
        IMITATION_INTRO,
        "",
        "### Does the current-loss ForgER separate from its baselines?",
        "",
        "By the claims' rule (whole 95% intervals of the final return apart, at least "
        f"{MIN_SEEDS_TO_DECIDE} seeds a side), using only cells whose runs were all made with the current loss on both "
        "sides:",
        "",
    ]
    lines += [f"- {statement['sentence']}" for statement in separation] + [""]
    lines += _ablation_lines(ablation_rows, earlier_results, ablation_results)
    lines += _margin_lines(margin_rows, hard_results)
    return lines


def _learners_lines(
    learners_results: Optional[str],
    paper_runs: Sequence[Mapping[str, Any]],
    report_dir: str,
    reps: int,
    seed: int,
    backend: str,
) -> List[str]:
    """The second learner's section: ForgERQRDQN against QR-DQN from scratch, beside ForgERDQN and DQN."""
    lines = [
        "## A second learner: ForgER on QR-DQN (`learners`)",
        "",
        "`ForgERQRDQN` (ForgER's buffers, phases and loss terms on sb3-contrib's QR-DQN, settings from "
        "`zoo_hyperparams/forger_qrdqn.yml`) against sb3-contrib's `QRDQN` from scratch (rl-zoo3's tuned settings), "
        "beside the paper grid's `forger` (ForgERDQN, current loss) and `dqn` runs of the same cells "
        "(`python benchmarks/run.py --grid learners`).",
        "",
    ]
    runs = learner_runs(paper_runs, load_runs(learners_results)) if learners_results is not None else []
    if not any(run["method"] in ("forger-qrdqn", "qrdqn") for run in runs):
        return lines + ["No runs yet.", ""]
    assert learners_results is not None
    tables = {metric: cell_table(runs, metric, reps=reps, seed=seed, backend=backend) for metric in METRICS}
    plots = plot_all(runs, os.path.join(learners_results, "plots"), reps=reps, seed=seed)
    for group in [g for g in group_keys(runs) if g[2] is not None]:
        image = os.path.relpath(plots[group], os.path.abspath(report_dir)).replace(os.sep, "/")
        lines += [f"### {group_title(group)}", "", markdown_group_table(group, tables), ""]
        lines += [f"- {sentence}" for sentence in learner_sentences(tables["final_return"], group)]
        lines += ["", f"![{group_title(group)}, second learner]({image})", ""]
    return lines


def _existing_notes(path: str) -> str:
    """The notes block of an existing report (markers included), or the placeholder."""
    try:
        with open(path, encoding="utf-8") as file:
            text = file.read()
    except OSError:
        return DEFAULT_NOTES
    start, end = text.find(NOTES_START), text.find(NOTES_END)
    if start < 0 or end < start:
        return DEFAULT_NOTES
    return text[start : end + len(NOTES_END)]


def _write(path: str, text: str) -> None:
    """Write through a temporary file and a rename, so a reader never sees half a report."""
    write_file_atomically(path, lambda file: file.write(text.encode("utf-8")))


CRAFTER_CHAIN_EDITS = (
    "`wood x 9` became `wood x 5`: the table takes 2 wood and the wood, stone and iron pickaxes 1 each; the expert "
    "collects more because it also makes swords, which the diamond does not need.",
    "The sword subgoals (`wood_sword x 1`) were removed: swords are not on the way to the diamond (the expert makes "
    "them to fight), and each subgoal costs the agent the steps of its own model.",
    "The material subgoals after `coal x 1` (the further `wood` and `stone` amounts of the extracted chain) were "
    "removed: their amounts are what the demonstrations happened to collect on the way (the expert's own stock for "
    "swords, bridges and shelters), not what the recipes need; `stone x 5` (1 for the stone pickaxe, 4 for the "
    "furnace, as collected stone) and `coal x 1` stay, and `iron x 1` follows `coal x 1` directly.",
    "The craft and place actions were trimmed to those the recipes use (`place_table` for the pickaxes, "
    "`place_furnace` before the iron and the iron pickaxe); the extraction had also attached `place_stone` and "
    "`place_plant`, taken by the noise or for bridging water. The actions are recorded on the subgoals and do not "
    "restrict their models, so this edit only documents the plan.",
    "Names were added to the two material subgoals whose amounts were chosen by hand.",
)
"""Why each hand edit of ``benchmarks/crafter_chain_edited.json`` (ForgER++) was made, for the report."""


def _share(count: int, n: int) -> str:
    return f"{count}/{n}"


def _reset_share(records: Sequence[Mapping[str, Any]]) -> str:
    """A sentence on the time evaluation spent building worlds (``reset``), from the episodes that recorded it."""
    timed = [e for r in records for e in r.get("episodes", []) if "reset_seconds" in e]
    if not timed:
        return ""
    total = sum(float(e["reset_seconds"]) for e in timed)
    return (
        f" Crafter builds every new world in Python: over the {len(timed)} evaluation episodes that timed it, a reset "
        f"took {total / len(timed):.1f} s on average."
    )


def _measured(crafter_results: str, name: str) -> Optional[Dict[str, Any]]:
    """The file ``name`` of a measurement script in ``crafter_results``, or None if the script did not measure there."""
    path = os.path.join(crafter_results, name)
    if not os.path.isfile(path):
        return None
    with open(path) as file:
        measured = json.load(file)
    return measured if measured["measurements"] else None


def _reward_scale_lines(crafter_results: str) -> List[str]:
    """The table of ``benchmarks/crafter_reward_scale.py`` (``reward_scale.json``), if it ran."""
    measured = _measured(crafter_results, "reward_scale.json")
    if measured is None:
        return []
    lines = [
        "### Reward scale of the flat agents (`benchmarks/crafter_reward_scale.py`)",
        "",
        f"Flat ForgERDQN's imitating phase on the {measured['settings']['n_demos']} demonstrations above, with the "
        "recorded ObtainDiamond reward and with its sign: *agreement* is the share of demonstration steps at which "
        "the greedy action is the demonstrator's, the losses are the means of the last measured window.",
        "",
        "| reward | gradient steps | agreement | 1-step TD loss | n-step TD loss | margin loss |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in measured["measurements"]:
        losses = row["losses"]
        lines.append(
            f"| {row['reward']} | {row['gradient_steps']:,} | {row['agreement']:.1%} | {losses['td_loss']:.3g} | "
            f"{losses['nstep_loss']:.3g} | {losses['margin_loss']:.3g} |"
        )
    return lines + [""]


def _first_subgoal_lines(crafter_results: str) -> List[str]:
    """The table of ``benchmarks/crafter_first_subgoal.py`` (``first_subgoal.json``), if it ran."""
    measured = _measured(crafter_results, "first_subgoal.json")
    if measured is None:
        return []
    rows = measured["measurements"]
    settings = measured["settings"]
    lines = [
        "### Imitation alone on the first subgoal (`benchmarks/crafter_first_subgoal.py`)",
        "",
        f"The first subgoal model (`{rows[0]['subgoal']}`) of a hierarchy on the {measured['chain']} chain, trained "
        "by its imitating phase only (its own segments plus the augmentation data, no env step), measured after each "
        f"stage: *agreement* on its own demonstration steps, and over the first {rows[0]['episodes']} worlds of the "
        f"evaluation pool (greedy with {settings['eval_epsilon']:.0%} random actions) the episodes that collected "
        "its item that many times, which is where the hierarchy hands over to the next subgoal. When this was "
        f"measured, the plan gave each subgoal model {settings['subgoal_pretrain_steps']:,} imitating steps.",
        "",
        "| imitating steps | agreement | episodes that reached the subgoal | item collected per episode | episode length |",
        "|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['gradient_steps']:,} | {row['agreement']:.1%} | {_share(row['reached'], row['episodes'])} | "
            f"{row['collected_mean']:.2f} | {row['length_mean']:.0f} |"
        )
    return lines + [""]


def _span(values: Sequence[str]) -> str:
    """``"a to b"`` from the first and last of the sorted formatted values, or the one value when they are all the same."""
    ordered = sorted(set(values), key=lambda value: float(value.rstrip("%")))
    return ordered[0] if len(ordered) == 1 else f"{ordered[0]} to {ordered[-1]}"


DEATH_CAUSE_LABELS = {
    "attack": "hits (zombies, arrows)",
    "attack_asleep": "hits while asleep",
    "needs": "food, drink or energy at 0",
    "lava": "lava",
}
"""Column headings of the death-cause table, per cause of :data:`~sb3_forger.envs.crafter.HEALTH_LOSS_CAUSES`."""


def _death_cause_lines(table_rows: Sequence[Mapping[str, Any]]) -> List[str]:
    """
    What took the last health point in the evaluation episodes, for the methods (or ablation arms) of ``table_rows``
    (rows of :func:`~harness.crafter.aggregate_crafter`'s ``main`` or ``ablation``) whose run files
    recorded it.
    """
    rows = [row for row in table_rows if row["death_causes"] is not None]
    if not rows:
        return []
    lines = [
        "What took the last health point (evaluation episodes of the runs that recorded it):",
        "",
        "| method | episodes | " + " | ".join(DEATH_CAUSE_LABELS.values()) + " | alive at the end |",
        "|---|---:|" + "---:|" * (len(DEATH_CAUSE_LABELS) + 1),
    ]
    for row in rows:
        n, causes = row["death_cause_episodes"], row["death_causes"]
        cells = " | ".join(_share(causes[cause], n) for cause in DEATH_CAUSE_LABELS)
        lines.append(f"| {row['label']} (`{row['method']}`) | {n} | {cells} | {_share(n - sum(causes.values()), n)} |")
    missing = [row["method"] for row in table_rows if row["death_cause_episodes"] < row["n_episodes"]]
    if missing:
        lines += ["", "Run files written before the env reported causes have none: " + ", ".join(f"`{m}`" for m in missing)
                  + " (all or some of their seeds)."]  # fmt: skip
    return lines + [""]


def _extracted_chain_variants() -> Dict[str, str]:
    """The variants of ``hier-extract`` the report compares with it, and what each one changes."""
    return {
        "hier-extract-health": (
            f"`hier-extract-health` is `hier-extract` whose subgoal models lose {HEALTH_PENALTY:g} of pseudo-reward per "
            f"health point lost (`decrease_penalty={{'health': {HEALTH_PENALTY:g}}}`), in their own steps and in all "
            "their demonstrations, the augmentation data included: a survival signal that the paper's item rewards do "
            "not give."
        ),
        "hier-extract-fights": (
            "`hier-extract-fights` is `hier-extract` whose subgoal models all imitate the demonstrator's won fights: "
            f"the {FIGHT_WINDOW} steps up to each defeat of a zombie or skeleton in the demonstrations "
            "(`fight_fragments`), given to every subgoal as `shared_demonstrations` (margin loss on, item reward 0, in "
            "both phases). Slicing by items hands each fight to whichever subgoal happened to be active."
        ),
    }


def _variant_lines(main_rows: Sequence[Mapping[str, Any]]) -> List[str]:
    """What each variant of ``hier-extract`` changes, and how it compares with ``hier-extract`` itself."""
    rows = {row["method"]: row for row in main_rows}
    plain = rows.get("hier-extract")
    lines: List[str] = []
    for method, text in _extracted_chain_variants().items():
        variant = rows.get(method)
        if variant is None:
            continue
        if plain is not None:
            n, m = variant["n_episodes"], plain["n_episodes"]
            items = ", ".join(
                f"{ITEM_LABELS[item]} {variant['success'][item]} vs {plain['success'][item]} "
                f"(z {two_proportion_z(variant['success'][item], n, plain['success'][item], m):.1f})"
                for item in ("collect_stone", *DEEP_ITEMS)
            )
            text += (
                f" Against `hier-extract` (seeds {', '.join(map(str, variant['seeds']))} vs "
                f"{', '.join(map(str, plain['seeds']))}): episodes last {variant['length_mean']:.0f} vs "
                f"{plain['length_mean']:.0f} steps on average and end in death in {variant['deaths']}/{n} vs "
                f"{plain['deaths']}/{m}; {items}; Crafter score {variant['crafter_score']:.2f} vs "
                f"{plain['crafter_score']:.2f}."
            )
        lines += [text, ""]
    return lines


def _first_step_lines(main_rows: Sequence[Mapping[str, Any]]) -> List[str]:
    """
    How soon each method obtained each item (``first_step_median`` of the rows of
    :func:`~harness.crafter.aggregate_crafter`), for the methods whose run files recorded it.
    """
    rows = [row for row in main_rows if row.get("first_step_median")]
    if not rows:
        return []
    lines = [
        "How soon: the median step of an episode at which each item was first obtained, over the episodes that "
        "obtained it (their number is in the table above; — where none did):",
        "",
        "| method | " + " | ".join(ITEM_LABELS[item] for item in TECH_TREE) + " |",
        "|---|" + "---:|" * len(TECH_TREE),
    ]
    for row in rows:
        steps = row["first_step_median"]
        cells = " | ".join("—" if steps[item] is None else f"{steps[item]:g}" for item in TECH_TREE)
        lines.append(f"| {row['label']} (`{row['method']}`) | {cells} |")
    return lines + [""]


def crafter_section(crafter_results: str, report_dir: str) -> str:
    """
    The Crafter section of REPORT.md, from the run files of ``crafter_results`` (empty string when there are none).

    :param crafter_results: The Crafter results folder (``benchmarks/results/crafter``).
    :param report_dir: Folder of REPORT.md (the plot is linked relative to it).
    :return: Markdown.
    """
    records = load_crafter_records(crafter_results)
    if not records:
        return ""
    tables = aggregate_crafter(records)
    folder = os.path.basename(os.path.normpath(crafter_results))
    if folder == DEFAULT_CRAFTER_FOLDER:
        lines = ["## Crafter: HierarchicalForgER on ObtainDiamond (`benchmarks/crafter_hierarchy.py`)", ""]
    else:  # a plan run with other settings (``--set ... --results <folder>``): its protocol paragraph says which
        lines = [f"## Crafter with other settings (`{folder}`)", ""]
    for settings in tables["settings"]:
        lines += [
            f"Protocol (from the run files): every method of the main table trains for **{settings['budget']:,} env steps** "
            f"(training episodes cut at {settings['train_max_steps']:,} steps) on `sb3_forger/CrafterObtainDiamond-v0`, "
            f"then plays one episode in each world of a fixed pool of **{settings['eval_episodes']} evaluation seeds** "
            f"({settings['eval_first_seed']}..{settings['eval_first_seed'] + settings['eval_episodes'] - 1}), each cut "
            f"at {settings['eval_max_steps']:,} steps, greedy with {settings['eval_epsilon']:.0%} random actions. The "
            f"demonstrations are {settings['n_demos']} episodes of the scripted expert with epsilon noise "
            f"{settings['demo_noise']:g} (cut at {settings['demo_max_steps']:,} steps); the demonstrator row is that "
            f"noisy expert on the same pool. Flat ForgERDQN imitates for {settings['pretrain_steps']:,} gradient steps, "
            f"each subgoal model of a hierarchy for {settings['subgoal_pretrain_steps']:,} (none for a "
            "subgoal without demonstration segments); ForgER forgets linearly until episode "
            f"{settings['demo_ratio_episodes']} (sub-episode of a subgoal)"
            + (
                f", down to a demonstration share of {settings['demo_ratio_floor']:g} that it keeps from then on"
                if settings.get("demo_ratio_floor")
                else ""
            )
            + ". All agents use the same small CNN + "
            "inventory network, "
            f"buffer {settings['buffer_size']:,}, batch {settings['batch_size']}, learning rate "
            f"{settings['learning_rate']:g}."
            + (
                " The flat agents learn from the sign of the ObtainDiamond reward (+1 for each new tech-tree item, in "
                "the environment and in the demonstrations); the subgoal models from their pseudo-rewards. With the "
                "raw doubling values (up to 1024) the n-step TD loss of the flat ForgERDQN drowns its margin loss "
                "and it hardly imitates (`benchmarks/crafter_reward_scale.py`, below)."
                if settings.get("clip_flat_reward")
                else ""
            ),
            "",
        ]
    head = (
        "| method | training seed(s) | "
        + " | ".join(ITEM_LABELS[item] for item in TECH_TREE)
        + " | Crafter score | return | length | deaths | train + eval time |"
    )
    lines += [
        "Episodes (out of *n* = episodes per seed x seeds) in which each item was obtained:",
        "",
        head,
        "|---|---|" + "---:|" * (len(TECH_TREE) + 5),
    ]
    for row in tables["main"]:
        n = row["n_episodes"]
        cells = " | ".join(_share(row["success"][item], n) for item in TECH_TREE)
        seeds = ", ".join(str(s) for s in row["seeds"]) if row["method"] not in EVALUATION_ONLY else "—"
        lines.append(
            f"| {row['label']} (`{row['method']}`) | {seeds} | {cells} | {row['crafter_score']:.2f} | "
            f"{row['return_mean']:.1f} | {row['length_mean']:.0f} | {row['deaths']}/{n} | "
            f"{row['train_seconds'] / 60:.0f} + {row['eval_seconds'] / 60:.0f} min |"
        )
    lines += [
        "",
        "The Crafter score is crafter's: `S = exp(mean_i ln(1 + s_i)) - 1` over the success rates `s_i` (in percent) of "
        "all 22 achievements, survival ones included (mean over seeds). *return* is the ObtainDiamond return, *length* "
        "the mean episode length. The budget is this small because the whole plan had to run on the two CPU cores of "
        "this machine within a working session: the last column is each run's wall time." + _reset_share(records),
        "",
    ]
    rows = [{"label": row["label"], "success": row["success"], "n_episodes": row["n_episodes"]} for row in tables["main"]]
    plot = plot_item_success(
        rows, list(TECH_TREE), [ITEM_LABELS[i] for i in TECH_TREE], os.path.join(crafter_results, "plots", "crafter_items.png")
    )
    image = os.path.relpath(plot, os.path.abspath(report_dir)).replace(os.sep, "/")
    lines += [f"![Crafter per-item success]({image})", ""]
    lines += _first_step_lines(tables["main"])

    lines += ["**Target** (the hierarchy obtains the deep items, stone pickaxe, iron and iron pickaxe, in clearly more "
              "episodes than both flat agents; *clearly* = more episodes and a pooled two-proportion z of at least "
              f"{tables['z_threshold']:g}):", ""]  # fmt: skip
    if not tables["verdicts"]:
        lines += ["- not decided: no hierarchical run yet.", ""]
    for verdict in tables["verdicts"]:
        parts = []
        for comparison in verdict["comparisons"]:
            items = ", ".join(
                f"{ITEM_LABELS[i['item']]} {i['hier']} vs {i['flat']} (z {i['z']:.1f})" for i in comparison["items"]
            )
            parts.append(f"against `{comparison['flat']}`: {items}")
        missing = [m for m in ("forger", "dqn") if m not in {c["flat"] for c in verdict["comparisons"]}]
        status = "**held**" if verdict["held"] else ("**not decided**" if missing else "**did not hold**")
        when = "yet" if folder == DEFAULT_CRAFTER_FOLDER else "in this plan"  # a plan of its own may leave them out
        extra = f" (no run of {', '.join(f'`{m}`' for m in missing)} {when})" if missing else ""
        lines.append(f"- `{verdict['hier']}`: " + "; ".join([f"{status}{extra}", *parts]) + ".")
    lines += [""]
    learned = [row for row in tables["main"] if row["method"] not in EVALUATION_ONLY]
    if learned and not any(row["success"][item] for row in learned for item in DEEP_ITEMS):
        deepest = max((TECH_TREE.index(item) for row in learned for item in TECH_TREE if row["success"][item]), default=-1)
        reached = f"none got further than the {ITEM_LABELS[TECH_TREE[deepest]]}" if deepest >= 0 else "none got any item"
        lines += [
            f"No learned agent obtained a deep item in any evaluation episode ({reached}): at this budget the target "
            "fails because no agent, hierarchical or flat, gets that far, not because the flat agents do better.",
            "",
        ]

    random_row = next((row for row in tables["main"] if row["method"] == "random"), None)
    if learned and random_row:
        lengths = _span([f"{row['length_mean']:.0f}" for row in learned])
        death_shares = _span([f"{row['deaths'] / row['n_episodes']:.0%}" for row in learned])
        lines += [
            f"Survival: the learned agents' episodes last {lengths} steps on average and end in death in {death_shares} "
            f"of them; uniformly random actions last {random_row['length_mean']:.0f} steps and die in "
            f"{random_row['deaths']}/{random_row['n_episodes']}.",
            "",
        ]

    lines += _death_cause_lines(tables["main"])
    lines += _variant_lines(tables["main"])

    for first in tables["first_subgoals"]:
        collected = ", ".join(f"`{method}` {c['episodes']}/{c['n']}" for method, c in first["collected"].items())
        training = (
            f" In the last {first['train_episodes']} training episodes of its runs it got past that subgoal in "
            f"{first['train_past_first']}."
            if first["train_episodes"]
            else ""
        )
        lines += [
            f"First subgoal of `{first['hier']}` (`{first['item']} x {first['count']}`): evaluation episodes that "
            f"collected {first['item']} at least {first['count']} times: {collected}.{training} Its later subgoal models "
            "act only in episodes that get past it.",
            "",
        ]

    extracted = next((row["chain"] for row in tables["main"] if row["method"] == "hier-extract" and row["chain"]), None)
    edited = next((row["chain"] for row in tables["main"] if row["method"] == "hier-edited" and row["chain"]), None)
    if extracted:
        lines += ["The extracted chain (`hier-extract`, subgoals held by at least half of the demonstrations):", "", "```",
                  extracted, "```", ""]  # fmt: skip
    # the committed plan runs every method, so it shows what is still to come; a plan kept under other settings is
    # judged by the methods it ran (it may have been run with --methods, and methods added to the plan since are not its own)
    whole_plan = folder == DEFAULT_CRAFTER_FOLDER
    if edited or whole_plan:
        chain_file = os.path.relpath(EDITED_CHAIN_PATH, os.path.abspath(report_dir)).replace(os.sep, "/")
        lines += [f"The hand-edited chain (`hier-edited`, [`{os.path.basename(EDITED_CHAIN_PATH)}`]({chain_file})):", ""]
        if edited:
            lines += ["```", edited, "```", ""]
        lines += ["Edits, from the chain extracted from the same demonstrations:", ""]
        lines += [f"{i}. {text}" for i, text in enumerate(CRAFTER_CHAIN_EDITS, 1)] + [""]

    lines += _reward_scale_lines(crafter_results)
    lines += _first_subgoal_lines(crafter_results)
    if tables["ablation"] or whole_plan:
        lines += ["### Augmentation ablation on the stone subgoal", ""]
    if tables["ablation"]:
        first = tables["ablation"][0]
        lines += [
            "A hierarchy on the hand-edited chain up to its first `stone x 1` subgoal (`wood x 5`, `wood_pickaxe x 1`, "
            f"`stone x 1`), trained for {first['budget']:,} env steps after the imitating phase, with task-specific "
            "augmentation (the other subgoals' segments with reward 0 and margin loss off in each subgoal's imitating "
            "phase) on and off; evaluated on the first worlds of the pool (episodes that obtained stone):",
            "",
            "| arm | seeds | stone per seed | stone, total | wood pickaxe, total | wood, total |",
            "|---|---|---|---:|---:|---:|",
        ]
        for row in tables["ablation"]:
            per_seed = ", ".join(f"{_share(p['stone'], p['n'])} (seed {p['seed']})" for p in row["per_seed"])
            n = row["n_episodes"]
            lines.append(
                f"| {row['label']} (`{row['method']}`) | {len(row['seeds'])} | {per_seed} | {_share(row['stone'], n)} | "
                f"{_share(row['wood_pickaxe'], n)} | {_share(row['wood'], n)} |"
            )
        lines.append("")
        lines += _death_cause_lines(tables["ablation"])
    elif whole_plan:
        lines += ["No ablation run yet.", ""]

    missing = missing_runs(records, None if whole_plan else sorted({r["method"] for r in records}))
    command = "`python benchmarks/crafter_hierarchy.py`" + (
        ""
        if folder == DEFAULT_CRAFTER_FOLDER
        else f" with this plan's `--set` values, `--methods` of its runs and `--results {os.path.relpath(crafter_results)}`"
    )
    lines += plan_status_lines(missing, command)
    hours = sum(r["wall_seconds"]["train"] + r["wall_seconds"]["eval"] for r in records) / 3600.0
    lines += [f"Compute: {len(records)} run files, {hours:.1f} h of training and evaluation in all.", ""]
    return "\n".join(lines)


DEFAULT_CRAFTER_FOLDER = "crafter"
"""The folder of the committed Crafter plan (``benchmarks/results/crafter``); its section has the report's main heading."""


def default_crafter_results(results: str) -> List[str]:
    """
    The Crafter results folders beside a grid's results folder: ``crafter`` first, then the other ``crafter-*``
    folders (plans run with ``--set``) in name order; ``crafter-smoke`` (the smoke plan) is left out.

    :param results: The grid's results folder (``benchmarks/results/paper``).
    :return: The folders that exist.
    """
    parent = os.path.dirname(os.path.abspath(results))
    others = sorted(
        name
        for name in os.listdir(parent)
        if name.startswith(f"{DEFAULT_CRAFTER_FOLDER}-") and name != f"{DEFAULT_CRAFTER_FOLDER}-smoke"
        # the protocol's folders have a section of their own (protocol_section)
        and not name.startswith(DEFAULT_PROTOCOL_FOLDER) and os.path.isdir(os.path.join(parent, name))
    )
    names = ([DEFAULT_CRAFTER_FOLDER] if os.path.isdir(os.path.join(parent, DEFAULT_CRAFTER_FOLDER)) else []) + others
    return [os.path.join(parent, name) for name in names]


DEFAULT_PROTOCOL_FOLDER = "crafter-protocol"
"""The folder of the protocol's committed plan (``benchmarks/results/crafter-protocol``)."""


def default_protocol_results(results: str) -> List[str]:
    """
    The protocol's results folders beside a grid's results folder: ``crafter-protocol`` first, then the other
    ``crafter-protocol-*`` folders (plans run with ``--set``) in name order; ``crafter-protocol-smoke`` is left out.

    :param results: The grid's results folder (``benchmarks/results/paper``).
    :return: The folders that exist.
    """
    parent = os.path.dirname(os.path.abspath(results))
    names = sorted(
        name
        for name in os.listdir(parent)
        if (name == DEFAULT_PROTOCOL_FOLDER or name.startswith(f"{DEFAULT_PROTOCOL_FOLDER}-"))
        and name != f"{DEFAULT_PROTOCOL_FOLDER}-smoke"
        and os.path.isdir(os.path.join(parent, name))
    )
    return [os.path.join(parent, name) for name in names]


def protocol_section(protocol_results: str) -> str:
    """
    The section of REPORT.md of crafter's own protocol (:func:`harness.crafter.protocol_markdown`): per method the
    Crafter score over the training episodes (mean and per seed), the per-achievement success rates, the score over
    training, the evaluation table, the unfinished runs, and crafter's published scoreboard for reference.

    :param protocol_results: The protocol's results folder (``benchmarks/results/crafter-protocol``).
    :return: The markdown (empty string when the folder holds no run).
    """
    return protocol_markdown(protocol_results)


def default_earlier_results(results: str) -> str:
    """
    :param results: The grid's results folder (``benchmarks/results/paper``).
    :return: The folder of its runs made with the earlier loss: ``<results>-loss1`` (``benchmarks/results/paper-loss1``).
    """
    return os.path.normpath(results) + "-loss1"


def default_hard_margin_results(results: str) -> str:
    """
    :param results: The grid's results folder (``benchmarks/results/paper``).
    :return: The folder of its runs made with the hard max (loss v2): ``<results>-loss2``.
    """
    return os.path.normpath(results) + "-loss2"


def _beside(results: str, name: str) -> str:
    return os.path.join(os.path.dirname(os.path.normpath(results)), name)


def default_ablation_results(results: str) -> str:
    """
    :param results: The grid's results folder (``benchmarks/results/paper``).
    :return: The ablation grid's folder beside it (``benchmarks/results/ablation``).
    """
    return _beside(results, "ablation")


def default_learners_results(results: str) -> str:
    """
    :param results: The grid's results folder (``benchmarks/results/paper``).
    :return: The second learner's grid folder beside it (``benchmarks/results/learners``).
    """
    return _beside(results, "learners")


def _compact_statement(statement: Mapping[str, Any]) -> Dict[str, Any]:
    """A separation statement for ``summary.json``: the verdicts and the sentence (the cells are under ``cells``)."""
    return {
        "experiment": statement["experiment"],
        "env": statement["env"],
        "demos": statement["demos"],
        "comparisons": [{"baseline": c["baseline"], "status": c["status"]} for c in statement["comparisons"]],
        "sentence": statement["sentence"],
    }


def build_report(
    results: str,
    out: str,
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    backend: str = "auto",
    crafter_results: Sequence[str] = (),
    earlier_results: Optional[str] = None,
    ablation_results: Optional[str] = None,
    protocol_results: Sequence[str] = (),
    learners_results: Optional[str] = None,
    hard_margin_results: Optional[str] = None,
) -> Dict[str, Any]:
    """
    Load the runs of ``results`` (and of the earlier loss, ``earlier_results``) and write the tables, summary and
    plots of ``results``, and ``<out>/REPORT.md``.

    :param results: Results folder of one grid (``benchmarks/results/paper``).
    :param out: Folder of ``REPORT.md``.
    :param reps: Bootstrap resamples.
    :param seed: Seed of the resampling.
    :param backend: Bootstrap implementation, see :func:`harness.aggregate.interval_estimate`.
    :param crafter_results: The Crafter results folders, one section of REPORT.md each (none: no Crafter section).
    :param earlier_results: Folder of the grid's runs made with the earlier loss (``benchmarks/results/paper-loss1``):
        a cell without current-loss runs is reported from it (none: every cell from ``results``).
    :param ablation_results: Folder of the ablation grid (``benchmarks/results/ablation``; none: its arms are not run).
    :param protocol_results: The folders of crafter's own protocol, one section of REPORT.md each (none: no section).
    :param learners_results: Folder of the second learner's grid (``benchmarks/results/learners``; none: its section
        says it has no runs).
    :param hard_margin_results: Folder of the grid's runs made with the hard max (``benchmarks/results/paper-loss2``),
        set beside the smooth margin's (none: that table says they are not given).
    :return: The summary written to ``summary.json``.
    """
    if earlier_results is not None and os.path.abspath(earlier_results) == os.path.abspath(results):
        raise ValueError(f"earlier_results is the results folder itself ({results!r}): give the earlier loss's folder")
    current = load_runs(results)
    earlier = load_runs(earlier_results) if earlier_results is not None else []
    ablation = load_runs(ablation_results) if ablation_results is not None else []
    runs = select_cells(current, earlier, current_source=results, earlier_source=earlier_results or "earlier")
    backend_used = bootstrap_backend(backend)
    tables = {metric: cell_table(runs, metric, reps=reps, seed=seed, backend=backend_used) for metric in METRICS}
    claim_results = evaluate_claims(tables, paper_claims(runs))
    separation = separation_statements(tables["final_return"])
    ablation_rows = ablation_table(
        current,
        earlier,
        ablation,
        reps=reps,
        seed=seed,
        backend=backend_used,
        current_source=results,
        earlier_source=earlier_results or "earlier",
        ablation_source=ablation_results or "ablation",
    )
    loss_counts = _loss_counts(tables["final_return"])
    hard_runs = load_runs(hard_margin_results) if hard_margin_results is not None else []
    margin_rows = margin_comparison(tables["final_return"], hard_runs, reps=reps, seed=seed, backend=backend_used)
    protocol = _protocol(runs)
    groups = group_keys(runs)
    imitation = {group: imitation_rows(tables["final_return"], group) for group in groups}
    plot_paths = plot_all(runs, os.path.join(results, "plots"), reps=reps, seed=seed)

    report_path = os.path.join(out, "REPORT.md")
    tables_md = [
        "# Benchmark tables",
        "",
        f"From `{results}`"
        + (f", and `{earlier_results}` for the cells without runs of a later loss than v1" if earlier else "")
        + "; IQM over seeds [95% percentile bootstrap CI].",
        "",
    ]
    sections: List[str] = []
    for experiment in _experiments(runs, claim_results):
        title = EXPERIMENT_TITLES.get(experiment, experiment)
        tables_md += [f"## {title} (`{experiment}`)", ""]
        sections += [f"## {title} (`{experiment}`)", ""]
        experiment_groups = [g for g in groups if g[0] == experiment]
        if not experiment_groups:
            sections += ["No runs yet.", ""]
        for group in experiment_groups:
            table = markdown_group_table(group, tables)
            imitation_table = markdown_imitation_table(imitation[group])
            imitation_lines = ["Imitating phase:", "", imitation_table, ""] if imitation_table else []
            tables_md += [f"### {group_title(group)}", "", table, "", *imitation_lines]
            image = os.path.relpath(plot_paths[group], os.path.dirname(os.path.abspath(report_path)))
            sections += [
                f"### {group_title(group)}",
                "",
                table,
                "",
                *imitation_lines,
                f"![{group_title(group)}]({image.replace(os.sep, '/')})",
                "",
            ]
            group_claims = [c for c in claim_results if (c.claim.experiment, c.claim.env, c.claim.demos) == group]
            if group_claims:
                sections += ["Claims:", ""] + [f"- {c.sentence}" for c in group_claims] + [""]
        # claims of groups with no runs at all (the paper's grid not run yet)
        unrun = [
            c
            for c in claim_results
            if c.claim.experiment == experiment and (c.claim.experiment, c.claim.env, c.claim.demos) not in groups
        ]
        if unrun:
            sections += ["Claims of groups without runs:", ""] + [f"- {c.sentence}" for c in unrun] + [""]
    tables_md += ["## Loss versions", "", *_ablation_lines(ablation_rows, earlier_results, ablation_results)]

    counts = Counter(c.status for c in claim_results)
    verdicts = ", ".join(
        f"{counts[s]} {name}"
        for s, name in [
            ("held", "held"),
            ("reversed", "reversed"),
            ("overlap", "not resolved"),
            ("too_few_seeds", "not decided (too few seeds)"),
            ("not_run", "not run yet"),
        ]
    )
    report = "\n".join(
        [
            _intro(results, runs, protocol, backend_used, reps, earlier_results),
            f"Claims: {verdicts} (of {len(claim_results)}).",
            "",
            "## Notes",
            "",
            _existing_notes(report_path),
            "",
            *_loss_section(
                earlier_results, ablation_results, loss_counts, separation, ablation_rows, margin_rows, hard_margin_results
            ),
            *sections,
            *_learners_lines(learners_results, runs, out, reps, seed, backend_used),
            _seed_table(tables["final_return"]),
            *[section for section in (crafter_section(folder, out) for folder in crafter_results) if section],
            *[section for section in (protocol_section(folder) for folder in protocol_results) if section],
        ]
    )
    summary = {
        "format": SUMMARY_FORMAT,
        "results": results,
        "earlier_results": earlier_results,
        "ablation_results": ablation_results,
        "learners_results": learners_results,
        "generated_from": sorted(os.path.relpath(r["_path"], results) for r in runs),
        "bootstrap": {
            "reps": reps,
            "seed": seed,
            "confidence": DEFAULT_CONFIDENCE,
            "backend": backend_used,
            "method": "percentile",
        },
        "protocol": protocol,
        "configs": _configs(runs),
        "loss_counts": loss_counts,
        "cells": {metric: [dict(row) for row in rows] for metric, rows in tables.items()},
        "imitation": [entry for group in groups for entry in imitation[group]],
        "curves": [
            {
                "experiment": e,
                "env": v,
                "demos": d,
                "method": m,
                "plot": os.path.relpath(plot_paths[(e, v, d)], results),
                **aggregate_curve(cell, reps=reps, seed=seed),
            }
            for (e, v, d) in groups
            for m, cell in group_runs(runs, (e, v, d)).items()
        ],
        "claims": [c.to_dict() for c in claim_results],
        "claim_counts": dict(counts),
        "separation": [_compact_statement(statement) for statement in separation],
        "ablation": ablation_rows,
        "hard_margin_results": hard_margin_results,
        "margin_comparison": margin_rows,
    }
    _write(os.path.join(results, "tables.md"), "\n".join(tables_md))
    _write(os.path.join(results, "summary.json"), json.dumps(_clean(summary), indent=2, allow_nan=False) + "\n")
    _write(report_path, report)
    return summary


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    :param argv: Command-line arguments (default ``sys.argv[1:]``).
    :return: Exit status (0, also when there are no runs yet: the report then says so).
    """
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--results", default=os.path.join("benchmarks", "results", "paper"), help="results folder of one grid")
    parser.add_argument("--out", default="benchmarks", help="folder of REPORT.md")
    parser.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap resamples (default %(default)s)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the bootstrap (default %(default)s)")
    parser.add_argument("--backend", choices=("auto", "rliable", "numpy"), default="auto", help="bootstrap implementation")
    parser.add_argument(
        "--earlier-results",
        help="folder of the grid's runs made with the earlier loss, for the cells without current-loss runs (default: "
        "'<results>-loss1', i.e. benchmarks/results/paper-loss1, when it exists)",
    )
    parser.add_argument(
        "--ablation-results",
        help="folder of the ablation grid of the loss's changes (default: the 'ablation' folder beside --results, "
        "i.e. benchmarks/results/ablation, when it exists)",
    )
    parser.add_argument(
        "--hard-margin-results",
        help="folder of the grid's runs made with the hard max (loss v2), set beside the smooth margin's (default: "
        "'<results>-loss2', i.e. benchmarks/results/paper-loss2, when it exists)",
    )
    parser.add_argument(
        "--learners-results",
        help="folder of the second learner's grid (default: the 'learners' folder beside --results, i.e. "
        "benchmarks/results/learners, when it exists)",
    )
    parser.add_argument(
        "--crafter-results",
        nargs="+",
        help="Crafter results folders, one section each (default: the 'crafter' folder beside --results, then the other "
        "'crafter-*' folders there but 'crafter-smoke'; folders without runs get no section)",
    )
    parser.add_argument(
        "--protocol-results",
        nargs="+",
        help="folders of crafter's own protocol (benchmarks/crafter_protocol.py), one section each (default: the "
        "'crafter-protocol' folder beside --results, then the other 'crafter-protocol-*' folders there but "
        "'crafter-protocol-smoke'; folders without runs get no section)",
    )
    args = parser.parse_args(argv)
    folders = {}
    for name, given, default in (
        ("--earlier-results", args.earlier_results, default_earlier_results(args.results)),
        ("--ablation-results", args.ablation_results, default_ablation_results(args.results)),
        ("--learners-results", args.learners_results, default_learners_results(args.results)),
        ("--hard-margin-results", args.hard_margin_results, default_hard_margin_results(args.results)),
    ):
        if given is not None and not os.path.isdir(given):
            parser.error(f"{name} {given}: no such folder; give an existing results folder, or leave the option out")
        # a default folder that does not exist yet is a grid not run yet: the report says so
        folders[name] = given if given is not None else (default if os.path.isdir(default) else None)
    if folders["--earlier-results"] is not None and os.path.abspath(folders["--earlier-results"]) == os.path.abspath(
        args.results
    ):
        parser.error("--earlier-results is the --results folder itself: give the folder of the earlier loss's runs")
    crafter_results = args.crafter_results or default_crafter_results(args.results)
    summary = build_report(
        args.results,
        args.out,
        reps=args.reps,
        seed=args.seed,
        backend=args.backend,
        crafter_results=crafter_results,
        protocol_results=args.protocol_results or default_protocol_results(args.results),
        earlier_results=folders["--earlier-results"],
        ablation_results=folders["--ablation-results"],
        learners_results=folders["--learners-results"],
        hard_margin_results=folders["--hard-margin-results"],
    )
    n_cells = len(summary["cells"]["final_return"])
    print(
        f"{len(summary['generated_from'])} runs, {n_cells} cells, {len(summary['claims'])} claims "
        f"({summary['claim_counts']}); wrote {os.path.join(args.results, 'tables.md')}, summary.json, plots/ and "
        f"{os.path.join(args.out, 'REPORT.md')} at {datetime.datetime.now().isoformat(timespec='seconds')}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
