from typing import Any, ClassVar, Dict, Optional, Tuple, Type, TypeVar, Union

import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_forger.dqn.policies import CnnPolicy, ForgERPolicy, MlpPolicy, MultiInputPolicy
from sb3_forger.forger.learner import FORGER_DEFAULTS, DemonstrationSource, ForgERMixin
from sb3_forger.forger.losses import bootstrapped_targets, concat_observations, large_margin_loss, weighted_mean
from sb3_forger.forger.replay_buffer import ForgERReplayBuffer, ForgERReplaySamples
from sb3_forger.forger.schedules import DemoRatioSchedule

SelfForgERDQN = TypeVar("SelfForgERDQN", bound="ForgERDQN")


class ForgERDQN(ForgERMixin, DQN):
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
        :mod:`sb3_forger.datasets.minari`)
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
    :param margin_temperature: A positive ``t`` (default 0.1, in the scaled units of ``reward_scale``) takes the
        smooth max ``t * logsumexp(. / t)`` in the margin loss (a cross-entropy with a margin), which ranks the most
        demonstrated action first also where it is taken less than half the time, as in heavily noised
        demonstrations. 0 is DQfD's hard max, ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)``, which then prefers no
        action (see ``docs/loss.md``)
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
        margin_temperature: float = 0.1,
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

    def _online_network(self) -> th.nn.Module:
        return self.q_net

    def _target_network(self) -> th.nn.Module:
        return self.q_net_target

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
            bootstrap_observations = concat_observations(batch.next_observations, batch.nstep_observations)
            # double Q-learning: the online net picks the action, the target net evaluates it
            best_actions = self.q_net(bootstrap_observations).argmax(dim=1, keepdim=True)
            bootstrap_values = self.q_net_target(bootstrap_observations).gather(1, best_actions).view(2, batch_size)
            targets = bootstrapped_targets(batch, bootstrap_values)  # (2, batch): y_1 and y_n

        q_taken = q.gather(1, batch.actions.unsqueeze(1)).squeeze(1)
        td_errors = targets - q_taken  # (2, batch): 1-step and n-step TD errors
        loss_dq, loss_n = weighted_mean(td_errors.pow(2), batch.weights)
        loss_e = large_margin_loss(q, batch, self.margin, self.margin_normalization, self.margin_temperature)

        loss = loss_dq + self.lambda_nstep * loss_n + self.lambda_margin * loss_e
        terms = {"td_loss": loss_dq, "nstep_loss": loss_n, "margin_loss": loss_e}
        if include_l2:
            terms["l2_loss"] = self.l2_loss()
            loss = loss + self.l2_coef * terms["l2_loss"]
        terms["loss"] = loss
        return loss, {name: value.detach() for name, value in terms.items()}, td_errors[0].detach()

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
