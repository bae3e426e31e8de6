"""What flushing float32 subnormals to zero saves ForgERDQN's gradient steps on a CPU.

Usage::

    python benchmarks/subnormals.py [--windows 4] [--steps 300] [--out benchmarks/results/subnormals.json]

Two ForgERDQN models with the MountainCar-v0 settings of ``zoo_hyperparams/forger_dqn.yml`` (``[256, 256]``,
batch 64, L2 ``1e-5``) and the ``mountaincar-high`` demonstrations collect 2,000 env steps through ``learn``. Then
each runs ``--windows`` windows of ``--steps`` gradient steps (``train``), the two models' windows interleaved
in the same process, with ``torch.set_num_threads(1)``. One model trains as ForgERDQN does, with subnormals
flushed to zero during its gradient steps; in the other the flushing is switched off. For every window the
script records the milliseconds per gradient step and how many of the online network's weights are subnormal
(non-zero and smaller in magnitude than float32's smallest normal number, 1.2e-38): the L2 gradient shrinks the
weights that no data reaches geometrically, and a CPU multiplies subnormal numbers far more slowly.
"""

import argparse
import contextlib
import json
import os
import sys
import time
from typing import Any, Dict, Iterator, List, Optional, Sequence

import torch as th
from harness.methods import forger_hyperparams

import sb3_forger.forger.learner as forger_learner_module
from sb3_forger import ForgERDQN
from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions
from sb3_forger.datasets import ensure_dataset

BENCHMARKS_DIR = os.path.dirname(os.path.abspath(__file__))

ENV_ID = "MountainCar-v0"
DEMOS = "mountaincar-high"
ARMS = ("flushed", "not_flushed")


def subnormal_weights(model: ForgERDQN) -> int:
    """How many of the online network's parameters are subnormal."""
    smallest_normal = th.finfo(th.float32).tiny
    return int(sum(((p != 0) & (p.abs() < smallest_normal)).sum() for p in model.q_net.parameters()))


def build(seed: int, data_dir: Optional[str]) -> ForgERDQN:
    """A ForgERDQN with the zoo's MountainCar settings, after 2,000 env steps of ``learn``."""
    # the zoo entry, policy included; its dataset name is replaced by the file in data_dir
    settings = forger_hyperparams(ENV_ID, {"pretrain_steps": 0, "demonstrations": ensure_dataset(DEMOS, data_dir)})
    model = ForgERDQN(env=ENV_ID, seed=seed, **settings)
    model.learn(2000)
    return model


@contextlib.contextmanager
def flushing(arm: str) -> Iterator[None]:
    """ForgERDQN as it is (``"flushed"``), or with its flushing of subnormals switched off (``"not_flushed"``)."""
    flushed = forger_learner_module._subnormals_flushed
    if arm == "not_flushed":
        forger_learner_module._subnormals_flushed = contextlib.nullcontext  # type: ignore[assignment]
    try:
        yield
    finally:
        forger_learner_module._subnormals_flushed = flushed  # type: ignore[assignment]


def measure(windows: int, steps: int, seed: int, data_dir: Optional[str]) -> Dict[str, Dict[str, Any]]:
    """The per-window step times and subnormal counts of both models."""
    models: Dict[str, ForgERDQN] = {}
    arms: Dict[str, Dict[str, Any]] = {}
    for arm in ARMS:
        with flushing(arm):
            models[arm] = build(seed, data_dir)
        arms[arm] = {"ms_per_step": [], "subnormal_weights": []}
    for window in range(windows):
        for arm in ARMS if window % 2 == 0 else ARMS[::-1]:
            model = models[arm]
            with flushing(arm):
                start = time.perf_counter()
                model.train(gradient_steps=steps, batch_size=model.batch_size)
                arms[arm]["ms_per_step"].append(1e3 * (time.perf_counter() - start) / steps)
            arms[arm]["subnormal_weights"].append(subnormal_weights(model))
    return arms


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--windows", type=int, default=4, help="windows of gradient steps per model")
    parser.add_argument("--steps", type=int, default=300, help="gradient steps per window")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", help="demonstration datasets folder (default $SB3_FORGER_DATA or the package's)")
    parser.add_argument("--out", default=os.path.join(BENCHMARKS_DIR, "results", "subnormals.json"))
    args = parser.parse_args(argv)
    if args.windows < 1 or args.steps < 1:
        parser.error("--windows and --steps must be >= 1")
    th.set_num_threads(1)
    arms = measure(args.windows, args.steps, args.seed, args.data_dir)
    slow, fast = arms["not_flushed"]["ms_per_step"], arms["flushed"]["ms_per_step"]
    ratios: List[float] = [not_flushed / flushed for not_flushed, flushed in zip(slow, fast)]
    result = {
        "env": ENV_ID,
        "demos": DEMOS,
        "steps_per_window": args.steps,
        "seed": args.seed,
        "torch_threads": th.get_num_threads(),
        "arms": arms,
        "slowdown_without_flushing": ratios,
        "versions": library_versions(),
    }
    text = json.dumps(result, indent=2) + "\n"
    write_file_atomically(args.out, lambda file: file.write(text.encode()))
    for arm, state in arms.items():
        times = ", ".join(f"{ms:.2f}" for ms in state["ms_per_step"])
        print(f"{arm:12s} ms/step per window: {times}; subnormal weights: {state['subnormal_weights']}")
    print("slowdown without flushing per window: " + ", ".join(f"{ratio:.2f}x" for ratio in ratios))
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
