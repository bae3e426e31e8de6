"""How far the imitating phase alone takes the first subgoal model of the Crafter hierarchy.

Usage::

    python benchmarks/crafter_first_subgoal.py [--chain edited] [--checkpoints 1500 3000 6000 12000 24000 48000] \\
        [--episodes 20] [--out benchmarks/results/crafter/first_subgoal.json]
    python benchmarks/crafter_first_subgoal.py --smoke --checkpoints 2 4 --episodes 2 --out /tmp/first_subgoal.json

With 1,500 imitating steps per subgoal model (an earlier plan of the Crafter benchmark), the hierarchies hardly ever
got past their first subgoal (``wood x 5`` in the hand-edited chain, ``wood x 9`` in the extracted one), so their
later subgoal models never acted. This script builds the benchmark's :class:`~sb3_forger.hierarchy.HierarchicalForgER`
(:data:`harness.crafter.STANDARD_SETTINGS`, the same demonstrations and models, task-specific
augmentation on) and runs only the imitating phase of its first subgoal model, in stages up to each checkpoint
(gradient steps in all). After each stage it measures:

- ``agreement``: the share of the subgoal's own demonstration steps whose greedy action is the demonstrator's;
- in play, on the first ``--episodes`` worlds of the benchmark's evaluation pool, with its protocol (greedy with 5%
  random actions, episodes cut at 1,000 steps): ``reached``, the episodes that collected the subgoal's item at least
  its count of times (where the hierarchy's routing hands over to the next subgoal), the mean number of times the
  item was collected, and the mean episode length.

No environment step is trained on: this isolates what imitation gives the first subgoal. ``--smoke`` uses the
benchmark's smoke settings (two short demonstrations, short evaluation episodes) to check the script in seconds.
The JSON is rewritten atomically after every checkpoint.
"""

import argparse
import os
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch as th
from harness.crafter import (
    CRAFTER_ACHIEVEMENTS,
    EDITED_CHAIN_PATH,
    SMOKE_SETTINGS,
    STANDARD_SETTINGS,
    CrafterSettings,
    build_hierarchy,
    ensure_crafter_demonstrations,
    epsilon_greedy,
    evaluate_policy_on_pool,
    greedy_agreement,
    model_actor,
)
from harness.runner import MeasurementFile, default_data_dir
from stable_baselines3.common.logger import Logger

from sb3_forger.common.json_utils import library_versions
from sb3_forger.hierarchy import SubgoalChain

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def measure(
    settings: CrafterSettings,
    chain_name: str,
    checkpoints: Sequence[int],
    n_episodes: int,
    seed: int,
    data_dir: str,
    report: Any,
) -> None:
    """Imitate with the first subgoal model up to each checkpoint; call ``report`` with each measurement."""
    demos = ensure_crafter_demonstrations(settings, data_dir)
    chain: Any = "extract" if chain_name == "extract" else SubgoalChain.load(EDITED_CHAIN_PATH)
    hierarchy = build_hierarchy(chain, demos, settings, seed)
    model, first = hierarchy.models[0], hierarchy.chain[0]
    model.set_logger(Logger(None, []))
    own_segments = hierarchy.subgoal_demonstrations[0]
    achievement = f"collect_{first.item}"
    if achievement not in CRAFTER_ACHIEVEMENTS:
        raise ValueError(
            f"the chain's first subgoal {first.item!r} is not collected but made or placed: this script counts "
            "collections; give a chain that starts with a material (wood, stone, ...)"
        )
    done = 0
    for checkpoint in checkpoints:
        start = time.time()
        model.pretrain(checkpoint - done)
        done = checkpoint
        train_seconds = time.time() - start
        act = epsilon_greedy(model_actor(model), settings.eval_epsilon, 17, settings.eval_first_seed + seed)
        episodes = evaluate_policy_on_pool(act, settings.eval_seeds[:n_episodes], settings.eval_max_steps)
        collected = np.array([episode["achievements"][achievement] for episode in episodes])
        report(
            {
                "gradient_steps": checkpoint,
                "subgoal": f"{first.item} x {first.count}",
                "agreement": greedy_agreement(model, own_segments),
                "reached": int((collected >= first.count).sum()),
                "episodes": len(episodes),
                "collected_mean": float(collected.mean()),
                "length_mean": float(np.mean([episode["length"] for episode in episodes])),
                "collected_per_episode": collected.tolist(),
                "seconds": {"imitating": train_seconds, "evaluation": time.time() - start - train_seconds},
            }
        )


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--smoke", action="store_true", help="the smoke settings: a check of the script in seconds")
    parser.add_argument("--chain", choices=("edited", "extract"), default="edited", help="the chain of the hierarchy")
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[1500, 3000, 6000, 12000, 24000, 48000])
    parser.add_argument("--episodes", type=int, default=20, help="evaluation worlds per checkpoint (from the pool's start)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", default=default_data_dir())
    parser.add_argument("--out", default=os.path.join(BENCHMARKS_DIR, "results", "crafter", "first_subgoal.json"))
    args = parser.parse_args(argv)
    settings = SMOKE_SETTINGS if args.smoke else STANDARD_SETTINGS
    checkpoints: List[int] = args.checkpoints
    if checkpoints[0] < 1 or any(later <= earlier for earlier, later in zip(checkpoints, checkpoints[1:])):
        parser.error(f"--checkpoints {checkpoints} must be positive and increasing")
    if not 1 <= args.episodes <= settings.eval_episodes:
        parser.error(f"--episodes {args.episodes} must lie in 1..{settings.eval_episodes} (the pool's size)")
    th.set_num_threads(1)
    results = MeasurementFile(
        args.out,
        {
            "chain": args.chain,
            "settings": settings.to_dict(),
            "seed": args.seed,
            "versions": library_versions(),
        },
    )

    def report(row: Dict[str, Any]) -> None:
        results.add(row)
        print(f"{row['subgoal']} after {row['gradient_steps']:>6} imitating steps: agreement {row['agreement']:.3f}, "
              f"reached in {row['reached']}/{row['episodes']} episodes, collected {row['collected_mean']:.2f} on average, "
              f"length {row['length_mean']:.0f}", flush=True)  # fmt: skip

    measure(settings, args.chain, checkpoints, args.episodes, args.seed, args.data_dir, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
