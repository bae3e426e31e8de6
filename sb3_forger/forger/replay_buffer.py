"""The replay buffer ForgERDQN trains from: a demonstration store and an agent store, sampled as one mixture.

Each batch is drawn by stratified sampling over the unit interval split between the two stores: a share
``w_demo`` of the interval maps onto the demonstration store's priority mass and the rest onto the agent
store's. Two mixtures cover the paper's methods:

* ForgER (``demo_ratio`` given): ``w_demo`` is the forgetting schedule's current demo share;
* DQfD (``demo_ratio=None``): ``w_demo`` is the demonstrations' share of the total priority mass, which is
  exactly sampling from one prioritized buffer holding both kinds of data.

Importance-sampling weights (``importance_weights``):

* ``"buffer"`` (ForgER's default): an item's weight corrects only for prioritization inside its own store,
  ``(N_b * p_i / sum_b p) ** -beta``, so that in expectation the loss is ``w * (demonstration loss) + (1 - w) *
  (agent loss)``: the forgetting schedule sets the demonstrations' share of the gradient, not only of the batch;
* ``"mixture"``: the weight uses the item's probability under the whole mixture, ``P(i) = w_b * p_i / sum_b p``,
  ``(N * P(i)) ** -beta``. At ``beta = 1`` the expected gradient is then the uniform average over both stores
  whatever ``w`` is, which undoes the schedule (kept for the ablation).

In DQfD's single-buffer mixture both formulas are standard PER weights over one buffer. Weights are divided by the
batch maximum.

Rewards can be multiplied by a ``reward_scale`` (the same for both stores) and normalised by a ``VecNormalize``
wrapper; both act on each reward before the n-step sum, so the n-step return stays a discounted sum of the
1-step rewards the loss sees.
"""

from typing import Any, Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_forger.common.type_aliases import TensorObs
from sb3_forger.forger.transition_store import SINGLE_KEY, PrioritizedTransitionStore, as_obs_dict, from_obs_dict

IMPORTANCE_WEIGHTS = ("buffer", "mixture")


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
    indices: np.ndarray  # flat index inside the item's own store
    from_demo: np.ndarray  # (batch,) bool: which store each item came from (priority updates, logging)


class ForgERReplayBuffer(ReplayBuffer):
    """
    Prioritized n-step replay of demonstrations and agent experience.

    It plugs into Stable-Baselines3 as ``replay_buffer_class``: ``add`` receives the agent's transitions
    from ``collect_rollouts``, demonstrations are loaded once with :meth:`set_demonstrations`, and
    ``save_replay_buffer`` / ``load_replay_buffer`` keep both stores with their priorities.

    It is a ``ReplayBuffer`` because SB3's ``load_replay_buffer`` accepts nothing else, but it does not run
    ``ReplayBuffer.__init__``: that would allocate SB3's observation arrays beside the two stores that hold the data.
    ``sample(batch_size, env)`` works as SB3's does (a DQfD-style mixture at ``beta = 0.6``); the keyword arguments
    it adds are what the forgetting schedule and the loss pass each step.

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
    :param importance_weights: ``"buffer"`` (correct for prioritization inside each store) or ``"mixture"``
        (correct for the item's probability under the whole mixture), see the module docstring.
    """

    # defaults for buffers pickled before these attributes existed
    importance_weights: str = "buffer"
    transitions_added: int = 0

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
        importance_weights: str = "buffer",
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(
                f"ForgERReplayBuffer needs a Discrete action space, got {action_space}: map continuous actions "
                "to a discrete set with an ActionWrapper."
            )
        if importance_weights not in IMPORTANCE_WEIGHTS:
            raise ValueError(f"importance_weights={importance_weights!r} is not one of {list(IMPORTANCE_WEIGHTS)}.")
        # skip ReplayBuffer.__init__: its arrays would duplicate the stores below
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device=device, n_envs=n_envs)
        # as SB3's ReplayBuffer: buffer_size is the total over envs, each env gets its share of the slots
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.importance_weights = importance_weights
        self.transitions_added = 0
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
        """
        Store one agent transition per env (SB3's ``ReplayBuffer.add`` signature).

        :raises ValueError: If a reward or observation is not finite (NaN or infinite), before anything is stored.
        """
        reward = np.asarray(reward).reshape(self.n_envs)
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        self._check_finite("reward", reward)
        self._check_finite("observation", obs)
        self._check_finite("next observation", next_obs)
        truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos], dtype=bool)
        self.agent.add(
            as_obs_dict(obs),
            as_obs_dict(next_obs),
            np.asarray(action).reshape(self.n_envs),
            reward,
            terminated=done & ~truncated,
            episode_end=done,
        )
        self.transitions_added += 1
        self.pos, self.full = self.agent.pos, self.agent.full

    def _check_finite(self, what: str, values: Union[np.ndarray, Dict[str, np.ndarray]]) -> None:
        for key, array in as_obs_dict(values).items():  # type: ignore[arg-type]
            array = np.asarray(array)
            if not np.issubdtype(array.dtype, np.inexact):
                continue  # integer and boolean data (images, discrete observations) are always finite
            finite = np.isfinite(array.reshape(self.n_envs, -1)).all(axis=1)
            if not finite.all():
                env_index = int(np.flatnonzero(~finite)[0])
                part = f" ({key!r})" if self.dict_observations else ""
                raise ValueError(
                    f"The env returned a non-finite {what}{part} in env {env_index} at its step {self.transitions_added + 1} "
                    "of this buffer: NaN or infinite values would reach the Q-network. Fix the env, or wrap it to "
                    "clip or replace such values before training."
                )

    def truncate_pending_episodes(self) -> None:
        """
        End every env's unfinished episode at its last stored transition, as a time-limit truncation.

        Called before the env is reset outside of an episode end (a new ``learn()``): the reset observation then
        overwrites the slot that held the last transition's next observation, so that observation is kept as the
        episode's final observation and n-step windows stop there, bootstrapping from it.
        """
        self.agent.truncate_pending()

    def reset(self) -> None:
        """Empty the agent store (demonstrations stay)."""
        self.agent = self._new_store(self.buffer_size + 1, self.n_envs, self.eps_agent)
        self.pos, self.full = 0, False
        self.transitions_added = 0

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
        reward_scale: float = 1.0,
    ) -> ForgERReplaySamples:
        """
        Draw a stratified prioritized batch from the demonstration/agent mixture.

        :param batch_size: Number of transitions.
        :param env: A ``VecNormalize`` wrapper to normalise observations and rewards with, if any.
        :param demo_ratio: Demo share of the batch (ForgER), or None for DQfD's single-buffer mixture.
        :param beta: Importance-sampling exponent.
        :param reward_scale: Factor applied to every reward (after ``env``'s normalization) before the n-step sums.
        :return: The batch.
        """
        w_demo = self.demo_weight(demo_ratio)
        if w_demo == 0.0 and self.agent.total_priority <= 0.0:
            raise RuntimeError("Cannot sample: there are neither demonstrations nor agent transitions in the buffer.")
        strata = (np.arange(batch_size) + self.rng.random(batch_size)) / batch_size
        # strata are sorted, so the demonstration items are the first n_demo of the batch
        from_demo = strata < w_demo
        n_demo = int(from_demo.sum())
        parts: List[Tuple[PrioritizedTransitionStore, np.ndarray, float]] = []
        if n_demo:
            assert self.demo is not None  # w_demo > 0 only with demonstrations
            parts.append((self.demo, strata[:n_demo] / w_demo, w_demo))
        if n_demo < batch_size:
            parts.append((self.agent, (strata[n_demo:] - w_demo) / (1.0 - w_demo), 1.0 - w_demo))
        # "buffer" weights correct each store for its own prioritization; "mixture" weights (and DQfD's one buffer,
        # where both are the same) use the probability under the whole mixture, scaled by the total count
        per_buffer = self.importance_weights == "buffer" and demo_ratio is not None
        total_transitions = self.num_demo_transitions + self.agent.num_transitions()
        # VecNormalize clips each reward, so it acts before the n-step sum; the scale is linear and acts after it
        reward_transform = env.normalize_reward if env is not None and env.norm_reward else None
        # rows: r_t, 1-step discount, n-step return, n-step discount (written by the stores), margin weight, IS weight
        scalars = np.empty((6, batch_size), dtype=np.float32)
        indices, inverse_weights, blocks, actions = [], [], [], []
        column = 0
        for store, fractions, share in parts:
            store_indices = store.sample_indices(fractions)
            slots, envs = store.split(store_indices)
            indices.append(store_indices)
            probability_in_store = store.priorities(store_indices) / store.total_priority
            count = store.num_transitions() if per_buffer else share * total_transitions
            inverse_weights.append(count * probability_in_store)
            blocks.append(store.gather_into(slots, envs, scalars[:4], column, reward_transform)[1])
            actions.append(store.actions[slots, envs])
            scalars[4, column : column + len(slots)] = store.margin_weight[slots, envs]
            column += len(slots)
        weights = np.concatenate(inverse_weights) ** (-beta)
        scalars[5] = weights / weights.max()
        if reward_scale != 1.0:
            scalars[[0, 2]] *= np.float32(reward_scale)

        # per key (3 * batch, ...) rows s, s', s+n; with two stores, each store's rows are regrouped by kind
        observations = {
            key: (
                blocks[0][key]
                if len(blocks) == 1
                else np.concatenate([block[key].reshape(3, -1, *block[key].shape[1:]) for block in blocks], axis=1).reshape(
                    3 * batch_size, *blocks[0][key].shape[1:]
                )
            )
            for key in blocks[0]
        }
        if env is not None:
            observations = as_obs_dict(env.normalize_obs(from_obs_dict(observations, self.dict_observations)))
        # one tensor per key for s, s' and s+n, split into views: the loss evaluates s' and s+n in one forward pass
        obs_tensors = {key: th.as_tensor(value, device=self.device).split(batch_size) for key, value in observations.items()}
        obs, next_obs, nstep_obs = (
            {key: views[i] for key, views in obs_tensors.items()} if self.dict_observations else obs_tensors[SINGLE_KEY][i]
            for i in range(3)
        )
        rewards, discounts, nstep_returns, nstep_discounts, margin_weights, weights_t = th.as_tensor(
            scalars, device=self.device
        )
        return ForgERReplaySamples(
            observations=obs,
            actions=th.as_tensor(np.concatenate(actions), device=self.device),
            next_observations=next_obs,
            rewards=rewards,
            discounts=discounts,
            nstep_observations=nstep_obs,
            nstep_returns=nstep_returns,
            nstep_discounts=nstep_discounts,
            weights=weights_t,
            margin_weights=margin_weights,
            indices=np.concatenate(indices),
            from_demo=from_demo,
        )

    def update_priorities(self, samples: ForgERReplaySamples, td_errors: np.ndarray) -> None:
        """
        Write new priorities for exactly the items of ``samples``, each into its own store.

        :param samples: The batch the TD errors were computed on.
        :param td_errors: One TD error per item, in batch order.
        """
        td_errors = np.asarray(td_errors)
        # a batch holds its demonstration items first (see sample), so each store's items are one slice
        n_demo = int(np.count_nonzero(samples.from_demo))
        if n_demo:
            assert self.demo is not None
            self.demo.update_priorities(samples.indices[:n_demo], td_errors[:n_demo])
        if n_demo < len(td_errors):
            self.agent.update_priorities(samples.indices[n_demo:], td_errors[n_demo:])
