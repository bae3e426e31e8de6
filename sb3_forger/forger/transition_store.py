"""Prioritized storage of transitions with observations stored once and n-step targets read by index.

Layout: ring arrays of shape ``(buffer_size, n_envs, ...)``. Slot ``t`` holds the observation in which the
action of slot ``t`` was taken; the next observation of a transition is simply slot ``t + 1`` of the same
env. The two cases where that is not true are handled explicitly:

* at an episode end the env has already been reset, so slot ``t + 1`` holds the first observation of the
  next episode: the real final observation is kept in a small side table (one row per episode end);
* the newest transition's next observation has no slot of its own yet: it is written to the slot of the
  write head, which therefore never holds a sampleable transition (its priority is zero).

So an image buffer costs one observation per transition plus one per episode, not two per transition.

n-step windows are read from the same arrays: a window starting at ``t`` stops at the first episode end
(inclusive), after ``n`` steps, or at the write head, whichever comes first, and never mixes envs. The
bootstrap term is dropped only on a true termination: a time-limit truncation bootstraps from the final
observation.
"""

from typing import Callable, Dict, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
from gymnasium import spaces

from sb3_forger.forger import sum_tree
from sb3_forger.forger.sum_tree import SumTree

ObsArrays = Dict[str, np.ndarray]
# key used for non-dict observation spaces, so one code path serves Box and Dict observations
SINGLE_KEY = "obs"


class TransitionBatch(NamedTuple):
    """Transitions read from a store with their 1-step and n-step targets."""

    observations: ObsArrays  # per key (3, batch, ...): s_t, the next observation, the n-step bootstrap observation
    actions: np.ndarray  # (batch,)
    rewards: np.ndarray  # r_t, (batch,)
    discounts: np.ndarray  # gamma, or 0 after a true termination, (batch,)
    nstep_returns: np.ndarray  # sum_j gamma^j r_{t+j} over the window, (batch,)
    nstep_discounts: np.ndarray  # gamma ** k, or 0 when the window ends in a true termination, (batch,)
    nstep_lengths: np.ndarray  # number of rewards k in the window, (batch,)
    margin_weights: np.ndarray  # weight of the large-margin loss, (batch,)


def observation_shapes(observation_space: spaces.Space) -> Dict[str, spaces.Space]:
    """
    Map an observation space to named sub-spaces (one per key; ``SINGLE_KEY`` for a non-dict space).

    :param observation_space: A Box, Discrete or Dict (of those) observation space.
    :return: Key -> the space of one stored observation under that key.
    """
    if isinstance(observation_space, spaces.Dict):
        return {key: _check_supported(space, key) for key, space in observation_space.spaces.items()}
    return {SINGLE_KEY: _check_supported(observation_space, SINGLE_KEY)}


def _check_supported(space: spaces.Space, key: str) -> spaces.Space:
    if isinstance(space, (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        return space
    raise ValueError(
        f"Observation space {key!r} of type {type(space).__name__} is not supported: use Box, Discrete, "
        "MultiDiscrete, MultiBinary or a Dict of those (flatten nested spaces with a gymnasium wrapper)."
    )


def _stored_shape(space: spaces.Space) -> tuple:
    if isinstance(space, spaces.Discrete):
        return ()
    return tuple(space.shape or ())


class DivergenceError(FloatingPointError, ValueError):
    """
    The Q-network diverged: a TD error is not finite. A ``ValueError`` too, so that tools that treat bad
    hyperparameters as ``ValueError`` (rl-zoo3's optuna objective prunes such trials) handle it.
    """


class PrioritizedTransitionStore:
    """
    Ring storage of transitions from ``n_envs`` parallel envs with a priority per transition.

    :param buffer_size: Number of slots per env (the write head's slot is never sampled, so at most
        ``buffer_size - 1`` transitions per env are sampleable at once).
    :param n_envs: Number of parallel envs writing one transition each per ``add``.
    :param observation_space: Observation space (Box, Discrete or Dict of those).
    :param gamma: Discount factor.
    :param n_step: Length of the n-step windows.
    :param alpha: Priority exponent: an item is sampled in proportion to ``priority ** alpha``.
    :param priority_eps: Constant added to every TD-error priority (eps_d for demonstrations, eps_a for
        agent data in the paper).
    """

    def __init__(
        self,
        buffer_size: int,
        n_envs: int,
        observation_space: spaces.Space,
        gamma: float = 0.99,
        n_step: int = 10,
        alpha: float = 0.4,
        priority_eps: float = 1e-4,
    ) -> None:
        if buffer_size < 2:
            raise ValueError(f"buffer_size must be at least 2 slots per env, got {buffer_size}")
        if n_step < 1:
            raise ValueError(f"n_step must be at least 1, got {n_step}")
        self.buffer_size = int(buffer_size)
        self.n_envs = int(n_envs)
        self.gamma = float(gamma)
        self.n_step = int(n_step)
        self.alpha = float(alpha)
        self.priority_eps = float(priority_eps)
        self.obs_spaces = observation_shapes(observation_space)
        self.observations: ObsArrays = {
            key: np.zeros((self.buffer_size, self.n_envs, *_stored_shape(space)), dtype=space.dtype)
            for key, space in self.obs_spaces.items()
        }
        self.actions = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self.rewards = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.terminated = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        self.episode_end = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        # per-transition flag: 1 where the large-margin loss applies (demonstrations), 0 elsewhere
        self.margin_weight = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        # side table of final observations: final_row[slot, env] is the row holding the observation that
        # followed an episode end at that slot, -1 where there is none
        self.final_row = np.full((self.buffer_size, self.n_envs), -1, dtype=np.int64)
        self._final_capacity = 16
        self.final_observations: ObsArrays = {
            key: np.zeros((self._final_capacity, *arr.shape[2:]), dtype=arr.dtype) for key, arr in self.observations.items()
        }
        self._final_owner = np.full(self._final_capacity, -1, dtype=np.int64)
        self._next_final_row = 0
        self.tree = SumTree(self.buffer_size * self.n_envs)
        self.max_priority = 1.0
        self.pos = 0
        self.full = False
        self._step_offsets = np.arange(self.n_step)
        self._discount_powers = self.gamma ** np.arange(self.n_step + 1)

    # ------------------------------------------------------------------ size and priorities
    def num_transitions(self) -> int:
        """Number of sampleable transitions (all envs)."""
        slots = self.buffer_size - 1 if self.full else self.pos
        return slots * self.n_envs

    @property
    def total_priority(self) -> float:
        """Sum of ``priority ** alpha`` over all sampleable transitions."""
        return self.tree.total

    def priorities(self, indices: np.ndarray) -> np.ndarray:
        """``priority ** alpha`` of the given flat indices (``slot * n_envs + env``)."""
        return self.tree[indices]

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """
        Set the priority of sampled items to ``|td_error| + priority_eps``.

        :param indices: Flat indices returned by :meth:`sample_indices`.
        :param td_errors: TD errors of those items.
        """
        priorities = np.abs(np.asarray(td_errors, dtype=np.float64)) + self.priority_eps
        if not np.all(np.isfinite(priorities)):
            raise DivergenceError(
                "Non-finite TD error in a priority update: the Q-network diverged (lower the learning rate, "
                "clip rewards or gradients)."
            )
        self.tree.update(indices, priorities**self.alpha)
        self.max_priority = max(self.max_priority, float(priorities.max(initial=0.0)))

    def mean_priority(self) -> float:
        """Mean ``priority ** alpha`` over the sampleable transitions (0 when empty)."""
        count = self.num_transitions()
        return self.tree.total / count if count else 0.0

    # ------------------------------------------------------------------ writing
    def add(
        self,
        obs: ObsArrays,
        next_obs: ObsArrays,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        episode_end: np.ndarray,
        margin_weight: float = 0.0,
    ) -> None:
        """
        Write one transition per env at the write head, with the current maximum priority.

        :param obs: Observations, one array per key, shape (n_envs, ...).
        :param next_obs: Next observations; at an episode end, the final observation (not the reset one).
        :param actions: Actions, shape (n_envs,).
        :param rewards: Rewards, shape (n_envs,).
        :param terminated: True where the episode ended by a true termination.
        :param episode_end: True where the episode ended (termination or truncation).
        :param margin_weight: Weight of the large-margin loss for these transitions.
        """
        pos = self.pos
        nxt = (pos + 1) % self.buffer_size
        for key in self.observations:
            self.observations[key][pos] = obs[key]
            self.observations[key][nxt] = next_obs[key]
        self.actions[pos] = actions
        self.rewards[pos] = rewards
        self.terminated[pos] = terminated
        self.episode_end[pos] = episode_end
        self.margin_weight[pos] = margin_weight
        ended_envs = np.flatnonzero(episode_end)
        if ended_envs.size:
            self._store_final_observations(
                np.full(ended_envs.size, pos), ended_envs, {k: v[ended_envs] for k, v in next_obs.items()}
            )
        first = pos * self.n_envs
        self.tree.update_range(first, first + self.n_envs, self.max_priority**self.alpha)
        self._advance(1)

    def add_episodes(self, episodes: Sequence, margin_weight: float = 1.0) -> None:
        """
        Append whole episodes (for ``n_envs == 1`` stores, e.g. demonstrations), vectorised per episode.

        :param episodes: Objects with ``obs`` (T+1 entries: an array, or a dict of arrays), ``acts`` (T),
            ``rews`` (T) and ``terminated`` (bool), as :class:`sb3_forger.demonstrations.Episode`.
        :param margin_weight: Weight of the large-margin loss for these transitions.
        """
        if self.n_envs != 1:
            raise ValueError("add_episodes writes a single stream: use a store with n_envs=1")
        total = sum(len(episode.acts) for episode in episodes)
        if total > self.buffer_size - 1 - self.num_transitions():
            raise ValueError(
                f"{total} transitions do not fit: the store has room for {self.buffer_size - 1 - self.num_transitions()}"
            )
        for episode in episodes:
            length = len(episode.acts)
            if length == 0:
                continue
            obs = episode.obs if isinstance(episode.obs, dict) else {SINGLE_KEY: episode.obs}
            start, stop = self.pos, self.pos + length
            for key in self.observations:
                self.observations[key][start:stop, 0] = obs[key][:-1]
                self.observations[key][stop % self.buffer_size, 0] = obs[key][-1]
            self.actions[start:stop, 0] = np.asarray(episode.acts).reshape(length)
            self.rewards[start:stop, 0] = episode.rews
            self.terminated[start:stop, 0] = False
            self.episode_end[start:stop, 0] = False
            self.episode_end[stop - 1, 0] = True
            self.terminated[stop - 1, 0] = bool(episode.terminated)
            self.margin_weight[start:stop, 0] = margin_weight
            self._store_final_observations(np.array([stop - 1]), np.array([0]), {k: v[-1:] for k, v in obs.items()})
            self.tree.update_range(start, stop, self.max_priority**self.alpha)
            self._advance(length)

    def truncate_pending(self) -> None:
        """
        Mark the newest transition of every env whose episode is still running as an episode end (a truncation,
        which bootstraps), its next observation, pending at the write head, kept as the final observation.

        After this the slot of the write head may be overwritten by an unrelated observation (an env reset).
        """
        if self.num_transitions() == 0:
            return
        last = (self.pos - 1) % self.buffer_size
        running = np.flatnonzero(~self.episode_end[last])
        if running.size == 0:
            return
        self.episode_end[last, running] = True
        self.terminated[last, running] = False
        pending = {key: arr[self.pos, running] for key, arr in self.observations.items()}
        self._store_final_observations(np.full(running.size, last), running, pending)

    def _advance(self, steps: int) -> None:
        self.pos += steps
        if self.pos >= self.buffer_size:
            self.full = True
            self.pos %= self.buffer_size
        # the head slot now holds a pending next observation, not a transition
        first = self.pos * self.n_envs
        self.tree.update_range(first, first + self.n_envs, 0.0)
        self.final_row[self.pos] = -1

    def _store_final_observations(self, slots: np.ndarray, envs: np.ndarray, final_obs: ObsArrays) -> None:
        rows = self._allocate_final_rows(slots.size)
        for key, arr in self.final_observations.items():
            arr[rows] = final_obs[key]
        self.final_row[slots, envs] = rows
        self._final_owner[rows] = slots * self.n_envs + envs

    def _allocate_final_rows(self, count: int) -> np.ndarray:
        rows = (self._next_final_row + np.arange(count)) % self._final_capacity
        owners = self._final_owner[rows]
        in_use = (owners >= 0) & (self.final_row.ravel()[np.maximum(owners, 0)] == rows)
        if not in_use.any():
            self._next_final_row = int((rows[-1] + 1) % self._final_capacity)
            return rows
        # every row of the ring still belongs to a live episode end: grow the table
        old = self._final_capacity
        self._final_capacity = max(2 * old, old + count)
        for key, arr in self.final_observations.items():
            grown = np.zeros((self._final_capacity, *arr.shape[1:]), dtype=arr.dtype)
            grown[:old] = arr
            self.final_observations[key] = grown
        self._final_owner = np.concatenate([self._final_owner, np.full(self._final_capacity - old, -1, dtype=np.int64)])
        self._next_final_row = (old + count) % self._final_capacity
        return np.arange(old, old + count)

    # ------------------------------------------------------------------ reading
    def sample_indices(self, fractions: np.ndarray) -> np.ndarray:
        """
        Map values in ``[0, 1)`` to flat indices in proportion to priority (prefix-sum search).

        :param fractions: Positions in ``[0, 1)`` of the total priority mass, shape (batch,).
        :return: Flat indices (``slot * n_envs + env``), shape (batch,).
        """
        return self.tree.find(np.asarray(fractions) * self.tree.total)

    def split(self, indices: np.ndarray) -> tuple:
        """Flat indices -> (slots, envs)."""
        return np.divmod(indices, self.n_envs)

    def gather(self, slots: np.ndarray, envs: np.ndarray) -> TransitionBatch:
        """
        Everything the loss needs about the transitions at ``(slots, envs)``, in one vectorised pass.

        n-step windows stop at the first episode end (inclusive), after ``n_step`` rewards or at the write
        head; the bootstrap discount ``gamma ** k`` is zeroed only after a true termination. Observations are
        gathered as one ``(3, batch, ...)`` block per key: the observation, the next observation (the saved
        final observation where the transition ended its episode) and the n-step bootstrap observation.

        :param slots: Slot of each transition, shape (batch,).
        :param envs: Env of each transition, shape (batch,).
        :return: The batch.
        """
        targets = np.empty((4, slots.shape[0]), dtype=np.float32)
        lengths, observations = self.gather_into(slots, envs, targets, 0)
        return TransitionBatch(
            observations={key: block.reshape(3, slots.shape[0], *block.shape[1:]) for key, block in observations.items()},
            actions=self.actions[slots, envs],
            rewards=targets[0],
            discounts=targets[1],
            nstep_returns=targets[2],
            nstep_discounts=targets[3],
            nstep_lengths=lengths,
            margin_weights=self.margin_weight[slots, envs],
        )

    def gather_into(
        self,
        slots: np.ndarray,
        envs: np.ndarray,
        targets: np.ndarray,
        column: int,
        reward_transform: Optional[Callable[[np.ndarray], np.ndarray]] = None,
    ) -> Tuple[np.ndarray, ObsArrays]:
        """
        The work of :meth:`gather`, writing the scalar targets into columns of a caller's array, so a batch drawn
        from several stores is assembled without copies.

        :param slots: Slot of each transition, shape (batch,), int64.
        :param envs: Env of each transition, shape (batch,), int64.
        :param targets: float32 array of shape (4, total), C-contiguous; rows ``r_t``, the 1-step discount,
            the n-step return and the n-step bootstrap discount of item ``i`` are written to column ``column + i``.
        :param column: First column to write.
        :param reward_transform: Applied to every reward of the windows before they are summed (e.g. a
            ``VecNormalize`` reward normalization), element-wise on an array of rewards.
        :return: The window lengths, shape (batch,), and per key the observations as ``(3 * batch, ...)``:
            ``s_t`` of every item, then the next observations, then the n-step bootstrap observations.
        """
        slots = np.ascontiguousarray(slots, dtype=np.int64)
        envs = np.ascontiguousarray(envs, dtype=np.int64)
        n = slots.shape[0]
        kernels = sum_tree._c
        if kernels is not None and reward_transform is None:
            lengths = np.empty(n, dtype=np.int64)
            rows = np.empty(3 * n, dtype=np.int64)
            final_rows = np.empty(3 * n, dtype=np.int64)
            kernels.nstep_windows(
                self.episode_end, self.terminated, self.rewards, self.final_row, slots, envs, self.buffer_size,
                self.n_envs, self.pos, self.n_step, self.gamma, self._discount_powers, targets, column, lengths, rows,
                final_rows,
            )  # fmt: skip
        else:
            lengths, rows, final_rows = self._nstep_windows_numpy(
                slots, envs, targets[:, column : column + n], reward_transform
            )
        replaced = final_rows >= 0
        observations = {}
        for key, arr in self.observations.items():
            block = arr.reshape(self.buffer_size * self.n_envs, *arr.shape[2:])[rows]
            if replaced.any():
                block[replaced] = self.final_observations[key][final_rows[replaced]]
            observations[key] = block
        return lengths, observations

    def _nstep_windows_numpy(
        self,
        slots: np.ndarray,
        envs: np.ndarray,
        targets: np.ndarray,
        reward_transform: Optional[Callable[[np.ndarray], np.ndarray]] = None,
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        # the reference implementation of the compiled nstep_windows kernel (same outputs), which also serves
        # transformed rewards: the kernel reads the stored ones
        window = (slots[:, None] + self._step_offsets) % self.buffer_size
        env_column = envs[:, None]
        ends = self.episode_end[window, env_column]
        rewards = self.rewards[window, env_column]
        if reward_transform is not None:
            rewards = np.asarray(reward_transform(rewards), dtype=np.float32).reshape(rewards.shape)
        available = (self.pos - slots) % self.buffer_size  # transitions from t up to the write head
        inside = ((np.cumsum(ends, axis=1) - ends) == 0) & (self._step_offsets < available[:, None])
        lengths = inside.sum(axis=1)
        last = (slots + lengths - 1) % self.buffer_size
        targets[0] = rewards[:, 0]
        targets[1] = np.where(self.terminated[slots, envs], 0.0, self.gamma)
        targets[2] = np.where(inside, rewards, 0.0) @ self._discount_powers[: self.n_step]
        targets[3] = np.where(self.terminated[last, envs], 0.0, self._discount_powers[lengths])

        # s_t, s_{t+1}, s_{t+k}; where an episode ended there, its saved final observation replaces the reset one
        read_slots = np.concatenate([slots, (slots + 1) % self.buffer_size, (last + 1) % self.buffer_size])
        rows = read_slots * self.n_envs + np.concatenate([envs, envs, envs])
        final_rows = np.full(3 * slots.shape[0], -1, dtype=np.int64)
        for part, at in ((1, slots), (2, last)):
            ended = self.episode_end[at, envs]
            final_rows[part * slots.shape[0] : (part + 1) * slots.shape[0]][ended] = self.final_row[at[ended], envs[ended]]
        return lengths, rows, final_rows


def as_obs_dict(obs: Union[np.ndarray, ObsArrays]) -> ObsArrays:
    """Wrap a non-dict observation batch under ``SINGLE_KEY`` so stores see one format."""
    return dict(obs) if isinstance(obs, dict) else {SINGLE_KEY: obs}


def from_obs_dict(obs: ObsArrays, dict_space: bool) -> Union[np.ndarray, ObsArrays]:
    """Inverse of :func:`as_obs_dict`."""
    return obs if dict_space else obs[SINGLE_KEY]
