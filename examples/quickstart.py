"""Quickstart: learn LunarLander from noisy demonstrations with ForgERDQN, next to DQN from scratch.

1. records demonstrations from gymnasium's built-in LunarLander heuristic with epsilon-random actions;
2. trains ForgERDQN (imitating phase, then forging with linear forgetting) and SB3's DQN with rl-zoo's
   tuned LunarLander settings, for the same number of environment steps, in two parallel processes;
3. evaluates both with the deterministic policy every ``--eval-freq`` steps and prints the final
   returns next to the demonstrator's;
4. writes ``<out>/quickstart.png`` (learning curves) and ``<out>/quickstart.json`` (every number).

Run it with ``make quickstart`` or ``python examples/quickstart.py``.
"""

import argparse
import json
import multiprocessing as mp
import os
import platform
import time
from typing import Any, Dict, List

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_forger import ForgERDQN, LinearForgetting
from sb3_forger.common.json_utils import library_versions
from sb3_forger.demonstrations import demonstrations_summary, save_demonstrations_npz
from sb3_forger.experts import LunarLanderExpert, lunar_lander_env_id
from sb3_forger.experts.rollouts import collect_episodes

ENV_ID = lunar_lander_env_id()


def forger_agent(env: gym.Env, demos_path: str, seed: int) -> ForgERDQN:
    return ForgERDQN(
        "MlpPolicy",
        env,
        demonstrations=demos_path,
        pretrain_steps=5_000,
        demo_ratio=LinearForgetting(episodes=60),
        learning_rate=6.3e-4,
        batch_size=64,
        buffer_size=50_000,
        learning_starts=0,
        train_freq=4,
        gradient_steps=2,
        target_update_interval=1_000,
        exploration_initial_eps=0.1,
        exploration_final_eps=0.01,
        exploration_decay=0.99,
        policy_kwargs=dict(net_arch=[256, 256]),
        seed=seed,
    )


def dqn_agent(env: gym.Env, seed: int) -> DQN:
    # rl-zoo3's tuned DQN hyperparameters for LunarLander
    return DQN(
        "MlpPolicy",
        env,
        learning_rate=6.3e-4,
        batch_size=128,
        buffer_size=50_000,
        learning_starts=0,
        gamma=0.99,
        target_update_interval=250,
        train_freq=4,
        gradient_steps=-1,
        exploration_fraction=0.12,
        exploration_final_eps=0.1,
        policy_kwargs=dict(net_arch=[256, 256]),
        seed=seed,
    )


class EvalCurve(BaseCallback):
    """Evaluate the deterministic policy every ``eval_freq`` steps on a fixed list of episode seeds."""

    def __init__(self, eval_freq: int, n_episodes: int, seed: int) -> None:
        super().__init__()
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.eval_env = Monitor(gym.make(ENV_ID))
        self.seed = seed
        self.curve: List[Dict[str, float]] = []

    def evaluate(self) -> None:
        self.eval_env.reset(seed=self.seed)
        returns, _ = evaluate_policy(
            self.model, self.eval_env, self.n_episodes, deterministic=True, return_episode_rewards=True
        )
        self.curve.append({"timesteps": self.num_timesteps, "mean": float(np.mean(returns)), "std": float(np.std(returns))})
        print(
            f"  {type(self.model).__name__:<10} {self.num_timesteps:>7} steps: eval return {np.mean(returns):7.1f}", flush=True
        )

    def _on_training_start(self) -> None:
        self.evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.eval_freq == 0:
            self.evaluate()
        return True


def train(job: Dict[str, Any]) -> Dict[str, Any]:
    th.set_num_threads(1)
    env = Monitor(gym.make(ENV_ID))
    env.reset(seed=job["seed"])
    if job["algo"] == "ForgERDQN":
        model = forger_agent(env, job["demos"], job["seed"])
    else:
        model = dqn_agent(env, job["seed"])
    curve = EvalCurve(job["eval_freq"], job["eval_episodes"], seed=10_000 + job["seed"])
    start = time.time()
    model.learn(job["timesteps"], callback=curve)
    model.save(os.path.join(job["out"], job["algo"].lower()))
    return {"algo": job["algo"], "curve": curve.curve, "seconds": time.time() - start}


def plot(results: List[Dict[str, Any]], demo_return: float, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for result, color in zip(results, ["tab:red", "tab:blue"]):
        steps = np.array([point["timesteps"] for point in result["curve"]])
        mean = np.array([point["mean"] for point in result["curve"]])
        std = np.array([point["std"] for point in result["curve"]])
        ax.plot(steps, mean, color=color, label=result["algo"])
        ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.15)
    ax.axhline(demo_return, color="black", linestyle="--", label="demonstrations")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (deterministic)")
    ax.set_title(f"{ENV_ID}: learning from noisy demonstrations")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=40_000, help="environment steps per agent")
    parser.add_argument("--demo-episodes", type=int, default=20)
    parser.add_argument("--epsilon", type=float, default=0.2, help="probability of a random demonstrator action")
    parser.add_argument("--eval-freq", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="quickstart_out")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    start = time.time()

    demos = collect_episodes(
        gym.make(ENV_ID), LunarLanderExpert(epsilon=args.epsilon, seed=args.seed), args.demo_episodes, seed=args.seed
    )
    demos_path = os.path.join(args.out, "demos.npz")
    save_demonstrations_npz(demos, demos_path)
    summary = demonstrations_summary(demos)
    print(
        f"demonstrations: {int(summary['n_episodes'])} episodes, {int(summary['n_transitions'])} transitions, "
        f"return {summary['return_mean']:.1f} +- {summary['return_std']:.1f} (heuristic with epsilon={args.epsilon})"
    )

    jobs = [
        dict(algo=algo, demos=demos_path, seed=args.seed, timesteps=args.timesteps, eval_freq=args.eval_freq,
             eval_episodes=args.eval_episodes, out=args.out)
        for algo in ("ForgERDQN", "DQN")
    ]  # fmt: skip
    print(f"training ForgERDQN and DQN for {args.timesteps} steps each, in parallel ...")
    with mp.get_context("spawn").Pool(2) as pool:
        results = pool.map(train, jobs)

    print(f"\n{'agent':<16}{'final eval return':>20}{'best eval return':>20}{'train minutes':>16}")
    print(f"{'demonstrations':<16}{summary['return_mean']:>20.1f}{'':>20}{'':>16}")
    for result in results:
        final, best = result["curve"][-1]["mean"], max(point["mean"] for point in result["curve"])
        print(f"{result['algo']:<16}{final:>20.1f}{best:>20.1f}{result['seconds'] / 60:>16.1f}")

    plot(results, summary["return_mean"], os.path.join(args.out, "quickstart.png"))
    with open(os.path.join(args.out, "quickstart.json"), "w") as handle:
        record = {"env": ENV_ID, "args": vars(args), "demonstrations": summary, "results": results, "machine": machine()}
        json.dump(record, handle, indent=1)
    print(f"\nwrote {args.out}/quickstart.png and {args.out}/quickstart.json ({(time.time() - start) / 60:.1f} min)")


def machine() -> Dict[str, Any]:
    """What a seeded run's numbers depend on besides the seed: the CPU and the library versions."""
    cpu = platform.processor() or platform.machine()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as handle:
            names = [line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")]
        cpu = names[0] if names else cpu
    return {"cpu": cpu, "platform": platform.platform(), "versions": library_versions()}


if __name__ == "__main__":
    main()
