"""
What a Crafter world costs to generate (``env.reset``), with and without numba, in the same run.

Crafter builds each world from ``opensimplex`` noise, which is pure Python unless numba is installed (opensimplex
compiles its kernels with numba when it can import it). ``pip install "sb3-forger[crafter]"`` brings numba. Each
variant runs in its own interpreter: one as installed, one with ``import numba`` made to fail, so the ratio compares
the same worlds on the same machine in one run.

    python benchmarks/crafter_reset.py                 # 5 resets each, seeds 1..5 (after one warm-up reset)
    python benchmarks/crafter_reset.py --resets 20 --out benchmarks/results/crafter_reset.json
"""

import argparse
import json
import subprocess
import sys
from typing import Any, Dict

from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions

MEASURE = """
import hashlib, json, sys, time
{block}
import gymnasium as gym
import sb3_forger  # noqa: F401  (registers the ids)
env = gym.make("sb3_forger/CrafterObtainDiamond-v0")
env.reset(seed=0)  # the first reset pays numba's compilation
times, worlds = [], hashlib.sha1()
for seed in range(1, {resets} + 1):
    start = time.perf_counter()
    env.reset(seed=seed)
    times.append(time.perf_counter() - start)
    worlds.update(env.unwrapped._env._world._mat_map.tobytes())  # the terrain generated (crafter 1.8.3's layout)
print(json.dumps({{"seconds": times, "numba": sys.modules.get("numba") is not None, "worlds": worlds.hexdigest()}}))
"""
BLOCK_NUMBA = "sys.modules['numba'] = None  # `import numba` now raises ImportError, as if it were not installed"


def measure(resets: int, numba: bool) -> Dict[str, Any]:
    """
    Time ``resets`` Crafter resets in a fresh interpreter.

    :param resets: Number of timed resets (seeds 1..resets).
    :param numba: Whether numba may be imported.
    :return: ``seconds`` (one per reset), ``mean``, whether numba was loaded, and ``worlds``, a hash of the terrain
        of every timed world (the same with and without numba when both generate the same worlds).
    """
    script = MEASURE.format(block="" if numba else BLOCK_NUMBA, resets=resets)
    result = json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout)
    result["mean"] = sum(result["seconds"]) / len(result["seconds"])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resets", type=int, default=5, help="timed resets per variant")
    parser.add_argument("--out", default=None, help="JSON file to write the measurement to")
    args = parser.parse_args()
    if args.resets < 1:
        parser.error("--resets must be at least 1")
    with_numba, without = measure(args.resets, numba=True), measure(args.resets, numba=False)
    if not with_numba["numba"]:
        print("numba is not installed: both variants are pure Python (pip install 'sb3-forger[crafter]')")
    report = {
        "with_numba": with_numba,
        "without_numba": without,
        "ratio_without_over_with": without["mean"] / with_numba["mean"],
        "same_worlds": with_numba["worlds"] == without["worlds"],
        "versions": library_versions(),
    }
    print(
        f"Crafter reset: {with_numba['mean']:.3f} s with numba, {without['mean']:.3f} s without "
        f"({report['ratio_without_over_with']:.1f}x); same worlds: {report['same_worlds']}"
    )
    if args.out:
        write_file_atomically(args.out, lambda file: file.write((json.dumps(report, indent=2) + "\n").encode()))


if __name__ == "__main__":
    main()
