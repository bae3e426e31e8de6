"""Building and training each method of the Crafter benchmark, and one run end to end."""

import json
import os
import time
import warnings
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, SupportsFloat, Tuple, Union, overload

import gymnasium as gym
import numpy as np
import torch as th

from harness.crafter.constants import (
    CRAFTER_EXPERIMENTS,
    CRAFTER_METHODS,
    EDITED_CHAIN_PATH,
    ENV_ID,
    EVALUATION_ONLY,
    FIGHT_ACHIEVEMENTS,
    FIGHT_WINDOW,
    HEALTH_PENALTY,
    HIERARCHICAL_METHODS,
    PROTOCOL_EXPERIMENT,
)
from harness.crafter.demonstrations import demonstrator_actor, ensure_crafter_demonstrations
from harness.crafter.evaluation import epsilon_greedy, hierarchy_actor, model_actor
from harness.crafter.network import CrafterExtractor
from harness.crafter.scores import summarize_episodes
from harness.crafter.settings import CrafterRunSpec, CrafterSettings
from harness.runner import RUN_FORMAT
from sb3_forger.common.json_utils import library_versions, to_jsonable
from sb3_forger.envs.crafter_episodes import evaluate_policy_on_pool

# ----------------------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------------------


def _policy_kwargs() -> Dict[str, Any]:
    return dict(features_extractor_class=CrafterExtractor, net_arch=[128])


def _shared_kwargs(settings: CrafterSettings) -> Dict[str, Any]:
    return dict(
        learning_rate=settings.learning_rate,
        buffer_size=settings.buffer_size,
        learning_starts=settings.learning_starts,
        batch_size=settings.batch_size,
        train_freq=4,
        gradient_steps=1,
        target_update_interval=settings.target_update_interval,
        policy_kwargs=_policy_kwargs(),
    )


def forger_kwargs(settings: CrafterSettings, pretrain_steps: int) -> Dict[str, Any]:
    """
    The ForgERDQN keyword arguments every ForgERDQN of the benchmark shares: the subgoal models and the flat agent.

    :param settings: The settings.
    :param pretrain_steps: Gradient steps of the imitating phase.
    :return: Keyword arguments of :class:`~sb3_forger.ForgERDQN` (without the env, policy and demonstrations).
    """
    return dict(
        _shared_kwargs(settings),
        pretrain_steps=pretrain_steps,
        demo_ratio=f"linear({settings.demo_ratio_episodes}, end={settings.demo_ratio_floor!r})",
        n_step=10,
        margin_temperature=settings.margin_temperature,
        exploration_initial_eps=0.1,
        exploration_final_eps=0.01,
    )


def stone_chain(chain: Any) -> Any:
    """
    The ablation's chain: ``chain`` up to and including its first ``stone`` subgoal.

    :param chain: A :class:`~sb3_forger.hierarchy.SubgoalChain`.
    :return: The shortened chain.
    """
    from sb3_forger.hierarchy import SubgoalChain

    items = chain.items
    if "stone" not in items:
        raise ValueError(f"the chain {items} has no stone subgoal: the augmentation ablation needs one")
    end = items.index("stone") + 1
    return SubgoalChain(list(chain)[:end], action_names=chain.action_names)


def _train_env(settings: CrafterSettings) -> gym.Env:
    return gym.make(ENV_ID, max_episode_steps=settings.train_max_steps)


def _flat_env(settings: CrafterSettings) -> gym.Env:
    env = _train_env(settings)
    return gym.wrappers.TransformReward(env, clipped_reward) if settings.clip_flat_reward else env


@overload
def clipped_reward(reward: np.ndarray) -> np.ndarray: ...  # type: ignore[overload-overlap]  # an array is SupportsFloat too


@overload
def clipped_reward(reward: SupportsFloat) -> float: ...


def clipped_reward(reward: Union[SupportsFloat, np.ndarray]) -> Union[float, np.ndarray]:
    """
    The sign of a reward, or of each reward of an array: what the flat agents learn from with
    :attr:`CrafterSettings.clip_flat_reward`, in the env and in the demonstrations alike.

    :param reward: One reward (the env wrapper's case) or an array of them (a demonstration's rewards).
    :return: A float for one reward, a float32 array of the same shape for an array.
    """
    if isinstance(reward, np.ndarray):
        return np.sign(reward).astype(np.float32)
    return float(np.sign(float(reward)))


def flat_demonstrations(demos: str, settings: CrafterSettings) -> Any:
    """
    The flat agents' demonstrations.

    :param demos: Path of the demonstration file.
    :param settings: The settings.
    :return: ``demos`` itself, or with :attr:`CrafterSettings.clip_flat_reward` its episodes with
        :func:`clipped_reward` applied to their rewards.
    """
    if not settings.clip_flat_reward:
        return demos
    from sb3_forger.demonstrations import load_demonstrations

    episodes = load_demonstrations(demos)
    for episode in episodes:
        episode.rews = clipped_reward(episode.rews)
    return episodes


def extract_kwargs(settings: CrafterSettings) -> Dict[str, Any]:
    """
    The ``extract_kwargs`` of the ``hier-extract`` method: Crafter's craft/place actions, and only the subgoals that
    at least half of the demonstrations hold (``min_trajectories``), which drops the one-off detours of the noise.

    :param settings: The settings.
    :return: Keyword arguments of :func:`~sb3_forger.hierarchy.extract_chain`.
    """
    from sb3_forger.hierarchy.crafter import CRAFTER_CRAFT_ACTIONS

    return dict(craft_actions=CRAFTER_CRAFT_ACTIONS, min_trajectories=max(1, settings.n_demos // 2))


def _resolve_chain(chain: Any, demos: str, settings: CrafterSettings) -> Tuple[Any, List[int]]:
    """The chain (extracted for ``"extract"``) and its subgoals that no demonstration segment reaches."""
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.hierarchy import extract_chain, slice_demonstrations
    from sb3_forger.hierarchy.crafter import CRAFTER_ITEMS, CRAFTER_VITALS

    episodes = load_demonstrations(demos)
    if isinstance(chain, str) and chain == "extract":
        chain = extract_chain(episodes, keys=CRAFTER_ITEMS, ignore=CRAFTER_VITALS, **extract_kwargs(settings))
    segments = slice_demonstrations(episodes, chain, keys=CRAFTER_ITEMS)
    return chain, [i for i, parts in enumerate(segments) if not parts]


def fight_fragments(
    episodes: Sequence[Any], window: int = FIGHT_WINDOW, achievements: Sequence[str] = FIGHT_ACHIEVEMENTS
) -> List[Any]:
    """
    The demonstrator's won fights: for every step whose info counts one more defeated creature, the ``window`` steps
    that end with it (fewer at the start of an episode). Overlapping windows merge into one fragment. A fragment that
    runs to the end of a terminated episode is terminated; any other ends as a cut.

    :param episodes: Demonstrations recorded with their infos (``info["achievements"]`` counts, as
        :class:`~sb3_forger.envs.crafter.CrafterEnv` gives them).
    :param window: Steps per fight.
    :param achievements: The achievements that count a won fight.
    :return: The fragments, as :class:`~sb3_forger.demonstrations.Episode` s in the demonstrations' order.
    """
    if int(window) < 1:
        raise ValueError(f"window={window} must be >= 1 (steps per fight)")
    fragments: List[Any] = []
    for i, episode in enumerate(episodes):
        if episode.infos is None or any("achievements" not in info for info in episode.infos):
            raise ValueError(
                f"demonstrations[{i}] has no achievements in its infos: fights are found by them (record the "
                "demonstrations from CrafterEnv and save them with include_infos=True)"
            )
        # achievement counts start at 0 in a new world: the first step that defeats a creature raises them from 0
        won = np.array([sum(info["achievements"].get(name, 0) for name in achievements) for info in episode.infos])
        ends = np.flatnonzero(np.diff(won, prepend=0) > 0)
        covering = np.zeros(len(episode) + 1, dtype=np.int64)  # +1 where a window starts, -1 one past its end
        np.add.at(covering, np.maximum(ends - int(window) + 1, 0), 1)
        np.add.at(covering, ends + 1, -1)
        covered = np.concatenate([[0], np.cumsum(covering[:-1]) > 0, [0]]).astype(np.int8)
        starts_stops = np.flatnonzero(np.diff(covered)).reshape(-1, 2)
        fragments.extend(episode.steps(int(start), int(stop)) for start, stop in starts_stops)
    return fragments


def build_hierarchy(
    chain: Any,
    demos: str,
    settings: CrafterSettings,
    seed: int,
    augmentation: bool = True,
    decrease_penalty: Optional[Mapping[str, float]] = None,
    shared_demonstrations: Optional[Sequence[Any]] = None,
) -> Any:
    """
    The benchmark's :class:`~sb3_forger.hierarchy.HierarchicalForgER` (not trained yet).

    :param chain: A :class:`~sb3_forger.hierarchy.SubgoalChain`, or ``"extract"`` for the chain extracted from ``demos``.
    :param demos: Path of the demonstration file.
    :param settings: The settings.
    :param seed: Seed of the hierarchy and its models.
    :param augmentation: Task-specific augmentation in the subgoals' imitating phases.
    :param decrease_penalty: The hierarchy's ``decrease_penalty`` (None: the paper's pseudo-rewards).
    :param shared_demonstrations: The hierarchy's ``shared_demonstrations`` (None: none).
    :return: The hierarchy, its demonstration stores filled.
    """
    from sb3_forger.hierarchy import HierarchicalForgER

    # a subgoal without demonstration segments has nothing to imitate: it learns from its own experience only
    chain, without_demos = _resolve_chain(chain, demos, settings)
    return HierarchicalForgER(
        _train_env(settings),
        chain,
        demonstrations=demos,
        model_kwargs=forger_kwargs(settings, settings.subgoal_pretrain_steps),
        subgoal_kwargs={i: {"pretrain_steps": 0} for i in without_demos},
        augmentation=augmentation,
        decrease_penalty=decrease_penalty,
        shared_demonstrations=shared_demonstrations,
        seed=seed,
    )


def _train(spec: CrafterRunSpec, demos: str) -> Tuple[Any, Callable[[Dict[str, np.ndarray], bool], int], Dict[str, Any]]:
    """Build and train the run's agent; return it, its greedy actor and what to record about it."""
    from stable_baselines3 import DQN

    from sb3_forger import ForgERDQN
    from sb3_forger.demonstrations import load_demonstrations
    from sb3_forger.hierarchy import SubgoalChain

    settings, method, seed = spec.settings, spec.method, spec.seed
    info: Dict[str, Any] = {}
    if method in HIERARCHICAL_METHODS or method in CRAFTER_EXPERIMENTS["ablation"]:
        if method.startswith("hier-extract"):
            chain: Any = "extract"
        else:
            chain = SubgoalChain.load(EDITED_CHAIN_PATH)
            if method.startswith("stone-"):
                chain = stone_chain(chain)
        penalty = {"health": HEALTH_PENALTY} if method.endswith("-health") else None
        fights = fight_fragments(load_demonstrations(demos)) if method.endswith("-fights") else None
        agent = build_hierarchy(
            chain,
            demos,
            settings,
            seed,
            augmentation=method != "stone-aug-off",
            decrease_penalty=penalty,
            shared_demonstrations=fights or None,  # no fight in the demonstrations: nothing to share
        )
        info["decrease_penalty"] = agent.decrease_penalty
        if fights is not None:
            info["shared_fragments"] = len(fights)
            info["shared_steps"] = int(sum(len(fragment) for fragment in fights))
        info["chain"] = str(agent.chain)
        info["chain_subgoals"] = [{"item": g.item, "count": g.count} for g in agent.chain]
        info["subgoal_segments"] = [len(segments) for segments in agent.subgoal_demonstrations]
        budget = settings.ablation_budget if spec.experiment == "ablation" else settings.budget
        agent.learn(budget, log_interval=None)
        reached = list(agent.subgoals_reached_buffer)
        info["train_subgoals_reached_last_episodes"] = reached
        info["train_episodes"] = int(agent._episode_num)
        return agent, hierarchy_actor(agent), info
    if method == "forger":
        agent = ForgERDQN(
            "MultiInputPolicy",
            _flat_env(settings),
            demonstrations=flat_demonstrations(demos, settings),
            seed=seed,
            **forger_kwargs(settings, settings.pretrain_steps),
        )
    elif method == "dqn":
        agent = DQN(
            "MultiInputPolicy",
            _flat_env(settings),
            seed=seed,
            exploration_fraction=0.1,
            exploration_initial_eps=1.0,
            exploration_final_eps=0.01,
            **_shared_kwargs(settings),
        )
    else:
        raise ValueError(f"method {method!r} is not trained")
    agent.learn(settings.budget, log_interval=None)
    info["train_episodes"] = int(agent._episode_num)
    return agent, model_actor(agent), info


def execute_crafter_run(spec: CrafterRunSpec, data_dir: Optional[str] = None) -> Dict[str, Any]:
    """
    Train and evaluate one Crafter run; return its record (what its JSON file holds). Runs in a worker process.

    :param spec: The run.
    :param data_dir: Folder of the demonstrations (default ``benchmarks/demos`` of the repository).
    :return: The record: the spec, ``success`` (tech tree achievement -> evaluation episodes that obtained it),
        ``achievement_rates``, ``crafter_score``, ``final_return`` (mean evaluation return), the per-episode
        ``episodes``, ``train`` details and timings.
    """
    warnings.filterwarnings("ignore")
    th.set_num_threads(1)
    settings = spec.settings
    data_dir = data_dir or os.path.join(os.path.dirname(EDITED_CHAIN_PATH), "demos")
    start = time.time()
    demos = ensure_crafter_demonstrations(settings, data_dir)
    demos_seconds = time.time() - start
    ablation = spec.experiment == "ablation"
    seeds = settings.eval_seeds[: settings.ablation_eval_episodes] if ablation else settings.eval_seeds
    max_steps = settings.ablation_eval_max_steps if ablation else settings.eval_max_steps
    train_start = time.time()
    info: Dict[str, Any] = {}
    act: Callable[[Dict[str, np.ndarray], bool], int]
    start_episode: Optional[Callable[[gym.Env], None]] = None
    env: Optional[gym.Env] = None  # None: evaluate_policy_on_pool makes (and closes) its own
    train_seconds = 0.0
    if spec.method == "demonstrator":
        env = gym.make(ENV_ID, max_episode_steps=max_steps)
        demonstrator = demonstrator_actor(env, settings, settings.eval_first_seed + spec.seed)
        act = lambda obs, _start: int(demonstrator(obs))  # noqa: E731
        start_episode = lambda _env: demonstrator.start_episode()  # noqa: E731
    elif spec.method == "random":
        rng = np.random.default_rng(settings.eval_first_seed + spec.seed)
        act = lambda _obs, _start: int(rng.integers(17))  # noqa: E731
    else:
        _agent, greedy, info = _train(spec, demos)
        train_seconds = time.time() - train_start
        act = epsilon_greedy(greedy, settings.eval_epsilon, 17, settings.eval_first_seed + spec.seed)
    eval_start = time.time()
    episodes = evaluate_policy_on_pool(act, seeds, max_steps, start_episode, env=env)
    if env is not None:
        env.close()
    eval_seconds = time.time() - eval_start
    summary = summarize_episodes(episodes)
    return {
        "format": RUN_FORMAT,
        "run_id": spec.run_id,
        "spec": spec.to_dict(),
        "grid": spec.grid,
        "experiment": spec.experiment,
        "method": spec.method,
        "method_label": CRAFTER_METHODS[spec.method],
        "seed": spec.seed,
        "budget": 0 if spec.method in EVALUATION_ONLY else (settings.ablation_budget if ablation else settings.budget),
        "eval_seeds": [int(s) for s in seeds],
        "eval_max_steps": max_steps,
        **summary,
        "final_return": summary["return_mean"],
        "train": to_jsonable(info, other=repr),
        "episodes": episodes,
        "wall_seconds": {"demonstrations": demos_seconds, "train": train_seconds, "eval": eval_seconds},
        "versions": library_versions(),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def load_crafter_records(results_dir: str) -> List[Dict[str, Any]]:
    """
    Every Crafter run file under ``<results_dir>/runs`` (files of other formats, and the ``protocol`` experiment's,
    are skipped).

    :param results_dir: The results folder (e.g. ``benchmarks/results/crafter``).
    :return: The records, sorted by run id.
    """
    records = []
    runs = os.path.join(results_dir, "runs")
    for folder, _dirs, files in os.walk(runs):
        for name in sorted(files):
            if not name.endswith(".json"):
                continue
            with open(os.path.join(folder, name)) as file:
                record = json.load(file)
            # the protocol's runs (crafter-protocol grids) are scored otherwise: see harness.crafter.protocol_aggregation
            if (
                record.get("format") == RUN_FORMAT
                and record.get("grid", "").startswith("crafter")
                and record.get("experiment") != PROTOCOL_EXPERIMENT
            ):
                records.append(record)
    return sorted(records, key=lambda record: record["run_id"])
