import contextlib
import io
import os
import pathlib
from typing import Any, Callable, ClassVar, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Type, TypeVar, Union

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import configure_logger, polyak_update

from sb3_forger.common.checks import check_choice, check_range
from sb3_forger.common.files import write_file_atomically
from sb3_forger.common.type_aliases import TensorObs
from sb3_forger.datasets import ensure_dataset, is_dataset_name
from sb3_forger.demonstrations import load_demonstrations, match_image_layout, validate_demonstrations
from sb3_forger.dqn.policies import CnnPolicy, ForgERPolicy, MlpPolicy, MultiInputPolicy
from sb3_forger.forger.replay_buffer import IMPORTANCE_WEIGHTS, ForgERReplayBuffer, ForgERReplaySamples
from sb3_forger.forger.schedules import DemoRatioSchedule, parse_demo_ratio
from sb3_forger.forger.transition_store import DivergenceError
from sb3_forger.minari_datasets import is_minari_source

SelfForgERDQN = TypeVar("SelfForgERDQN", bound="ForgERDQN")

DemonstrationSource = Union[str, Sequence[Any], None]
StepTerms = Dict[str, Union[th.Tensor, float]]  # what one gradient step reports for logging
BUFFER_MODES = ("forger", "dqfd")
MARGIN_NORMALIZATIONS = ("demo", "batch")


def _concat_observations(*batches: TensorObs) -> TensorObs:
    """Stack several observation batches so one forward pass evaluates them all."""
    if isinstance(batches[0], dict):
        return {key: th.cat([batch[key] for batch in batches]) for key in batches[0]}  # type: ignore[index]
    return th.cat(batches)  # type: ignore[arg-type]


class ForgERDQN(DQN):
    """
    Forgetful Experience Replay (ForgER): Deep Q-learning from imperfect demonstrations.

    Paper: Skrynnik et al., "Forgetful Experience Replay in Hierarchical Reinforcement Learning from
    Demonstrations" (2020), https://arxiv.org/abs/2006.09939

    Training has two phases. The *imitating phase* runs ``pretrain_steps`` gradient steps on demonstrations
    only. In the *forging phase* the agent acts, stores its own transitions in a second prioritized buffer,
    and each batch mixes both buffers with a demo share given by the forgetting schedule ``demo_ratio``,
    so imperfect demonstrations guide early learning and are then forgotten. With ``buffer_mode="dqfd"``
    both kinds of data are sampled as one prioritized buffer instead (DQfD), demonstrations kept forever
    with the ``eps_demo`` priority bonus.

    The loss is DQfD's ``L = L_DQ + lambda_nstep * L_n + lambda_margin * L_E + l2_coef * L_L2``: 1-step and
    n-step double-Q TD errors, the large-margin loss ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`` on
    demonstration samples, and L2 on the online network's weights; the TD terms are importance-weighted.

    Gradient steps run with float32 subnormals flushed to zero (``torch.set_flush_denormal``, restored afterwards).
    The L2 gradient shrinks the weights of units that no data reaches geometrically towards zero. On a CPU, once
    they are subnormal, every matrix product that touches them is several times slower: without flushing, the
    MountainCar gradient step (``[256, 256]``, batch 64) was 5 to 7 times slower after 900 to 1,200 steps
    (``benchmarks/subnormals.py``).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy, ...)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: Size of the agent's replay buffer
    :param learning_starts: How many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: The soft update coefficient ("Polyak update", between 0 and 1), 1 for a hard update
    :param gamma: The discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and
        unit like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (-1: as many as env steps collected)
    :param replay_buffer_class: Must be None or a subclass of :class:`ForgERReplayBuffer`
    :param replay_buffer_kwargs: Extra keyword arguments for the replay buffer
    :param optimize_memory_usage: Must stay False: the buffer already stores every observation once (SB3's flag
        would make its ``learn()`` reach for arrays this buffer does not have)
    :param target_update_interval: Update the target network every ``target_update_interval`` environment
        steps (forging) or gradient steps (imitating)
    :param exploration_fraction: Fraction of the training period over which epsilon decays linearly (used when
        ``exploration_decay`` is None)
    :param exploration_initial_eps: Initial probability of a random action
    :param exploration_final_eps: Final probability of a random action
    :param exploration_decay: Multiplicative decay of epsilon per finished episode (the paper's 0.99), or None
        for Stable-Baselines3's linear schedule over ``exploration_fraction``
    :param max_grad_norm: The maximum value for the gradient clipping
    :param demonstrations: Demonstrations: a sequence of ``imitation`` ``TrajectoryWithRew`` (or
        :class:`sb3_forger.demonstrations.Episode`), a folder saved with ``imitation.data.serialize.save``,
        a ``.npz`` file written by :func:`sb3_forger.demonstrations.save_demonstrations_npz`, the name of a
        dataset in :data:`sb3_forger.datasets.DATASETS` (``"lunarlander-high"``), recorded on first use, or a Minari
        dataset: a ``minari.MinariDataset`` or ``"minari:<dataset_id>"`` from the local Minari root (see
        :mod:`sb3_forger.minari_datasets`)
    :param pretrain_steps: Gradient steps of the imitating phase, run once at the start of the first ``learn()``
    :param demo_ratio: Forgetting schedule: share of each batch drawn from demonstrations. A
        :class:`sb3_forger.forger.schedules.DemoRatioSchedule`, a number, or a string such as ``"linear(500)"``
    :param buffer_mode: ``"forger"`` (two buffers, scheduled share) or ``"dqfd"`` (one prioritized mixture)
    :param n_step: Length of the n-step returns. ForgER always learns from both the 1-step and the n-step double-Q
        targets, computed in its own buffers for demonstrations and agent data alike (``lambda_nstep`` weighs the
        n-step term; 0 leaves 1-step targets only). This is not Stable-Baselines3's ``n_steps`` (SB3 >= 2.7), which
        swaps the 1-step target for an n-step one through its ``NStepReplayBuffer``: ``n_steps`` is refused
    :param lambda_nstep: Weight of the n-step TD loss
    :param lambda_margin: Weight of the large-margin loss
    :param margin: Expert margin ``l(a_E, a)`` for ``a != a_E``
    :param margin_normalization: ``"batch"`` sums the margin loss over the batch's demonstration samples and divides
        by the batch size, as DQfD's loss over a mixed minibatch: its weight falls with the demo share and is 0 at
        share 0. ``"demo"`` averages over the demonstration samples only, so imitation keeps full strength until the
        share reaches exactly 0
    :param reward_scale: Factor on every reward (demonstrations and agent data alike) in the loss, so that Q-values,
        and with them the margin, are on a known scale. ``"auto"``: one over the largest absolute discounted
        return-to-go in the demonstrations (1 without demonstrations), which puts the demonstrator's Q-values in
        [-1, 1], the scale of DQfD's clipped rewards for which the paper's margin of 0.4 was set; the imitating phase
        then pulls as hard whatever the env's reward scale. Greedy actions do not depend on it; ``q_net`` outputs are in
        the scaled units
    :param importance_weights: ``"buffer"``: importance weights correct only for prioritization inside each buffer,
        so the forgetting schedule's share is the demonstrations' share of the loss. ``"mixture"``: they correct for
        each item's probability under the whole mixture, which at ``beta = 1`` cancels the schedule (an ablation).
        ``dqfd`` mode has one buffer and uses standard PER weights either way
    :param l2_coef: Weight of the L2 penalty on the online network's parameters
    :param prioritized_alpha: Priority exponent alpha
    :param prioritized_beta0: Initial importance-sampling exponent, annealed linearly to 1 over the forging phase
    :param prioritized_beta_timesteps: Forging env steps (over all ``learn()`` calls, kept across save/load) over
        which beta reaches 1; None: the ``total_timesteps`` of the first ``learn()``
    :param eps_agent: Priority constant of agent transitions
    :param eps_demo: Priority constant (bonus) of demonstration transitions
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (e.g.
        ``dict(net_arch=[256, 256], dueling=True, noisy=True)``)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param n_steps: Not supported: a ``ValueError`` points to ``n_step`` (see above). Accepted as an argument only to
        give that error on every Stable-Baselines3 version rather than a bare ``TypeError``
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: ForgERPolicy
    replay_buffer: ForgERReplayBuffer

    def __init__(
        self,
        policy: Union[str, Type[ForgERPolicy]],
        env: Union[GymEnv, str],
        learning_rate: Union[float, Schedule] = 1e-4,
        buffer_size: int = 100_000,
        learning_starts: int = 1000,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: Union[int, Tuple[int, str]] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: Optional[Type[ReplayBuffer]] = None,
        replay_buffer_kwargs: Optional[Dict[str, Any]] = None,
        optimize_memory_usage: bool = False,
        target_update_interval: int = 2000,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 0.1,
        exploration_final_eps: float = 0.01,
        exploration_decay: Optional[float] = 0.99,
        max_grad_norm: float = 10,
        demonstrations: DemonstrationSource = None,
        pretrain_steps: int = 0,
        demo_ratio: Union[DemoRatioSchedule, float, str] = "linear(500)",
        buffer_mode: str = "forger",
        n_step: int = 10,
        lambda_nstep: float = 1.0,
        lambda_margin: float = 1.0,
        margin: float = 0.4,
        margin_normalization: str = "batch",
        reward_scale: Union[float, str] = "auto",
        importance_weights: str = "buffer",
        l2_coef: float = 1e-5,
        prioritized_alpha: float = 0.4,
        prioritized_beta0: float = 0.6,
        prioritized_beta_timesteps: Optional[int] = None,
        eps_agent: float = 1e-4,
        eps_demo: float = 1.0,
        stats_window_size: int = 100,
        tensorboard_log: Optional[str] = None,
        policy_kwargs: Optional[Dict[str, Any]] = None,
        verbose: int = 0,
        seed: Optional[int] = None,
        device: Union[th.device, str] = "auto",
        n_steps: Optional[int] = None,
        _init_setup_model: bool = True,
    ) -> None:
        if n_steps is not None:
            raise ValueError(_n_steps_refusal(n_steps))
        self.demonstrations = demonstrations
        self.pretrain_steps = pretrain_steps
        self.buffer_mode = buffer_mode
        self.n_step = n_step
        self.lambda_nstep = lambda_nstep
        self.lambda_margin = lambda_margin
        self.margin = margin
        self.margin_normalization = margin_normalization
        self.reward_scale = reward_scale
        self.importance_weights = importance_weights
        self.l2_coef = l2_coef
        self.prioritized_alpha = prioritized_alpha
        self.prioritized_beta0 = prioritized_beta0
        self.prioritized_beta_timesteps = prioritized_beta_timesteps
        self.eps_agent = eps_agent
        self.eps_demo = eps_demo
        self.exploration_decay = exploration_decay
        self.demo_ratio = parse_demo_ratio(demo_ratio)
        self.replay_buffer_class = replay_buffer_class  # type: ignore[assignment]
        self.optimize_memory_usage = optimize_memory_usage
        # SB3's own arguments that ForgER reads in ways SB3 does not check; the ForgER ones are checked in _check_settings
        check_range("buffer_size", buffer_size, 1, None, "an integer >= 1 (agent transitions over all envs)", integer=True)
        self.buffer_size = buffer_size
        check_range("batch_size", batch_size, 1, None, "an integer >= 1", integer=True)
        check_range("gamma", gamma, 0.0, 1.0, "a number in [0, 1]")
        check_range("target_update_interval", target_update_interval, 1, None, "an integer >= 1", integer=True)
        # everything a user can get wrong is checked before any model is built
        self._check_settings()
        # SB3 restarts num_timesteps and _episode_num at every learn(reset_num_timesteps=True): these offsets
        # carry the earlier counts, so the forgetting schedule keeps its position (also across save/load)
        self._episodes_offset = 0
        self._timesteps_offset = 0
        self.pretrain_steps_done = 0
        self._beta_horizon: Optional[int] = prioritized_beta_timesteps
        self._demo_reward_scale = 1.0  # the "auto" reward scale, computed from the demonstrations when they are set

        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class or ForgERReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()
            self._ensure_demonstrations()

    # ------------------------------------------------------------------ set-up
    def _check_settings(self) -> None:
        """
        Validate the ForgER settings and parse ``demo_ratio``. Runs in the constructor and again in ``_setup_model``,
        because ``load(path, **kwargs)`` sets keyword arguments as attributes without calling the constructor.
        """
        self.demo_ratio = parse_demo_ratio(self.demo_ratio)
        # SB3 >= 2.7 stores n_steps=1 (its default) on every off-policy model; load(path, n_steps=k) would set another
        sb3_n_steps = getattr(self, "n_steps", None)
        if sb3_n_steps not in (None, 1):
            raise ValueError(_n_steps_refusal(sb3_n_steps))
        check_choice("buffer_mode", self.buffer_mode, BUFFER_MODES, "'forger' for ForgER's two buffers, 'dqfd' for DQfD")
        check_choice("margin_normalization", self.margin_normalization, MARGIN_NORMALIZATIONS, "'batch' or 'demo'")
        check_choice("importance_weights", self.importance_weights, IMPORTANCE_WEIGHTS, "'buffer' or 'mixture'")
        if self.reward_scale != "auto":
            check_range("reward_scale", self.reward_scale, 0.0, None, "'auto' or a positive number", strict=True)
        # a window longer than the agent buffer could never be filled (and n_step=10**9 would exhaust memory)
        check_range(
            "n_step",
            self.n_step,
            1,
            self.buffer_size,
            f"an integer in [1, buffer_size={self.buffer_size}] (the paper uses 10)",
            integer=True,
        )
        for name in ("lambda_nstep", "lambda_margin", "l2_coef"):
            check_range(name, getattr(self, name), 0.0, None, "a finite number >= 0")
        if self.prioritized_beta_timesteps is not None:
            check_range(
                "prioritized_beta_timesteps",
                self.prioritized_beta_timesteps,
                1,
                None,
                "an integer >= 1, or None",
                integer=True,
            )
        if self.optimize_memory_usage:
            raise ValueError(
                "optimize_memory_usage=True is not supported and not needed: ForgERReplayBuffer already stores every "
                "observation once. Leave it False."
            )
        check_range("pretrain_steps", self.pretrain_steps, 0, None, "an integer >= 0", integer=True)
        check_range("margin", self.margin, 0.0, None, "a non-negative number (the paper uses 0.4)")
        check_range("prioritized_alpha", self.prioritized_alpha, 0.0, None, "a number >= 0 (the paper uses 0.4)")
        check_range("prioritized_beta0", self.prioritized_beta0, 0.0, 1.0, "a number in [0, 1] (the paper uses 0.6)")
        check_range("eps_agent", self.eps_agent, 0.0, None, "a positive number (the paper uses 1e-4)", strict=True)
        check_range("eps_demo", self.eps_demo, 0.0, None, "a positive number (the paper uses 1.0)", strict=True)
        if self.exploration_decay is not None:
            check_range("exploration_decay", self.exploration_decay, 0.0, 1.0, "a number in (0, 1], or None", strict=True)
        if self.replay_buffer_class is not None and not issubclass(self.replay_buffer_class, ForgERReplayBuffer):
            raise ValueError(
                f"replay_buffer_class={self.replay_buffer_class.__name__} is not supported: ForgERDQN needs its prioritized "
                "demonstration/agent buffer. Leave replay_buffer_class=None (or pass a ForgERReplayBuffer subclass)."
            )

    def _setup_model(self) -> None:
        self._check_settings()
        if self.replay_buffer is None:
            self.replay_buffer = self.replay_buffer_class(  # type: ignore[assignment]
                self.buffer_size,
                self.observation_space,
                self.action_space,
                device=self.device,
                n_envs=self.n_envs,
                n_step=self.n_step,
                gamma=self.gamma,
                alpha=self.prioritized_alpha,
                eps_agent=self.eps_agent,
                eps_demo=self.eps_demo,
                seed=self.seed,
                importance_weights=self.importance_weights,
                **self.replay_buffer_kwargs,
            )
        super()._setup_model()

    def set_random_seed(self, seed: Optional[int] = None) -> None:
        super().set_random_seed(seed)
        if seed is not None and getattr(self, "replay_buffer", None) is not None:
            self.replay_buffer.rng = np.random.default_rng(seed)

    def _excluded_save_params(self) -> List[str]:
        # `demonstrations` stays in the zip (a path, or the episodes once); the buffers holding them do not
        return [*super()._excluded_save_params(), "_q_net_parameters_of", "_q_net_parameter_list"]

    def save(
        self,
        path: Union[str, pathlib.Path, io.BufferedIOBase],
        exclude: Optional[Iterable[str]] = None,
        include: Optional[Iterable[str]] = None,
    ) -> None:
        """
        Save the model to a zip file, as SB3 does, but atomically: written next to ``path`` and moved into place,
        so an interruption never leaves a truncated file or destroys an earlier save.

        :param path: Path to the file (``.zip`` is added when it has no suffix), or a file-like object.
        :param exclude: Name of parameters that should be excluded in addition to the default ones
        :param include: Name of parameters that might be excluded but should be included anyway
        """
        _save_atomically(path, "zip", lambda file: super(ForgERDQN, self).save(file, exclude=exclude, include=include))

    def save_replay_buffer(self, path: Union[str, pathlib.Path, io.BufferedIOBase]) -> None:
        """
        Save both buffers (demonstrations and agent experience, with their priorities) to a pickle file,
        atomically like :meth:`save`.

        :param path: Path to the file (``.pkl`` is added when it has no suffix), or a file-like object.
        """
        _save_atomically(path, "pkl", lambda file: super(ForgERDQN, self).save_replay_buffer(file))

    def load_replay_buffer(self, path: Union[str, pathlib.Path, io.BufferedIOBase], truncate_last_traj: bool = True) -> None:
        """
        Load a buffer saved with :meth:`save_replay_buffer` (a pickle: load only files from a trusted source). It is
        refused before it replaces the current one unless it was saved by a model with the same number of envs and
        the same spaces.

        :param path: Path to the pickled buffer, or a file-like object.
        :param truncate_last_traj: Unused (SB3's flag for ``optimize_memory_usage``); the buffer's unfinished
            episodes are ended as truncations when the next ``learn()`` resets the env.
        """
        current = self.replay_buffer
        super().load_replay_buffer(path, truncate_last_traj=False)
        loaded = self.replay_buffer
        problem = None
        if not isinstance(loaded, ForgERReplayBuffer):
            problem = f"it holds a {type(loaded).__name__}, not a ForgERReplayBuffer"
        elif loaded.n_envs != self.n_envs:
            problem = f"it was saved with n_envs={loaded.n_envs} and this model has n_envs={self.n_envs}"
        elif loaded.observation_space != self.observation_space or loaded.action_space != self.action_space:
            problem = "its observation or action space differs from this model's"
        if problem is not None:
            self.replay_buffer = current
            raise ValueError(
                f"Cannot load the replay buffer {path!r}: {problem}. Load it into a model built like the one that saved it."
            )
        loaded.importance_weights = self.importance_weights

    def set_demonstrations(self, demonstrations: DemonstrationSource) -> None:
        """
        Replace the demonstrations. They are validated against the model's spaces before anything changes.

        :param demonstrations: Same forms as the constructor's ``demonstrations``.
        """
        if demonstrations is None:
            raise ValueError("set_demonstrations(None): pass demonstrations (episodes, a dataset folder or a .npz file).")
        source = demonstrations
        is_minari = is_minari_source(demonstrations)
        is_name = not is_minari and is_dataset_name(demonstrations) and not os.path.exists(demonstrations)  # type: ignore[arg-type]
        if is_name:
            source = ensure_dataset(demonstrations, progress_bar=self.verbose >= 1)  # type: ignore[arg-type]
        if is_minari:
            from sb3_forger.minari_datasets import check_dataset_spaces, open_minari_dataset

            # the dataset's recorded spaces first: a dataset of another environment is refused before it is read
            source = open_minari_dataset(demonstrations)
            check_dataset_spaces(source, self.observation_space, self.action_space)
        episodes = match_image_layout(load_demonstrations(source), self.observation_space)
        validate_demonstrations(episodes, self.observation_space, self.action_space)
        is_path = isinstance(demonstrations, (str, bytes)) or hasattr(demonstrations, "__fspath__")
        # a dataset name stays a name (it resolves on any machine); a path is kept absolute, so a saved model finds
        # its data from any working directory; in-memory data: keep the validated episodes, so a saved model
        # carries them exactly once; a whole Minari dataset of the local root is kept as "minari:<id>"
        if is_minari:
            from sb3_forger.minari_datasets import minari_source_to_store

            self.demonstrations = minari_source_to_store(demonstrations, episodes)  # type: ignore[assignment]
        elif is_name:
            self.demonstrations = demonstrations
        else:
            self.demonstrations = os.path.abspath(os.fsdecode(demonstrations)) if is_path else episodes  # type: ignore[arg-type]
        self.replay_buffer.set_demonstrations(episodes)
        self._demo_reward_scale = demonstration_reward_scale(episodes, self.gamma)

    @property
    def effective_reward_scale(self) -> float:
        """The factor on every reward in the loss: ``reward_scale``, or the value ``"auto"`` resolved to."""
        return self._demo_reward_scale if self.reward_scale == "auto" else float(self.reward_scale)

    def _ensure_demonstrations(self) -> None:
        """Load, validate and store the demonstrations unless the buffer already holds them."""
        if self.demonstrations is not None and self.replay_buffer.demo is None:
            self.set_demonstrations(self.demonstrations)

    # ------------------------------------------------------------------ schedules
    @property
    def num_episodes(self) -> int:
        """Episodes finished in the forging phase, over all ``learn()`` calls."""
        return self._episodes_offset + self._episode_num

    @property
    def forging_timesteps(self) -> int:
        """Environment steps of the forging phase, over all ``learn()`` calls."""
        return self._timesteps_offset + self.num_timesteps

    def current_demo_ratio(self) -> Optional[float]:
        """The forgetting schedule's demo share now, or None in DQfD mode (share set by priorities)."""
        if self.buffer_mode == "dqfd":
            return None
        return self.demo_ratio.value(episodes=self.num_episodes, timesteps=self.forging_timesteps)

    def current_beta(self) -> float:
        """
        Importance-sampling exponent, annealed linearly from ``prioritized_beta0`` to 1 over the forging phase's env
        steps (all ``learn()`` calls together, see ``prioritized_beta_timesteps``); ``prioritized_beta0`` while imitating.
        """
        if not self._beta_horizon:
            return self.prioritized_beta0
        progress = min(self.forging_timesteps / self._beta_horizon, 1.0)
        return self.prioritized_beta0 + (1.0 - self.prioritized_beta0) * progress

    # ------------------------------------------------------------------ loss
    def compute_loss(
        self, batch: ForgERReplaySamples, include_l2: bool = True
    ) -> Tuple[th.Tensor, Dict[str, th.Tensor], th.Tensor]:
        """
        DQfD's loss on a mixed batch: ``L = L_DQ + lambda_nstep * L_n + lambda_margin * L_E + l2_coef * L_L2``.

        The L2 term is a constant in the returned graph: :meth:`backward` adds its gradient.

        :param batch: A batch from :meth:`ForgERReplayBuffer.sample`.
        :param include_l2: Whether to evaluate the L2 term (its value only, see :meth:`l2_loss`). Training leaves
            it out of each step and logs it once per ``train()`` call, since the value is not needed for the update.
        :return: The total loss, its terms (detached) and the 1-step TD errors (for priorities).
        """
        batch_size = batch.actions.shape[0]
        q = self.q_net(batch.observations)
        with th.inference_mode():
            # s' and s+n go through each net in one batched pass. They stay out of the graph: on small networks the
            # backward pass costs in proportion to the rows it holds, so s' and s+n would triple it for nothing
            bootstrap_observations = _concat_observations(batch.next_observations, batch.nstep_observations)
            # double Q-learning: the online net picks the action, the target net evaluates it
            best_actions = self.q_net(bootstrap_observations).argmax(dim=1, keepdim=True)
            q_bootstrap_target = self.q_net_target(bootstrap_observations)
            bootstrap_values = q_bootstrap_target.gather(1, best_actions).view(2, batch_size)
            # row 0: y_1 = r + gamma * Q'(s', a*);  row 1: y_n = sum_j gamma^j r_{t+j} + gamma^k * Q'(s_{t+k}, a*)
            returns = th.stack([batch.rewards, batch.nstep_returns])
            discounts = th.stack([batch.discounts, batch.nstep_discounts])
            targets = returns + discounts * bootstrap_values

        q_taken = q.gather(1, batch.actions.unsqueeze(1)).squeeze(1)
        td_errors = targets - q_taken  # (2, batch): 1-step and n-step TD errors
        loss_dq, loss_n = (batch.weights * td_errors.pow(2)).mean(dim=1)

        # large margin: max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E), with l = margin for every a != a_E and 0 for a_E
        q_with_margin = (q + self.margin).scatter(1, batch.actions.unsqueeze(1), q_taken.unsqueeze(1))
        margin_gap = q_with_margin.max(dim=1).values - q_taken
        # "batch": DQfD's mean over the mixed batch, so the term fades with the demo share; "demo": over demo items only
        margin_samples = batch.margin_weights.sum().clamp(min=1.0) if self.margin_normalization == "demo" else batch_size
        loss_e = (batch.weights * batch.margin_weights * margin_gap).sum() / margin_samples

        loss = loss_dq + self.lambda_nstep * loss_n + self.lambda_margin * loss_e
        terms = {"td_loss": loss_dq, "nstep_loss": loss_n, "margin_loss": loss_e}
        if include_l2:
            terms["l2_loss"] = self.l2_loss()
            loss = loss + self.l2_coef * terms["l2_loss"]
        terms["loss"] = loss
        return loss, {name: value.detach() for name, value in terms.items()}, td_errors[0].detach()

    def l2_loss(self) -> th.Tensor:
        """
        ``L_L2 = ||theta||^2`` over the online network's parameters, without a graph: its gradient,
        ``2 * l2_coef * theta``, is added in one fused op by :meth:`backward`, the same update as back-propagating it.
        """
        with th.no_grad():
            return th.stack(th._foreach_norm(self._q_net_parameters())).pow(2).sum()

    def _q_net_parameters(self) -> List[th.Tensor]:
        # cached: walking the module tree on every gradient step costs more than the small networks' maths
        if getattr(self, "_q_net_parameters_of", None) is not self.q_net:
            self._q_net_parameters_of = self.q_net
            self._q_net_parameter_list: List[th.Tensor] = list(self.q_net.parameters())
        return self._q_net_parameter_list

    def backward(self, loss: th.Tensor) -> None:
        """
        Gradients of ``loss`` plus those of its L2 term ``l2_coef * ||theta||^2``, which :meth:`compute_loss`
        reports but leaves out of the graph.

        :param loss: The total loss from :meth:`compute_loss`.
        """
        loss.backward()
        if self.l2_coef:
            with_grad = [param for param in self._q_net_parameters() if param.grad is not None]
            th._foreach_add_([param.grad for param in with_grad], with_grad, alpha=2.0 * self.l2_coef)  # type: ignore[misc]

    def _gradient_step(self, batch_size: int, demo_ratio: Optional[float]) -> StepTerms:
        if self.policy.noisy:
            self.policy.reset_noise()
        batch = self.replay_buffer.sample(
            batch_size,
            env=self._vec_normalize_env,
            demo_ratio=demo_ratio,
            beta=self.current_beta(),
            reward_scale=self.effective_reward_scale,
        )
        loss, loss_terms, td_errors = self.compute_loss(batch, include_l2=False)
        terms: StepTerms = dict(loss_terms)
        self.policy.optimizer.zero_grad()
        self.backward(loss)
        grad_norm = th.nn.utils.clip_grad_norm_(self._q_net_parameters(), self.max_grad_norm)
        # checked before the step, so a diverged update never reaches the weights
        if not bool(th.isfinite(loss)) or not bool(th.isfinite(grad_norm)):
            raise DivergenceError(_non_finite_report(loss_terms, grad_norm))
        self.policy.optimizer.step()
        self.replay_buffer.update_priorities(batch, td_errors.cpu().numpy())
        terms["demo_fraction_sampled"] = float(batch.from_demo.mean())
        return terms

    def _record_terms(self, prefix: str, steps: List[StepTerms]) -> None:
        means = {}
        for name, first in steps[0].items():
            values = [step[name] for step in steps]
            means[name] = th.stack(values).mean().item() if isinstance(first, th.Tensor) else float(np.mean(values))  # type: ignore
        # the steps leave L2 out (see compute_loss): it is measured once, on the weights after the last step
        means["l2_loss"] = self.l2_loss().item()
        means["loss"] += self.l2_coef * means["l2_loss"]
        for name, mean in means.items():
            self.logger.record(f"{prefix}/{name}", mean)

    def _record_buffer_stats(self, prefix: str) -> None:
        demo = self.replay_buffer.demo
        self.logger.record(f"{prefix}/mean_priority_demo", demo.mean_priority() if demo is not None else 0.0)
        self.logger.record(f"{prefix}/mean_priority_agent", self.replay_buffer.agent.mean_priority())

    # ------------------------------------------------------------------ forging
    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        demo_ratio = self.current_demo_ratio()
        with _subnormals_flushed():
            steps = [self._gradient_step(batch_size, demo_ratio) for _ in range(gradient_steps)]
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/demo_ratio", self.replay_buffer.demo_weight(demo_ratio))
        self.logger.record("train/beta", self.current_beta())
        if steps:
            self._record_terms("train", steps)
        self._record_buffer_stats("train")

    def _on_step(self) -> None:
        super()._on_step()
        if self.exploration_decay is not None:
            decayed = self.exploration_initial_eps * self.exploration_decay**self.num_episodes
            self.exploration_rate = max(self.exploration_final_eps, decayed)
            self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("rollout/episodes", self.num_episodes)

    # ------------------------------------------------------------------ imitating
    def _update_target(self) -> None:
        polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
        polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    def pretrain(
        self: SelfForgERDQN, gradient_steps: int, progress_bar: bool = False, log_interval: int = 1000
    ) -> SelfForgERDQN:
        """
        Imitating phase: ``gradient_steps`` updates on demonstrations only, with a hard target copy every
        ``target_update_interval`` gradient steps. ``learn()`` runs the remaining ``pretrain_steps`` itself.

        :param gradient_steps: Number of gradient steps.
        :param progress_bar: Display a progress bar.
        :param log_interval: Log ``pretrain/*`` every ``log_interval`` gradient steps.
        :return: the model
        """
        check_range("gradient_steps", gradient_steps, 0, None, "an integer >= 0", integer=True)
        self._ensure_demonstrations()
        if self.replay_buffer.demo is None:
            raise ValueError(
                "pretrain() needs demonstrations: pass demonstrations=... to ForgERDQN or call set_demonstrations()."
            )
        if getattr(self, "_logger", None) is None:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, "ForgERDQN_pretrain", True)
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        progress = _progress(gradient_steps, progress_bar, "imitating")
        window: List[StepTerms] = []
        with _subnormals_flushed():
            for _ in range(gradient_steps):
                window.append(self._gradient_step(self.batch_size, demo_ratio=1.0))
                self.pretrain_steps_done += 1
                if self.pretrain_steps_done % max(self.target_update_interval, 1) == 0:
                    self._update_target()
                if progress is not None:
                    progress.update(1)
                if len(window) == log_interval:
                    self._log_pretrain(window)
                    window = []
        if window:
            self._log_pretrain(window)
        if progress is not None:
            progress.close()
        self.policy.set_training_mode(False)
        return self

    def _log_pretrain(self, window: List[StepTerms]) -> None:
        self._record_terms("pretrain", window)
        self.logger.record("pretrain/steps", self.pretrain_steps_done)
        self._record_buffer_stats("pretrain")
        self.logger.dump(step=self.pretrain_steps_done)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Tuple[int, BaseCallback]:
        if reset_num_timesteps or self._last_obs is None:
            # SB3 resets the env now: the episodes in the buffer end here, or the reset observation would become the
            # next observation of their last transition
            self.replay_buffer.truncate_pending_episodes()
        if reset_num_timesteps:
            self._episodes_offset, self._timesteps_offset = self.num_episodes, self.forging_timesteps
        if self._beta_horizon is None:
            self._beta_horizon = total_timesteps
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._ensure_demonstrations()
        remaining = self.pretrain_steps - self.pretrain_steps_done
        if remaining > 0:
            self.pretrain(remaining, progress_bar=progress_bar)
        return result

    def learn(
        self: SelfForgERDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "ForgERDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfForgERDQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )


def _save_atomically(path: Union[str, pathlib.Path, io.BufferedIOBase], suffix: str, write: Callable[[Any], None]) -> None:
    # SB3 adds the suffix to a path without one; a file-like object belongs to the caller and is written directly
    if not isinstance(path, (str, os.PathLike)):
        write(path)
        return
    final = pathlib.Path(path)
    if not final.suffix:
        final = final.with_suffix(f".{suffix}")
    write_file_atomically(final, write)


def demonstration_reward_scale(episodes: Sequence[Any], gamma: float) -> float:
    """
    ``reward_scale="auto"``: one over the largest absolute discounted return-to-go of any demonstration transition,
    so that the demonstrator's returns, and the Q-values that estimate them, lie in [-1, 1]; 1 when that is 0 (no
    rewards) or there are no transitions.

    :param episodes: Validated episodes (``rews`` per episode).
    :param gamma: Discount factor.
    :return: The reward scale.
    """
    magnitudes = []
    for episode in episodes:
        rewards = np.asarray(episode.rews, dtype=np.float64)
        if rewards.size == 0:
            continue
        # G_t = r_t + gamma * G_{t+1}, once per set of demonstrations (a closed form with gamma ** t underflows on
        # long episodes)
        returns_to_go = np.empty_like(rewards)
        running = 0.0
        for t in range(rewards.size - 1, -1, -1):
            running = rewards[t] + gamma * running
            returns_to_go[t] = running
        magnitudes.append(np.abs(returns_to_go))
    if not magnitudes:
        return 1.0
    largest = float(np.max(np.concatenate(magnitudes)))
    return 1.0 / largest if largest > 0 and np.isfinite(largest) else 1.0


def _non_finite_report(terms: Dict[str, th.Tensor], grad_norm: th.Tensor) -> str:
    bad = [name for name, value in terms.items() if not bool(th.isfinite(value))]
    if not bool(th.isfinite(grad_norm)):
        bad.append("gradient norm")
    return (
        f"Non-finite {', '.join(bad)} in a gradient step; the update was not applied and the weights are unchanged. "
        "The Q-network diverged: lower the learning rate, scale or clip the rewards (reward_scale), or lower max_grad_norm."
    )


@contextlib.contextmanager
def _subnormals_flushed() -> Iterator[None]:
    """Run the block with float32 subnormals flushed to zero on the CPU (see :class:`ForgERDQN`), then as before."""
    # torch has no getter for the flag: a subnormal times one is zero only while flushing
    was_flushing = bool((th.tensor([1e-39], dtype=th.float32) * 1.0).item() == 0.0)
    th.set_flush_denormal(True)
    try:
        yield
    finally:
        th.set_flush_denormal(was_flushing)


def _progress(total: int, enabled: bool, description: str) -> Any:
    if not enabled:
        return None
    try:
        from tqdm.rich import tqdm
    except ImportError:  # rich is optional
        from tqdm import tqdm
    return tqdm(total=total, desc=description)


def _n_steps_refusal(n_steps: Any) -> str:
    return (
        f"n_steps={n_steps!r} is Stable-Baselines3's n-step replay (NStepReplayBuffer, SB3 >= 2.7), which ForgERDQN does "
        "not use: pass ForgER's own n_step instead (e.g. n_step=10, the paper's), which learns from both the 1-step and "
        "the n-step targets in its own buffers (lambda_nstep weighs the n-step term, 0 keeps 1-step targets only), and "
        "leave n_steps out"
    )
