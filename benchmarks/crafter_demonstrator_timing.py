"""When the Crafter protocol's demonstrator reaches each subgoal of the protocol's chain, against crafter's clock.

Usage::

    python benchmarks/crafter_demonstrator_timing.py [--data-dir benchmarks/demos] \\
        [--out benchmarks/results/crafter_demonstrator_timing.json]
    python benchmarks/crafter_demonstrator_timing.py --smoke --out /tmp/timing.json

The protocol's hierarchies die about 15 steps after the first dusk (see the protocol's deaths table in REPORT.md),
most often before their chain's first subgoal. This script says where the demonstrations they imitate stand at that
hour. It loads the protocol's demonstrations (recorded first if missing, as ``crafter_protocol.py`` does), extracts
the protocol's chain from them (``hier``'s, without survival options) and walks every demonstration along it as the
hierarchy's router does: subgoal ``k`` is passed at the first step after which the collected counts meet the
targets of subgoals ``1..k``. Per subgoal it writes how many demonstrations pass it, the median step at which they
do, and how many pass it before the first night begins (daylight below ``NIGHT_DAYLIGHT`` on crafter's clock, steps
161 to 259). Per demonstration it keeps its length and whether it ended in a terminal state (the player died) before
the recording's cut. No model is trained: it reads the demonstrations only, in seconds.
"""

import argparse
import datetime
import json
import os
import sys
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from harness.crafter import PROTOCOL_SMOKE_SETTINGS, PROTOCOL_STANDARD_SETTINGS, ensure_crafter_demonstrations
from harness.crafter.protocol import protocol_chain
from harness.runner import default_data_dir

from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions
from sb3_forger.demonstrations import Episode, load_demonstrations
from sb3_forger.envs.crafter import NIGHT_STEPS
from sb3_forger.hierarchy import SubgoalChain
from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS
from sb3_forger.hierarchy.inventories import collected_counts, inventories

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def passing_steps(episode: Episode, chain: SubgoalChain) -> List[Optional[int]]:
    """
    The steps at which a demonstration passes each subgoal of ``chain``, as the hierarchy's router sees it.

    :param episode: A demonstration whose observations carry the inventory (``obs["inventory"]``, columns
        :data:`~sb3_forger.hierarchy.crafter.CRAFTER_ITEMS`).
    :param chain: The chain.
    :return: Per subgoal ``k``, the number of steps taken when the collected counts first meet the targets of
        subgoals ``1..k`` (step ``t`` means after ``t`` actions), ``None`` if the demonstration never does.
    """
    counts, names = inventories(episode, keys=CRAFTER_ITEMS)
    active = chain.active_indices(collected_counts(counts), names)  # row t: the first unmet subgoal after t steps
    steps: List[Optional[int]] = []
    for k in range(len(chain)):
        past = np.flatnonzero(active > k)
        steps.append(int(past[0]) if len(past) else None)
    return steps


def demonstrator_timing(episodes: Sequence[Episode], chain: SubgoalChain) -> Dict[str, Any]:
    """
    Per subgoal of ``chain``: ``subgoal`` (``item x count``), ``passed`` (demonstrations that pass it),
    ``step_median`` (over those), ``before_first_night`` (those that pass it before the first night, ``NIGHT_STEPS``); and
    per demonstration its ``length`` and ``terminated``.
    """
    steps = [passing_steps(episode, chain) for episode in episodes]
    subgoals = []
    for k, subgoal in enumerate(chain):
        passed = np.array([s[k] for s in steps if s[k] is not None], dtype=np.int64)
        subgoals.append(
            {
                "subgoal": f"{subgoal.item} x {subgoal.count}",
                "passed": int(len(passed)),
                "step_median": float(np.median(passed)) if len(passed) else None,
                "before_first_night": int(np.sum(passed < NIGHT_STEPS.start)),
            }
        )
    return {
        "n_demonstrations": len(episodes),
        "first_night_step": NIGHT_STEPS.start,
        "first_night_end_step": NIGHT_STEPS.stop,
        "subgoals": subgoals,
        "lengths": [len(episode) for episode in episodes],
        "terminated": [bool(episode.terminated) for episode in episodes],
    }


def markdown(timing: Dict[str, Any]) -> str:
    """The per-subgoal table of :func:`demonstrator_timing`."""
    n = timing["n_demonstrations"]
    lines = [
        f"| subgoal | demonstrations past it (of {n}) | median step | past it before step {timing['first_night_step']} |",
        "|:--|--:|--:|--:|",
    ]
    for row in timing["subgoals"]:
        median = "–" if row["step_median"] is None else f"{row['step_median']:.0f}"
        lines.append(f"| `{row['subgoal']}` | {row['passed']} | {median} | {row['before_first_night']} |")
    lengths, terminated = np.array(timing["lengths"]), np.array(timing["terminated"], dtype=bool)
    first_night = terminated & (lengths >= timing["first_night_step"]) & (lengths < timing["first_night_end_step"])
    lines += [
        "",
        f"{int(terminated.sum())} of the {n} demonstrations ended in the player's death, "
        f"{int(np.sum(terminated & (lengths < timing['first_night_step'])))} before the first night and "
        f"{int(first_night.sum())} during it (steps {timing['first_night_step']} to {timing['first_night_end_step'] - 1}); "
        f"median length {np.median(lengths):.0f} steps.",
    ]
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--smoke", action="store_true", help="the protocol's smoke demonstrations (two short ones)")
    parser.add_argument("--data-dir", default=default_data_dir())
    parser.add_argument("--out", default=os.path.join(BENCHMARKS_DIR, "results", "crafter_demonstrator_timing.json"))
    args = parser.parse_args(argv)
    settings = PROTOCOL_SMOKE_SETTINGS if args.smoke else PROTOCOL_STANDARD_SETTINGS
    demos = ensure_crafter_demonstrations(settings, args.data_dir)
    episodes = load_demonstrations(demos)
    chain = protocol_chain(episodes, settings, survival=False)
    timing = demonstrator_timing(episodes, chain)
    record = {
        "command": "python benchmarks/crafter_demonstrator_timing.py" + (" --smoke" if args.smoke else ""),
        "demonstrations": os.path.basename(demos),
        "chain": str(chain),
        **timing,
        "versions": library_versions(),
        "finished_at": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    text = json.dumps(record, indent=1)
    write_file_atomically(args.out, lambda file: file.write(text.encode()))
    print(markdown(timing))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
