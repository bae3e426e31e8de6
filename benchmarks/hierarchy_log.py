"""
What a hierarchy's log says about each of its models over training: a table of chosen keys of an SB3 ``progress.csv``
(the one ``crafter_protocol.py --set log_interval=N`` writes beside each run file), one row per checkpoint.

    python benchmarks/hierarchy_log.py benchmarks/results/crafter-protocol-250k-scaled/runs/protocol/hier/seed0.progress/\
progress.csv
    python benchmarks/hierarchy_log.py PROGRESS.csv --every 50000 --keys hier/reached_0 subgoal_0/rollout/ep_rew_mean

Each row is the last logged episode row (one with ``time/episodes``) at or before the checkpoint; a key a row lacks is
shown as ``-``.
"""

import argparse
import csv
import sys
from typing import Dict, List, Optional, Sequence

DEFAULT_KEYS = (
    "hier/reached_0",
    "hier/reached_1",
    "subgoal_0/rollout/success_rate",
    "subgoal_0/rollout/ep_rew_mean",
    "subgoal_0/rollout/ep_len_mean",
    "subgoal_0/rollout/episodes",
    "subgoal_0/train/demo_ratio",
    "rollout/ep_len_mean",
)
STEP_KEY = "time/total_timesteps"


def checkpoint_rows(rows: Sequence[Dict[str, str]], every: int) -> List[Dict[str, str]]:
    """
    The episode rows of a log at every ``every`` env steps: for each multiple of ``every`` up to the last logged step,
    the last episode row at or before it (none before the first episode row).

    :param rows: The log's rows (``csv.DictReader``).
    :param every: Env steps between two checkpoints.
    :return: One row per checkpoint that has one.
    """
    if every < 1:
        raise ValueError(f"every={every} must be >= 1")
    episode_rows = [row for row in rows if row.get("time/episodes") and row.get(STEP_KEY)]
    chosen: List[Dict[str, str]] = []
    if not episode_rows:
        return chosen
    last_step = int(float(episode_rows[-1][STEP_KEY]))
    index = 0
    for checkpoint in range(every, last_step + every, every):
        while index + 1 < len(episode_rows) and int(float(episode_rows[index + 1][STEP_KEY])) <= checkpoint:
            index += 1
        row = episode_rows[index]
        if int(float(row[STEP_KEY])) <= checkpoint and (not chosen or chosen[-1] is not row):
            chosen.append(row)
    return chosen


def markdown_table(rows: Sequence[Dict[str, str]], keys: Sequence[str]) -> str:
    """The rows as a markdown table: env steps, then each key (numbers with 3 decimals, ``-`` where missing)."""

    def cell(row: Dict[str, str], key: str) -> str:
        value = row.get(key, "")
        if value == "":
            return "-"
        number = float(value)
        return f"{number:.0f}" if number.is_integer() else f"{number:.3f}"

    lines = ["| env steps | " + " | ".join(keys) + " |", "|---:|" + "---:|" * len(keys)]
    lines += ["| " + " | ".join([cell(row, STEP_KEY), *(cell(row, key) for key in keys)]) + " |" for row in rows]
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("progress", help="an SB3 progress.csv")
    parser.add_argument("--every", type=int, default=25_000, help="env steps between two rows (default 25000)")
    parser.add_argument("--keys", nargs="+", default=list(DEFAULT_KEYS), help="the columns (default: the first subgoal's)")
    args = parser.parse_args(argv)
    with open(args.progress, newline="", encoding="utf-8") as file:
        rows = list(csv.DictReader(file))
    try:
        chosen = checkpoint_rows(rows, args.every)
    except ValueError as error:
        parser.error(str(error))
    if not chosen:
        print(f"{args.progress} has no episode rows (was the run made with log_interval > 0?)", file=sys.stderr)
        return 1
    print(markdown_table(chosen, args.keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
