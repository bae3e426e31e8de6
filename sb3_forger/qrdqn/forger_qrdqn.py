from typing import Any, ClassVar, Dict, Optional, Tuple, Type, TypeVar, Union

import torch as th
from sb3_contrib import QRDQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_forger.forger.learner import FORGER_DEFAULTS, DemonstrationSource, ForgERMixin
from sb3_forger.forger.losses import (
    bootstrapped_targets,
    concat_observations,
    large_margin_loss,
    quantile_huber_loss_per_sample,
    weighted_mean,
)
from sb3_forger.forger.replay_buffer import ForgERReplayBuffer, ForgERReplaySamples
from sb3_forger.forger.schedules import DemoRatioSchedule
from sb3_forger.qrdqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, QRDQNPolicy

SelfForgERQRDQN = TypeVar("SelfForgERQRDQN", bound="ForgERQRDQN")


class ForgERQRDQN(ForgERMixin, QRDQN):
    """
    Forgetful Experience Replay (ForgER) on Quantile Regression DQN (sb3-contrib's :class:`~sb3_contrib.QRDQN`).

    ForgER: Skrynnik et al. (2020), https://arxiv.org/abs/2006.09939; QR-DQN: Dabney et al. (2017),
    https://arxiv.org/abs/1710.10044. The phases, buffers and schedules are those of :class:`sb3_forger.ForgERDQN`;
    only the Q-function differs: the network predicts ``n_quantiles`` quantiles of the return of each action, and
    ``Q(s, a)`` is their mean. The loss is ``L = L_DQ + lambda_nstep * L_n + lambda_margin * L_E + l2_coef * L_L2``
    with the importance-weighted quantile Huber loss towards the 1-step and the n-step double-Q quantile targets
    (the online net's mean picks the action, the target net's quantiles of it are bootstrapped), the large-margin
    loss on the mean of the quantiles, counted once per quantile (``margin_per_quantile``), and L2 on the online
    network's weights. Priorities are the 1-step TD errors
    of the means. As in QR-DQN, unless ``policy_kwargs`` has an ``optimizer_class`` the optimizer is Adam with
    ``eps=0.01 / batch_size``, which replaces any ``optimizer_kwargs`` (name the class to pass your own).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy; ``policy_kwargs`` may set
        ``n_quantiles``, 200 by default)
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
    :param optimize_memory_usage: Must stay False (the buffer already stores every observation once)
    :param target_update_interval: Update the target network every ``target_update_interval`` environment
        steps (forging) or gradient steps (imitating)
    :param exploration_fraction: Fraction of the training period over which epsilon decays linearly (used when
        ``exploration_decay`` is None)
    :param exploration_initial_eps: Initial probability of a random action
    :param exploration_final_eps: Final probability of a random action
    :param exploration_decay: Multiplicative decay of epsilon per finished episode, or None for the linear schedule
    :param max_grad_norm: The maximum value for the gradient clipping (None: no clipping; the gradient norm is
        still checked for divergence)
    :param demonstrations: The ForgER settings, as in :class:`sb3_forger.ForgERDQN`: the demonstrations
    :param pretrain_steps: Gradient steps of the imitating phase
    :param demo_ratio: The forgetting schedule (demo share of each batch)
    :param buffer_mode: ``"forger"`` (two buffers) or ``"dqfd"`` (one prioritized mixture)
    :param n_step: Length of the n-step returns (ForgER's own, not SB3's ``n_steps``)
    :param lambda_nstep: Weight of the n-step quantile loss
    :param lambda_margin: Weight of the large-margin loss
    :param margin: Expert margin ``l(a_E, a)`` for ``a != a_E``
    :param margin_normalization: ``"batch"`` or ``"demo"``
    :param margin_temperature: The smooth max's temperature in the margin loss, or 0 for DQfD's hard max
    :param margin_per_quantile: Whether the margin loss counts ``n_quantiles`` times, as the quantile loss is summed
        over the quantiles: each quantile of ``Q(s, a)`` then feels the pull that ForgERDQN's margin puts on its
        ``Q(s, a)``. False counts it once, so that its pull on each quantile is ``1 / n_quantiles`` of that (a model
        saved before the setting existed loads with False, the loss it trained with).
    :param reward_scale: Factor on every reward in the loss, or ``"auto"``
    :param importance_weights: ``"buffer"`` or ``"mixture"``
    :param l2_coef: Weight of the L2 penalty
    :param prioritized_alpha: Priority exponent alpha
    :param prioritized_beta0: Initial importance-sampling exponent
    :param prioritized_beta_timesteps: Forging env steps over which beta reaches 1
    :param eps_agent: Priority constant of agent transitions
    :param eps_demo: Priority constant (bonus) of demonstration transitions
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param n_steps: Not supported: a ``ValueError`` points to ``n_step``, as in :class:`sb3_forger.ForgERDQN`
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: QRDQNPolicy
    replay_buffer: ForgERReplayBuffer

    def __init__(
        self,
        policy: Union[str, Type[QRDQNPolicy]],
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
        max_grad_norm: Optional[float] = 10,
        demonstrations: DemonstrationSource = None,
        pretrain_steps: int = 0,
        demo_ratio: Union[DemoRatioSchedule, float, str] = "linear(500)",
        buffer_mode: str = "forger",
        n_step: int = 10,
        lambda_nstep: float = 1.0,
        lambda_margin: float = 1.0,
        margin: float = 0.4,
        margin_normalization: str = "batch",
        margin_temperature: float = 0.1,
        margin_per_quantile: bool = True,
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
        # the ForgER arguments, by name (FORGER_DEFAULTS lists them)
        self._init_forger(
            {name: value for name, value in locals().items() if name in FORGER_DEFAULTS},
            buffer_size=buffer_size,
            batch_size=batch_size,
            gamma=gamma,
            target_update_interval=target_update_interval,
            replay_buffer_class=replay_buffer_class,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            loading=not _init_setup_model,
        )

        if not isinstance(margin_per_quantile, bool):
            raise ValueError(f"margin_per_quantile must be True or False, got {margin_per_quantile!r}")
        # load() builds the model with _init_setup_model=False, then sets the saved attributes: a file written
        # before this setting existed has none, and trained with the margin counted once
        self.margin_per_quantile = margin_per_quantile if _init_setup_model else False

        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,  # type: ignore[arg-type]  # QRDQN annotates int; SB3 accepts the tuple too
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class or ForgERReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            # the mixin's gradient step always measures the norm for its divergence check: an infinite bound
            # measures without clipping, which is what QR-DQN's None means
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

    def _online_network(self) -> th.nn.Module:
        return self.quantile_net

    def _target_network(self) -> th.nn.Module:
        return self.quantile_net_target

    def compute_loss(
        self, batch: ForgERReplaySamples, include_l2: bool = True
    ) -> Tuple[th.Tensor, Dict[str, th.Tensor], th.Tensor]:
        """
        DQfD's loss with quantile regression: ``L = L_DQ + lambda_nstep * L_n + lambda_margin * L_E + l2_coef * L_L2``.

        ``L_DQ`` and ``L_n`` are the importance-weighted quantile Huber losses (summed over quantiles) towards the
        1-step and n-step quantile targets; ``L_E`` is the large-margin loss on ``Q(s, .)``, the mean of the
        quantiles, times ``n_quantiles`` when ``margin_per_quantile`` (the logged ``margin_loss`` is the term as it
        enters ``L``). The L2 term is a constant in the returned graph: :meth:`backward` adds its gradient.

        :param batch: A batch from :meth:`ForgERReplayBuffer.sample`.
        :param include_l2: Whether to evaluate the L2 term (its value only, see :meth:`l2_loss`).
        :return: The total loss, its terms (detached) and the 1-step TD errors of the means (for priorities).
        """
        batch_size = batch.actions.shape[0]
        quantiles = self.quantile_net(batch.observations)  # (batch, n_quantiles, n_actions)
        with th.inference_mode():
            # s' and s+n in one batched pass per net, out of the graph (as ForgERDQN: backward would pay for them)
            bootstrap_observations = concat_observations(batch.next_observations, batch.nstep_observations)
            # double Q-learning: the online net's mean over quantiles picks the action, the target net's quantiles
            # of that action are bootstrapped
            best_actions = self.quantile_net(bootstrap_observations).mean(dim=1).argmax(dim=1)
            best_actions = best_actions.view(-1, 1, 1).expand(-1, self.n_quantiles, 1)
            bootstrap_quantiles = self.quantile_net_target(bootstrap_observations).gather(2, best_actions)
            # (2, batch, n_quantiles): the quantiles of y_1 and of y_n
            targets = bootstrapped_targets(batch, bootstrap_quantiles.view(2, batch_size, self.n_quantiles))

        actions = batch.actions.view(-1, 1, 1).expand(-1, self.n_quantiles, 1)
        current = quantiles.gather(2, actions).squeeze(2)  # (batch, n_quantiles)
        loss_dq, loss_n = weighted_mean(quantile_huber_loss_per_sample(current, targets), batch.weights)
        loss_e = large_margin_loss(
            quantiles.mean(dim=1), batch, self.margin, self.margin_normalization, self.margin_temperature
        )
        if self.margin_per_quantile:
            # the margin's gradient on each quantile is 1 / n_quantiles of its gradient on the mean, while each
            # quantile's own Huber loss pulls it at full strength: counted n times, it matches ForgERDQN's balance
            loss_e = self.n_quantiles * loss_e

        loss = loss_dq + self.lambda_nstep * loss_n + self.lambda_margin * loss_e
        terms = {"td_loss": loss_dq, "nstep_loss": loss_n, "margin_loss": loss_e}
        if include_l2:
            terms["l2_loss"] = self.l2_loss()
            loss = loss + self.l2_coef * terms["l2_loss"]
        terms["loss"] = loss
        td_errors = targets[0].mean(dim=1) - current.detach().mean(dim=1)
        return loss, {name: value.detach() for name, value in terms.items()}, td_errors

    def learn(
        self: SelfForgERQRDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "ForgERQRDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfForgERQRDQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
