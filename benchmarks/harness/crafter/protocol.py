"""
The Crafter benchmark's ``protocol`` experiment: each method trained on crafter's own evaluation protocol (Hafner
2021; danijar/crafter's README), on the symbolic observation, and measured as crafter measures it.

Every run trains for ``budget`` env steps (crafter's 1M) on ``sb3_forger/CrafterSymbolic-v0`` (crafter's own reward,
10000-step episodes) and is measured on

- its **training episodes**, all of them (:class:`~harness.crafter.training_episodes.TrainingEpisodeRecorder`):
  the success rate of each of the 22 achievements (the share of the episodes that unlocked it at least once) and the
  Crafter score; an episode still running when the budget is spent is not counted. One line per episode (length,
  return, achievements, death cause) is kept for curves, and every ``stats_interval`` steps the run rewrites a side
  file with them (``<run>.partial.json``, :func:`~harness.crafter.protocol_settings.partial_stats_path`), so that a
  run stopped early still leaves the statistics of its first steps;
- the benchmark's **evaluation table**: the fixed pool of evaluation worlds, per item the episodes that obtained it
  (:func:`~sb3_forger.envs.crafter_episodes.evaluate_policy_on_pool`, epsilon-greedy as in ``main``).

The methods (:data:`~harness.crafter.constants.PROTOCOL_METHODS`), all with the same MLP (``mlp_depth`` layers of
``mlp_width`` units on the flattened observation, Stable-Baselines3's ``MultiInputPolicy``):

- ``hier-survival``: :class:`~sb3_forger.hierarchy.HierarchicalForgER` with the chain extracted from the
  demonstrations and the survival options :data:`~harness.crafter.constants.PROTOCOL_SURVIVAL` (those the setting
  ``survival_vitals`` keeps);
- ``hier``: the same chain without survival options;
- ``forger``: a flat :class:`~sb3_forger.ForgERDQN` with the same demonstrations, their reward relabelled to crafter's
  own (:func:`~harness.crafter.demonstrations.with_crafter_rewards`), since it learns from the env's reward;
- ``dqn``: Stable-Baselines3's DQN from scratch, the benchmark's DQN settings;
- ``ppo``: Stable-Baselines3's PPO from scratch with Stable-Baselines3's default hyperparameters. Crafter's scoreboard
  PPO is exactly that (``PPO('CnnPolicy', env)``, danijar/crafter-baselines ``ppo/main.py``), so this row is the
  scoreboard's PPO with only the policy changed: the MLP of the other methods in place of the pixel CNN.

The demonstrations are recorded once, on the symbolic ObtainDiamond env (the benchmark's worlds and expert), into
the data folder; ``dqn`` and ``ppo`` never need them.
"""

import functools
import hashlib
import json
import os
import time
import warnings
from typing import Any, Callable, Dict, List, Optional, Tuple

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.utils import set_random_seed

from harness.crafter.constants import PROTOCOL_DEMO_METHODS, PROTOCOL_EXPERIMENT, PROTOCOL_HIERARCHY_METHODS, PROTOCOL_METHODS
from harness.crafter.demonstrations import ensure_crafter_demonstrations, with_crafter_rewards
from harness.crafter.evaluation import epsilon_greedy, hierarchy_actor, model_actor
from harness.crafter.protocol_settings import (
    IMITATION_FREE_SETTINGS,
    ProtocolRunSpec,
    ProtocolSettings,
    partial_stats_path,
    progress_log_folder,
)
from harness.crafter.scores import summarize_episodes
from harness.crafter.training import _shared_kwargs, clipped_reward, extract_kwargs, forger_kwargs
from harness.crafter.training_episodes import TrainingEpisodeRecorder, training_summary, write_training_stats
from harness.runner import RUN_FORMAT
from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.json_utils import library_versions, to_jsonable
from sb3_forger.envs.crafter import ACTION_NAMES
from sb3_forger.envs.crafter_episodes import evaluate_policy_on_pool

__all__ = ["build_protocol_hierarchy", "execute_protocol_run", "protocol_chain", "protocol_executor"]

Actor = Callable[[Dict[str, np.ndarray], bool], int]

# ----------------------------------------------------------------------------------------------------------------
# Building the agents
# ----------------------------------------------------------------------------------------------------------------


def _mlp_kwargs(settings: ProtocolSettings) -> Dict[str, Any]:
    return dict(policy_kwargs=dict(net_arch=settings.net_arch))


def protocol_chain(episodes: List[Any], settings: ProtocolSettings, survival: bool) -> Any:
    """
    The chain of the protocol's hierarchies: extracted from the demonstrations as ``hier-extract``'s, with the
    settings' survival options (``survival_vitals`` of :data:`~harness.crafter.constants.PROTOCOL_SURVIVAL`) for
    ``survival``.

    :param episodes: The demonstrations.
    :param settings: The settings.
    :param survival: Whether to add the survival options.
    :return: A :class:`~sb3_forger.hierarchy.SubgoalChain`.
    """
    from sb3_forger.hierarchy import extract_chain
    from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS, CRAFTER_VITALS

    chain = extract_chain(episodes, keys=CRAFTER_ITEMS, ignore=CRAFTER_VITALS, **extract_kwargs(settings))
    return chain.with_survival(settings.survival_options) if survival else chain


def build_protocol_hierarchy(
    env: gym.Env, demos: str, settings: ProtocolSettings, seed: int, survival: bool
) -> Tuple[Any, Dict[str, Any]]:
    """
    The ``hier`` / ``hier-survival`` agent (not trained yet).

    :param env: Its training env.
    :param demos: Path of the demonstration file.
    :param settings: The settings.
    :param seed: Seed of the hierarchy and its models.
    :param survival: With the survival options (``hier-survival``).
    :return: The hierarchy and what to record about it (chain, demonstration segments per subgoal and per option).
    """
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.hierarchy import HierarchicalForgER, slice_demonstrations
    from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS

    episodes = load_demonstrations(demos)
    chain = protocol_chain(episodes, settings, survival)
    segments = slice_demonstrations(episodes, chain, keys=CRAFTER_ITEMS)
    # a subgoal or option without demonstration segments has nothing to imitate: it learns from its own experience
    subgoal_kwargs: Dict[Any, Dict[str, Any]] = {i: {"pretrain_steps": 0} for i, parts in enumerate(segments) if not parts}
    if settings.first_subgoal_pretrain_steps and segments[0]:
        subgoal_kwargs[0] = {"pretrain_steps": int(settings.first_subgoal_pretrain_steps)}
    info: Dict[str, Any] = {
        "chain": str(chain),
        "chain_subgoals": [{"item": g.item, "count": g.count} for g in chain],
        "subgoal_segments": [len(parts) for parts in segments],
    }
    if survival:
        from sb3_forger.hierarchy import slice_survival_demonstrations

        option_segments = slice_survival_demonstrations(episodes, chain, keys=CRAFTER_ITEMS)
        empty = [option.label for option, parts in zip(chain.survival, option_segments) if not parts]
        subgoal_kwargs.update({label: {"pretrain_steps": 0} for label in empty})
        info["survival"] = [str(option) for option in chain.survival]
        info["survival_segments"] = {o.label: len(parts) for o, parts in zip(chain.survival, option_segments)}
        info["survival_segment_steps"] = {
            o.label: int(sum(len(part) for part in parts)) for o, parts in zip(chain.survival, option_segments)
        }
    agent = HierarchicalForgER(
        env,
        chain,
        demonstrations=episodes,
        model_kwargs=dict(forger_kwargs(settings, settings.subgoal_pretrain_steps), **_mlp_kwargs(settings)),
        subgoal_kwargs=subgoal_kwargs,
        restrict_actions=settings.restrict_actions,
        interruption=settings.interruption,
        seed=seed,
    )
    # each ForgER model's factor on its rewards, resolved from its own segments (1.0 for a model without segments)
    info["reward_scales"] = [float(getattr(model, "effective_reward_scale", 1.0)) for model in agent.models]
    return agent, info


def imitation_cache_folder(settings: ProtocolSettings, seed: int, survival: bool, demos: str) -> str:
    """
    The ``imitation_cache`` entry of a hierarchy run: ``<cache>/<method>-seed<k>-<key>``, the key a hash of everything
    its imitating phase depends on (the settings but :data:`~harness.crafter.protocol_settings.IMITATION_FREE_SETTINGS`,
    the seed, the survival options, the demonstration file's name).
    """
    relevant = {name: value for name, value in settings.to_dict().items() if name not in IMITATION_FREE_SETTINGS}
    identity = {"settings": relevant, "seed": int(seed), "survival": bool(survival), "demonstrations": os.path.basename(demos)}
    key = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]
    method = "hier-survival" if survival else "hier"
    return os.path.join(settings.imitation_cache, f"{method}-seed{seed}-{key}")


def imitated_hierarchy(
    env: gym.Env, demos: str, settings: ProtocolSettings, seed: int, survival: bool
) -> Tuple[Any, Dict[str, Any]]:
    """
    The ``hier`` / ``hier-survival`` agent after its imitating phase, through ``settings.imitation_cache``: the first
    run builds it, runs the imitating phase (``learn(0)``) and saves it there; every run, the first included, then
    loads that folder onto ``env``, seeds it as the run's seed says and sets the run's ``restrict_actions`` and
    ``interruption``. A loaded
    hierarchy starts forging with its demonstrations at their initial priorities (replay buffers are not saved).

    :return: The agent and what to record about it (as :func:`build_protocol_hierarchy`, with ``imitation_cache``:
        the entry's name, and ``imitation_cached``: whether an earlier run had left it).
    """
    from sb3_forger.hierarchy import HierarchicalForgER

    folder = imitation_cache_folder(settings, seed, survival, demos)
    info_file = folder + ".json"  # written after the folder: a folder without it is an interrupted entry
    cached = os.path.isdir(folder) and os.path.isfile(info_file)
    if cached:
        with open(info_file, encoding="utf-8") as file:
            info = json.load(file)
    else:
        agent, info = build_protocol_hierarchy(env, demos, settings, seed, survival)
        agent.learn(0, log_interval=None)  # every model's imitating phase, no env step
        agent.save(folder)
        text = json.dumps(to_jsonable(info, other=repr), indent=1)
        write_file_atomically(info_file, lambda file: file.write(text.encode()))
    agent = HierarchicalForgER.load(folder, env=env)
    agent.set_action_restriction(settings.restrict_actions)
    agent.interruption = settings.interruption
    agent.env.seed(seed)  # the same worlds whether the entry was just written or found
    set_random_seed(seed)
    return agent, {**info, "imitation_cache": os.path.basename(folder), "imitation_cached": cached}


def _flat_agent(spec: ProtocolRunSpec, env: gym.Env, demos: Optional[str]) -> Any:
    """The ``forger``, ``dqn`` or ``ppo`` agent (not trained yet) on ``env``."""
    from stable_baselines3 import DQN, PPO

    from sb3_forger import ForgERDQN
    from sb3_forger.demonstrations import load_demonstrations

    settings, seed = spec.settings, spec.seed
    if spec.method == "forger":
        assert demos is not None
        episodes = with_crafter_rewards(load_demonstrations(demos))
        if settings.clip_flat_reward:
            for episode in episodes:
                episode.rews = clipped_reward(episode.rews)
        kwargs = dict(forger_kwargs(settings, settings.pretrain_steps), **_mlp_kwargs(settings))
        return ForgERDQN("MultiInputPolicy", env, demonstrations=episodes, seed=seed, **kwargs)
    if spec.method == "dqn":
        return DQN(
            "MultiInputPolicy",
            env,
            seed=seed,
            exploration_fraction=0.1,
            exploration_initial_eps=1.0,
            exploration_final_eps=0.01,
            **dict(_shared_kwargs(settings), **_mlp_kwargs(settings)),
        )
    if spec.method == "ppo":
        # Stable-Baselines3's defaults, as the scoreboard's PPO (see the module docstring)
        return PPO("MultiInputPolicy", env, seed=seed, n_steps=settings.ppo_n_steps, **_mlp_kwargs(settings))
    raise ValueError(f"method {spec.method!r} is not a flat protocol method")


# ----------------------------------------------------------------------------------------------------------------
# One run
# ----------------------------------------------------------------------------------------------------------------


def _train_env(settings: ProtocolSettings, recorder: TrainingEpisodeRecorder) -> gym.Env:
    """The env a flat agent trains on: the recorder, its reward clipped outside it (the recorder logs crafter's own)."""
    return gym.wrappers.TransformReward(recorder, clipped_reward) if settings.clip_flat_reward else recorder


def _learn(agent: Any, settings: ProtocolSettings, log_folder: Optional[str]) -> None:
    """Train ``agent`` for the budget, writing its Stable-Baselines3 log as CSV into ``log_folder`` if one is given."""
    if log_folder is not None and settings.log_interval > 0:
        from stable_baselines3.common.logger import configure

        agent.set_logger(configure(log_folder, ["csv"]))
        agent.learn(settings.budget, log_interval=settings.log_interval)
    else:
        agent.learn(settings.budget, log_interval=None)


def _train(
    spec: ProtocolRunSpec, recorder: TrainingEpisodeRecorder, demos: Optional[str], log_folder: Optional[str] = None
) -> Tuple[Any, Actor, Dict[str, Any]]:
    """
    Build and train the run's agent on the recorder's env; return it, its greedy actor and what to record about it.
    With ``log_folder`` and ``settings.log_interval``, the agent's log goes there.
    """
    settings = spec.settings
    if spec.method in PROTOCOL_HIERARCHY_METHODS:
        assert demos is not None
        # the hierarchy learns from its pseudo-rewards: the env's reward is never clipped for it
        survival = spec.method == "hier-survival"
        if settings.imitation_cache:
            agent, info = imitated_hierarchy(recorder, demos, settings, spec.seed, survival)
        else:
            agent, info = build_protocol_hierarchy(recorder, demos, settings, spec.seed, survival)
        _learn(agent, settings, log_folder)
        info["train_subgoals_reached_last_episodes"] = list(agent.subgoals_reached_buffer)
        info["agent_episodes"] = int(agent._episode_num)
        return agent, hierarchy_actor(agent), info
    agent = _flat_agent(spec, _train_env(settings, recorder), demos)
    _learn(agent, settings, log_folder)
    return agent, model_actor(agent), {"agent_episodes": int(getattr(agent, "_episode_num", 0))}


def execute_protocol_run(
    spec: ProtocolRunSpec, data_dir: Optional[str] = None, results_dir: Optional[str] = None
) -> Dict[str, Any]:
    """
    Train and evaluate one ``protocol`` run; return its record (what its JSON file holds). Runs in a worker process.

    :param spec: The run.
    :param data_dir: Folder of the demonstrations (default ``benchmarks/demos`` of the repository).
    :param results_dir: The grid's results folder: where the side file of training-episode statistics goes (every
        ``stats_interval`` env steps and at the end of training); None: no side file.
    :return: The record: the spec; ``train`` (over the training episodes: ``n_episodes``, ``achievement_rates``,
        ``crafter_score``, ``return_mean``, ``length_mean``, ``deaths``, ``death_causes``, and ``episodes``, their
        columns), ``env_steps`` (the steps the agent played, more than the budget for PPO's last rollout),
        ``agent`` (what the agent's set-up was: chain, segments), ``eval`` (the evaluation pool's summary, see
        :func:`~harness.crafter.scores.summarize_episodes`, and its ``episodes``), ``final_return`` (mean evaluation
        return), timings and ``steps_per_second`` (env steps per second of training after the imitating phase).
    """
    warnings.filterwarnings("ignore")
    th.set_num_threads(1)
    settings = spec.settings
    data_dir = data_dir or os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "demos")
    start = time.time()
    demos = ensure_crafter_demonstrations(settings, data_dir) if spec.method in PROTOCOL_DEMO_METHODS else None
    demos_seconds = time.time() - start

    header = {"run_id": spec.run_id, "spec": spec.to_dict()}
    side_file = partial_stats_path(results_dir, spec.run_id) if results_dir is not None else None
    first_step: List[float] = []

    def on_interval(recorder: TrainingEpisodeRecorder) -> None:
        if side_file is not None:
            write_training_stats(side_file, header, recorder, complete=False)

    recorder = TrainingEpisodeRecorder(
        gym.make(settings.env_id, max_episode_steps=settings.train_max_steps),
        settings.budget,
        interval=settings.stats_interval,
        on_interval=on_interval,
        on_first_step=lambda _recorder: first_step.append(time.time()),
    )
    train_start = time.time()
    log_folder = progress_log_folder(results_dir, spec.run_id) if results_dir is not None else None
    _agent, greedy, agent_info = _train(spec, recorder, demos, log_folder)
    train_end = time.time()
    if side_file is not None:
        write_training_stats(side_file, header, recorder, complete=True)
    columns = recorder.log.to_dict()
    online_seconds = train_end - (first_step[0] if first_step else train_end)

    eval_start = time.time()
    act = epsilon_greedy(greedy, settings.eval_epsilon, len(ACTION_NAMES), settings.eval_first_seed + spec.seed)
    episodes = evaluate_policy_on_pool(act, settings.eval_seeds, settings.eval_max_steps, env_id=settings.eval_env_id)
    eval_seconds = time.time() - eval_start
    evaluation = summarize_episodes(episodes)
    return {
        "format": RUN_FORMAT,
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "grid": spec.grid,
        "experiment": PROTOCOL_EXPERIMENT,
        "method": spec.method,
        "method_label": PROTOCOL_METHODS[spec.method],
        "seed": spec.seed,
        "budget": settings.budget,
        "env_id": settings.env_id,
        "env_steps": recorder.steps,
        "train": {**training_summary(columns), "episodes": columns},
        "agent": to_jsonable(agent_info, other=repr),
        "eval": {
            **evaluation,
            "env_id": settings.eval_env_id,
            "seeds": [int(s) for s in settings.eval_seeds],
            "max_steps": settings.eval_max_steps,
            "episodes": episodes,
        },
        "final_return": evaluation["return_mean"],
        "wall_seconds": {
            "demonstrations": demos_seconds,
            "train": train_end - train_start,
            "train_online": online_seconds,
            "eval": eval_seconds,
        },
        "steps_per_second": recorder.steps / online_seconds if online_seconds > 0 else None,
        "versions": library_versions(),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def protocol_executor(results_dir: str) -> Callable[..., Dict[str, Any]]:
    """
    What :func:`harness.runner.run_grid` runs each protocol run with: :func:`execute_protocol_run` writing its side
    file into ``results_dir`` (a ``functools.partial`` of a module-level function, so worker processes can import it).
    """
    return functools.partial(execute_protocol_run, results_dir=results_dir)
