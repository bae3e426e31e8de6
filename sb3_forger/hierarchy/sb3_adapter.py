"""
The one place where :class:`~sb3_forger.hierarchy.HierarchicalForgER` relies on Stable-Baselines3's internals.

A hierarchy runs several off-policy models on one stream of experience, so no model can run its own ``learn()``:
``OffPolicyAlgorithm.collect_rollouts`` steps the model's own environment and counts its own steps. The hierarchy
instead replays, one step at a time for the active model, what ``learn()`` and ``collect_rollouts()`` do, and that
needs members SB3 does not document as public. They are used here and nowhere else:

- :class:`SB3OffPolicyAdapter` wraps one model with what the hierarchy needs (:meth:`~SB3OffPolicyAdapter.start_learning`,
  :meth:`~SB3OffPolicyAdapter.choose_action`, :meth:`~SB3OffPolicyAdapter.store_transition`,
  :meth:`~SB3OffPolicyAdapter.train_if_due`, ...). Each method says which private member it relies on and why;
- :class:`SubgoalVecEnv` is the environment each model is built on, which exists only because SB3 needs one
  (``_setup_learn`` resets it, ``set_env``/``load`` check its spaces);
- :class:`SubgoalLogger` routes a model's log keys into the hierarchy's logger;
- :func:`wrap_env` wraps an environment as SB3 does for a model (``BaseAlgorithm._wrap_env``);
- :func:`episode_end_info` writes the ``info`` dict that SB3's buffers and episode statistics read at an episode end.

Checked against Stable-Baselines3 2.2.1 (gymnasium 0.29) and 2.9.2 (gymnasium 1.4): every member used here has the
same name, signature and meaning in both (``tests/test_sb3_adapter.py`` checks each method on both stacks). A later
SB3 that renames or changes one of them needs changes in this module only.
"""

import copy
from typing import Any, Callable, Dict, List, Optional, Tuple, Type, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.logger import INFO, Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, TrainFreq
from stable_baselines3.common.utils import should_collect_more_steps
from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "SB3_VERSIONS_CHECKED",
    "SB3OffPolicyAdapter",
    "SubgoalLogger",
    "SubgoalVecEnv",
    "episode_end_info",
    "wrap_env",
]

SB3_VERSIONS_CHECKED = ("2.2.1", "2.9.2")
"""The Stable-Baselines3 versions whose internals this module was checked against."""

Obs = Union[np.ndarray, Dict[str, np.ndarray]]
"""A batched observation of one env, as a ``VecEnv`` returns it (a Dict of arrays for Dict spaces)."""


def wrap_env(env: Union[GymEnv, str], verbose: int) -> VecEnv:
    """
    The environment as Stable-Baselines3 wraps it for a model: made from its id if a string, then ``Monitor``,
    ``DummyVecEnv`` and ``VecTransposeImage`` (channel-last images) where needed.

    Relies on ``BaseAlgorithm._wrap_env`` (a private static method, same signature in 2.2.1 and 2.9.2): the hierarchy's
    real environment must be wrapped exactly as the models' would be, so that their spaces (images channel-first)
    match it.

    :param env: A gymnasium env, its id, or a ``VecEnv``.
    :param verbose: Verbosity level (1: SB3 prints the wrappers it adds).
    :return: The wrapped environment.
    """
    return BaseAlgorithm._wrap_env(maybe_make_env(env, verbose), verbose, monitor_wrapper=True)


def episode_end_info(
    final_obs: Any, truncated: bool, success: bool, episode_return: float, episode_length: int, elapsed: float
) -> Dict[str, Any]:
    """
    The ``info`` dict of the step that ends an episode, with the keys Stable-Baselines3 reads there.

    - ``"terminal_observation"``: the episode's last observation; ``_store_transition`` stores it as the next
      observation (a ``VecEnv`` has already reset, so the step's observation is the next episode's first);
    - ``"TimeLimit.truncated"``: the replay buffer's timeout handling (``handle_timeout_termination``) keeps
      bootstrapping from a truncated step;
    - ``"is_success"`` and ``"episode"`` (``r``, ``l``, ``t`` as ``Monitor`` writes them): ``_update_info_buffer``
      appends them to ``ep_success_buffer`` and ``ep_info_buffer``.

    :param final_obs: The episode's last observation (not batched).
    :param truncated: Whether the episode was cut (time limit) rather than terminated.
    :param success: Whether the episode reached its goal.
    :param episode_return: The episode's return.
    :param episode_length: The episode's number of steps.
    :param elapsed: Seconds since training started (``Monitor``'s ``t``).
    :return: The info dict.
    """
    return {
        "terminal_observation": final_obs,
        "TimeLimit.truncated": bool(truncated),
        "is_success": bool(success),
        "episode": {"r": episode_return, "l": episode_length, "t": round(elapsed, 6)},
    }


class SB3OffPolicyAdapter:
    """
    One Stable-Baselines3 off-policy model, driven one step at a time from outside its own ``learn()``.

    The methods reproduce, in order, what ``OffPolicyAlgorithm.learn`` and ``collect_rollouts`` do around each
    ``env.step`` (the environment is stepped by the caller): :meth:`start_learning` once per ``learn()``, then per
    step :meth:`choose_action`, :meth:`store_transition` (which records the episode statistics) and
    :meth:`train_if_due`. :meth:`begin_sub_episode` gives the model the observation its next step starts from when
    the caller hands control to it. The steps and episodes collected since the last training (``collect_rollouts``'s
    ``num_collected_steps`` / ``num_collected_episodes``) are kept here, across ``learn()`` calls: a model may get few
    steps of each call.

    :param model: The model. Its environment must be a one-env ``VecEnv`` that it never steps itself (a
        :class:`SubgoalVecEnv`) and that is no ``VecNormalize``.
    """

    def __init__(self, model: OffPolicyAlgorithm) -> None:
        self.model = model
        self.rollout_steps = 0
        """Steps stored since the model last trained (or since this adapter was made)."""
        self.rollout_episodes = 0
        """Episodes ended since the model last trained (or since this adapter was made)."""

    def log_to(self, parent: Logger, prefix: str) -> None:
        """
        Make the model write its logs to ``parent`` with every key prefixed (``BaseAlgorithm.set_logger``, public).

        :param parent: The caller's logger.
        :param prefix: The prefix, e.g. ``"subgoal_0/"``.
        """
        self.model.set_logger(SubgoalLogger(parent, prefix))

    def start_learning(
        self, total_timesteps: int, reset_num_timesteps: bool, tb_log_name: str, progress_bar: bool, progress_remaining: float
    ) -> None:
        """
        The model's own set-up of a ``learn()`` call, then the caller's progress and evaluation mode.

        Relies on ``_setup_learn`` (``OffPolicyAlgorithm`` and ``BaseAlgorithm``, same in 2.2.1 and 2.9.2): it resets
        ``num_timesteps``, ``_episode_num``, ``ep_info_buffer`` and ``ep_success_buffer`` with
        ``reset_num_timesteps`` (else adds ``num_timesteps`` to ``total_timesteps``), sets ``start_time``,
        ``_total_timesteps`` and ``_num_timesteps_at_start``, resets its environment into ``_last_obs`` (so the
        model's :class:`SubgoalVecEnv` returns the caller's current observation) and configures the logger unless
        one was set. Subclasses extend it: :class:`~sb3_forger.ForgERDQN` runs its remaining imitating phase there.
        No callback is passed: the caller runs the callbacks of its own ``learn()``.

        Then sets ``_current_progress_remaining`` (see :meth:`set_progress_remaining`) and puts the policy in
        evaluation mode, as ``collect_rollouts`` does before stepping.

        :param total_timesteps: The caller's step budget (as given to its ``learn()``, offset by its own count).
        :param reset_num_timesteps: Restart the model's step and episode counters.
        :param tb_log_name: Name of the tensorboard run.
        :param progress_bar: Passed on (ForgER's imitating phase shows a progress bar with it).
        :param progress_remaining: The caller's progress, from 1 (start) to 0 (end of its budget).
        """
        self.model._setup_learn(total_timesteps, None, reset_num_timesteps, tb_log_name, progress_bar)
        self.set_progress_remaining(progress_remaining)
        self.model.policy.set_training_mode(False)

    def set_progress_remaining(self, progress_remaining: float) -> None:
        """
        Set the progress the model's schedules read.

        Relies on ``_current_progress_remaining`` (``BaseAlgorithm``): ``_update_learning_rate`` (in ``train``), DQN's
        ``_on_step`` (exploration fraction) and ForgER's PER beta read it. ``collect_rollouts`` computes it from the
        model's own ``num_timesteps`` with ``_update_current_progress_remaining``; a model driven here does not know
        how many steps it will get, so the caller's progress is written directly (which also allows a budget of 0,
        where ``_update_current_progress_remaining`` would divide by zero).

        :param progress_remaining: From 1 (start) to 0 (end of the budget).
        """
        self.model._current_progress_remaining = progress_remaining

    def begin_sub_episode(self, obs: Obs) -> None:
        """
        Give the model the first observation of its next (sub-)episode, as a ``VecEnv`` reset would.

        Relies on ``_last_obs`` (what ``_sample_action`` acts on and ``_store_transition`` stores as the transition's
        observation), ``_last_original_obs`` (its unnormalised copy) and ``_last_episode_starts`` (``BaseAlgorithm``,
        same in 2.2.1 and 2.9.2). ``_last_obs`` also tells ForgER's ``_setup_learn`` whether an episode is running.

        :param obs: The observation, batched for one env.
        """
        self.model._last_obs = obs
        self.model._last_original_obs = obs
        self.model._last_episode_starts = np.ones((1,), dtype=bool)

    def choose_action(self, obs: Obs) -> Tuple[np.ndarray, np.ndarray]:
        """
        The model's exploring action at ``obs``: the environment's action and the one to store in the replay buffer.

        Relies on ``_sample_action(learning_starts, action_noise, n_envs)`` (``OffPolicyAlgorithm``, same in 2.2.1 and
        2.9.2): a uniformly random action while ``num_timesteps < learning_starts`` (the warm-up), else
        ``predict(_last_obs, deterministic=False)`` (DQN: epsilon-greedy with ``exploration_rate``); Box actions are
        scaled to [-1, 1] for the buffer. ``_last_obs`` is set to ``obs`` first, so that the next
        :meth:`store_transition` stores ``obs`` as the transition's observation.

        :param obs: The current observation, batched for one env.
        :return: ``(action, buffer_action)``, each batched for one env.
        """
        self.model._last_obs = obs
        return self.model._sample_action(self.model.learning_starts, None, 1)

    def record_episode_info(self, info: Dict[str, Any], done: bool) -> None:
        """
        Add a step's episode statistics to the model's ``ep_info_buffer`` and ``ep_success_buffer``.

        Relies on ``_update_info_buffer(infos, dones)`` (``BaseAlgorithm``, same in 2.2.1 and 2.9.2): ``info["episode"]``
        is appended to ``ep_info_buffer`` whenever present, ``info["is_success"]`` to ``ep_success_buffer`` only when
        ``done`` (see :func:`episode_end_info`).

        :param info: The step's info dict.
        :param done: Whether the step ends the episode.
        """
        self.model._update_info_buffer([info], np.array([done]))

    def store_transition(
        self,
        buffer_action: np.ndarray,
        new_obs: Obs,
        reward: float,
        done: bool,
        info: Dict[str, Any],
        progress_remaining: float,
        obs: Optional[Obs] = None,
    ) -> None:
        """
        Hand one step to the model, as ``collect_rollouts`` does after ``env.step``: count it, record its episode
        statistics (:meth:`record_episode_info`), store it in the replay buffer, update the progress
        (:meth:`set_progress_remaining`), run ``_on_step`` and count the episode end.

        Relies on:

        - ``num_timesteps += 1``: the model's warm-up (``learning_starts``), ``train_freq`` and ForgER's forgetting
          schedule count the model's own steps;
        - ``_store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)`` (``OffPolicyAlgorithm``,
          same in 2.2.1 and 2.9.2): stores ``(_last_obs, next_obs, buffer_action, reward, done)`` with ``next_obs`` the
          ``info["terminal_observation"]`` when ``done`` (else ``new_obs``), passes ``info`` on to the buffer (whose
          timeout handling reads ``"TimeLimit.truncated"``), then sets ``_last_obs = new_obs``. With ``done`` the
          caller gives the model its next observation with :meth:`begin_sub_episode`;
        - ``_on_step()``: DQN's target-network updates (every ``target_update_interval`` of the model's own steps,
          counted in ``_n_calls``) and exploration rate; ForgER's per-episode exploration decay;
        - ``_episode_num += 1`` at an episode end: ``collect_rollouts`` counts episodes there (``_episode_num`` is what
          ForgER's ``num_episodes``, its forgetting schedule and exploration decay read).

        :param buffer_action: The action to store (the second value of :meth:`choose_action`).
        :param new_obs: The observation after the step, batched for one env (the next episode's first when ``done``
            and the environment has reset).
        :param reward: The reward to store.
        :param done: Whether the step ends the model's episode (terminated or truncated, as ``info`` says).
        :param info: The step's info dict: ``{}`` within an episode, :func:`episode_end_info` at its end.
        :param progress_remaining: The caller's progress after the step, from 1 to 0.
        :param obs: The observation the step started from, batched for one env: set as ``_last_obs`` (and
            ``_last_original_obs``) first, for a step stored later than the model took it. None: the model's
            ``_last_obs``, the observation of the last :meth:`choose_action`.
        """
        model = self.model
        if obs is not None:
            model._last_obs, model._last_original_obs = obs, obs
        dones = np.array([done])
        model.num_timesteps += 1
        self.record_episode_info(info, done)
        assert model.replay_buffer is not None
        model._store_transition(
            model.replay_buffer, buffer_action, new_obs, np.array([reward], dtype=np.float32), dones, [info]
        )
        self.set_progress_remaining(progress_remaining)
        model._on_step()
        self.rollout_steps += 1
        if done:
            model._episode_num += 1
            self.rollout_episodes += 1

    def train_if_due(self) -> bool:
        """
        Train once the model's ``train_freq`` worth of steps (or episodes) is stored, as ``OffPolicyAlgorithm.learn``
        does after each ``collect_rollouts``.

        When ``train_freq`` is complete the collected counts restart, and the model trains if its ``num_timesteps``
        is past ``learning_starts``: ``train(batch_size, gradient_steps)`` with ``gradient_steps`` the model's own, or
        the number of steps collected when it is negative (none when it is 0). ``train`` is public; the
        ``num_timesteps > learning_starts`` rule and the evaluation mode afterwards (``collect_rollouts`` sets it before
        its next step) are what SB3's loop does, in 2.2.1 and 2.9.2.

        :return: Whether the model ran gradient steps.
        """
        model = self.model
        assert isinstance(model.train_freq, TrainFreq)  # converted by the model's _setup_model
        if should_collect_more_steps(model.train_freq, self.rollout_steps, self.rollout_episodes):
            return False
        collected_steps = self.rollout_steps
        self.rollout_steps = self.rollout_episodes = 0
        if not (model.num_timesteps > 0 and model.num_timesteps > model.learning_starts):
            return False
        gradient_steps = model.gradient_steps if model.gradient_steps >= 0 else collected_steps
        if gradient_steps <= 0:
            return False
        model.train(batch_size=model.batch_size, gradient_steps=gradient_steps)
        model.policy.set_training_mode(False)
        return True

    @property
    def episodes(self) -> int:
        """
        The model's episode count: ForgER's ``num_episodes`` (over all ``learn()`` calls), else SB3's private
        ``_episode_num`` (episodes since the last ``learn(reset_num_timesteps=True)``; SB3 has no public counter).
        """
        return getattr(self.model, "num_episodes", self.model._episode_num)


class SubgoalVecEnv(VecEnv):
    """
    The environment a model driven by an :class:`SB3OffPolicyAdapter` is built on: one env with the spaces of the
    caller's (wrapped) environment, which exists only because SB3 needs one.

    The model never steps it: the caller steps the real environment and hands each transition to the model.
    ``reset()`` (called by SB3's ``_setup_learn``) returns the caller's current observation without touching the real
    environment; attribute queries (``get_attr``, ``env_method``, ...) go to the real environment.

    :param index: The model's index (subgoal of the chain), for the errors.
    :param observation_space: Observation space (of the wrapped real environment: images channel-first).
    :param action_space: Action space.
    :param current_obs: Returns the caller's current observation (None while none is running).
    :param real_env: Returns the real environment (None where there is none, e.g. loaded without one).
    """

    def __init__(
        self,
        index: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        current_obs: Callable[[], Optional[Obs]],
        real_env: Callable[[], Optional[VecEnv]],
    ) -> None:
        self.index = index
        self._current_obs = current_obs
        self._real_env = real_env
        super().__init__(1, observation_space, action_space)

    def reset(self) -> Obs:
        obs = self._current_obs()
        if obs is None:
            raise RuntimeError(
                f"subgoal {self.index}'s environment has no current observation: subgoal models are stepped by "
                "HierarchicalForgER.learn(), not by their own learn()"
            )
        return copy.deepcopy(obs)  # SB3 may keep it; the caller's observation stays its own

    def step_async(self, actions: np.ndarray) -> None:
        raise RuntimeError(
            f"subgoal {self.index}'s model cannot step its environment itself: train the hierarchy with "
            "HierarchicalForgER.learn(), evaluate it with HierarchicalForgER.predict() on the real environment"
        )

    def step_wait(self) -> Any:
        raise RuntimeError("SubgoalVecEnv cannot be stepped: use HierarchicalForgER.learn()")

    def close(self) -> None:
        pass  # the caller owns (and closes) the real environment

    def seed(self, seed: Optional[int] = None) -> List[Optional[int]]:
        return [None]  # the caller seeds the real environment once, not once per model

    def get_attr(self, attr_name: str, indices: Any = None) -> List[Any]:
        real = self._real_env()
        if real is None:
            if attr_name == "render_mode":  # asked by SB3 when a model is built or loaded
                return [None]
            raise AttributeError(f"subgoal {self.index}'s environment has no real environment (load with env=...)")
        return real.get_attr(attr_name, indices)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        real = self._real_env()
        if real is not None:
            real.set_attr(attr_name, value, indices)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> List[Any]:
        real = self._real_env()
        if real is None:
            raise AttributeError(f"subgoal {self.index}'s environment has no real environment (load with env=...)")
        return real.env_method(method_name, *method_args, indices=indices, **method_kwargs)

    def env_is_wrapped(self, wrapper_class: Type[gym.Wrapper], indices: Any = None) -> List[bool]:
        real = self._real_env()
        return real.env_is_wrapped(wrapper_class, indices) if real is not None else [False]


class SubgoalLogger(Logger):
    """
    The logger a driven model writes to: every key goes to the caller's logger as ``<prefix><key>``.

    Overrides the ``Logger`` methods that models call (``record``, ``record_mean``, ``dump``, ``log``, ``close``; the
    ``debug``/``info``/``warn``/``error`` helpers go through ``log``), the same set in 2.2.1 and 2.9.2.

    :param parent: The caller's logger.
    :param prefix: The key prefix, e.g. ``"subgoal_0/"``.
    """

    def __init__(self, parent: Logger, prefix: str) -> None:
        super().__init__(folder=parent.get_dir(), output_formats=[])
        self.parent = parent
        self.prefix = prefix
        self.level = parent.level

    def record(self, key: str, value: Any, exclude: Optional[Union[str, Tuple[str, ...]]] = None) -> None:
        self.parent.record(self.prefix + key, value, exclude)

    def record_mean(self, key: str, value: Optional[float], exclude: Optional[Union[str, Tuple[str, ...]]] = None) -> None:
        self.parent.record_mean(self.prefix + key, value, exclude)

    def dump(self, step: int = 0) -> None:
        # only ForgER's imitating phase dumps from inside a model (a driven model's _dump_logs never runs)
        self.parent.dump(step)

    def log(self, *args: Any, level: int = INFO) -> None:
        self.parent.log(*args, level=level)

    def close(self) -> None:
        pass  # the caller's logger is closed by its owner
