"""How well flat ForgERDQN imitates the Crafter demonstrations with the raw ObtainDiamond reward and with its sign.

Usage::

    python benchmarks/crafter_reward_scale.py [--steps 3000] [--every 1000] \\
        [--out benchmarks/results/crafter/reward_scale.json]

The demonstrations are those of the Crafter benchmark's settings (:data:`harness.crafter.STANDARD_SETTINGS`,
recorded on first use). For each reward (``obtain_diamond``: the doubling values 1..1024 as recorded; ``sign``: +1 for
each new item, :func:`~harness.crafter.clipped_reward`) one ForgERDQN with the benchmark's network and
hyperparameters runs its imitating phase on them, and every ``--every`` gradient steps the script measures:

- ``agreement``: the share of demonstration steps whose greedy action is the demonstrator's (on the data it trains on:
  how far the large-margin loss has pulled the demonstrated action to the top);
- the mean 1-step TD, n-step TD and margin losses of the last ``--every`` steps, as the model logs them.

The JSON is rewritten atomically after every measurement.
"""

import argparse
import dataclasses
import os
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

import gymnasium as gym
import torch as th
from harness.crafter import (
    ENV_ID,
    STANDARD_SETTINGS,
    ensure_crafter_demonstrations,
    flat_demonstrations,
    forger_kwargs,
    greedy_agreement,
)
from harness.runner import MeasurementFile, default_data_dir
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_forger import ForgERDQN
from sb3_forger.common.json_utils import library_versions
from sb3_forger.demonstrations import Episode, load_demonstrations

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))

REWARDS = ("obtain_diamond", "sign")


class LastValues(KVWriter):
    """A logger output that keeps the values of the last dump."""

    def __init__(self) -> None:
        self.values: Dict[str, Any] = {}

    def write(self, key_values: Dict[str, Any], key_excluded: Dict[str, Any], step: int = 0) -> None:
        self.values = dict(key_values)


def measure(reward: str, path: str, steps: int, every: int, seed: int, report: Any) -> None:
    """Run the imitating phase of one ForgERDQN on the demonstrations with ``reward``; call ``report`` per measurement."""
    if reward == "sign":  # the benchmark's own transform of the flat agents' demonstrations
        episodes: List[Episode] = flat_demonstrations(path, dataclasses.replace(STANDARD_SETTINGS, clip_flat_reward=True))
    else:
        episodes = load_demonstrations(path)
    env = gym.make(ENV_ID, max_episode_steps=STANDARD_SETTINGS.train_max_steps)
    model = ForgERDQN("MultiInputPolicy", env, demonstrations=episodes, seed=seed, **forger_kwargs(STANDARD_SETTINGS, 0))
    losses = LastValues()
    model.set_logger(Logger(None, [losses]))
    for done in range(every, steps + 1, every):
        start = time.time()
        model.pretrain(every, log_interval=every)  # logs the means of the window's loss terms once, at its end
        report(
            {
                "reward": reward,
                "gradient_steps": done,
                "agreement": greedy_agreement(model, episodes),
                "losses": {
                    key.split("/", 1)[1]: float(value) for key, value in losses.values.items() if key.endswith("_loss")
                },
                "seconds": time.time() - start,
            }
        )
    env.close()


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="imitating-phase gradient steps per reward")
    parser.add_argument("--every", type=int, default=1000, help="gradient steps between measurements")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", default=default_data_dir())
    parser.add_argument("--out", default=os.path.join(BENCHMARKS_DIR, "results", "crafter", "reward_scale.json"))
    args = parser.parse_args(argv)
    if args.steps < 1 or args.every < 1 or args.steps % args.every:
        parser.error(f"--steps ({args.steps}) must be a positive multiple of --every ({args.every})")
    th.set_num_threads(1)
    path = ensure_crafter_demonstrations(STANDARD_SETTINGS, args.data_dir)
    results = MeasurementFile(
        args.out,
        {
            "demonstrations": os.path.basename(path),
            "settings": STANDARD_SETTINGS.to_dict(),
            "seed": args.seed,
            "versions": library_versions(),
        },
    )

    def report(row: Dict[str, Any]) -> None:
        results.add(row)
        print(f"{row['reward']:>15} after {row['gradient_steps']:>5} steps: agreement {row['agreement']:.3f}, "
              f"losses {', '.join(f'{k} {v:.3g}' for k, v in row['losses'].items())}", flush=True)  # fmt: skip

    for reward in REWARDS:
        measure(reward, path, args.steps, args.every, args.seed, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
