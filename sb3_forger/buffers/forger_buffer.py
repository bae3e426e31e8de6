"""The replay buffer ForgERDQN trains from: a demonstration store and an agent store, sampled as one mixture.

Each batch is drawn by stratified sampling over the unit interval split between the two stores: a share
``w_demo`` of the interval maps onto the demonstration store's priority mass and the rest onto the agent
store's. Two mixtures cover the paper's methods:

* ForgER (``demo_ratio`` given): ``w_demo`` is the forgetting schedule's current demo share;
* DQfD (``demo_ratio=None``): ``w_demo`` is the demonstrations' share of the total priority mass, which is
  exactly sampling from one prioritized buffer holding both kinds of data.

Importance-sampling weights use each item's true probability under that mixture,
``P(i) = w_buffer * p_i / sum_buffer(p)``, so they stay correct whatever the split of the batch.
"""

from typing import Any, Dict, List, NamedTuple, Optional, Sequence, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_forger.buffers.transition_store import (
    ObsArrays,
    PrioritizedTransitionStore,
    WindowTargets,
    as_obs_dict,
    from_obs_dict,
)

TensorObs = Union[th.Tensor, Dict[str, th.Tensor]]


class ForgERReplaySamples(NamedTuple):
    """A mixed batch: 1-step and n-step targets, importance weights and where each item came from."""

    observations: TensorObs
    actions: th.Tensor  # (batch,) long
    next_observations: TensorObs
    rewards: th.Tensor  # (batch,)
    discounts: th.Tensor  # gamma, or 0 after a true termination, (batch,)
    nstep_observations: TensorObs
    nstep_returns: th.Tensor  # (batch,)
    nstep_discounts: th.Tensor  # gamma ** k, or 0 after a true termination, (batch,)
    weights: th.Tensor  # importance-sampling weights, max 1, (batch,)
    margin_weights: th.Tensor  # 1 where the large-margin loss applies, (batch,)
    is_demo: th.Tensor  # (batch,) bool
    indices: np.ndarray  # flat index inside the item's own store
    from_demo: np.ndarray  # (batch,) bool, numpy twin of is_demo for priority updates


class ForgERReplayBuffer(ReplayBuffer):
    """
    Prioritized n-step replay of demonstrations and agent experience.

    It plugs into Stable-Baselines3 as ``replay_buffer_class``: ``add`` receives the agent's transitions
    from ``collect_rollouts``, demonstrations are loaded once with :meth:`set_demonstrations`, and
    ``save_replay_buffer`` / ``load_replay_buffer`` keep both stores with their priorities.

    :param buffer_size: Capacity for agent transitions (over all envs, as in SB3).
    :param observation_space: Observation space.
    :param action_space: Action space (Discrete).
    :param device: PyTorch device of the sampled tensors.
    :param n_envs: Number of parallel envs.
    :param optimize_memory_usage: Accepted for SB3 compatibility; observations are always stored once.
    :param handle_timeout_termination: Accepted for SB3 compatibility; time-limit truncations always
        bootstrap.
    :param n_step: Length of the n-step return windows.
    :param gamma: Discount factor.
    :param alpha: Priority exponent.
    :param eps_agent: Priority constant of agent transitions.
    :param eps_demo: Priority constant (bonus) of demonstration transitions.
    :param seed: Seed of the sampling random generator (saved with the buffer).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: Union[th.device, str] = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_step: int = 10,
        gamma: float = 0.99,
        alpha: float = 0.4,
        eps_agent: float = 1e-4,
        eps_demo: float = 1.0,
        seed: Optional[int] = None,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(
                f"ForgERReplayBuffer needs a Discrete action space, got {action_space}: map continuous actions "
                "to a discrete set with an ActionWrapper."
            )
        # skip ReplayBuffer.__init__: its arrays would duplicate the stores below
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device=device, n_envs=n_envs)
        self.optimize_memory_usage = optimize_memory_usage
        self.handle_timeout_termination = handle_timeout_termination
        self.n_step = n_step
        self.gamma = gamma
        self.alpha = alpha
        self.eps_agent = eps_agent
        self.eps_demo = eps_demo
        self.dict_observations = isinstance(observation_space, spaces.Dict)
        self.rng = np.random.default_rng(seed)
        self.agent = self._new_store(self.buffer_size + 1, n_envs, eps_agent)
        self.demo: Optional[PrioritizedTransitionStore] = None

    def _new_store(self, slots: int, n_envs: int, priority_eps: float) -> PrioritizedTransitionStore:
        return PrioritizedTransitionStore(
            slots,
            n_envs,
            self.observation_space,
            gamma=self.gamma,
            n_step=self.n_step,
            alpha=self.alpha,
            priority_eps=priority_eps,
        )

    # ------------------------------------------------------------------ filling
    def set_demonstrations(self, episodes: Sequence, extra_episodes: Sequence = ()) -> None:
        """
        Replace the demonstration store with ``episodes`` (margin loss on) and ``extra_episodes``
        (margin loss off, e.g. relabelled data of other subgoals).

        :param episodes: Aligned episodes (see :class:`sb3_forger.demonstrations.Episode`).
        :param extra_episodes: Episodes stored with the large-margin loss switched off.
        """
        total = sum(len(episode.acts) for episode in [*episodes, *extra_episodes])
        if total == 0:
            self.demo = None
            return
        store = self._new_store(total + 1, 1, self.eps_demo)
        store.add_episodes(episodes, margin_weight=1.0)
        store.add_episodes(extra_episodes, margin_weight=0.0)
        self.demo = store

    def add(
        self,
        obs: Union[np.ndarray, Dict[str, np.ndarray]],
        next_obs: Union[np.ndarray, Dict[str, np.ndarray]],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: List[Dict[str, Any]],
    ) -> None:
        """Store one agent transition per env (SB3's ``ReplayBuffer.add`` signature)."""
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos], dtype=bool)
        self.agent.add(
            as_obs_dict(obs, self.dict_observations),
            as_obs_dict(next_obs, self.dict_observations),
            np.asarray(action).reshape(self.n_envs),
            np.asarray(reward).reshape(self.n_envs),
            terminated=done & ~truncated,
            episode_end=done,
        )
        self.pos, self.full = self.agent.pos, self.agent.full

    def reset(self) -> None:
        """Empty the agent store (demonstrations stay)."""
        self.agent = self._new_store(self.buffer_size + 1, self.n_envs, self.eps_agent)
        self.pos, self.full = 0, False

    def size(self) -> int:
        """Number of agent transitions per env, as SB3's ``ReplayBuffer.size``."""
        return self.agent.num_transitions() // self.n_envs

    @property
    def num_demo_transitions(self) -> int:
        return self.demo.num_transitions() if self.demo is not None else 0

    # ------------------------------------------------------------------ sampling
    def demo_weight(self, demo_ratio: Optional[float]) -> float:
        """
        Share of the batch's sampling interval given to demonstrations.

        :param demo_ratio: The scheduled demo share, or None for DQfD's single-buffer mixture.
        :return: The share actually used: 1 when there is no agent data yet, 0 without demonstrations.
        """
        demo_mass = self.demo.total_priority if self.demo is not None else 0.0
        agent_mass = self.agent.total_priority
        if demo_mass <= 0.0:
            return 0.0
        if agent_mass <= 0.0:
            return 1.0
        if demo_ratio is None:
            return demo_mass / (demo_mass + agent_mass)
        return float(demo_ratio)

    def sample(  # type: ignore[override]
        self,
        batch_size: int,
        env: Optional[VecNormalize] = None,
        demo_ratio: Optional[float] = None,
        beta: float = 0.6,
    ) -> ForgERReplaySamples:
        """
        Draw a stratified prioritized batch from the demonstration/agent mixture.

        :param batch_size: Number of transitions.
        :param env: A ``VecNormalize`` wrapper to normalise observations and rewards with, if any.
        :param demo_ratio: Demo share of the batch (ForgER), or None for DQfD's single-buffer mixture.
        :param beta: Importance-sampling exponent.
        :return: The batch.
        """
        w_demo = self.demo_weight(demo_ratio)
        if w_demo == 0.0 and self.agent.total_priority <= 0.0:
            raise RuntimeError("Cannot sample: there are neither demonstrations nor agent transitions in the buffer.")
        strata = (np.arange(batch_size) + self.rng.random(batch_size)) / batch_size
        from_demo = strata < w_demo
        parts = []
        if from_demo.any():
            parts.append((self.demo, (strata[from_demo] / w_demo), w_demo))
        if not from_demo.all():
            parts.append((self.agent, (strata[~from_demo] - w_demo) / (1.0 - w_demo), 1.0 - w_demo))
        pieces = [self._gather(store, fractions, share) for store, fractions, share in parts]
        indices = np.concatenate([piece["indices"] for piece in pieces])
        batch_from_demo = np.concatenate([np.full(len(piece["indices"]), piece["store"] is self.demo) for piece in pieces])
        probabilities = np.concatenate([piece["probabilities"] for piece in pieces])
        weights = probabilities ** (-beta)
        weights /= weights.max()

        def cat_obs(name: str) -> TensorObs:
            merged = {key: np.concatenate([piece[name][key] for piece in pieces]) for key in pieces[0][name]}
            if env is not None:
                merged = as_obs_dict(env.normalize_obs(from_obs_dict(merged, self.dict_observations)), self.dict_observations)
            return self._obs_to_torch(merged)

        def cat(name: str, dtype: th.dtype = th.float32, normalize_reward: bool = False) -> th.Tensor:
            values = np.concatenate([piece[name] for piece in pieces])
            if normalize_reward and env is not None:
                values = env.normalize_reward(values)
            return th.as_tensor(values, device=self.device, dtype=dtype)

        return ForgERReplaySamples(
            observations=cat_obs("obs"),
            actions=cat("actions", th.long),
            next_observations=cat_obs("next_obs"),
            rewards=cat("rewards", normalize_reward=True),
            discounts=cat("discounts"),
            nstep_observations=cat_obs("nstep_obs"),
            nstep_returns=cat("nstep_returns", normalize_reward=True),
            nstep_discounts=cat("nstep_discounts"),
            weights=th.as_tensor(weights, device=self.device, dtype=th.float32),
            margin_weights=cat("margin_weights"),
            is_demo=th.as_tensor(batch_from_demo, device=self.device),
            indices=indices,
            from_demo=batch_from_demo,
        )

    def _gather(self, store: PrioritizedTransitionStore, fractions: np.ndarray, share: float) -> Dict[str, Any]:
        indices = store.sample_indices(fractions)
        slots, envs = store.split(indices)
        one_step: WindowTargets = store.one_step_targets(slots, envs)
        n_step: WindowTargets = store.n_step_targets(slots, envs)
        return {
            "store": store,
            "indices": indices,
            "probabilities": share * store.priorities(indices) / store.total_priority,
            "obs": store.gather_observations(slots, envs),
            "actions": store.actions[slots, envs],
            "next_obs": one_step.bootstrap_observations,
            "rewards": one_step.returns,
            "discounts": one_step.discounts,
            "nstep_obs": n_step.bootstrap_observations,
            "nstep_returns": n_step.returns,
            "nstep_discounts": n_step.discounts,
            "margin_weights": store.margin_weight[slots, envs],
        }

    def _obs_to_torch(self, obs: ObsArrays) -> TensorObs:
        tensors = {key: th.as_tensor(value, device=self.device) for key, value in obs.items()}
        return tensors if self.dict_observations else from_obs_dict(tensors, False)

    def update_priorities(self, samples: ForgERReplaySamples, td_errors: np.ndarray) -> None:
        """
        Write new priorities for exactly the items of ``samples``, each into its own store.

        :param samples: The batch the TD errors were computed on.
        :param td_errors: One TD error per item, in batch order.
        """
        td_errors = np.asarray(td_errors)
        if samples.from_demo.any():
            assert self.demo is not None
            self.demo.update_priorities(samples.indices[samples.from_demo], td_errors[samples.from_demo])
        if not samples.from_demo.all():
            self.agent.update_priorities(samples.indices[~samples.from_demo], td_errors[~samples.from_demo])
