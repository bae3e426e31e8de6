"""
Hierarchical ForgER (Skrynnik et al. 2020, section 4.3): one Stable-Baselines3 model per subgoal of a chain.

:class:`HierarchicalForgER` owns one environment and one off-policy model per subgoal (by default a
:class:`~sb3_forger.ForgERDQN`). At every step the *active* subgoal is the first one of the chain whose target is not
yet met by the items **collected** so far in the episode (so consuming wood to craft a pickaxe does not send the agent
back to the wood subgoal). The active model picks the action; the transition goes to that model only, with a
pseudo-reward of +1 per unit of its item gained, and its sub-episode ends (terminated) at the step that meets its
target. The environment's own episode end closes the active sub-episode with the environment's flag (death:
terminated, time limit: truncated).

How each model is driven (the models never run their own ``learn()``): every use of Stable-Baselines3's internals
is in :mod:`sb3_forger.hierarchy.sb3_adapter`, which says which private member each step relies on.

- every model is built on a :class:`~sb3_forger.hierarchy.sb3_adapter.SubgoalVecEnv`, a one-env ``VecEnv`` with the
  spaces of the real (wrapped) env whose ``reset()`` returns the hierarchy's current observation and whose ``step()``
  refuses to run. So SB3's own set-up of ``learn()`` (buffers, counters, ForgER's imitating phase) runs unchanged on
  each model at every :meth:`HierarchicalForgER.learn`;
- :meth:`HierarchicalForgER.learn` replays SB3's ``collect_rollouts`` step by step for the active model, through its
  :class:`~sb3_forger.hierarchy.sb3_adapter.SB3OffPolicyAdapter`: the model's exploring action (its
  ``learning_starts`` warm-up and its epsilon), the real ``env.step``, then the transition stored with the
  pseudo-reward and the sub-episode flags (step and episode counts, episode statistics, target-network updates every
  ``target_update_interval`` of its own steps, exploration), and training once its own ``train_freq`` is complete
  (``gradient_steps`` as in SB3);
- learning-rate, exploration-fraction and PER-beta schedules follow the progress of the *hierarchy's* ``learn()``
  budget, since a subgoal model does not know how many of the steps it will get.
"""

import dataclasses
import json
import os
import pathlib
import time
import warnings
from collections import deque
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Type, TypeVar, Union, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import configure_logger, safe_mean, set_random_seed
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_forger.common.checks import check_range
from sb3_forger.common.files import folder_written_atomically
from sb3_forger.common.type_aliases import PathType
from sb3_forger.demonstrations import (
    Episode,
    load_demonstrations,
    match_image_layout,
    validate_demonstrations,
)
from sb3_forger.demonstrations.minari import is_minari_source
from sb3_forger.dqn.forger_dqn import ForgERDQN
from sb3_forger.forger.learner import ForgERMixin
from sb3_forger.forger.replay_buffer import ForgERReplayBuffer
from sb3_forger.hierarchy.chain import SubgoalChain
from sb3_forger.hierarchy.extraction import extract_chain
from sb3_forger.hierarchy.inventories import decrease_penalties, decrease_weights
from sb3_forger.hierarchy.model_specs import check_off_policy_class, model_specs
from sb3_forger.hierarchy.saved_folder import (
    CHAIN_FILE,
    DEMOS_FILE,
    HIERARCHY_FORMAT,
    META_FILE,
    SHARED_DEMOS_FILE,
    class_path,
    read_saved_hierarchy,
    save_source,
)
from sb3_forger.hierarchy.sb3_adapter import SB3OffPolicyAdapter, SubgoalVecEnv, episode_end_info, wrap_env
from sb3_forger.hierarchy.slicing import slice_demonstrations, slice_survival_demonstrations

__all__ = ["HIERARCHY_FORMAT", "HierarchicalForgER", "SubgoalVecEnv"]

SelfHierarchicalForgER = TypeVar("SelfHierarchicalForgER", bound="HierarchicalForgER")
ObsDict = Dict[str, np.ndarray]


def _unbatch(obs: ObsDict) -> ObsDict:
    return {key: value[0] for key, value in obs.items()}


def _declared_inventory(venv: VecEnv) -> Tuple[Optional[List[str]], Optional[List[str]]]:
    """
    What an env declares about its inventory vector, if anything: attributes ``inventory_keys`` (the item of each
    entry) and ``non_subgoal_items`` (entries that are not items to collect, such as vitals) of the env.

    :param venv: The wrapped env (one env).
    :return: ``(inventory_keys, non_subgoal_items)``, each None when the env does not declare it.
    """
    declared: List[Optional[List[str]]] = []
    for name in ("inventory_keys", "non_subgoal_items"):
        try:
            with warnings.catch_warnings():  # gymnasium 0.29 warns when a wrapper forwards an attribute
                warnings.simplefilter("ignore")
                value = venv.get_attr(name)[0]
        except AttributeError:
            value = None
        declared.append(None if value is None else [str(item) for item in value])
    return declared[0], declared[1]


@dataclasses.dataclass
class _ModelStep:
    """One step of a model, as its buffer will store it (a step interrupted by a survival option waits in this form)."""

    obs: ObsDict  # the observation the model acted on
    buffer_action: np.ndarray
    reward: float
    sub_return: float  # the sub-episode's statistics, this step included
    sub_length: int


class HierarchicalForgER:
    """
    Hierarchical ForgER: one Stable-Baselines3 model per subgoal of a :class:`~sb3_forger.hierarchy.SubgoalChain`,
    routed by the items collected in the episode (Skrynnik et al. 2020, section 4.3 and Algorithms 1-3).

    - **Routing**: the active subgoal is ``chain.active_index(collected counts)``, where the collected counts are the
      episode's first inventory plus every gain since (consumption not subtracted). After the whole chain is met, the
      last subgoal's model keeps acting until the episode ends; those steps are stored in no buffer.
    - **Survival options** (the chain's :attr:`~sb3_forger.hierarchy.SubgoalChain.survival`, part of its file): while
      a vital entry of the inventory is low (below an option's ``below``, until it is back at its ``until``), the
      option's own model is in control, before the chain's next subgoal; the first option of the list wins. Its
      pseudo-reward is the vital's change (minus the ``decrease_penalty``), its sub-episode ends as terminated when
      the vital is back at ``until``. A model interrupted by a survival option (a subgoal's, or an option's by an
      earlier one) keeps its sub-episode (``interruption="resume"``): its last step waits and ends at the state where
      it next gets control, as in the options framework, where the option's steps are part of the environment (the
      span counts as one step of discount), or as terminated where its goal is met or the episode ends first (as the
      environment says). So a model never bootstraps from a state it does not act in: the states where an option
      takes over are states its model never acts in, and with ``interruption="cut"`` (the interrupted sub-episode
      ends there as a truncation, and a new one starts when control comes back) their values are only ever
      extrapolated, never learned.
      The option's model imitates the demonstrator's own survival segments
      (:func:`~sb3_forger.hierarchy.slice_survival_demonstrations`) and forges like the subgoal models. Models are
      numbered subgoals first, then options (``len(chain) + j`` for option ``j``).
    - **Pseudo-rewards and sub-episodes**: a subgoal's model is trained on its own steps only, with a reward of +1 per
      unit of its item gained in the step (the environment's reward is not used), minus the ``decrease_penalty`` of
      the inventory entries that went down in the step (none by default, as in the paper). Its sub-episode ends as
      *terminated* at the step that meets its target; when the environment's episode ends first, as the environment
      says (terminated on death, truncated on a time limit, so the n-step targets bootstrap). Each sub-episode counts
      as one episode of that model: for ForgER's forgetting schedule ``demo_ratio``, the per-episode exploration
      decay and ``train_freq=(n, "episode")``.
    - **Demonstrations**: cut into one set per subgoal by :func:`~sb3_forger.hierarchy.slice_demonstrations` (the same
      pseudo-rewards, segments terminated where the target is met). A :class:`~sb3_forger.ForgERDQN` subgoal model
      runs its ``pretrain_steps`` (imitating phase) on its set at the first :meth:`learn` and forges with it.
    - **Task-specific augmentation** (``augmentation=True``): during the imitating phase a subgoal also samples the
      other subgoals' segments with their item reward zeroed (the ``decrease_penalty``, which concerns every subgoal,
      is kept) and margin loss off (margin weight 0), ending as cuts (not terminal).
      After its imitating phase only its own segments stay in its demonstration buffer, with their priorities.
    - **Shared demonstrations** (``shared_demonstrations``): demonstrations of a skill that every subgoal needs, such
      as fighting back, which the item-based slicing hands to whichever subgoal happened to be active. Every subgoal
      model stores them beside its own segments, in both phases, with the margin loss on and its item reward zeroed
      (the ``decrease_penalty`` is kept); they end as the episodes say (a death stays terminal, anything else is a cut).

    Only one environment is supported (``n_envs = 1``): the subgoal models take turns on one stream of experience.

    :param env: The environment: a gymnasium env, its id, or a ``VecEnv`` with one env. Observations must be a
        ``Dict`` holding the inventory count vector under ``inventory_obs_key`` (Crafter's ``pov`` + ``inventory``).
    :param chain: The subgoals: a :class:`~sb3_forger.hierarchy.SubgoalChain`, the path of a chain saved with
        :meth:`SubgoalChain.save`, or ``"extract"`` to extract it from the demonstrations with
        :func:`~sb3_forger.hierarchy.extract_chain`.
    :param demonstrations: Demonstrations of the whole task (episodes, a ``.npz`` file or an imitation dataset
        folder), with the inventory in the observations; or None.
    :param model_class: The default model class of the subgoals (an SB3 off-policy algorithm).
    :param model_kwargs: Keyword arguments of every subgoal model's constructor (e.g. ``pretrain_steps``,
        ``demo_ratio``, ``buffer_size``, ``policy_kwargs``). ``env``, ``demonstrations`` and ``tensorboard_log`` are set
        by the hierarchy.
    :param subgoal_kwargs: Per-model overrides: ``{model index, item name or survival option name: kwargs}`` (an
        index wins over a name, an item name applies to every subgoal of that item; model ``len(chain) + j`` is survival
        option ``j``). Besides constructor arguments an entry may hold
        ``"model_class"`` and ``"model"``: a model instance or the path of a saved model, used as it is (see
        :meth:`set_subgoal_model`).
    :param augmentation: Add the other subgoals' demonstrations, with their item reward 0 and margin loss off, to each
        subgoal's imitating phase.
    :param decrease_penalty: ``{inventory entry: reward subtracted per unit it goes down}``, in every subgoal's
        pseudo-reward, its own steps and its demonstrations alike: e.g. ``{"health": 0.1}`` so that each subgoal
        model learns that losing health is bad, which the item rewards alone never tell it. None: no penalty.
    :param shared_demonstrations: Demonstrations given to every subgoal model as its own (margin loss on, item
        reward 0, ``decrease_penalty`` kept), in the same forms as ``demonstrations``: e.g. short fragments of the
        demonstrator's fights, cut out of the demonstrations with their infos. None: none.
    :param restrict_actions: Restrict each model to the craft and place actions its chain entry lists: the
        environment executes ``noop_action`` instead of any other action of the chain's ``action_names`` (Crafter's
        craft and place actions when the chain was extracted with them) that the model chooses, in :meth:`learn` and
        :meth:`predict` alike; the model's replay buffer stores the action it chose. Needs a ``Discrete`` action
        space and a chain with ``action_names``.
    :param noop_action: The action executed instead of a restricted one (Crafter's ``noop`` is 0).
    :param interruption: What a model's sub-episode does when a survival option takes control: ``"resume"`` (its last
        step ends where the model next gets control, its goal is met or the episode ends) or ``"cut"`` (it ends there,
        truncated, so its target bootstraps from the state the option took over in). See :attr:`INTERRUPTIONS`.
    :param inventory_keys: The item of each entry of the inventory vector; None: the env's own ``inventory_keys``
        attribute (:class:`~sb3_forger.envs.crafter.CrafterEnv` declares its items), an error if it has none.
    :param inventory_obs_key: The key of the inventory vector in the observations.
    :param ignore: Items that are not subgoals (None: the env's ``non_subgoal_items`` attribute if it has one, such as
        Crafter's vitals, else none): for ``chain="extract"`` and the checks.
    :param extract_kwargs: Extra arguments of :func:`~sb3_forger.hierarchy.extract_chain` for ``chain="extract"``
        (``craft_actions``, ``min_trajectories``, ``count_reduce``).
    :param policy: Policy of the subgoal models (overridable per subgoal with a ``"policy"`` entry).
    :param stats_window_size: Number of episodes the rollout statistics are averaged over.
    :param seed: Seed of the environment and the random generators; subgoal ``i``'s model gets ``seed + i``.
    :param verbose: Verbosity level (0: nothing, 1: training logs on stdout).
    :param tensorboard_log: Folder for tensorboard logs (one run for the whole hierarchy), or None.
    :param device: Device of the subgoal models (unless their kwargs say otherwise).
    """

    INTERRUPTIONS = ("resume", "cut")
    """The values of ``interruption``: what an interrupted model's sub-episode does."""

    def __init__(
        self,
        env: Union[GymEnv, str],
        chain: Union[SubgoalChain, PathType],
        demonstrations: Union[PathType, Sequence[Any], None] = None,
        model_class: Type[OffPolicyAlgorithm] = ForgERDQN,
        model_kwargs: Optional[Dict[str, Any]] = None,
        subgoal_kwargs: Optional[Mapping[Union[int, str], Dict[str, Any]]] = None,
        augmentation: bool = True,
        decrease_penalty: Optional[Mapping[str, float]] = None,
        shared_demonstrations: Union[PathType, Sequence[Any], None] = None,
        restrict_actions: bool = False,
        noop_action: int = 0,
        interruption: str = "resume",
        inventory_keys: Optional[Sequence[str]] = None,
        inventory_obs_key: str = "inventory",
        ignore: Optional[Iterable[str]] = None,
        extract_kwargs: Optional[Dict[str, Any]] = None,
        policy: Union[str, type] = "MultiInputPolicy",
        stats_window_size: int = 100,
        seed: Optional[int] = None,
        verbose: int = 0,
        tensorboard_log: Optional[str] = None,
        device: Union[th.device, str] = "auto",
    ) -> None:
        venv = wrap_env(env, verbose)
        # an env may declare what its inventory counts (CrafterEnv does): the defaults of the two settings
        declared_keys, declared_ignore = _declared_inventory(venv)
        if inventory_keys is None:
            if declared_keys is None:
                raise ValueError(
                    "inventory_keys=None and the env declares no `inventory_keys`: pass inventory_keys=[item of entry 0, "
                    "...] naming each entry of the inventory vector"
                )
            inventory_keys = declared_keys
        self._init_settings(
            inventory_keys,
            inventory_obs_key,
            (declared_ignore or ()) if ignore is None else ignore,
            augmentation,
            decrease_penalty,
            policy,
            stats_window_size,
            seed,
            verbose,
            tensorboard_log,
        )
        self.model_class = model_class
        # ---- every check runs before any model is built
        check_off_policy_class(model_class, "model_class")
        if not isinstance(augmentation, (bool, np.bool_)):
            raise ValueError(f"augmentation={augmentation!r} must be True or False")
        self._check_env(venv)
        episodes = None
        if demonstrations is not None:
            episodes = self._prepare_demonstrations(demonstrations, venv.observation_space, venv.action_space)
        self.chain = self._resolve_chain(chain, episodes, extract_kwargs)
        self._init_action_restriction(restrict_actions, noop_action, venv.action_space)
        self.interruption = interruption
        self.demonstrations = self._demonstration_source(demonstrations, episodes)
        self._slice_all(episodes)
        shared = None
        if shared_demonstrations is not None:
            shared = self._prepare_demonstrations(
                shared_demonstrations, venv.observation_space, venv.action_space, name="shared_demonstrations"
            )
        self.shared_demonstrations = self._demonstration_source(shared_demonstrations, shared)
        self._shared_episodes = self._item_free(shared or [])
        segments = [self._segments(i) for i in range(self.n_models)]
        specs = model_specs(self.chain, model_class, model_kwargs, subgoal_kwargs, segments, device, verbose, seed)
        # ---- build
        self._set_real_env(venv)
        self.models: List[OffPolicyAlgorithm] = []
        self._given: List[bool] = []
        self._demo_has_extra: List[bool] = [False] * self.n_models
        for i, (cls, kwargs, given) in enumerate(specs):
            sub_env = self._new_subgoal_env(i, venv.observation_space, venv.action_space)
            if given is not None:
                self.models.append(self._adopt_model(i, given, cls))
                self._given.append(True)
            else:
                policy_arg = kwargs.pop("policy", self.policy)
                self.models.append(cls(policy_arg, sub_env, **kwargs))
                self._given.append(False)
                self._fill_demo_store(i)
        if seed is not None:
            # each model seeded the global generators with its own seed; leave them at the hierarchy's seed
            set_random_seed(seed)
            venv.seed(seed)

    # ------------------------------------------------------------------------------------------------------------
    # Set-up and checks
    # ------------------------------------------------------------------------------------------------------------
    def _init_settings(
        self,
        inventory_keys: Sequence[str],
        inventory_obs_key: str,
        ignore: Iterable[str],
        augmentation: bool,
        decrease_penalty: Optional[Mapping[str, float]],
        policy: Union[str, type],
        stats_window_size: int,
        seed: Optional[int],
        verbose: int,
        tensorboard_log: Optional[str],
    ) -> None:
        self.inventory_keys: List[str] = [str(key) for key in inventory_keys]
        if not self.inventory_keys or len(set(self.inventory_keys)) != len(self.inventory_keys):
            raise ValueError(f"inventory_keys={list(inventory_keys)!r} must name each inventory entry once")
        self.inventory_obs_key = str(inventory_obs_key)
        self.ignore: List[str] = sorted({str(item) for item in ignore})
        self.augmentation = bool(augmentation)
        self._decrease_weights = decrease_weights(decrease_penalty, self.inventory_keys)
        self.decrease_penalty: Dict[str, float] = {str(k): float(v) for k, v in (decrease_penalty or {}).items()}
        self.policy = policy
        self.seed = seed
        self.verbose = verbose
        self.tensorboard_log = tensorboard_log
        self._stats_window_size = int(stats_window_size)
        self.env: Optional[VecEnv] = None
        self._subgoal_envs: List[SubgoalVecEnv] = []
        # what drives each model (by subgoal index), made for it at its first use: see _adapter
        self._adapters: Dict[int, SB3OffPolicyAdapter] = {}
        self.num_timesteps = 0
        self._episode_num = 0
        self._total_timesteps = 0
        self._num_timesteps_at_start = 0
        self._current_progress_remaining = 1.0
        self.start_time = time.time_ns()
        self.ep_info_buffer: deque = deque(maxlen=self._stats_window_size)
        self.ep_success_buffer: deque = deque(maxlen=self._stats_window_size)
        self.subgoals_reached_buffer: deque = deque(maxlen=self._stats_window_size)
        """Per finished episode (last ``stats_window_size``): how many subgoals of the chain it reached, in order."""
        self._logger: Optional[Logger] = None
        self._custom_logger = False
        # state of the running episode
        self._last_obs: Optional[ObsDict] = None
        self._inventory: Optional[np.ndarray] = None
        self._collected: Optional[np.ndarray] = None
        self._active = 0
        self._sub_return = 0.0
        self._sub_length = 0
        self._interrupted: Dict[int, _ModelStep] = {}  # by model index (interruption="resume")

    def _wrapped_and_checked(self, env: Union[GymEnv, str]) -> VecEnv:
        venv = wrap_env(env, self.verbose)
        self._check_env(venv)
        return venv

    def _check_env(self, venv: VecEnv) -> None:
        if venv.num_envs != 1:
            raise ValueError(
                f"HierarchicalForgER runs one environment, got a VecEnv with {venv.num_envs}: the subgoal models take "
                "turns on a single stream of experience (pass a gymnasium env or a VecEnv with one env)"
            )
        if unwrap_vec_normalize(venv) is not None:
            raise ValueError(
                "VecNormalize is not supported: routing reads raw inventory counts from the observations (normalise "
                "the other observation keys with a gymnasium wrapper instead)"
            )
        self._check_obs_space(venv.observation_space)

    def _check_obs_space(self, space: spaces.Space) -> None:
        key = self.inventory_obs_key
        if not isinstance(space, spaces.Dict) or key not in space.spaces:
            raise ValueError(
                f"the observation space must be a Dict with the inventory count vector under {key!r} (as Crafter's "
                f"'pov' + 'inventory'), got {space}: routing reads the inventory from the observations"
            )
        inventory_space = space.spaces[key]
        if not isinstance(inventory_space, spaces.Box) or inventory_space.shape != (len(self.inventory_keys),):
            raise ValueError(
                f"observation {key!r} is {inventory_space}, but inventory_keys names {len(self.inventory_keys)} items "
                f"{self.inventory_keys}: pass inventory_keys=[item of entry 0, ...] matching the env's inventory vector"
            )

    def _init_action_restriction(self, restrict_actions: Any, noop_action: Any, action_space: spaces.Space) -> None:
        """Check the restriction settings against the chain and the action space; build each model's action table."""
        if not isinstance(restrict_actions, (bool, np.bool_)):
            raise ValueError(f"restrict_actions={restrict_actions!r} must be True or False")
        self.restrict_actions = bool(restrict_actions)
        self.noop_action = noop_action
        # per model: the action the env executes for each action the model chooses (None: every action is its own)
        self._executed_actions: Optional[List[np.ndarray]] = None
        if not self.restrict_actions:
            return
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"restrict_actions=True needs a Discrete action space, got {action_space}")
        n_actions = int(action_space.n)
        check_range("noop_action", noop_action, 0, n_actions - 1, f"an action id in [0, {n_actions - 1}]", integer=True)
        self.noop_action = int(noop_action)
        if not self.chain.action_names:
            raise ValueError(
                "restrict_actions=True, but the chain names no craft or place actions (action_names is empty): extract "
                "it with craft_actions (e.g. extract_kwargs=dict(craft_actions=CRAFTER_CRAFT_ACTIONS)) or give "
                "SubgoalChain(..., action_names={id: name})"
            )
        if self.noop_action in self.chain.action_names:
            raise ValueError(
                f"noop_action={self.noop_action} is one of the chain's craft/place actions "
                f"({self.chain.action_names[self.noop_action]!r}): pass the id of the action that does nothing"
            )
        self._executed_actions = [self.chain.executed_actions(i, n_actions, self.noop_action) for i in range(self.n_models)]

    def _executed(self, route: int, actions: np.ndarray) -> np.ndarray:
        """What the environment executes for the actions the model of ``route`` chose (see ``restrict_actions``)."""
        if self._executed_actions is None:
            return actions
        return self._executed_actions[self._acting_model(route)][np.asarray(actions, dtype=np.int64)].astype(actions.dtype)

    def _prepare_demonstrations(
        self, source: Any, observation_space: spaces.Space, action_space: spaces.Space, name: str = "demonstrations"
    ) -> List[Episode]:
        """
        Load the demonstrations, check they carry inventories, and validate them against the (wrapped) spaces;
        errors name the argument ``name``.
        """
        episodes = load_demonstrations(source, name=name)
        key = self.inventory_obs_key
        for i, episode in enumerate(episodes):
            if not isinstance(episode.obs, dict) or key not in episode.obs:
                raise ValueError(
                    f"{name}[{i}] has no inventories: its observations need the {key!r} count vector (record "
                    "them from the same environment, e.g. with sb3_forger.experts.rollouts.collect_episodes)"
                )
            width = np.shape(episode.obs[key])[1:] if np.ndim(episode.obs[key]) == 2 else None
            if width != (len(self.inventory_keys),):
                raise ValueError(
                    f"{name}[{i}].obs[{key!r}] has shape {np.shape(episode.obs[key])}: expected "
                    f"(T+1, {len(self.inventory_keys)}), one count per item of inventory_keys"
                )
        episodes = match_image_layout(episodes, observation_space)
        validate_demonstrations(episodes, observation_space, action_space, name=name)
        return episodes

    def _resolve_chain(
        self, chain: Union[SubgoalChain, PathType], episodes: Optional[List[Episode]], extract_kwargs: Optional[Dict[str, Any]]
    ) -> SubgoalChain:
        is_extract = isinstance(chain, str) and chain == "extract"
        if extract_kwargs and not is_extract:
            raise ValueError('extract_kwargs only apply to chain="extract"')
        if is_extract:
            if episodes is None:
                raise ValueError('chain="extract" needs demonstrations to extract the subgoals from')
            kwargs = dict(extract_kwargs or {})
            clash = {"keys", "obs_key"} & set(kwargs)
            if clash:
                raise ValueError(f"extract_kwargs may not set {sorted(clash)}: use inventory_keys / inventory_obs_key")
            kwargs.setdefault("ignore", self.ignore)
            chain = extract_chain(episodes, keys=self.inventory_keys, obs_key=self.inventory_obs_key, **kwargs)
        elif isinstance(chain, (str, os.PathLike)):
            if not os.path.isfile(chain):
                raise ValueError(f'chain={os.fspath(chain)!r} is not a file: pass a SubgoalChain, a saved chain or "extract"')
            chain = SubgoalChain.load(chain)
        elif not isinstance(chain, SubgoalChain):
            raise ValueError(
                f'chain must be a SubgoalChain, the path of a saved chain or "extract", got {type(chain).__name__}'
            )
        if len(chain) == 0:
            raise ValueError("the subgoal chain is empty: it needs at least one subgoal (item x count)")
        missing = [item for item in chain.items if item not in self.inventory_keys]
        if missing:
            raise ValueError(
                f"the chain names items the environment's inventory lacks: {sorted(set(missing))}; the inventory has "
                f"{self.inventory_keys} (check the spelling, or pass inventory_keys)"
            )
        ignored = [item for item in chain.items if item in self.ignore]
        if ignored:
            raise ValueError(f"the chain names ignored items {sorted(set(ignored))}: remove them from ignore or the chain")
        chain.validate(self.inventory_keys)
        return chain

    @staticmethod
    def _demonstration_source(source: Any, episodes: Optional[List[Episode]]) -> Any:
        # a path stays a path (absolute, so a saved hierarchy finds it from anywhere); in-memory data: the episodes
        if source is None:
            return None
        if is_minari_source(source) and isinstance(source, str):
            return source  # "minari:<id>" names a dataset of the local Minari root, not a path
        if isinstance(source, (str, bytes, os.PathLike)):
            return os.path.abspath(os.fsdecode(source))
        return episodes

    def _set_real_env(self, venv: VecEnv) -> None:
        self.env = venv

    def _current_obs(self) -> Optional[ObsDict]:
        return self._last_obs

    def _new_subgoal_env(self, index: int, observation_space: spaces.Space, action_space: spaces.Space) -> SubgoalVecEnv:
        """The environment subgoal ``index``'s model is built on: its reset is the hierarchy's current observation."""
        sub_env = SubgoalVecEnv(index, observation_space, action_space, current_obs=self._current_obs, real_env=self.get_env)
        self._subgoal_envs.append(sub_env)
        return sub_env

    def _adapter(self, index: int) -> SB3OffPolicyAdapter:
        """
        What drives subgoal ``index``'s model (and counts its steps and episodes since it last trained); a model put in
        ``models`` some other way than through the hierarchy gets a new one.
        """
        adapter = self._adapters.get(index)
        if adapter is None or adapter.model is not self.models[index]:
            adapter = self._adapters[index] = SB3OffPolicyAdapter(self.models[index])
        return adapter

    def _adopt_model(self, index: int, model: Union[OffPolicyAlgorithm, PathType], cls: Type[OffPolicyAlgorithm]) -> Any:
        sub_env = self._subgoal_envs[index]
        if isinstance(model, (str, os.PathLike)):
            return cls.load(os.fspath(model), env=sub_env)
        if not isinstance(model, OffPolicyAlgorithm):
            raise ValueError(
                f"subgoal {index}: expected an SB3 off-policy model or the path of one, got {type(model).__name__}"
            )
        if model.n_envs != 1:
            raise ValueError(f"subgoal {index}: the model was built for {model.n_envs} envs; the hierarchy runs one")
        model.set_env(sub_env)  # checks the spaces (ValueError on a mismatch)
        return model

    # ------------------------------------------------------------------------------------------------------------
    # Demonstration stores
    # ------------------------------------------------------------------------------------------------------------
    def _slice_all(self, episodes: Optional[Sequence[Any]]) -> None:
        """Cut the demonstrations into each subgoal's and each survival option's segments (none without episodes)."""
        self.subgoal_demonstrations: List[List[Episode]] = [[] for _ in self.chain]
        self.survival_demonstrations: List[List[Episode]] = [[] for _ in self.chain.survival]
        if episodes is None:
            return
        kwargs: Dict[str, Any] = dict(
            keys=self.inventory_keys, obs_key=self.inventory_obs_key, decrease_penalty=self.decrease_penalty
        )
        self.subgoal_demonstrations = slice_demonstrations(episodes, self.chain, **kwargs)
        if self.chain.survival:
            self.survival_demonstrations = slice_survival_demonstrations(episodes, self.chain, **kwargs)

    def _segments(self, index: int) -> List[Episode]:
        """The demonstration segments of model ``index`` (a subgoal's, then a survival option's)."""
        n = len(self.chain)
        return self.subgoal_demonstrations[index] if index < n else self.survival_demonstrations[index - n]

    def _penalties(self, inventories: np.ndarray) -> np.ndarray:
        """The ``decrease_penalty`` of each step between consecutive rows of an inventory table."""
        return decrease_penalties(inventories, self._decrease_weights)

    def _item_free(self, episodes: Sequence[Episode], cut: bool = False) -> List[Episode]:
        """
        ``episodes`` with no item reward, only the ``decrease_penalty`` of their steps; they keep their ``terminated``
        flag, or end as cuts with ``cut=True``.
        """
        return [
            Episode(
                obs=episode.obs,
                acts=episode.acts,
                rews=-self._penalties(self._counts(episode.obs[self.inventory_obs_key])),
                terminated=False if cut else episode.terminated,
            )
            for episode in episodes
        ]

    def _extra_demonstrations(self, index: int) -> List[Episode]:
        """The other models' segments, item-free and ending as cuts: their end is no terminal of this model."""
        others = [segment for j in range(self.n_models) if j != index for segment in self._segments(j)]
        return self._item_free(others, cut=True)

    def _own_demonstrations(self, index: int) -> List[Episode]:
        """What model ``index`` imitates in both phases: its own segments, then the shared demonstrations."""
        return [*self._segments(index), *self._shared_episodes]

    def _uses_demo_store(self, index: int) -> bool:
        return not self._given[index] and isinstance(self.models[index], ForgERMixin)

    def _forger_buffer(self, index: int) -> ForgERReplayBuffer:
        buffer = self.models[index].replay_buffer
        assert isinstance(buffer, ForgERReplayBuffer)
        return buffer

    def _pretrain_pending(self, index: int) -> bool:
        model = self.models[index]
        return getattr(model, "pretrain_steps_done", 0) < getattr(model, "pretrain_steps", 0)

    def _fill_demo_store(self, index: int) -> None:
        """Put subgoal ``index``'s segments (plus the augmentation data while its imitating phase is pending) in its buffer."""
        if not self._uses_demo_store(index):
            return
        with_extra = self.augmentation and self._pretrain_pending(index)
        extra = self._extra_demonstrations(index) if with_extra else []
        # margin weight 1 for the subgoal's own segments, 0 for the extra data; the model's reward_scale="auto" is
        # resolved from its own segments
        cast(ForgERMixin, self.models[index]).store_demonstrations(self._own_demonstrations(index), extra_episodes=extra)
        self._demo_has_extra[index] = bool(extra)

    def _drop_extra_demonstrations(self, index: int) -> None:
        """After the imitating phase: keep the subgoal's own (and shared) data only, with the priorities they earned."""
        if not self._demo_has_extra[index]:
            return
        buffer = self._forger_buffer(index)
        old = buffer.demo
        own = self._own_demonstrations(index)
        n_own = sum(len(segment) for segment in own)
        cast(ForgERMixin, self.models[index]).store_demonstrations(own)
        if buffer.demo is not None and old is not None and n_own:
            # the own segments were written first, at flat indices 0 .. n_own-1 of both stores
            rows = np.arange(n_own)
            buffer.demo.tree.update(rows, old.priorities(rows))
            buffer.demo.max_priority = old.max_priority
        self._demo_has_extra[index] = False

    # ------------------------------------------------------------------------------------------------------------
    # Models
    # ------------------------------------------------------------------------------------------------------------
    def set_subgoal_model(
        self, index: int, model: Union[OffPolicyAlgorithm, PathType], model_class: Optional[Type[OffPolicyAlgorithm]] = None
    ) -> None:
        """
        Replace subgoal ``index``'s model by a given one, e.g. a ``log`` policy pretrained on Treechop as in the paper.

        The model is used as it is: its settings, counters, demonstrations and imitating phase are its own (the
        hierarchy's segments of this subgoal still serve as augmentation data of the other subgoals). It is stepped
        and trained by :meth:`learn` like the others. Its spaces must match the hierarchy's environment.

        :param index: The subgoal's index in the chain, or ``len(chain) + j`` for survival option ``j``.
        :param model: An SB3 off-policy model, or the path of one saved with ``model.save``.
        :param model_class: The class to load a path with (default: the hierarchy's ``model_class``).
        """
        if not 0 <= index < self.n_models:
            raise ValueError(
                f"model index {index} is out of range: the chain has {len(self.chain)} subgoals and "
                f"{len(self.chain.survival)} survival options"
            )
        cls = model_class or self.model_class
        check_off_policy_class(cls, "model_class")
        self.models[index] = self._adopt_model(index, model, cls)
        self._given[index] = True
        self._demo_has_extra[index] = False
        self._adapters.pop(index, None)  # the new model starts its own train_freq count, even if it was there already
        if self._model_of(self._active) == index and self._last_obs is not None:
            self._hand_over(self._active, self._last_obs)

    @property
    def n_subgoals(self) -> int:
        """Number of subgoals of the chain."""
        return len(self.chain)

    @property
    def n_models(self) -> int:
        """Number of models: one per subgoal, then one per survival option."""
        return len(self.chain) + len(self.chain.survival)

    @property
    def active_subgoal(self) -> int:
        """
        Who is in control in the training episode, as :meth:`route` numbers it: a subgoal's index, ``len(chain)``
        once the whole chain is met, ``len(chain) + 1 + j`` while survival option ``j`` is.
        """
        return self._active

    def _model_of(self, route: int) -> Optional[int]:
        """The index in :attr:`models` of the model a route index gives control to; None after the whole chain."""
        n = len(self.chain)
        return route if route < n else (route - 1 if route > n else None)

    def _acting_model(self, route: int) -> int:
        """The model that acts for a route index: after the whole chain, the last subgoal's (storing nothing)."""
        model = self._model_of(route)
        return len(self.chain) - 1 if model is None else model

    def _log_prefix(self, index: int) -> str:
        n = len(self.chain)
        return f"subgoal_{index}/" if index < n else f"survival_{self.chain.survival[index - n].label}/"

    @property
    def logger(self) -> Logger:
        """The hierarchy's logger (the subgoal models write to it under ``subgoal_<i>/``)."""
        if self._logger is None:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, "HierarchicalForgER", True)
        return self._logger

    def set_logger(self, logger: Logger) -> None:
        """
        Use ``logger`` instead of the one :meth:`learn` would configure.

        :param logger: An SB3 logger.
        """
        self._logger = logger
        self._custom_logger = True

    def get_env(self) -> Optional[VecEnv]:
        """The (wrapped) training environment."""
        return self.env

    def get_vec_normalize_env(self) -> None:
        """Always None: VecNormalize is not supported (SB3 callbacks ask)."""
        return None

    def set_env(self, env: Union[GymEnv, str]) -> None:
        """
        Train on another environment with the same spaces (e.g. after :meth:`load` without one). The next
        :meth:`learn` starts a new episode.

        :param env: A gymnasium env, its id, or a VecEnv with one env.
        """
        venv = self._wrapped_and_checked(env)
        for i, model in enumerate(self.models):
            if venv.observation_space != model.observation_space or venv.action_space != model.action_space:
                raise ValueError(
                    f"the environment's spaces {venv.observation_space}, {venv.action_space} differ from subgoal {i}'s "
                    f"model's {model.observation_space}, {model.action_space}"
                )
        self._set_real_env(venv)
        for model, sub_env in zip(self.models, self._subgoal_envs):
            model.set_env(sub_env)
        self._last_obs = None
        self._interrupted = {}  # the episode they belong to is over; each model's buffer ends its episode at learn()

    @property
    def interruption(self) -> str:
        """What a model's sub-episode does when a survival option takes control (see the constructor); settable."""
        return self._interruption

    @interruption.setter
    def interruption(self, value: str) -> None:
        if value not in self.INTERRUPTIONS:
            raise ValueError(f"interruption={value!r} must be one of {', '.join(map(repr, self.INTERRUPTIONS))}")
        if self._interrupted:
            raise ValueError("interruption cannot change while interrupted steps wait: set it between episodes")
        self._interruption = value

    def set_action_restriction(self, restrict_actions: bool, noop_action: int = 0) -> None:
        """
        Switch the action restriction on or off (see the constructor's ``restrict_actions``), e.g. on a loaded
        hierarchy: the next steps of :meth:`learn` and :meth:`predict` follow it.

        :param restrict_actions: Whether each model may only use the craft and place actions its chain entry lists.
        :param noop_action: The action executed instead of a restricted one.
        """
        action_space = self.env.action_space if self.env is not None else self.models[0].action_space
        self._init_action_restriction(restrict_actions, noop_action, action_space)

    # ------------------------------------------------------------------------------------------------------------
    # Routing
    # ------------------------------------------------------------------------------------------------------------
    def _counts(self, inventory: Any) -> np.ndarray:
        return np.rint(np.asarray(inventory, dtype=np.float64)).astype(np.int64)

    def _route(self, collected: np.ndarray, inventory: np.ndarray, previous: int) -> int:
        return int(
            self.chain.route_indices(collected[None, :], inventory[None, :], np.array([previous]), self.inventory_keys)[0]
        )

    def route(
        self,
        observation: Dict[str, np.ndarray],
        state: Optional[Tuple[np.ndarray, ...]] = None,
        episode_start: Optional[np.ndarray] = None,
    ) -> Tuple[np.ndarray, Tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """
        Who is in control of each env (:meth:`SubgoalChain.route_indices`), from the inventories in ``observation``
        and the collected counts and previous routes in ``state``.

        The state is ``(collected counts, last inventory, last route)``, one row per env. Without a state the
        inventory is taken as the collected counts (exact at the start of an episode, or when no chain item was
        consumed yet) and no survival option as in control. Rows whose ``episode_start`` is true restart from their
        inventory. Pass the returned state back at the next call (as
        :func:`stable_baselines3.common.evaluation.evaluate_policy` does) so that consumed items still count and a
        survival option keeps control until its vital is back at ``until``.

        :param observation: A Dict observation, batched (``(n_envs, ...)`` per key) or not.
        :param state: The state returned by the previous call, or None.
        :param episode_start: Per env, whether ``observation`` is the first of an episode.
        :return: Per env, the active subgoal's index (``len(chain)`` where the whole chain is met, ``len(chain) + 1 + j``
            where survival option ``j`` is in control), and the new state.
        """
        if not isinstance(observation, Mapping) or self.inventory_obs_key not in observation:
            raise ValueError(f"predict/route need a Dict observation with the {self.inventory_obs_key!r} inventory vector")
        inventory = self._counts(observation[self.inventory_obs_key]).reshape(-1, len(self.inventory_keys))
        previous = np.zeros(len(inventory), dtype=np.int64)  # a subgoal: no survival option in control
        if state is None:
            collected = inventory.copy()
        else:
            if len(state) not in (2, 3):
                raise ValueError("state must be the tuple returned by the previous predict() or route(), or None")
            previous_collected, previous_inventory = (np.asarray(part, dtype=np.int64) for part in state[:2])
            if previous_collected.shape != inventory.shape or previous_inventory.shape != inventory.shape:
                raise ValueError(
                    f"state holds counts of shape {previous_collected.shape} for {inventory.shape[0]} envs: pass the state "
                    "returned by the previous predict() on the same envs, or None"
                )
            collected = previous_collected + np.maximum(inventory - previous_inventory, 0)
            if len(state) == 3:
                previous = np.asarray(state[2], dtype=np.int64).reshape(-1)
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            collected[starts] = inventory[starts]
            previous[starts] = 0
        routes = self.chain.route_indices(collected, inventory, previous, self.inventory_keys)
        return routes, (collected, inventory, routes)

    def predict(
        self,
        observation: Dict[str, np.ndarray],
        state: Optional[Tuple[np.ndarray, ...]] = None,
        episode_start: Optional[np.ndarray] = None,
        deterministic: bool = False,
    ) -> Tuple[np.ndarray, Tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """
        The action of the model in control of each env, routed as :meth:`route` says; the last subgoal's model acts
        once the whole chain is met (unless a survival option is in control).

        :param observation: A Dict observation, batched or not (any number of envs).
        :param state: The routing state returned by the previous call (collected counts, inventory and route per env),
            or None.
        :param episode_start: Per env, whether ``observation`` is the first of an episode.
        :param deterministic: Greedy actions (else the models' epsilon-greedy exploration).
        :return: The actions and the routing state to pass to the next call.
        """
        indices, new_state = self.route(observation, state, episode_start)
        vectorized = np.ndim(observation[self.inventory_obs_key]) == 2
        batch = {key: np.asarray(value) if vectorized else np.asarray(value)[None] for key, value in observation.items()}
        actions: Optional[np.ndarray] = None
        for index in np.unique(indices).tolist():
            rows = np.flatnonzero(indices == index)
            model = self.models[self._acting_model(index)]
            chosen, _ = model.predict({key: value[rows] for key, value in batch.items()}, deterministic=deterministic)
            chosen = self._executed(index, np.asarray(chosen).reshape(len(rows), *np.shape(chosen)[1:]))
            if actions is None:
                actions = np.zeros((len(indices), *chosen.shape[1:]), dtype=chosen.dtype)
            actions[rows] = chosen
        assert actions is not None
        return (actions if vectorized else actions[0]), new_state

    # ------------------------------------------------------------------------------------------------------------
    # Learning
    # ------------------------------------------------------------------------------------------------------------
    def _read_inventory(self, obs: ObsDict) -> np.ndarray:
        return self._counts(obs[self.inventory_obs_key]).reshape(-1)

    def _start_episode(self, obs: ObsDict) -> None:
        self._inventory = self._read_inventory(_unbatch(obs))
        self._collected = self._inventory.copy()
        self._activate(self._route(self._collected, self._inventory, 0), obs)

    def _activate(self, route: int, obs: ObsDict, resumed: Optional[_ModelStep] = None) -> None:
        """
        Hand control to route ``route`` (see :meth:`route`) at ``obs``: its model's sub-episode starts here, or goes on
        when it ``resumed`` from an interruption (its waiting step just ended at ``obs``).
        """
        self._active = route
        if resumed is None:
            self._sub_return, self._sub_length = 0.0, 0
            self._hand_over(route, obs)
        else:
            self._sub_return, self._sub_length = resumed.sub_return, resumed.sub_length

    def _hand_over(self, route: int, obs: ObsDict) -> None:
        """Give the model of route ``route`` the current observation: its sub-episode starts there."""
        model = self._model_of(route)
        if model is not None:
            self._adapter(model).begin_sub_episode(obs)

    def _setup_learn(
        self, total_timesteps: int, callback: MaybeCallback, reset_num_timesteps: bool, tb_log_name: str, progress_bar: bool
    ) -> Tuple[int, BaseCallback]:
        if self.env is None:
            raise ValueError("HierarchicalForgER has no environment: pass env= to load(), or call set_env(env)")
        self.start_time = time.time_ns()
        if reset_num_timesteps:
            self.num_timesteps = 0
            self._episode_num = 0
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
            self.subgoals_reached_buffer = deque(maxlen=self._stats_window_size)
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        # the models' learning-rate, exploration-fraction and PER-beta schedules follow this (see the module docstring)
        self._current_progress_remaining = 1.0 - float(self.num_timesteps) / float(max(total_timesteps, 1))
        if not self._custom_logger:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        # Unlike SB3, a running episode is not cut at a new learn(): the active model's buffer would keep a sub-episode
        # without its end. The environment is reset only when no episode runs (first learn, after load or set_env).
        if self._last_obs is None:
            self._last_obs = self.env.reset()  # type: ignore[assignment]
            self._start_episode(self._last_obs)  # type: ignore[arg-type]
        for i in range(len(self.models)):
            adapter = self._adapter(i)
            adapter.log_to(self.logger, self._log_prefix(i))
            # the model's own set-up: counters, info buffers, its observation (our env returns the current one), and
            # ForgER's imitating phase (the remaining pretrain_steps, with the augmentation data still in the store)
            adapter.start_learning(
                total_timesteps, reset_num_timesteps, tb_log_name, progress_bar, self._current_progress_remaining
            )
            self._drop_extra_demonstrations(i)
        self._hand_over(self._active, self._last_obs)  # type: ignore[arg-type]
        return total_timesteps, self._init_callback(callback, progress_bar)

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool) -> BaseCallback:
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, ProgressBarCallback()])
        callback.init_callback(self)  # type: ignore[arg-type]
        return callback

    def _select_action(self, route: int) -> Tuple[np.ndarray, np.ndarray]:
        """
        The exploring action of the model in control and the one to store (they differ for Box actions); after the
        chain, the last subgoal model's action, stored nowhere.
        """
        assert self._last_obs is not None
        model = self._model_of(route)
        if model is not None:
            return self._adapter(model).choose_action(self._last_obs)
        action, _ = self.models[self._acting_model(route)].predict(self._last_obs, deterministic=False)
        return action, action

    def learn(
        self: SelfHierarchicalForgER,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: Optional[int] = 4,
        tb_log_name: str = "HierarchicalForgER",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfHierarchicalForgER:
        """
        Train the hierarchy for ``total_timesteps`` environment steps (all subgoals together).

        The first call runs each ForgER subgoal model's imitating phase (its ``pretrain_steps``) first. Then every step
        goes to the active subgoal's model (see the module docstring). ``callback`` is an SB3 callback (or list of
        them): ``on_step`` runs once per environment step, after the transition is stored, with ``self.locals``
        holding ``new_obs``, ``rewards``, ``dones``, ``infos``, ``actions`` (what the env executed), ``chosen`` (what
        the model chose, which differs only under ``restrict_actions``), ``active_subgoal``, ``next_subgoal`` and
        ``pseudo_reward``; ``self.model`` is the hierarchy and ``num_timesteps`` counts its steps. Returning False
        stops training.

        Logged: ``rollout/ep_rew_mean`` and ``rollout/ep_len_mean`` (the environment's reward), ``hier/active_subgoal``,
        ``hier/subgoals_reached`` (mean number of subgoals reached per episode), ``hier/reached_<i>`` (share of
        episodes that reached subgoal ``i``), and each model's keys under ``subgoal_<i>/`` (``survival_<name>/`` for a
        survival option's) (``train/loss``,
        ``train/demo_ratio``, ``rollout/ep_rew_mean`` of its pseudo-rewards per sub-episode, ``rollout/success_rate``,
        ...), every ``log_interval`` episodes.

        :param total_timesteps: Number of environment steps.
        :param callback: SB3 callback(s) called at every step.
        :param log_interval: Dump the logs every ``log_interval`` episodes (None: never).
        :param tb_log_name: Name of the tensorboard run.
        :param reset_num_timesteps: Restart the step counters (as in SB3; ForgER's forgetting schedules keep their
            position). Unlike SB3 the running episode goes on.
        :param progress_bar: Show a progress bar.
        :return: The hierarchy.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        while self.num_timesteps < total_timesteps:
            if not self._step(callback, log_interval):
                break
        callback.on_training_end()
        return self

    def _step(self, callback: BaseCallback, log_interval: Optional[int]) -> bool:
        """One environment step; the names of its locals are what callbacks see in ``self.locals``."""
        assert self.env is not None and self._collected is not None and self._inventory is not None
        active_subgoal = self._active
        model_index = self._model_of(active_subgoal)
        chosen, buffer_actions = self._select_action(active_subgoal)
        actions = self._executed(active_subgoal, chosen)  # what the env executes; the buffer stores the choice
        step_obs, rewards, dones, infos = self.env.step(actions)
        new_obs = cast(ObsDict, step_obs)  # a Dict observation space (checked at construction)
        self.num_timesteps += 1
        self._current_progress_remaining = 1.0 - float(self.num_timesteps) / float(max(self._total_timesteps, 1))
        done = bool(dones[0])
        truncated = done and bool(infos[0].get("TimeLimit.truncated", False))
        final_obs = infos[0]["terminal_observation"] if done else _unbatch(new_obs)
        # collected counts: gains only, so crafting (which consumes items) never undoes a subgoal
        previous_inventory, inventory = self._inventory, self._read_inventory(final_obs)
        gains = np.maximum(inventory - previous_inventory, 0)
        penalty = float(self._penalties(np.stack([previous_inventory, inventory]))[0])
        self._collected += gains
        self._inventory = inventory
        next_subgoal = self._route(self._collected, inventory, active_subgoal)

        pseudo_reward = 0.0
        if model_index is not None:
            pseudo_reward, reached = self._outcome(model_index, previous_inventory, inventory, penalty)
            handed_over = next_subgoal != active_subgoal
            step = self._count_step(buffer_actions, pseudo_reward)
            # the sub-episode ends at the step that meets its goal (terminated), that ends the episode (as the env
            # says) or that hands control to another model: a survival option's interruption waits (see interruption)
            if handed_over and not (reached or done) and self.interruption == "resume":
                self._interrupted[model_index] = step  # it ends where the model gets control back
            else:
                self._hand_to_model(
                    model_index, step, final_obs, new_obs, reached or handed_over or done, reached, truncated if done else True
                )
        resumed = self._end_interrupted_steps(self._model_of(next_subgoal), final_obs, new_obs, done, truncated)

        self.logger.record("hier/active_subgoal", active_subgoal)
        self._update_info_buffer(infos, dones)
        if done:
            self._episode_num += 1
            self.subgoals_reached_buffer.append(int(self.chain.active_indices(self._collected[None], self.inventory_keys)[0]))
            self._start_episode(new_obs)
            if log_interval is not None and self._episode_num % log_interval == 0:
                self._dump_logs()
        elif next_subgoal != active_subgoal:
            self._activate(next_subgoal, new_obs, resumed)
        self._last_obs = new_obs

        callback.update_locals(locals())
        if not callback.on_step():
            return False
        if model_index is not None:
            self._adapter(model_index).train_if_due()  # SB3's learn loop: once the model's train_freq is complete
        return True

    def _outcome(self, index: int, before: np.ndarray, after: np.ndarray, penalty: float) -> Tuple[float, bool]:
        """
        Model ``index``'s pseudo-reward for a step from inventory ``before`` to ``after``, and whether its goal is met
        after it (:meth:`_goal_met`).
        """
        n = len(self.chain)
        column = self.inventory_keys.index(self.chain[index].item if index < n else self.chain.survival[index - n].vital)
        change = float(after[column] - before[column])
        return (max(change, 0.0) if index < n else change) - penalty, self._goal_met(index, after)

    def _goal_met(self, index: int, inventory: np.ndarray) -> bool:
        """Whether model ``index``'s goal is met: a subgoal's target on the collected counts, an option's vital back at
        ``until``."""
        n = len(self.chain)
        if index < n:
            assert self._collected is not None
            return bool(self._collected[self.inventory_keys.index(self.chain[index].item)] >= self.chain[index].count)
        option = self.chain.survival[index - n]
        return bool(inventory[self.inventory_keys.index(option.vital)] >= option.until)

    def _end_interrupted_steps(
        self, next_model: Optional[int], final_obs: ObsDict, new_obs: ObsDict, done: bool, truncated: bool
    ) -> Optional[_ModelStep]:
        """
        End the waiting steps of interrupted models that can end after this step: every one when the episode ended
        (as the environment says, or terminated where the goal is met), one whose goal is now met (terminated), and
        the one of the model that gets control back (not an end of its sub-episode: returned, so that it goes on).
        """
        assert self._inventory is not None
        resumed = None
        for index, step in list(self._interrupted.items()):
            reached = self._goal_met(index, self._inventory)
            if not (done or reached or index == next_model):
                continue
            del self._interrupted[index]
            sub_done = done or reached
            self._hand_to_model(index, step, final_obs, new_obs, sub_done, reached, truncated if done else False)
            if not sub_done:
                resumed = step
        return resumed

    def _count_step(self, buffer_actions: np.ndarray, pseudo_reward: float) -> _ModelStep:
        """The step the model in control just took, counted in its sub-episode's statistics."""
        assert self._last_obs is not None
        self._sub_return += pseudo_reward
        self._sub_length += 1
        return _ModelStep(self._last_obs, buffer_actions, pseudo_reward, self._sub_return, self._sub_length)

    def _hand_to_model(
        self,
        index: int,
        step: _ModelStep,
        final_obs: ObsDict,
        new_obs: ObsDict,
        sub_done: bool,
        reached: bool,
        truncated: bool,
    ) -> None:
        """
        Store ``step`` in model ``index``'s buffer, ending at ``new_obs`` (at ``final_obs`` when ``sub_done``, as
        terminated when ``reached`` or not ``truncated``).
        """
        info: Dict[str, Any] = {}
        if sub_done:
            # reaching the goal is a true terminal of the model, whatever the environment does at that step
            info = episode_end_info(
                final_obs,
                truncated=not reached and truncated,
                success=reached,
                episode_return=step.sub_return,
                episode_length=step.sub_length,
                elapsed=(time.time_ns() - self.start_time) / 1e9,
            )
        # each sub-episode is one episode of the model: for ForgER's forgetting schedule and exploration decay
        self._adapter(index).store_transition(
            step.buffer_action, new_obs, step.reward, sub_done, info, self._current_progress_remaining, obs=step.obs
        )

    def _update_info_buffer(self, infos: List[Dict[str, Any]], dones: np.ndarray) -> None:
        for info, done in zip(infos, dones):
            if info.get("episode") is not None:
                self.ep_info_buffer.append(info["episode"])
            if info.get("is_success") is not None and done:
                self.ep_success_buffer.append(info["is_success"])

    def _dump_logs(self) -> None:
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, 1e-9)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        logger = self.logger
        logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        if self.ep_info_buffer:
            logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        if self.ep_success_buffer:
            logger.record("rollout/success_rate", safe_mean(list(self.ep_success_buffer)))
        logger.record("time/fps", fps)
        logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        logger.record("hier/active_subgoal", self._active)
        if self.subgoals_reached_buffer:
            reached = np.asarray(self.subgoals_reached_buffer)
            logger.record("hier/subgoals_reached", float(reached.mean()))
            for i in range(len(self.chain)):
                logger.record(f"hier/reached_{i}", float((reached > i).mean()))
        for i, model in enumerate(self.models):
            prefix = self._log_prefix(i)
            if model.ep_info_buffer:
                logger.record(prefix + "rollout/ep_rew_mean", safe_mean([info["r"] for info in model.ep_info_buffer]))
                logger.record(prefix + "rollout/ep_len_mean", safe_mean([info["l"] for info in model.ep_info_buffer]))
            if model.ep_success_buffer:
                logger.record(prefix + "rollout/success_rate", safe_mean(list(model.ep_success_buffer)))
            logger.record(prefix + "rollout/episodes", self._adapter(i).episodes)
            logger.record(prefix + "time/num_timesteps", model.num_timesteps)
        logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------------------------------------------------
    # Saving
    # ------------------------------------------------------------------------------------------------------------
    def save(self, path: PathType, include_replay_buffers: bool = False) -> None:
        """
        Save the hierarchy into the folder ``path``: ``subgoal_<i>.zip`` and ``survival_<j>.zip`` (each an SB3 zip),
        ``chain.json`` (with the survival options),
        ``hierarchy.json`` (settings and counters), ``demonstrations.npz`` and ``shared_demonstrations.npz``
        (in-memory demonstrations; a path is kept as a path) and, with ``include_replay_buffers``,
        ``subgoal_<i>_replay_buffer.pkl`` (``survival_<j>_replay_buffer.pkl``).

        The folder is written with :func:`~sb3_forger.common.files.folder_written_atomically`: under a temporary name
        of its own beside ``path`` (``.<name>.<random>.partial``), then renamed into place, so an interrupted save never
        leaves a half-written folder at ``path``; an existing folder is replaced only once the new one is complete.
        Saves running at the same time, in threads or processes, each write their own temporary folder; the last to
        finish wins. What earlier interrupted saves to ``path`` left beside it (their temporary folders and backups) is
        removed (on systems with ``fcntl``, which tells a killed save's folder from a running one's). The running
        episode is not saved: a loaded hierarchy starts a new one.

        :param path: The folder.
        :param include_replay_buffers: Also save each model's replay buffer (agent data and demonstration store).
        """
        final = pathlib.Path(path)
        if final.exists() and not final.is_dir():
            raise ValueError(f"{final} exists and is not a folder: HierarchicalForgER.save writes a folder")
        with folder_written_atomically(final, overwrite=True) as folder:
            self._write_folder(folder, include_replay_buffers)

    def _write_folder(self, folder: pathlib.Path, include_replay_buffers: bool) -> None:
        """
        Write the files of :meth:`save` into the (empty) folder ``folder``.

        :param folder: The folder.
        :param include_replay_buffers: Also save each model's replay buffer.
        """
        subgoals = []
        for i, model in enumerate(self.models):
            stem = f"subgoal_{i}" if i < len(self.chain) else f"survival_{i - len(self.chain)}"
            model.save(folder / f"{stem}.zip")
            buffer_file = None
            if include_replay_buffers and getattr(model, "replay_buffer", None) is not None:
                buffer_file = f"{stem}_replay_buffer.pkl"
                model.save_replay_buffer(folder / buffer_file)
            subgoals.append(
                {
                    "file": f"{stem}.zip",
                    "class": class_path(type(model)),
                    "given": self._given[i],
                    "demo_has_extra": self._demo_has_extra[i],
                    "replay_buffer": buffer_file,
                }
            )
        self.chain.save(folder / CHAIN_FILE)
        demonstrations = save_source(self.demonstrations, folder / DEMOS_FILE)
        shared_demonstrations = save_source(self.shared_demonstrations, folder / SHARED_DEMOS_FILE)
        meta = {
            "format": HIERARCHY_FORMAT,
            "subgoals": subgoals,
            "settings": {
                "model_class": class_path(self.model_class),
                "augmentation": self.augmentation,
                "decrease_penalty": self.decrease_penalty,
                "restrict_actions": self.restrict_actions,
                "noop_action": self.noop_action,
                "interruption": self.interruption,
                "inventory_keys": self.inventory_keys,
                "inventory_obs_key": self.inventory_obs_key,
                "ignore": self.ignore,
                "policy": self.policy if isinstance(self.policy, str) else class_path(self.policy),
                "stats_window_size": self._stats_window_size,
                "seed": self.seed,
                "verbose": self.verbose,
                "tensorboard_log": self.tensorboard_log,
            },
            "demonstrations": demonstrations,
            "shared_demonstrations": shared_demonstrations,
            "counters": {
                "num_timesteps": self.num_timesteps,
                "episode_num": self._episode_num,
                "subgoals_reached": [int(n) for n in self.subgoals_reached_buffer],
                "ep_info_buffer": [
                    {key: float(value) for key, value in info.items() if isinstance(value, (int, float, np.number))}
                    for info in self.ep_info_buffer
                ],
            },
        }
        with open(folder / META_FILE, "w", encoding="utf-8") as file:
            json.dump(meta, file, indent=2)

    def _load_source(
        self,
        source: Optional[str],
        in_folder: bool,
        file_name: str,
        observation_space: spaces.Space,
        action_space: spaces.Space,
    ) -> Tuple[Any, Optional[List[Episode]]]:
        """
        A demonstration source as :meth:`save` recorded it, already checked by :func:`saved_source_path`:
        (source, episodes). A file of the folder becomes in-memory episodes again; a path stays a path.

        :param source: Where to read the demonstrations (None: there are none).
        :param in_folder: Whether ``source`` is a file of the saved folder (in-memory demonstrations when saved).
        :param file_name: The file's name in the folder, which the errors are named after.
        :param observation_space: Observation space to validate the demonstrations against.
        :param action_space: Action space to validate them against.
        :return: The hierarchy's source (episodes or the path) and the episodes.
        """
        if source is None:
            return None, None
        episodes = self._prepare_demonstrations(source, observation_space, action_space, name=file_name.removesuffix(".npz"))
        return (episodes if in_folder else source), episodes

    @classmethod
    def load(
        cls: Type[SelfHierarchicalForgER],
        path: PathType,
        env: Optional[Union[GymEnv, str]] = None,
        device: Union[th.device, str] = "auto",
        custom_objects: Optional[Dict[str, Any]] = None,
        trusted_classes: Iterable[type] = (),
        allow_external_demonstrations: bool = False,
    ) -> SelfHierarchicalForgER:
        """
        Load a hierarchy saved with :meth:`save`. Without ``env`` it can predict; give one (or call :meth:`set_env`)
        to continue training. A ForgER model whose imitating phase has not run yet still runs it (with the
        augmentation data) at the next :meth:`learn`.

        Before anything is imported or read, every entry of ``hierarchy.json`` is checked: the files it names
        (subgoal models, replay buffers, demonstrations) must be relative paths that resolve, symbolic links
        followed, to files inside the folder; the classes it names (``"module:QualName"``) must belong to
        Stable-Baselines3, sb3-contrib or sb3_forger (off-policy algorithms, policies), or be one of
        ``trusted_classes``. A ``ValueError`` names the first entry that is not. The subgoal models' zips and replay
        buffers are still unpickled as Stable-Baselines3 does: only load folders you trust.

        :param path: The folder.
        :param env: The environment to continue training on (same spaces), or None.
        :param device: Device of the models.
        :param custom_objects: Passed to each model's ``load`` (objects to replace when unpickling).
        :param trusted_classes: Model or policy classes from other packages that ``hierarchy.json`` may name (your own
            ``OffPolicyAlgorithm`` or policy subclasses): matched by ``"module:QualName"``, never imported by name.
        :param allow_external_demonstrations: Read demonstrations the hierarchy was given as a path (kept as that path
            by :meth:`save`, so outside the folder). Off by default: a folder from elsewhere could name any file.
        :return: The hierarchy.
        """
        saved = read_saved_hierarchy(path, trusted_classes, allow_external_demonstrations)
        settings = saved.settings
        self = cls.__new__(cls)
        self._init_settings(
            settings["inventory_keys"],
            settings["inventory_obs_key"],
            settings["ignore"],
            settings["augmentation"],
            settings.get("decrease_penalty"),  # absent from hierarchies saved before it existed
            saved.policy,
            settings["stats_window_size"],
            settings["seed"],
            settings["verbose"],
            saved.tensorboard_log,
        )
        self.model_class = saved.model_class
        self.chain = SubgoalChain.load(saved.chain_path, known_items=self.inventory_keys)
        restrict_actions = settings.get("restrict_actions", False)  # absent from hierarchies saved before it existed
        noop_action = settings.get("noop_action", 0)
        # hierarchies saved before the setting existed were trained with cuts; what they do next is today's default
        self.interruption = settings.get("interruption", "resume")
        counters = saved.counters
        self.num_timesteps = int(counters["num_timesteps"])
        self._episode_num = int(counters["episode_num"])
        self.subgoals_reached_buffer.extend(counters["subgoals_reached"])
        self.ep_info_buffer.extend(counters["ep_info_buffer"])

        if len(saved.entries) != self.n_models:
            raise ValueError(
                f"{saved.meta_path} lists {len(saved.entries)} models for a chain of {len(self.chain)} subgoals and "
                f"{len(self.chain.survival)} survival options"
            )
        models: List[OffPolicyAlgorithm] = [
            cast(Type[OffPolicyAlgorithm], model_cls).load(model_file, device=device, custom_objects=custom_objects)
            for model_cls, model_file in zip(saved.model_classes, saved.model_files)
        ]
        if env is not None:
            self._set_real_env(self._wrapped_and_checked(env))
        observation_space = self.env.observation_space if self.env is not None else models[0].observation_space
        action_space = self.env.action_space if self.env is not None else models[0].action_space
        self._check_obs_space(observation_space)
        self._init_action_restriction(restrict_actions, noop_action, action_space)

        self.demonstrations, episodes = self._load_source(*saved.demonstrations, DEMOS_FILE, observation_space, action_space)
        self._slice_all(episodes)
        self.shared_demonstrations, shared = self._load_source(
            *saved.shared_demonstrations, SHARED_DEMOS_FILE, observation_space, action_space
        )
        self._shared_episodes = self._item_free(shared or [])

        self.models, self._given, self._demo_has_extra = [], [], [False] * self.n_models
        for i, (entry, model, buffer_file) in enumerate(zip(saved.entries, models, saved.buffer_files)):
            # set_env checks the model's spaces against the given environment's
            model.set_env(self._new_subgoal_env(i, observation_space, action_space))
            self.models.append(model)
            self._given.append(bool(entry["given"]))
            if buffer_file is not None:
                model.load_replay_buffer(buffer_file)
                self._demo_has_extra[i] = bool(entry.get("demo_has_extra", False))
            else:
                self._fill_demo_store(i)
        return self
