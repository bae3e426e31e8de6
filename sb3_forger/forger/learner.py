"""
The learner-independent half of ForgER: its settings, the demonstrations, the two phases and their counters, the
gradient step and its logging. :class:`ForgERMixin` goes in front of a Stable-Baselines3 off-policy algorithm
(``class ForgERDQN(ForgERMixin, DQN)``), which then only has to say which networks it trains and what its loss is.
"""

import contextlib
import io
import math
import os
import pathlib
from typing import TYPE_CHECKING, Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, TypeVar, Union

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import configure_logger, polyak_update

from sb3_forger.common.checks import check_choice, check_range
from sb3_forger.common.files import write_file_atomically
from sb3_forger.demonstrations import load_demonstrations, match_image_layout, validate_demonstrations
from sb3_forger.demonstrations.minari import (
    check_dataset_spaces,
    is_minari_source,
    minari_source_to_store,
    open_minari_dataset,
)
from sb3_forger.forger.replay_buffer import IMPORTANCE_WEIGHTS, ForgERReplayBuffer, ForgERReplaySamples
from sb3_forger.forger.schedules import DemoRatioSchedule, parse_demo_ratio
from sb3_forger.forger.transition_store import DivergenceError

SelfForgER = TypeVar("SelfForgER", bound="ForgERMixin")

if TYPE_CHECKING:  # the mixin is always combined with an off-policy algorithm: let the type checker see its attributes
    _AlgorithmBase = OffPolicyAlgorithm
else:
    _AlgorithmBase = object

#: episodes (``imitation`` trajectories or :class:`~sb3_forger.demonstrations.Episode`), a ``.npz`` file or an
#: imitation folder, a Minari dataset or ``"minari:<id>"``, or None
DemonstrationSource = Union[str, "os.PathLike[str]", Sequence[Any], Any, None]
StepTerms = Dict[str, Union[th.Tensor, float]]  # what one gradient step reports for logging
BUFFER_MODES = ("forger", "dqfd")
MARGIN_NORMALIZATIONS = ("demo", "batch")
#: the settings every ForgER learner takes, with the constructor's defaults
FORGER_DEFAULTS: Dict[str, Any] = dict(
    demonstrations=None,
    pretrain_steps=0,
    demo_ratio="linear(500)",
    buffer_mode="forger",
    n_step=10,
    lambda_nstep=1.0,
    lambda_margin=1.0,
    margin=0.4,
    margin_normalization="batch",
    margin_temperature=0.1,
    reward_scale="auto",
    importance_weights="buffer",
    l2_coef=1e-5,
    prioritized_alpha=0.4,
    prioritized_beta0=0.6,
    prioritized_beta_timesteps=None,
    eps_agent=1e-4,
    eps_demo=1.0,
    exploration_decay=0.99,
)
#: settings added after ForgER models were first saved, with the value a file that lacks them was trained with
SETTINGS_OF_EARLIER_FILES: Dict[str, Any] = dict(margin_temperature=0.0)


class ForgERMixin(_AlgorithmBase):
    """
    ForgER's phases on top of a Stable-Baselines3 off-policy algorithm with a discrete-action Q-function.

    The learner class lists the mixin first and provides :meth:`compute_loss` (its TD terms and the margin on its
    Q-values, from :mod:`sb3_forger.forger.losses`), :meth:`_online_network` and :meth:`_target_network`. Its
    constructor calls :meth:`_init_forger` with the ForgER settings (see :data:`FORGER_DEFAULTS`; documented on
    :class:`sb3_forger.ForgERDQN`) before the algorithm's own ``__init__`` with ``_init_setup_model=False``, then
    ``_setup_model()`` and ``_ensure_demonstrations()``.
    """

    # the ForgER settings (set by _init_forger, see FORGER_DEFAULTS)
    demonstrations: Any
    pretrain_steps: int
    demo_ratio: DemoRatioSchedule
    buffer_mode: str
    n_step: int
    lambda_nstep: float
    lambda_margin: float
    margin: float
    margin_normalization: str
    margin_temperature: float
    reward_scale: Union[float, str]
    importance_weights: str
    l2_coef: float
    prioritized_alpha: float
    prioritized_beta0: float
    prioritized_beta_timesteps: Optional[int]
    eps_agent: float
    eps_demo: float
    exploration_decay: Optional[float]
    # set by the algorithm this mixin is combined with
    policy: Any
    replay_buffer: ForgERReplayBuffer  # type: ignore[assignment]
    target_update_interval: int
    exploration_rate: float
    exploration_initial_eps: float
    exploration_final_eps: float
    max_grad_norm: Any  # a float, or None (QR-DQN's default): no clipping
    batch_norm_stats: List[th.Tensor]
    batch_norm_stats_target: List[th.Tensor]

    def _init_forger(
        self,
        settings: Dict[str, Any],
        buffer_size: int,
        batch_size: int,
        gamma: float,
        target_update_interval: int,
        replay_buffer_class: Any,
        optimize_memory_usage: bool,
        n_steps: Optional[int],
        loading: bool = False,
    ) -> None:
        """
        Store and check the ForgER settings and start the counters; called before the algorithm's ``__init__``.

        :param settings: The ForgER settings (the keys of :data:`FORGER_DEFAULTS`).
        :param buffer_size: The agent buffer's capacity (over all envs).
        :param batch_size: Minibatch size.
        :param gamma: Discount factor.
        :param target_update_interval: Target update interval.
        :param replay_buffer_class: None or a :class:`ForgERReplayBuffer` subclass.
        :param optimize_memory_usage: Must be False.
        :param n_steps: Stable-Baselines3's n-step replay: must be None.
        :param loading: Whether the model is built by ``load`` (``_init_setup_model=False``), which then sets the
            saved attributes: the settings of :data:`SETTINGS_OF_EARLIER_FILES` start at the value a file without them
            was trained with, not at today's default.
        """
        if n_steps is not None:
            raise ValueError(_n_steps_refusal(n_steps, type(self).__name__))
        unknown = sorted(set(settings) - set(FORGER_DEFAULTS))
        if unknown:
            raise TypeError(f"unknown ForgER settings {unknown}")
        for name, value in {**FORGER_DEFAULTS, **settings, **(SETTINGS_OF_EARLIER_FILES if loading else {})}.items():
            setattr(self, name, value)
        self.demo_ratio = parse_demo_ratio(self.demo_ratio)
        self.replay_buffer_class = replay_buffer_class
        self.optimize_memory_usage = optimize_memory_usage
        # the algorithm's own arguments that ForgER reads in ways SB3 does not check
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
        self._beta_horizon: Optional[int] = self.prioritized_beta_timesteps
        self._demo_reward_scale = 1.0  # the "auto" reward scale, computed from the demonstrations when they are set

    # ------------------------------------------------------------------ the learner's part
    def compute_loss(
        self, batch: ForgERReplaySamples, include_l2: bool = True
    ) -> Tuple[th.Tensor, Dict[str, th.Tensor], th.Tensor]:
        """
        The learner's loss on a mixed batch, ``L = L_DQ + lambda_nstep * L_n + lambda_margin * L_E + l2_coef * L_L2``.

        :param batch: A batch from :meth:`ForgERReplayBuffer.sample`.
        :param include_l2: Whether to evaluate the L2 term (its value only, see :meth:`l2_loss`).
        :return: The total loss, its terms (detached) and the 1-step TD errors (for priorities).
        """
        raise NotImplementedError

    def _online_network(self) -> th.nn.Module:
        """The network the gradient steps train."""
        raise NotImplementedError

    def _target_network(self) -> th.nn.Module:
        """The network the bootstrap targets are evaluated with."""
        raise NotImplementedError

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
            raise ValueError(_n_steps_refusal(sb3_n_steps, type(self).__name__))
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
        check_range("margin_temperature", self.margin_temperature, 0.0, None, "0 (the paper's hard max) or a positive number")
        check_range("prioritized_alpha", self.prioritized_alpha, 0.0, None, "a number >= 0 (the paper uses 0.4)")
        check_range("prioritized_beta0", self.prioritized_beta0, 0.0, 1.0, "a number in [0, 1] (the paper uses 0.6)")
        check_range("eps_agent", self.eps_agent, 0.0, None, "a positive number (the paper uses 1e-4)", strict=True)
        check_range("eps_demo", self.eps_demo, 0.0, None, "a positive number (the paper uses 1.0)", strict=True)
        if self.exploration_decay is not None:
            check_range("exploration_decay", self.exploration_decay, 0.0, 1.0, "a number in (0, 1], or None", strict=True)
        if self.replay_buffer_class is not None and not issubclass(self.replay_buffer_class, ForgERReplayBuffer):
            raise ValueError(
                f"replay_buffer_class={self.replay_buffer_class.__name__} is not supported: ForgER needs its prioritized "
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
        _save_atomically(path, "zip", lambda file: super(ForgERMixin, self).save(file, exclude=exclude, include=include))

    def save_replay_buffer(self, path: Union[str, pathlib.Path, io.BufferedIOBase]) -> None:
        """
        Save both buffers (demonstrations and agent experience, with their priorities) to a pickle file,
        atomically like :meth:`save`.

        :param path: Path to the file (``.pkl`` is added when it has no suffix), or a file-like object.
        """
        _save_atomically(path, "pkl", lambda file: super(ForgERMixin, self).save_replay_buffer(file))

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

        :param demonstrations: Same forms as the constructor's ``demonstrations``. A named dataset of the package
            (``"lunarlander-low"``) is resolved by ``sb3_forger.datasets.load(name)``, which returns its episodes.
        """
        if demonstrations is None:
            raise ValueError("set_demonstrations(None): pass demonstrations (episodes, a dataset folder or a .npz file).")
        is_path = isinstance(demonstrations, (str, bytes)) or hasattr(demonstrations, "__fspath__")
        is_minari = is_minari_source(demonstrations)
        if is_path and not is_minari and not os.path.exists(os.fsdecode(demonstrations)):  # type: ignore[arg-type]
            raise FileNotFoundError(
                f"demonstrations={demonstrations!r}: no such file or folder. Pass episodes, a .npz file, an imitation "
                "dataset folder or 'minari:<id>'; for a named dataset of the package, pass "
                f"sb3_forger.datasets.load({demonstrations!r}) (it records the dataset on first use)."
            )
        source = demonstrations
        if is_minari:
            # the dataset's recorded spaces first: a dataset of another environment is refused before it is read
            source = open_minari_dataset(demonstrations)
            check_dataset_spaces(source, self.observation_space, self.action_space)
        episodes = match_image_layout(load_demonstrations(source), self.observation_space)
        validate_demonstrations(episodes, self.observation_space, self.action_space)
        # a path is kept absolute, so a saved model finds its data from any working directory; in-memory data: keep
        # the validated episodes, so a saved model carries them exactly once; a whole Minari dataset of the local root
        # is kept as "minari:<id>"
        if is_minari:
            self.demonstrations = minari_source_to_store(demonstrations, episodes)
        elif is_path:
            self.demonstrations = os.path.abspath(os.fsdecode(demonstrations))  # type: ignore[arg-type]
        else:
            self.demonstrations = episodes
        self.store_demonstrations(episodes)

    def store_demonstrations(self, episodes: Sequence[Any], extra_episodes: Sequence[Any] = ()) -> None:
        """
        Replace what the demonstration store holds, without changing the model's ``demonstrations``: for a caller that
        keeps and saves the demonstrations itself (:class:`~sb3_forger.hierarchy.HierarchicalForgER` gives each of its
        models its own segments). ``reward_scale="auto"`` is resolved from ``episodes``, as
        :meth:`set_demonstrations` does, so a model filled this way scales its rewards the same way.

        :param episodes: Validated episodes (see :func:`~sb3_forger.demonstrations.validate_demonstrations`), stored
            with the large-margin loss on.
        :param extra_episodes: Validated episodes stored with the large-margin loss off (margin weight 0), e.g. other
            subgoals' segments with their item reward zeroed; they do not enter the reward scale.
        """
        self.replay_buffer.set_demonstrations(episodes, extra_episodes=extra_episodes)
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

    def l2_loss(self) -> th.Tensor:
        """
        ``L_L2 = ||theta||^2`` over the online network's parameters, without a graph: its gradient,
        ``2 * l2_coef * theta``, is added in one fused op by :meth:`backward`, the same update as back-propagating it.
        """
        with th.no_grad():
            return th.stack(th._foreach_norm(self._q_net_parameters())).pow(2).sum()

    def _q_net_parameters(self) -> List[th.Tensor]:
        # cached: walking the module tree on every gradient step costs more than the small networks' maths
        online = self._online_network()
        if getattr(self, "_q_net_parameters_of", None) is not online:
            self._q_net_parameters_of = online
            self._q_net_parameter_list: List[th.Tensor] = list(online.parameters())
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
        if getattr(self.policy, "noisy", False):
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
        # the norm is measured even without clipping: the divergence check below needs it
        max_norm = math.inf if self.max_grad_norm is None else self.max_grad_norm
        grad_norm = th.nn.utils.clip_grad_norm_(self._q_net_parameters(), max_norm)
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
        polyak_update(self._online_network().parameters(), self._target_network().parameters(), self.tau)
        polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    def pretrain(self: SelfForgER, gradient_steps: int, progress_bar: bool = False, log_interval: int = 1000) -> SelfForgER:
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
                "pretrain() needs demonstrations: pass demonstrations=... to the model or call set_demonstrations()."
            )
        if getattr(self, "_logger", None) is None:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, f"{type(self).__name__}_pretrain", True)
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


def _n_steps_refusal(n_steps: Any, learner: str) -> str:
    return (
        f"n_steps={n_steps!r} is Stable-Baselines3's n-step replay (NStepReplayBuffer, SB3 >= 2.7), which {learner} does "
        "not use: pass ForgER's own n_step instead (e.g. n_step=10, the paper's), which learns from both the 1-step and "
        "the n-step targets in its own buffers (lambda_nstep weighs the n-step term, 0 keeps 1-step targets only), and "
        "leave n_steps out"
    )
