"""Speed and memory benchmark of sb3_forger, measured against Stable-Baselines3 and cpprb in the same run.

Usage::

    python benchmarks/speed.py [--quick] [--qrdqn] [--out benchmarks/results/speed.json]

Three things are measured (and, with ``--qrdqn``, the QR-DQN gradient step); every comparison is made against a
baseline timed in the same process, with baseline and candidate repetitions interleaved (the order alternates
between repetitions) and medians reported, so that a noisy, shared machine shifts both sides alike.
``torch.set_num_threads(1)`` is called first: the networks are tiny and two contending intra-op threads are much
slower than one on a small machine (the thread count is written to the JSON).

1. ``gradient_step``: milliseconds per gradient step of ``ForgERDQN.train(gradient_steps=K, batch_size=32)``
   versus SB3's ``DQN.train`` on the same network (``net_arch=[256, 256]``), LunarLander-v2 observations.
   Both replay buffers receive the same transitions, collected by stepping LunarLander-v2 with random
   actions; ForgER also holds demonstrations of the scripted LunarLander expert (``epsilon=0.1``) and samples
   half of each batch from them (``demo_ratio=0.5``), with n-step (10) returns, the large-margin loss and L2.
   ``ratio`` is the median over repetitions of ForgER's time divided by DQN's time in the same repetition
   (target: at most 1.25). ForgERDQN asks Adam for its fused implementation by default (SB3's DQN gets PyTorch's
   per-parameter loop), so a third model, SB3's DQN with ``optimizer_kwargs=dict(fused=True)``, is timed in the
   same repetitions too: ``ratio_same_optimizer`` is the cost of the rest of ForgER's step. ``profile_ms``
   splits one step of each into phases (sampling, loss forward, backward + optimizer step, priority update) by
   timing the same calls ``train`` makes one by one; ``cprofile`` lists where ForgER's step spends its time
   function by function (cProfile inflates Python overhead, so read it for proportions, not absolute numbers).

   ``qrdqn_gradient_step`` (only with ``--qrdqn``, off by default so the default run keeps its length):
   milliseconds per gradient step of ``ForgERQRDQN.train`` versus sb3-contrib's ``QRDQN.train``, timed the same
   way (interleaved repetitions, same batch size 32, same LunarLander-v2 transitions added to both buffers one
   ``add`` at a time, same demonstrations for ForgER, same starting weights) on the network of the RL Zoo's QR-DQN
   LunarLander setting, ``net_arch=[256, 256], n_quantiles=170``. ``ratio`` is ForgERQRDQN's time divided by
   QRDQN's in the same repetition (median; no target). Both use QR-DQN's optimizer, PyTorch's default Adam with
   ``eps=0.01 / batch_size`` (ForgERQRDQN does not switch to fused Adam), so no same-optimizer row is needed.
   Both steps are dominated by the quantile Huber loss over all 170 x 170 quantile pairs of each row, which
   ForgER evaluates twice (1-step and n-step targets), so each repetition runs ``qrdqn_steps_per_rep`` (50)
   steps rather than ``grad_steps_per_rep`` (200); the repetition count and warm-up are those of section 1.

2. ``prioritized_buffer``: throughput of one "op" = sample a batch and update the priorities of exactly that
   batch, for batch sizes 32 and 256, priority exponent alpha = 0.4, at a capacity of one million
   transitions of 8-dim float32 observations. Ours is timed at three levels:

   * ``sum_tree``: ``SumTree.find`` on stratified values + ``SumTree.update`` with ``(|td| + eps) ** alpha``;
   * ``store``: ``PrioritizedTransitionStore.sample_indices`` + ``update_priorities``;
   * ``forger_buffer``: ``ForgERReplayBuffer.sample`` (1-step and 10-step targets, importance weights,
     torch tensors) + ``update_priorities``, agent data only (no demonstrations, like a single cpprb buffer);

   and cpprb's ``PrioritizedReplayBuffer.sample(batch)`` + ``update_priorities(indexes, priorities)`` on a
   buffer of the same layout (obs stored once via ``next_of="obs"``, plus action, reward and done), filled
   to the same size with the same priorities. cpprb's ``sample`` also gathers the stored fields and computes
   importance weights, which ``sum_tree`` and ``store`` do not, so those two do strictly less work per op
   than cpprb. ``*_vs_cpprb`` is ours ops/s divided by cpprb's ops/s in the same repetition (median): above
   1 ours is faster (target for ``sum_tree``: at least 1). The store is filled through its vectorised
   ``add_episodes`` (one numpy slice assignment per array and episode, 1000-step episodes), not one ``add``
   per transition, and every structure then gets the same random priorities through batched updates.

3. ``bytes_per_transition``: memory of the stored arrays for 64x64x3 uint8 observations (12288 bytes each).
   A ``PrioritizedTransitionStore`` and SB3 ``ReplayBuffer`` (``optimize_memory_usage`` False and True) of
   the same capacity are filled with the same stream of 1000-step episodes, past their capacity so the ring
   has wrapped; the figure is the sum of ``nbytes`` of every numpy array the buffer holds (observations,
   final-observation table, actions, rewards, flags, tree levels, ...; each memory block once; observation
   spaces are not counted) divided by the number of transitions it can sample from, and
   ``ratio_to_observation`` divides that by 12288 (target for ours: at most 1.1). SB3's
   ``optimize_memory_usage=True`` needs ``handle_timeout_termination=False`` and loses the final observation
   of every episode; it is listed for size only.

``--quick`` runs everything with fewer repetitions and smaller fills (well under a minute) for tests; its
numbers are too noisy to quote.
"""

import argparse
import cProfile
import dataclasses
import datetime
import gc
import json
import os
import platform
import pstats
import shlex
import statistics
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Set, Tuple

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import QRDQN
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from torch.nn import functional as F

from sb3_forger import ForgERDQN, ForgERQRDQN
from sb3_forger.demonstrations import Episode
from sb3_forger.experts import LunarLanderExpert, lunar_lander_env_id
from sb3_forger.experts.rollouts import collect_episodes
from sb3_forger.forger import ForgERReplayBuffer, PrioritizedTransitionStore, SumTree
from sb3_forger.forger.transition_store import as_obs_dict

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "speed.json"
BATCH_SIZE = 32
NET_ARCH = [256, 256]
N_QUANTILES = 170  # the RL Zoo's QR-DQN LunarLander-v2 setting: policy_kwargs=dict(net_arch=[256, 256], n_quantiles=170)
ALPHA = 0.4
BETA = 0.6
PRIORITY_EPS = 1e-4
DEMO_RATIO = 0.5
N_STEP = 10
IMAGE_SHAPE = (64, 64, 3)
GRADIENT_STEP_TARGET = 1.25
SUM_TREE_TARGET = 1.0
BYTES_TARGET = 1.1
FORGER_PHASES = ("sample", "loss_forward", "backward_step", "priority_update")
DQN_PHASES = ("sample", "loss_forward", "backward_step")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes and repetition counts of one run."""

    agent_transitions: int  # random-action LunarLander transitions put in both replay buffers
    demo_transitions: int  # at least this many expert transitions for ForgER
    train_buffer_size: int
    grad_reps: int
    grad_steps_per_rep: int
    grad_warmup_steps: int
    qrdqn_steps_per_rep: int  # --qrdqn only: a QR-DQN step (170 quantiles) costs about ten DQN steps
    profile_reps: int
    profile_steps_per_rep: int
    cprofile_steps: int
    per_capacity: int
    per_batch_sizes: Tuple[int, ...]
    per_reps: int
    per_ops_per_rep: Tuple[int, ...]  # one entry per batch size
    per_warmup_ops: int
    image_capacity: int
    image_episode_length: int
    image_transitions_added: int


FULL = Settings(
    agent_transitions=50_000,
    demo_transitions=3_000,
    train_buffer_size=100_000,
    grad_reps=21,
    grad_steps_per_rep=200,
    grad_warmup_steps=100,
    qrdqn_steps_per_rep=50,
    profile_reps=5,
    profile_steps_per_rep=200,
    cprofile_steps=300,
    per_capacity=1_000_000,
    per_batch_sizes=(32, 256),
    per_reps=15,
    per_ops_per_rep=(300, 100),
    per_warmup_ops=50,
    image_capacity=20_000,
    image_episode_length=1_000,
    image_transitions_added=30_000,
)

QUICK = Settings(
    agent_transitions=4_000,
    demo_transitions=800,
    train_buffer_size=10_000,
    grad_reps=3,
    grad_steps_per_rep=20,
    grad_warmup_steps=5,
    qrdqn_steps_per_rep=5,
    profile_reps=2,
    profile_steps_per_rep=10,
    cprofile_steps=10,
    per_capacity=100_000,
    per_batch_sizes=(32, 256),
    per_reps=3,
    per_ops_per_rep=(30, 10),
    per_warmup_ops=5,
    image_capacity=4_000,
    image_episode_length=1_000,
    image_transitions_added=6_000,
)


# ---------------------------------------------------------------------------------------------------- helpers


def timed(fn: Callable[[], Any]) -> float:
    """Wall-clock seconds of one call, with the garbage collector paused so it cannot land on one side only."""
    gc.collect()
    gc.disable()
    try:
        start = time.perf_counter()
        fn()
        return time.perf_counter() - start
    finally:
        gc.enable()


def interleaved(candidates: Dict[str, Callable[[], Any]], reps: int) -> Dict[str, List[float]]:
    """
    Time every candidate once per repetition, rotating the order between repetitions.

    :return: Name -> seconds of each repetition.
    """
    names = list(candidates)
    seconds: Dict[str, List[float]] = {name: [] for name in names}
    for rep in range(reps):
        shift = rep % len(names)
        for name in names[shift:] + names[:shift]:
            seconds[name].append(timed(candidates[name]))
    return seconds


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


def paired_median_ratio(numerators: Sequence[float], denominators: Sequence[float]) -> float:
    """Median over repetitions of ``numerator / denominator`` of the same repetition."""
    return median([a / b for a, b in zip(numerators, denominators)])


def version_of(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine_info(quick: bool) -> Dict[str, Any]:
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": shlex.join([sys.executable, *sys.argv]),
        "cwd": os.getcwd(),
        "quick": quick,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "versions": {
            "torch": th.__version__,
            "numpy": np.__version__,
            "stable_baselines3": version_of("stable-baselines3"),
            "sb3_contrib": version_of("sb3-contrib"),
            "cpprb": version_of("cpprb"),
            "gymnasium": gym.__version__,
            "sb3_forger": version_of("sb3-forger"),
        },
        "torch_threads": th.get_num_threads(),
        "torch_threads_note": (
            "torch.set_num_threads(1) is called at start: the networks are tiny and two contending intra-op "
            "threads are much slower than one on a small, shared machine"
        ),
    }


# ---------------------------------------------------------------------------------------------------- 1. gradient step


def collect_random_transitions(env_id: str, count: int, seed: int) -> Dict[str, np.ndarray]:
    """Step ``env_id`` with uniformly random actions; ``next_obs`` holds the real final observation at episode ends."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs_dim = int(np.prod(env.observation_space.shape or ()))
    data: Dict[str, np.ndarray] = {
        "obs": np.zeros((count, obs_dim), dtype=np.float32),
        "next_obs": np.zeros((count, obs_dim), dtype=np.float32),
        "actions": np.zeros(count, dtype=np.int64),
        "rewards": np.zeros(count, dtype=np.float32),
        "dones": np.zeros(count, dtype=bool),
        "truncated": np.zeros(count, dtype=bool),
    }
    obs, _ = env.reset(seed=seed)
    for step in range(count):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        data["obs"][step], data["next_obs"][step] = obs, next_obs
        data["actions"][step], data["rewards"][step] = action, reward
        data["dones"][step] = terminated or truncated
        data["truncated"][step] = truncated and not terminated
        obs = env.reset()[0] if terminated or truncated else next_obs
    env.close()
    return data


def collect_demonstrations(env_id: str, min_transitions: int, seed: int) -> List[Episode]:
    """Episodes of the scripted expert (10% random actions) until at least ``min_transitions`` are recorded."""
    env = gym.make(env_id)
    expert = LunarLanderExpert(env, epsilon=0.1, seed=seed)
    episodes: List[Episode] = []
    while sum(len(episode) for episode in episodes) < min_transitions:
        episodes += collect_episodes(env, expert, 1, seed=seed + len(episodes))
    env.close()
    return episodes


def fill_replay_buffer(buffer: ReplayBuffer, data: Dict[str, np.ndarray]) -> None:
    """Feed the transitions one ``add`` at a time, as ``collect_rollouts`` does (one env)."""
    for step in range(data["obs"].shape[0]):
        buffer.add(
            data["obs"][step : step + 1],
            data["next_obs"][step : step + 1],
            data["actions"][step : step + 1],
            data["rewards"][step : step + 1],
            data["dones"][step : step + 1],
            [{"TimeLimit.truncated": bool(data["truncated"][step])}],
        )


def profile_forger_step(model: ForgERDQN, steps: int) -> Dict[str, float]:
    """Seconds per phase over ``steps`` gradient steps, making the calls of ``ForgERDQN._gradient_step`` one by one."""
    buffer, policy = model.replay_buffer, model.policy
    demo_ratio, beta = model.current_demo_ratio(), model.current_beta()
    totals = dict.fromkeys(FORGER_PHASES, 0.0)
    policy.set_training_mode(True)
    for _ in range(steps):
        start = time.perf_counter()
        if policy.noisy:
            policy.reset_noise()
        batch = buffer.sample(BATCH_SIZE, env=model._vec_normalize_env, demo_ratio=demo_ratio, beta=beta)
        sampled = time.perf_counter()
        loss, _, td_errors = model.compute_loss(batch, include_l2=False)
        forward = time.perf_counter()
        policy.optimizer.zero_grad()
        model.backward(loss)
        th.nn.utils.clip_grad_norm_(model._q_net_parameters(), model.max_grad_norm)
        policy.optimizer.step()
        stepped = time.perf_counter()
        buffer.update_priorities(batch, td_errors.cpu().numpy())
        updated = time.perf_counter()
        totals["sample"] += sampled - start
        totals["loss_forward"] += forward - sampled
        totals["backward_step"] += stepped - forward
        totals["priority_update"] += updated - stepped
    return totals


def profile_dqn_step(model: DQN, steps: int) -> Dict[str, float]:
    """Seconds per phase over ``steps`` gradient steps, making the calls of SB3's ``DQN.train`` one by one."""
    policy = model.policy
    totals = dict.fromkeys(DQN_PHASES, 0.0)
    policy.set_training_mode(True)
    for _ in range(steps):
        start = time.perf_counter()
        data = model.replay_buffer.sample(BATCH_SIZE, env=model._vec_normalize_env)  # type: ignore[union-attr]
        sampled = time.perf_counter()
        with th.no_grad():
            next_q = model.q_net_target(data.next_observations).max(dim=1).values.reshape(-1, 1)
            target = data.rewards + (1 - data.dones) * model.gamma * next_q
        current = th.gather(model.q_net(data.observations), dim=1, index=data.actions.long())
        loss = F.smooth_l1_loss(current, target)
        loss.item()
        forward = time.perf_counter()
        policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
        policy.optimizer.step()
        stepped = time.perf_counter()
        totals["sample"] += sampled - start
        totals["loss_forward"] += forward - sampled
        totals["backward_step"] += stepped - forward
    return totals


def _short_location(key: Tuple[str, int, str]) -> str:
    filename, line, function = key
    for marker in ("site-packages/", "/sb3_forger/"):
        if marker in filename:
            filename = ("sb3_forger/" if marker == "/sb3_forger/" else "") + filename.split(marker, 1)[1]
            break
    return f"{filename}:{line}({function})" if line else function


def cprofile_forger(model: ForgERDQN, steps: int, top: int = 15) -> Dict[str, Any]:
    """cProfile of ``model.train(steps)``: top functions by own time, and sb3_forger functions by cumulative time."""
    profiler = cProfile.Profile()
    profiler.runcall(model.train, gradient_steps=steps, batch_size=BATCH_SIZE)
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    rows = [
        {
            "function": _short_location(key),
            "calls_per_step": calls / steps,
            "own_us_per_step": 1e6 * own / steps,
            "cumulative_us_per_step": 1e6 * cumulative / steps,
        }
        for key, (_, calls, own, cumulative, _) in stats.items()
    ]
    total = sum(row["own_us_per_step"] for row in rows)
    by_own = sorted(rows, key=lambda row: -row["own_us_per_step"])[:top]
    ours = [row for row in rows if row["function"].startswith("sb3_forger/")]
    return {
        "steps": steps,
        "profiled_us_per_step": total,
        "top_own_time": by_own,
        "sb3_forger_cumulative": sorted(ours, key=lambda row: -row["cumulative_us_per_step"])[:top],
    }


GradientInputs = Tuple[str, Dict[str, np.ndarray], List[Episode]]


def gradient_step_inputs(settings: Settings, seed: int = 0) -> GradientInputs:
    """The env id, the random-action transitions for every replay buffer and ForgER's demonstrations."""
    env_id = lunar_lander_env_id()
    data = collect_random_transitions(env_id, settings.agent_transitions, seed)
    demos = collect_demonstrations(env_id, settings.demo_transitions, seed)
    return env_id, data, demos


def forger_setup(forger: Any) -> Dict[str, Any]:
    """
    The ForgER settings a gradient-step measurement records (both learners are built with the same ones).

    :param forger: The ForgER model being timed.
    :return: Its demo ratio, n-step length, margin, L2 weight and prioritization exponents.
    """
    return {
        "demo_ratio": DEMO_RATIO,
        "n_step": N_STEP,
        "margin": forger.margin,
        "l2_coef": forger.l2_coef,
        "alpha": forger.prioritized_alpha,
        "beta": forger.current_beta(),
    }


def gradient_step_setup(settings: Settings, env_id: str, demos: List[Episode]) -> Dict[str, Any]:
    """The part of a gradient-step section's ``setup`` that both sections share."""
    return {
        "env_id": env_id,
        "agent_transitions": settings.agent_transitions,
        "agent_data": "uniformly random actions on the environment",
        "demo_transitions": int(sum(len(episode) for episode in demos)),
        "demo_episodes": len(demos),
        "demo_data": "LunarLanderExpert(epsilon=0.1) episodes",
        "buffer_size": settings.train_buffer_size,
        "batch_size": BATCH_SIZE,
        "net_arch": NET_ARCH,
    }


def optimizer_info(model: Any) -> Dict[str, Any]:
    return {"class": type(model.policy.optimizer).__name__, "fused": bool(model.policy.optimizer.defaults.get("fused"))}


def bench_gradient_step(settings: Settings, seed: int = 0, inputs: Optional[GradientInputs] = None) -> Dict[str, Any]:
    env_id, data, demos = inputs or gradient_step_inputs(settings, seed)
    common: Dict[str, Any] = dict(
        learning_rate=1e-4,
        buffer_size=settings.train_buffer_size,
        learning_starts=0,
        batch_size=BATCH_SIZE,
        gamma=0.99,
        max_grad_norm=10,
        policy_kwargs=dict(net_arch=NET_ARCH),
        seed=seed,
        device="cpu",
    )
    dqn = DQN("MlpPolicy", gym.make(env_id), **common)
    # SB3's DQN given the optimizer implementation ForgERDQN uses by default (fused Adam), to separate that choice
    # from the rest of the step
    fused_kwargs = dict(common, policy_kwargs=dict(net_arch=NET_ARCH, optimizer_kwargs=dict(fused=True)))
    dqn_fused = DQN("MlpPolicy", gym.make(env_id), **fused_kwargs)
    forger = ForgERDQN("MlpPolicy", gym.make(env_id), demonstrations=demos, demo_ratio=DEMO_RATIO, n_step=N_STEP, **common)
    # identical starting weights, so the nets see similar value scales (timing does not depend on them)
    for model in (forger, dqn_fused):
        model.q_net.load_state_dict(dqn.q_net.state_dict())
        model.q_net_target.load_state_dict(dqn.q_net_target.state_dict())
    for model in (dqn, dqn_fused, forger):
        fill_replay_buffer(model.replay_buffer, data)  # type: ignore[arg-type]
        model.set_logger(Logger(None, []))
        model.train(gradient_steps=settings.grad_warmup_steps, batch_size=BATCH_SIZE)

    steps = settings.grad_steps_per_rep
    seconds = interleaved(
        {
            "sb3_dqn": lambda: dqn.train(gradient_steps=steps, batch_size=BATCH_SIZE),
            "forger": lambda: forger.train(gradient_steps=steps, batch_size=BATCH_SIZE),
            "sb3_dqn_fused_adam": lambda: dqn_fused.train(gradient_steps=steps, batch_size=BATCH_SIZE),
        },
        settings.grad_reps,
    )
    ms = {name: [1e3 * value / steps for value in values] for name, values in seconds.items()}
    ratio = paired_median_ratio(ms["forger"], ms["sb3_dqn"])
    ratio_same_optimizer = paired_median_ratio(ms["forger"], ms["sb3_dqn_fused_adam"])
    profiles: Dict[str, List[Dict[str, float]]] = {"forger": [], "sb3_dqn": []}
    for rep in range(settings.profile_reps):  # the two profiles alternate as well
        for name in ("forger", "sb3_dqn") if rep % 2 == 0 else ("sb3_dqn", "forger"):
            if name == "forger":
                profiles[name].append(profile_forger_step(forger, settings.profile_steps_per_rep))
            else:
                profiles[name].append(profile_dqn_step(dqn, settings.profile_steps_per_rep))
    profile_ms: Dict[str, Dict[str, float]] = {}
    for name, runs in profiles.items():
        phases = {key: 1e3 * median([run[key] for run in runs]) / settings.profile_steps_per_rep for key in runs[0]}
        phases["sum_of_phases"] = sum(phases.values())
        phases["train_minus_phases"] = median(ms[name]) - phases["sum_of_phases"]
        profile_ms[name] = phases
    return {
        "setup": {
            **gradient_step_setup(settings, env_id, demos),
            "forger": forger_setup(forger),
            "reps": settings.grad_reps,
            "steps_per_rep": steps,
            "warmup_steps": settings.grad_warmup_steps,
            "timed_call": "model.train(gradient_steps=steps_per_rep, batch_size=32), reps interleaved",
        },
        "sb3_dqn_ms_per_step": median(ms["sb3_dqn"]),
        "forger_ms_per_step": median(ms["forger"]),
        "ratio": ratio,
        "ratio_definition": "median over reps of forger ms / sb3_dqn ms in the same rep",
        "optimizers": {
            name: optimizer_info(model)
            for name, model in (("forger", forger), ("sb3_dqn", dqn), ("sb3_dqn_fused_adam", dqn_fused))
        },
        "sb3_dqn_fused_adam_ms_per_step": median(ms["sb3_dqn_fused_adam"]),
        "ratio_same_optimizer": ratio_same_optimizer,
        "ratio_same_optimizer_definition": (
            "the same ratio against SB3's DQN given optimizer_kwargs=dict(fused=True), the Adam implementation "
            "ForgERDQN uses by default: what the rest of ForgER's step costs"
        ),
        "target": GRADIENT_STEP_TARGET,
        "target_met": bool(ratio <= GRADIENT_STEP_TARGET),
        "ms_per_step_reps": ms,
        "profile_ms": profile_ms,
        "profile_note": (
            "phases timed call by call (median over profile reps); train_minus_phases is what train() adds "
            "(logging of the loss terms, buffer statistics) plus noise, and can be negative"
        ),
        "cprofile": cprofile_forger(forger, settings.cprofile_steps),
    }


def bench_qrdqn_gradient_step(settings: Settings, seed: int = 0, inputs: Optional[GradientInputs] = None) -> Dict[str, Any]:
    """
    ``ForgERQRDQN.train`` against sb3-contrib's ``QRDQN.train``, per gradient step, timed as ``bench_gradient_step``.

    QRDQN's step: sample 32 transitions uniformly from one buffer, one target-net pass on ``s'`` for the 1-step
    quantile target (greedy action from the target net's means), the quantile Huber loss, backward, clip, Adam.
    ForgERQRDQN's step does in addition: prioritized (sum tree) sampling from two buffers, the agent's and the
    demonstrations' (half of the batch each, ``demo_ratio=0.5``), with importance weights; the n-step (10)
    return and bootstrap observation of every sampled transition; online and target passes on both ``s'`` and
    ``s+n`` (double Q: the online net's means pick the action) for the 1-step and n-step quantile targets, so two
    quantile Huber losses; the large-margin loss on the quantile means of the demonstration rows; the L2 term's
    gradient; and the priority update of the sampled transitions from their 1-step TD errors.
    """
    env_id, data, demos = inputs or gradient_step_inputs(settings, seed)
    common: Dict[str, Any] = dict(
        learning_rate=1e-4,
        buffer_size=settings.train_buffer_size,
        learning_starts=0,
        batch_size=BATCH_SIZE,
        gamma=0.99,
        max_grad_norm=10,
        policy_kwargs=dict(net_arch=NET_ARCH, n_quantiles=N_QUANTILES),
        seed=seed,
        device="cpu",
    )
    qrdqn = QRDQN("MlpPolicy", gym.make(env_id), **common)
    forger = ForgERQRDQN("MlpPolicy", gym.make(env_id), demonstrations=demos, demo_ratio=DEMO_RATIO, n_step=N_STEP, **common)
    # identical starting weights, as in bench_gradient_step (timing does not depend on them)
    forger.quantile_net.load_state_dict(qrdqn.quantile_net.state_dict())
    forger.quantile_net_target.load_state_dict(qrdqn.quantile_net_target.state_dict())
    for model in (qrdqn, forger):
        fill_replay_buffer(model.replay_buffer, data)  # type: ignore[arg-type]
        model.set_logger(Logger(None, []))
        model.train(gradient_steps=settings.grad_warmup_steps, batch_size=BATCH_SIZE)

    steps = settings.qrdqn_steps_per_rep
    seconds = interleaved(
        {
            "sb3_qrdqn": lambda: qrdqn.train(gradient_steps=steps, batch_size=BATCH_SIZE),
            "forger_qrdqn": lambda: forger.train(gradient_steps=steps, batch_size=BATCH_SIZE),
        },
        settings.grad_reps,
    )
    ms = {name: [1e3 * value / steps for value in values] for name, values in seconds.items()}
    return {
        "setup": {
            **gradient_step_setup(settings, env_id, demos),
            "n_quantiles": N_QUANTILES,
            "network_source": "RL Zoo 2.2.1 hyperparams/qrdqn.yml, LunarLander-v2: net_arch=[256, 256], n_quantiles=170",
            "forger": forger_setup(forger),
            "reps": settings.grad_reps,
            "steps_per_rep": steps,
            "warmup_steps": settings.grad_warmup_steps,
            "timed_call": "model.train(gradient_steps=steps_per_rep, batch_size=32), reps interleaved",
        },
        "sb3_qrdqn_ms_per_step": median(ms["sb3_qrdqn"]),
        "forger_qrdqn_ms_per_step": median(ms["forger_qrdqn"]),
        "ratio": paired_median_ratio(ms["forger_qrdqn"], ms["sb3_qrdqn"]),
        "ratio_definition": "median over reps of forger_qrdqn ms / sb3_qrdqn ms in the same rep",
        "forger_extra_work": (
            "prioritized sampling from two buffers (agent + demonstrations, demo_ratio 0.5) with importance weights, "
            "n-step (10) returns and a second (n-step) quantile Huber loss with online + target passes on s' and s+n, "
            "the large-margin loss on the quantile means, the L2 gradient, and the priority update"
        ),
        "optimizers": {
            name: {**optimizer_info(model), "eps": float(model.policy.optimizer.defaults["eps"])}
            for name, model in (("forger_qrdqn", forger), ("sb3_qrdqn", qrdqn))
        },
        "ms_per_step_reps": ms,
    }


# ---------------------------------------------------------------------------------------------------- 2. prioritized buffer


def fill_forger_buffer(capacity: int, priorities: np.ndarray, rng: np.random.Generator) -> ForgERReplayBuffer:
    """
    A ForgERReplayBuffer whose agent store holds ``capacity`` transitions of 8-dim float32 observations.

    The store is written through ``add_episodes`` (1000-step episodes, each one numpy slice assignment per
    array), then ``priorities`` are set with batched tree updates; this takes seconds instead of the minutes
    of one ``add`` per transition.
    """
    space = spaces.Box(-np.inf, np.inf, (8,), np.float32)
    buffer = ForgERReplayBuffer(
        capacity, space, spaces.Discrete(4), device="cpu", n_step=N_STEP, alpha=ALPHA, eps_agent=PRIORITY_EPS, seed=0
    )
    store = buffer.agent
    episode_length = 1000
    for start in range(0, capacity, episode_length):
        length = min(episode_length, capacity - start)
        store.add_episodes(
            [
                Episode(
                    obs=rng.standard_normal((length + 1, 8), dtype=np.float32),
                    acts=rng.integers(0, 4, length),
                    rews=rng.standard_normal(length, dtype=np.float32),
                    terminated=False,
                )
            ],
            margin_weight=0.0,
        )
    assert store.num_transitions() == capacity
    set_tree_priorities(store.tree, priorities**ALPHA)
    store.max_priority = float(priorities.max())
    buffer.pos, buffer.full = store.pos, store.full
    return buffer


def set_tree_priorities(tree: SumTree, values: np.ndarray, chunk: int = 100_000) -> None:
    for start in range(0, values.shape[0], chunk):
        stop = min(start + chunk, values.shape[0])
        tree.update(np.arange(start, stop), values[start:stop])


def fill_cpprb(capacity: int, priorities: np.ndarray, rng: np.random.Generator, chunk: int = 100_000) -> Any:
    from cpprb import PrioritizedReplayBuffer

    buffer = PrioritizedReplayBuffer(
        capacity,
        {
            "obs": {"shape": 8, "dtype": np.float32},
            "act": {"shape": 1, "dtype": np.int64},
            "rew": {"dtype": np.float32},
            "done": {"dtype": np.float32},
        },
        alpha=ALPHA,
        eps=PRIORITY_EPS,
        next_of="obs",
    )
    for start in range(0, capacity, chunk):
        size = min(chunk, capacity - start)
        obs = rng.standard_normal((size + 1, 8), dtype=np.float32)
        buffer.add(
            obs=obs[:-1],
            next_obs=obs[1:],
            act=rng.integers(0, 4, (size, 1)),
            rew=rng.standard_normal(size, dtype=np.float32),
            done=np.zeros(size, dtype=np.float32),
        )
    assert buffer.get_stored_size() == capacity
    for start in range(0, capacity, chunk):
        stop = min(start + chunk, capacity)
        # cpprb stores (p + eps) ** alpha: subtract eps so its leaves equal ours
        buffer.update_priorities(np.arange(start, stop), priorities[start:stop] - PRIORITY_EPS)
    return buffer


def per_candidates(
    batch_size: int,
    td_pool: np.ndarray,
    rng: np.random.Generator,
    tree: SumTree,
    store: PrioritizedTransitionStore,
    buffer: ForgERReplayBuffer,
    cpprb_buffer: Any,
) -> Dict[str, Callable[..., None]]:
    """
    One function per structure running ``count`` ops (default: one per row of ``td_pool``), each op sampling
    ``batch_size`` items and writing priorities from that row of TD errors.
    """
    offsets = np.arange(batch_size)
    ops = td_pool.shape[0]

    def sum_tree_ops(count: int = ops) -> None:
        for row in td_pool[:count]:
            values = (offsets + rng.random(batch_size)) / batch_size * tree.total
            indices = tree.find(values)
            tree.update(indices, (np.abs(row) + PRIORITY_EPS) ** ALPHA)

    def store_ops(count: int = ops) -> None:
        for row in td_pool[:count]:
            indices = store.sample_indices((offsets + rng.random(batch_size)) / batch_size)
            store.update_priorities(indices, row)

    def forger_buffer_ops(count: int = ops) -> None:
        for row in td_pool[:count]:
            batch = buffer.sample(batch_size, beta=BETA)
            buffer.update_priorities(batch, row)

    def cpprb_ops(count: int = ops) -> None:
        for row in td_pool[:count]:
            batch = cpprb_buffer.sample(batch_size, beta=BETA)
            cpprb_buffer.update_priorities(batch["indexes"], np.abs(row))

    return {"sum_tree": sum_tree_ops, "store": store_ops, "forger_buffer": forger_buffer_ops, "cpprb": cpprb_ops}


def bench_prioritized_buffer(settings: Settings, seed: int = 0) -> Dict[str, Any]:
    rng = np.random.default_rng(seed)
    capacity = settings.per_capacity
    # initial raw priorities |td| + eps, the same in every structure
    priorities = np.abs(rng.standard_normal(capacity)) + PRIORITY_EPS
    tree = SumTree(capacity)
    set_tree_priorities(tree, priorities**ALPHA)
    buffer = fill_forger_buffer(capacity, priorities, rng)
    store = buffer.agent
    cpprb_buffer = fill_cpprb(capacity, priorities, rng)

    results: Dict[str, Any] = {
        "setup": {
            "capacity": capacity,
            "obs": "8-dim float32, stored once (cpprb: next_of='obs')",
            "alpha": ALPHA,
            "beta": BETA,
            "priority_eps": PRIORITY_EPS,
            "reps": settings.per_reps,
            "ops_per_rep": dict(zip(map(str, settings.per_batch_sizes), settings.per_ops_per_rep)),
            "warmup_ops": settings.per_warmup_ops,
            "op": "sample one batch + update the priorities of exactly that batch (new |td| ~ |N(0, 1)|)",
            "fill": "store via add_episodes (1000-step episodes) + batched SumTree.update; cpprb via batched add",
        }
    }
    for batch_size, ops in zip(settings.per_batch_sizes, settings.per_ops_per_rep):
        candidates = per_candidates(batch_size, rng.standard_normal((ops, batch_size)), rng, tree, store, buffer, cpprb_buffer)
        for candidate in candidates.values():
            candidate(settings.per_warmup_ops)
        seconds = interleaved(candidates, settings.per_reps)
        ops_per_s = {name: [ops / value for value in values] for name, values in seconds.items()}
        entry: Dict[str, Any] = {f"{name}_ops_per_s": median(values) for name, values in ops_per_s.items()}
        entry.update({f"{name}_us_per_op": 1e6 / median(values) for name, values in ops_per_s.items()})
        for name in ("sum_tree", "store", "forger_buffer"):
            entry[f"{name}_vs_cpprb"] = paired_median_ratio(ops_per_s[name], ops_per_s["cpprb"])
        entry["target"] = SUM_TREE_TARGET
        entry["target_met"] = bool(entry["sum_tree_vs_cpprb"] >= SUM_TREE_TARGET)
        entry["ops_per_s_reps"] = ops_per_s
        results[f"batch_{batch_size}"] = entry
    results["ratio_definition"] = "median over reps of ours ops/s / cpprb ops/s in the same rep (> 1: ours faster)"
    return results


# ---------------------------------------------------------------------------------------------------- 3. bytes


def held_array_bytes(obj: Any) -> Dict[str, int]:
    """
    Bytes of every numpy array reachable from ``obj`` through attributes, dicts, lists and tuples.

    Only objects of sb3_forger and stable_baselines3 classes are entered (gymnasium spaces, devices and
    random generators are not storage); each memory block is counted once, views by their base array.

    :return: Attribute path -> nbytes.
    """
    found: Dict[str, int] = {}
    seen_objects: Set[int] = set()
    seen_blocks: Set[int] = set()

    def visit(value: Any, path: str) -> None:
        if isinstance(value, np.ndarray):
            root = value
            while isinstance(root.base, np.ndarray):
                root = root.base
            if id(root) not in seen_blocks:
                seen_blocks.add(id(root))
                found[path] = int(root.nbytes)
            return
        if isinstance(value, spaces.Space) or id(value) in seen_objects:
            return
        seen_objects.add(id(value))
        if isinstance(value, dict):
            for key, item in value.items():
                visit(item, f"{path}[{key!r}]")
        elif isinstance(value, (list, tuple)):
            for index, item in enumerate(value):
                visit(item, f"{path}[{index}]")
        elif hasattr(value, "__dict__") and type(value).__module__.startswith(("sb3_forger", "stable_baselines3")):
            for key, item in vars(value).items():
                visit(item, f"{path}.{key}" if path else key)

    visit(obj, "")
    return found


def image_stream(settings: Settings, pool_size: int = 8) -> Any:
    """Yield (obs, next_obs, episode_end) for ``image_transitions_added`` steps of 1000-step episodes."""
    frames = np.random.default_rng(0).integers(0, 256, (pool_size, *IMAGE_SHAPE), dtype=np.uint8)
    for step in range(settings.image_transitions_added):
        episode_end = (step + 1) % settings.image_episode_length == 0
        yield frames[step % pool_size][None], frames[(step + 1) % pool_size][None], episode_end


def memory_entry(arrays: Dict[str, int], transitions: int, obs_bytes: int) -> Dict[str, Any]:
    total = sum(arrays.values())
    return {
        "total_bytes": total,
        "stored_transitions": transitions,
        "bytes_per_transition": total / transitions,
        "ratio_to_observation": total / transitions / obs_bytes,
        "arrays": arrays,
    }


def bench_bytes_per_transition(settings: Settings) -> Dict[str, Any]:
    obs_space = spaces.Box(0, 255, IMAGE_SHAPE, np.uint8)
    action_space = spaces.Discrete(4)
    obs_bytes = int(np.prod(IMAGE_SHAPE))
    capacity = settings.image_capacity
    zeros_f, zeros_b, zeros_i = np.zeros(1, np.float32), np.zeros(1, bool), np.zeros(1, np.int64)

    store = PrioritizedTransitionStore(capacity, 1, obs_space, n_step=N_STEP, alpha=ALPHA)
    for obs, next_obs, episode_end in image_stream(settings):
        store.add(
            as_obs_dict(obs),
            as_obs_dict(next_obs),
            zeros_i,
            zeros_f,
            terminated=zeros_b,
            episode_end=np.array([episode_end]),
        )
    result: Dict[str, Any] = {
        "setup": {
            "obs_shape": list(IMAGE_SHAPE),
            "obs_dtype": "uint8",
            "obs_bytes": obs_bytes,
            "capacity": capacity,
            "n_envs": 1,
            "episode_length": settings.image_episode_length,
            "transitions_added": settings.image_transitions_added,
            "fill": "one add() per step; every episode_length-th step ends an episode (time-limit truncation)",
            "counted": "sum of nbytes of every numpy array held (each block once), spaces excluded",
            "stored_transitions": "transitions the buffer can sample from once full",
        },
        "forger_store": memory_entry(held_array_bytes(store), store.num_transitions(), obs_bytes),
    }
    result["forger_store"]["target"] = BYTES_TARGET
    result["forger_store"]["target_met"] = bool(result["forger_store"]["ratio_to_observation"] <= BYTES_TARGET)
    del store
    gc.collect()

    for optimize in (False, True):
        buffer = ReplayBuffer(
            capacity,
            obs_space,
            action_space,
            device="cpu",
            optimize_memory_usage=optimize,
            handle_timeout_termination=not optimize,
        )
        for obs, next_obs, episode_end in image_stream(settings):
            buffer.add(obs, next_obs, zeros_i, zeros_f, np.array([episode_end]), [{"TimeLimit.truncated": episode_end}])
        # SB3 samples every slot, except the write head's with optimize_memory_usage (its next obs is pending)
        transitions = buffer.size() - 1 if optimize and buffer.full else buffer.size()
        result[f"sb3_replay_buffer_optimize_{str(optimize).lower()}"] = memory_entry(
            held_array_bytes(buffer), transitions, obs_bytes
        )
        del buffer
        gc.collect()
    result["note"] = (
        "SB3 with optimize_memory_usage=True requires handle_timeout_termination=False and overwrites the "
        "final observation of each episode with the reset one; it is listed for size only"
    )
    return result


# ---------------------------------------------------------------------------------------------------- report


def print_report(report: Dict[str, Any]) -> None:
    meta = report["machine"]
    print(
        f"\n{meta['date']}  cpus={meta['cpu_count']}  torch threads={meta['torch_threads']}  "
        f"torch {meta['versions']['torch']}  numpy {meta['versions']['numpy']}  "
        f"sb3 {meta['versions']['stable_baselines3']}  cpprb {meta['versions']['cpprb']}"
        + ("  [QUICK: noisy numbers]" if meta["quick"] else "")
    )
    grad = report["gradient_step"]
    print("\n1. Time per gradient step (batch 32, LunarLander, net [256, 256])")
    print(f"   SB3 DQN.train       {grad['sb3_dqn_ms_per_step']:8.3f} ms/step")
    print(f"   ForgERDQN.train     {grad['forger_ms_per_step']:8.3f} ms/step")
    status = "met" if grad["target_met"] else "MISSED"
    print(f"   ratio ForgER/DQN    {grad['ratio']:8.3f} x   (target <= {grad['target']}: {status})")
    print(f"   vs DQN, fused Adam  {grad['ratio_same_optimizer']:8.3f} x   (both with the same optimizer implementation)")
    print("   profile, ms/step:   " + "".join(f"{name:>17s}" for name in (*FORGER_PHASES, "sum_of_phases")))
    for name in ("forger", "sb3_dqn"):
        phases = grad["profile_ms"][name]
        cells = "".join(
            f"{phases[key]:17.3f}" if key in phases else f"{'-':>17s}" for key in (*FORGER_PHASES, "sum_of_phases")
        )
        print(f"   {name:<18s}{cells}")
    if "qrdqn_gradient_step" in report:
        qr = report["qrdqn_gradient_step"]
        quantiles = qr["setup"]["n_quantiles"]
        print(f"\n1b. Time per gradient step, QR-DQN (batch 32, LunarLander, net [256, 256], {quantiles} quantiles)")
        print(f"   sb3-contrib QRDQN.train  {qr['sb3_qrdqn_ms_per_step']:8.3f} ms/step")
        print(f"   ForgERQRDQN.train        {qr['forger_qrdqn_ms_per_step']:8.3f} ms/step")
        optimizer = qr["optimizers"]["sb3_qrdqn"]
        print(f"   ratio ForgERQRDQN/QRDQN  {qr['ratio']:8.3f} x   (both {optimizer['class']}, eps={optimizer['eps']:g})")

    per = report["prioritized_buffer"]
    print(f"\n2. Prioritized buffer, capacity {per['setup']['capacity']:,}, alpha {ALPHA}: sample + update priorities")
    print(f"   {'batch':>5s} {'':16s}{'ops/s':>12s}{'us/op':>10s}{'vs cpprb':>10s}")
    for key in (k for k in per if k.startswith("batch_")):
        entry = per[key]
        for name in ("sum_tree", "store", "forger_buffer", "cpprb"):
            ratio = entry.get(f"{name}_vs_cpprb")
            cell = f"{ratio:10.3f}" if ratio is not None else f"{'1':>10s}"
            print(f"   {key[6:]:>5s} {name:16s}{entry[f'{name}_ops_per_s']:12.0f}{entry[f'{name}_us_per_op']:10.1f}{cell}")
        print(f"   {'':5s} sum tree target >= {entry['target']}: {'met' if entry['target_met'] else 'MISSED'}")

    mem = report["bytes_per_transition"]
    print(
        f"\n3. Bytes per transition, 64x64x3 uint8 obs ({mem['setup']['obs_bytes']} B), capacity {mem['setup']['capacity']:,}"
    )
    for name in ("forger_store", "sb3_replay_buffer_optimize_false", "sb3_replay_buffer_optimize_true"):
        entry = mem[name]
        print(f"   {name:34s}{entry['bytes_per_transition']:12.1f} B{entry['ratio_to_observation']:8.3f} x obs")
    status = "met" if mem["forger_store"]["target_met"] else "MISSED"
    print(f"   forger_store target <= {BYTES_TARGET} x obs: {status}")
    print(f"\ntotal time {report['elapsed_s']:.1f} s")


def main(argv: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    th.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions and smaller fills (for tests)")
    parser.add_argument(
        "--qrdqn", action="store_true", help="also time ForgERQRDQN's gradient step against sb3-contrib's QRDQN.train"
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON output (default: {DEFAULT_OUT})")
    args = parser.parse_args(argv)
    settings = QUICK if args.quick else FULL
    started = time.perf_counter()
    report: Dict[str, Any] = {"machine": machine_info(args.quick), "settings": dataclasses.asdict(settings)}
    th.manual_seed(0)
    inputs = gradient_step_inputs(settings)
    report["gradient_step"] = bench_gradient_step(settings, inputs=inputs)
    if args.qrdqn:
        report["qrdqn_gradient_step"] = bench_qrdqn_gradient_step(settings, inputs=inputs)
    report["prioritized_buffer"] = bench_prioritized_buffer(settings)
    report["bytes_per_transition"] = bench_bytes_per_transition(settings)
    report["machine"]["load_average_at_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    report["elapsed_s"] = time.perf_counter() - started
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    print_report(report)
    print(f"written to {args.out}")
    return report


if __name__ == "__main__":
    main()
