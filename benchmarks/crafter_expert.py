"""Per-item success of the scripted Crafter expert over a fixed pool of seeded worlds.

Usage::

    python benchmarks/crafter_expert.py [--episodes 100] [--first-seed 1000] [--max-episode-steps 3000] \\
        [--noise 0.0 0.15] [--out benchmarks/results/crafter/expert.json]

Episode ``i`` of every configuration is played by :func:`harness.crafter.expert_evaluation.evaluate_crafter_expert`
with ``n_episodes=1`` and ``seed=first_seed + i``: the world of ``reset(seed=first_seed + i)`` on
``sb3_forger/CrafterObtainDiamond-v0`` with a ``max_episode_steps`` time limit, the expert's exploration and the
noise seeded with the same number. Each episode is therefore reproducible on its own, whatever ran before it.

One configuration per ``--noise`` level (``NoisyExpert`` ``"epsilon"`` noise; 0 is the expert alone). The default
levels are 0 and 0.15, the starting noise of the ``high`` demonstration tier
(:data:`sb3_forger.datasets.tiers.INITIAL_LEVELS`).

The seed pool is disjoint from the demonstration datasets' worlds: ``sb3-forger collect-demos`` (default ``--seed 0``)
and the named datasets reset with ``seed=0`` once and then without a seed, so their worlds are the successive draws
of the environment's ``np_random`` seeded with 0. The JSON lists the crafter world seed of each episode and the
number of them that are among the first ``--demo-worlds`` worlds of that stream (``demo_world_overlap``, 0 expected).

The JSON is rewritten atomically after every episode, so an interrupted run keeps what it measured; run the same
command again to resume (episodes already in the file are skipped; a file measured with other settings is refused
unless ``--restart`` is given).
"""

import argparse
import datetime
import json
import os
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from gymnasium.utils import seeding
from harness.crafter.expert_evaluation import evaluate_crafter_expert

import sb3_forger
from sb3_forger.common.files import write_file_atomically
from sb3_forger.experts.crafter import TECH_TREE

ENV_ID = "sb3_forger/CrafterObtainDiamond-v0"
FORMAT = "sb3_forger.benchmarks.crafter_expert/1"
DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "crafter", "expert.json")


def world_seed(seed: Optional[int], generator: Optional[np.random.Generator] = None) -> int:
    """
    The crafter world seed that ``CrafterEnv.reset`` draws: one integer from the env's ``np_random``.

    :param seed: The ``reset`` seed (used when ``generator`` is ``None``).
    :param generator: The env's ``np_random`` for a reset without a seed.
    :return: The world seed.
    """
    if generator is None:
        generator, _ = seeding.np_random(seed)
    return int(generator.integers(0, 2**31 - 1))


def demo_world_seeds(seed: int, n_worlds: int) -> List[int]:
    """
    The world seeds of a recording that resets with ``seed`` once and then without a seed (``collect_in_band``).

    :param seed: The seed of the first reset.
    :param n_worlds: Number of worlds.
    :return: Their world seeds, in order.
    """
    generator, _ = seeding.np_random(seed)
    return [world_seed(None, generator) for _ in range(n_worlds)]


def config_key(noise: float) -> str:
    """Name of a configuration in the JSON."""
    return f"noise={noise:g}"


def summarise(episodes: Sequence[Dict[str, Any]], max_episode_steps: int) -> Dict[str, Any]:
    """
    The aggregate of one configuration's episodes.

    :param episodes: The per-episode records.
    :param max_episode_steps: The time limit (an episode that lasted that long without dying or the diamond was
        truncated).
    :return: ``n_episodes``, ``success`` (achievement -> episodes that reached it), ``deaths``, ``truncated``,
        ``length_mean``, ``return_mean``, ``seconds`` (sum over episodes).
    """
    n = len(episodes)
    truncated = sum(
        e["length"] >= max_episode_steps and not e["died"] and "collect_diamond" not in e["first_step"] for e in episodes
    )
    return {
        "n_episodes": n,
        "success": {k: sum(k in e["first_step"] for e in episodes) for k in TECH_TREE},
        "deaths": sum(bool(e["died"]) for e in episodes),
        "truncated": int(truncated),
        "length_mean": float(np.mean([e["length"] for e in episodes])) if n else 0.0,
        "return_mean": float(np.mean([e["return"] for e in episodes])) if n else 0.0,
        "seconds": float(sum(e["seconds"] for e in episodes)),
    }


def write_json(report: Dict[str, Any], path: str) -> None:
    """Write ``report`` to ``path`` atomically (a temporary file in the same folder, then ``os.replace``)."""
    write_file_atomically(path, lambda file: file.write((json.dumps(report, indent=2) + "\n").encode()))


def run(
    out: str,
    n_episodes: int,
    first_seed: int,
    max_episode_steps: int,
    noises: Sequence[float],
    demo_worlds: int,
    restart: bool = False,
) -> Dict[str, Any]:
    """
    Measure every configuration, resuming from ``out`` when it holds a run with the same settings.

    :param out: The JSON path.
    :param n_episodes: Episodes per configuration.
    :param first_seed: Seed of episode 0.
    :param max_episode_steps: Time limit.
    :param noises: Epsilon noise levels.
    :param demo_worlds: How many worlds of the demonstration stream (seed 0) to check the pool against.
    :param restart: Discard an existing file measured with other settings instead of refusing to run.
    :return: The report.
    """
    if n_episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {n_episodes}")
    if max_episode_steps < 1:
        raise ValueError(f"--max-episode-steps must be at least 1, got {max_episode_steps}")
    for noise in noises:
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"--noise levels must lie in [0, 1], got {noise}")
    settings = {"env_id": ENV_ID, "first_seed": first_seed, "max_episode_steps": max_episode_steps}
    report: Dict[str, Any] = {}
    if os.path.exists(out):
        with open(out) as file:
            report = json.load(file)
        if report.get("format") != FORMAT or report.get("settings") != settings:
            if not restart:
                raise ValueError(
                    f"{out} holds a run with other settings ({report.get('settings')}, asked {settings}): pass --restart "
                    "to replace it, or --out another file"
                )
            report = {}
    demo = set(demo_world_seeds(0, demo_worlds))
    report.update(
        {
            "format": FORMAT,
            "settings": settings,
            "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
            "versions": {"sb3_forger": sb3_forger.__version__, "numpy": np.__version__},
            "tech_tree": list(TECH_TREE),
            "demo_worlds_checked": demo_worlds,
        }
    )
    report.setdefault("configs", {})
    for noise in noises:
        key = config_key(noise)
        config = report["configs"].setdefault(key, {"noise": noise, "episodes": []})
        done = {e["seed"] for e in config["episodes"]}
        for i in range(n_episodes):
            seed = first_seed + i
            if seed in done:
                continue
            start = time.time()
            result = evaluate_crafter_expert(1, seed=seed, env_id=ENV_ID, max_episode_steps=max_episode_steps, noise=noise)
            episode = dict(result["episodes"][0])
            episode["seconds"] = time.time() - start
            episode["world_seed"] = world_seed(seed)
            config["episodes"].append(episode)
            config["episodes"].sort(key=lambda e: e["seed"])
            config["summary"] = summarise(config["episodes"], max_episode_steps)
            config["demo_world_overlap"] = sum(e["world_seed"] in demo for e in config["episodes"])
            report["updated"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            write_json(report, out)
            reached = [k for k in TECH_TREE if k in episode["first_step"]]
            print(
                f"{key} seed {seed}: {episode['length']} steps, return {episode['return']:.0f}, died {episode['died']}, "
                f"last {reached[-1] if reached else None}, {episode['seconds']:.1f} s",
                flush=True,
            )
        config["summary"] = summarise(config["episodes"], max_episode_steps)
        config["demo_world_overlap"] = sum(e["world_seed"] in demo for e in config["episodes"])
        write_json(report, out)
    return report


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per configuration (default 100)")
    parser.add_argument("--first-seed", type=int, default=1000, help="reset seed of episode 0 (default 1000)")
    parser.add_argument("--max-episode-steps", type=int, default=3000, help="time limit (default 3000)")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.15], help="epsilon noise levels (default 0 0.15)")
    parser.add_argument(
        "--demo-worlds", type=int, default=10000, help="worlds of the seed-0 demonstration stream checked (default 10000)"
    )
    parser.add_argument("--out", default=DEFAULT_OUT, help="JSON path (default benchmarks/results/crafter/expert.json)")
    parser.add_argument("--restart", action="store_true", help="replace a file measured with other settings")
    args = parser.parse_args(argv)
    try:
        report = run(
            args.out, args.episodes, args.first_seed, args.max_episode_steps, args.noise, args.demo_worlds, args.restart
        )
    except ValueError as err:
        print(f"crafter_expert.py: error: {err}", file=sys.stderr)
        return 1
    for key, config in report["configs"].items():
        summary = config["summary"]
        print(f"{key}: {json.dumps(summary['success'])}, deaths {summary['deaths']}, length {summary['length_mean']:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
