"""
What one Crafter try costs, pixels against the symbolic observation, measured in the same run.

Three costs, each for ``sb3_forger/CrafterObtainDiamond-v0`` (pixels: the Crafter benchmark's CNN extractor,
:class:`harness.crafter.CrafterExtractor`, with ``net_arch=[128]``) and ``sb3_forger/CrafterSymbolicObtainDiamond-v0``
(the symbolic observation: SB3's ``MultiInputPolicy`` MLP, ``net_arch=[256, 256]``):

- ``env_step_ms``: one ``env.step`` of a fixed random action sequence (the same for both), resets included where an
  episode ends (their share is what ~200-step episodes pay for world generation, with numba when it is installed);
- ``online_step_ms``: one environment step of ``ForgERDQN.learn`` past its warm-up: the env step, the action, the
  replay-buffer write and a quarter of a gradient step (``train_freq=4``), batch 32, half of each batch from
  demonstrations;
- ``imitating_step_ms``: one gradient step of ``ForgERDQN.pretrain`` (the imitating phase) on the demonstrations.

Repetitions of the two observations alternate (pixels first in even repetitions, symbolic first in odd ones), and the
medians and the median of the per-repetition ratios (pixels / symbolic) are reported, so a shared, noisy machine
shifts both sides alike. ``torch.set_num_threads(1)``, as in ``benchmarks/speed.py``.

    python benchmarks/crafter_cost.py                                   # ~5 minutes on 2 cores
    python benchmarks/crafter_cost.py --quick                           # a smoke run
    python benchmarks/crafter_cost.py --out benchmarks/results/crafter_cost.json
"""

import argparse
import dataclasses
import functools
import json
import statistics
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import gymnasium as gym
import numpy as np
import torch as th
from harness.crafter import CrafterExtractor

import sb3_forger  # noqa: F401  (registers the ids)
from sb3_forger import ForgERDQN
from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions
from sb3_forger.demonstrations import Episode
from sb3_forger.experts.crafter import CrafterExpert
from sb3_forger.experts.rollouts import collect_episodes

OBSERVATIONS: Dict[str, str] = {
    "pixels": "sb3_forger/CrafterObtainDiamond-v0",
    "symbolic": "sb3_forger/CrafterSymbolicObtainDiamond-v0",
}
POLICY_KWARGS: Dict[str, Dict[str, Any]] = {
    "pixels": dict(features_extractor_class=CrafterExtractor, net_arch=[128]),
    "symbolic": dict(net_arch=[256, 256]),
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """
    :param reps: Repetitions of each measurement (alternating observations).
    :param env_steps: Environment steps per repetition of ``env_step_ms``.
    :param online_steps: ``learn`` steps per repetition of ``online_step_ms``.
    :param imitating_steps: ``pretrain`` gradient steps per repetition of ``imitating_step_ms``.
    :param demo_episodes: Demonstration episodes of the scripted expert (per observation, same worlds).
    :param demo_max_steps: Their time limit.
    :param episode_steps: Time limit of the env-step and online episodes.
    """

    reps: int = 5
    env_steps: int = 600
    online_steps: int = 400
    imitating_steps: int = 200
    demo_episodes: int = 2
    demo_max_steps: int = 300
    episode_steps: int = 300


QUICK = Settings(reps=2, env_steps=60, online_steps=40, imitating_steps=20, demo_episodes=1, demo_max_steps=40)


def make_env(observation: str, max_steps: int) -> gym.Env:
    return gym.make(OBSERVATIONS[observation], max_episode_steps=max_steps)


def demonstrations(observation: str, settings: Settings) -> List[Episode]:
    """The noise-free expert on the same worlds for both observations (the expert reads the world, not the view)."""
    env = make_env(observation, settings.demo_max_steps)
    expert = CrafterExpert(env, seed=0)
    return collect_episodes(env, expert, settings.demo_episodes, seed=0)


def build_model(observation: str, demos: List[Episode], settings: Settings) -> ForgERDQN:
    return ForgERDQN(
        "MultiInputPolicy",
        make_env(observation, settings.episode_steps),
        demonstrations=demos,
        demo_ratio=0.5,
        pretrain_steps=0,
        learning_starts=64,
        buffer_size=20_000,
        batch_size=32,
        train_freq=4,
        gradient_steps=1,
        target_update_interval=500,
        policy_kwargs=POLICY_KWARGS[observation],
        seed=0,
        device="cpu",
    )


def timed_ms(fn: Callable[[], Any], count: int) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3 / count


def env_steps(env: gym.Env, actions: np.ndarray) -> None:
    env.reset(seed=0)
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()


def measure(settings: Settings) -> Dict[str, Any]:
    """Every cost of both observations, repetitions alternating; see the module docstring."""
    actions = np.random.default_rng(0).integers(0, 17, size=settings.env_steps)
    envs = {name: make_env(name, settings.episode_steps) for name in OBSERVATIONS}
    models = {name: build_model(name, demonstrations(name, settings), settings) for name in OBSERVATIONS}
    for model in models.values():  # past the warm-up, so every timed learn() step stores and trains
        model.learn(model.learning_starts + 4)
    costs: Dict[str, Dict[str, List[float]]] = {
        name: {"env_step_ms": [], "online_step_ms": [], "imitating_step_ms": []} for name in OBSERVATIONS
    }
    for rep in range(settings.reps):
        order = list(OBSERVATIONS) if rep % 2 == 0 else list(reversed(OBSERVATIONS))
        for name in order:
            model, env = models[name], envs[name]
            online = functools.partial(model.learn, settings.online_steps, reset_num_timesteps=False)
            costs[name]["env_step_ms"].append(timed_ms(functools.partial(env_steps, env, actions), settings.env_steps))
            costs[name]["online_step_ms"].append(timed_ms(online, settings.online_steps))
            costs[name]["imitating_step_ms"].append(
                timed_ms(functools.partial(model.pretrain, settings.imitating_steps), settings.imitating_steps)
            )
    report: Dict[str, Any] = {
        name: {key: statistics.median(values) for key, values in measured.items()} for name, measured in costs.items()
    }
    report["pixels_over_symbolic"] = {
        key: statistics.median(p / s for p, s in zip(costs["pixels"][key], costs["symbolic"][key])) for key in costs["pixels"]
    }
    report["repetitions"] = costs
    return report


def main(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a smoke run (tiny counts)")
    parser.add_argument("--out", default=None, help="JSON file to write the measurement to")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    settings = QUICK if args.quick else Settings()
    report = measure(settings)
    report["settings"] = dataclasses.asdict(settings)
    report["torch_threads"] = th.get_num_threads()
    report["numba"] = _numba_loaded()
    report["versions"] = library_versions()
    for key, ratio in report["pixels_over_symbolic"].items():
        print(f"{key:18s} pixels {report['pixels'][key]:8.2f}  symbolic {report['symbolic'][key]:8.2f}  ratio {ratio:5.1f}x")
    if args.out:
        write_file_atomically(args.out, lambda file: file.write((json.dumps(report, indent=2) + "\n").encode()))
    return report


def _numba_loaded() -> bool:
    return sys.modules.get("numba") is not None


if __name__ == "__main__":
    main()
