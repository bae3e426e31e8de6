"""What one ForgER run of a paper-grid cell costs on this machine, from its measured parts.

Usage::

    python benchmarks/run_cost.py --env sb3_forger/CarRacingDiscretized-v0 [--out benchmarks/results/run_cost.json]

A ForgER run of the grid (``benchmarks/harness/grids.py``) has three parts, and this script times a short
stretch of each with the env's settings from ``zoo_hyperparams/forger_dqn.yml``, ``torch.set_num_threads(1)``
like the grid's runs:

- the imitating phase: ``pretrain_steps`` gradient steps on the demonstrations (``--pretrain-steps`` of them timed);
- the forging phase: the cell's ``budget`` env steps of ``learn`` with its gradient steps (``--env-steps`` timed);
- the evaluations: ``budget / eval_freq + 1`` points of ``eval_episodes`` deterministic episodes run side by side,
  as :class:`harness.methods.EvaluationCurve` runs them (``--eval-steps`` steps of the vectorised env
  timed). An episode lasts at most the env's time limit, so this part of the estimate is an upper bound.

The estimate is the sum of each part's measured cost per unit times its count in the cell; DQfD and the
fixed-share variants run the same loop at the same cost. Each part is timed twice: by the CPU time of this
process (``time.process_time``), which is what a run costs on a core of its own, as the grid's runs have when no
more of them run than there are cores, and by the wall clock, which also counts the time other processes took the
core. The estimate is from the CPU time; the wall-clock one (``*_wall``) shows how much a loaded machine inflates
a short timing. The result is added to ``--out`` under the env's name.
"""

import argparse
import json
import os
import sys
import time
from typing import Any, Callable, Dict, Optional, Sequence, Tuple

import torch as th
from harness.grids import GRIDS
from harness.methods import EvaluationCurve, forger_hyperparams

from sb3_forger import ForgERDQN
from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions
from sb3_forger.datasets import ensure_dataset

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))


def forger_cell(env: str) -> Any:
    """The paper grid's ``forger`` cell on ``env``."""
    cells = [cell for cell in GRIDS["paper"] if cell.env == env and cell.method == "forger"]
    if not cells:
        known = sorted({cell.env for cell in GRIDS["paper"] if cell.method == "forger"})
        raise ValueError(f"the paper grid has no forger cell on {env!r}: choose one of {known}")
    return cells[0]


def seconds_per_unit(work: Callable[[], object], units: int) -> Tuple[float, float]:
    """Run ``work`` once and return its CPU seconds and wall-clock seconds per unit of the ``units`` it does."""
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    work()
    return (time.process_time() - cpu_start) / units, (time.perf_counter() - wall_start) / units


def measure(env: str, pretrain_steps: int, env_steps: int, eval_steps: int, data_dir: Optional[str]) -> Dict[str, Any]:
    """Time the three parts of a run of the ``forger`` cell on ``env`` and estimate the whole run."""
    cell = forger_cell(env)
    # the zoo entry, policy included, with the cell's dataset; the imitating steps are timed, not run in full
    settings = forger_hyperparams(env, {"demonstrations": ensure_dataset(cell.demos, data_dir)})
    cell_pretrain_steps = int(settings.get("pretrain_steps", 0))
    load_average = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    model = ForgERDQN(env=env, seed=0, **{**settings, "pretrain_steps": 0})

    pretrain_cost = seconds_per_unit(lambda: model.pretrain(pretrain_steps, log_interval=10**9), pretrain_steps)
    learn_cost = seconds_per_unit(lambda: model.learn(env_steps), env_steps)

    curve = EvaluationCurve(env, cell.eval_episodes, seed=0)
    try:
        curve.venv.seed(0)
        observations = curve.venv.reset()

        def evaluation_steps() -> None:
            nonlocal observations
            for _ in range(eval_steps):
                actions, _ = model.predict(observations, deterministic=True)  # type: ignore[arg-type]
                observations, _, _, _ = curve.venv.step(actions)

        evaluation_cost = seconds_per_unit(evaluation_steps, eval_steps)  # one step of every env side by side
        time_limit = curve.venv.envs[0].spec.max_episode_steps  # type: ignore[union-attr]
    finally:
        curve.close()
    if time_limit is None:
        raise ValueError(f"{env} has no time limit: the evaluation's upper bound needs one")

    evaluation_points = cell.budget // cell.eval_freq + 1
    evaluation_steps_upper_bound = evaluation_points * time_limit
    counts = {"pretrain": cell_pretrain_steps, "forging": cell.budget, "evaluation_upper_bound": evaluation_steps_upper_bound}
    costs = {"pretrain": pretrain_cost, "forging": learn_cost, "evaluation_upper_bound": evaluation_cost}
    minutes = {name: counts[name] * costs[name][0] / 60 for name in counts}
    wall_minutes = {name: counts[name] * costs[name][1] / 60 for name in counts}
    return {
        "cell": {"demos": cell.demos, "budget": cell.budget, "eval_freq": cell.eval_freq, "eval_episodes": cell.eval_episodes},
        "pretrain_steps": cell_pretrain_steps,
        "evaluation_points": evaluation_points,
        "time_limit": int(time_limit),
        "timed": {"pretrain_steps": pretrain_steps, "env_steps": env_steps, "eval_steps": eval_steps},
        "ms_per_pretrain_step": 1e3 * pretrain_cost[0],
        "ms_per_env_step_of_learn": 1e3 * learn_cost[0],
        "ms_per_evaluation_step": 1e3 * evaluation_cost[0],
        "estimate_minutes": minutes,
        "estimate_total_minutes": sum(minutes.values()),
        "wall_ms_per_pretrain_step": 1e3 * pretrain_cost[1],
        "wall_ms_per_env_step_of_learn": 1e3 * learn_cost[1],
        "wall_ms_per_evaluation_step": 1e3 * evaluation_cost[1],
        "estimate_minutes_wall": wall_minutes,
        "estimate_total_minutes_wall": sum(wall_minutes.values()),
        "load_average_at_start": load_average,
        "versions": library_versions(),
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help="an env of the paper grid, e.g. sb3_forger/CarRacingDiscretized-v0")
    parser.add_argument("--pretrain-steps", type=int, default=100, help="imitating steps timed")
    parser.add_argument("--env-steps", type=int, default=400, help="env steps of learn timed")
    parser.add_argument("--eval-steps", type=int, default=50, help="steps of the vectorised evaluation env timed")
    parser.add_argument("--data-dir", help="demonstration datasets folder (default $SB3_FORGER_DATA or the package's)")
    parser.add_argument("--out", default=os.path.join(BENCHMARKS_DIR, "results", "run_cost.json"))
    args = parser.parse_args(argv)
    if min(args.pretrain_steps, args.env_steps, args.eval_steps) < 1:
        parser.error("--pretrain-steps, --env-steps and --eval-steps must be >= 1")
    try:
        forger_cell(args.env)
    except ValueError as error:
        parser.error(str(error))
    th.set_num_threads(1)
    result = measure(args.env, args.pretrain_steps, args.env_steps, args.eval_steps, args.data_dir)
    results: Dict[str, Any] = {}
    if os.path.isfile(args.out):
        with open(args.out) as file:
            results = json.load(file)
    results[args.env] = result
    text = json.dumps(results, indent=2, sort_keys=True) + "\n"
    write_file_atomically(args.out, lambda file: file.write(text.encode()))
    parts = ", ".join(f"{name} {minutes:.1f}" for name, minutes in result["estimate_minutes"].items())
    print(
        f"{args.env}: one forger run ~{result['estimate_total_minutes']:.0f} min of a core of its own ({parts}), "
        f"~{result['estimate_total_minutes_wall']:.0f} min at this load; written to {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
