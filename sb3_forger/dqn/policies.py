"""
Q-network policies for ForgER.

The policies extend SB3's :class:`~stable_baselines3.dqn.policies.DQNPolicy` with two optional
features, both disabled by default:

* ``dueling=True``: dueling head (Wang et al. 2016),
  ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')``, where the value and advantage streams are
  each an MLP of ``net_arch`` on top of the features extractor.
* ``noisy=True``: every linear layer of the Q head (not the features extractor) is replaced by a
  factorised Gaussian :class:`NoisyLinear` layer (Fortunato et al. 2017, "Noisy Networks for Exploration").

With both options disabled, :class:`ForgERQNetwork` is functionally identical to SB3's
:class:`~stable_baselines3.dqn.policies.QNetwork` (same ``create_mlp`` head, same parameter names and
same initialisation), so ForgER with default options is directly comparable to SB3 DQN.

Noise rule
----------
SB3 collects rollouts with the policy in evaluation mode (``set_training_mode(False)``) and keeps the
target network in evaluation mode at all times, so tying the noise to ``nn.Module.training`` would turn
exploration off exactly when it is needed. The noisy layers therefore ignore ``train()`` / ``eval()``:

* Noise is **on** by default, in both training and evaluation mode, for the online and the target network.
  It is switched off temporarily with the :func:`no_noise` context manager on any module (``with
  no_noise(model.policy):``), or for good by setting a layer's ``noise_enabled`` to False; the layers then use their
  mean weights only.
* Deterministic prediction (``predict(obs, deterministic=True)``, as used by ``evaluate_policy`` and
  ``EvalCallback``) uses the mean weights; stochastic prediction (``deterministic=False``, as used by
  SB3 when collecting rollouts) uses the current noise sample.
* Noise is only redrawn by :meth:`ForgERPolicy.reset_noise` (or :func:`reset_noise` on any module), which
  resamples the noise of the online and of the target network independently. The algorithm is expected to call it
  once per gradient step
  (SB3's own ``DQN`` never calls it, so with plain ``DQN`` the noise sample stays fixed).
"""

import math
from contextlib import contextmanager
from typing import Any, Dict, Iterator, List, Optional, Tuple, Type

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn
from torch.nn import functional as F

from sb3_forger.common.type_aliases import TensorObs

__all__ = [
    "NoisyLinear",
    "DuelingHead",
    "ForgERQNetwork",
    "ForgERPolicy",
    "MlpPolicy",
    "CnnPolicy",
    "MultiInputPolicy",
    "create_q_head",
    "noisy_layers",
    "reset_noise",
    "no_noise",
]


class NoisyLinear(nn.Module):
    """
    Linear layer with factorised Gaussian noise (Fortunato et al. 2017).

    ``y = x @ (mu_w + sigma_w * eps_w).T + (mu_b + sigma_b * eps_b)`` with the factorised noise
    ``eps_w = outer(f(eps_out), f(eps_in))``, ``eps_b = f(eps_out)``, ``f(x) = sign(x) * sqrt(|x|)``
    and ``eps_in ~ N(0, I_p)``, ``eps_out ~ N(0, I_q)``.

    The mean weights are initialised from ``U(-1/sqrt(p), 1/sqrt(p))`` and the noise scales to
    ``std_init / sqrt(p)``, where ``p = in_features``.

    Whether the noise is used depends only on the ``noise_enabled`` attribute (``True`` by default),
    not on ``train()`` / ``eval()`` mode; when it is ``False`` the layer computes ``x @ mu_w.T + mu_b``.
    The noise is redrawn only by :meth:`reset_noise`. The noise buffers are part of the state dict,
    so a saved and reloaded layer reproduces the same noisy output.

    :param in_features: Size of each input sample (``p``)
    :param out_features: Size of each output sample (``q``)
    :param std_init: Initial noise scale ``sigma_0``; the noise standard deviations start at
        ``std_init / sqrt(in_features)``
    """

    epsilon_in: th.Tensor
    epsilon_out: th.Tensor
    weight_epsilon: th.Tensor
    bias_epsilon: th.Tensor

    def __init__(self, in_features: int, out_features: int, std_init: float = 0.5) -> None:
        super().__init__()
        if in_features <= 0 or out_features <= 0:
            raise ValueError(f"in_features and out_features must be positive, got {in_features} and {out_features}")
        if std_init < 0:
            raise ValueError(f"std_init must be non-negative, got {std_init}")
        self.in_features = in_features
        self.out_features = out_features
        self.std_init = std_init
        self.noise_enabled = True

        self.weight_mu = nn.Parameter(th.empty(out_features, in_features))
        self.weight_sigma = nn.Parameter(th.empty(out_features, in_features))
        self.bias_mu = nn.Parameter(th.empty(out_features))
        self.bias_sigma = nn.Parameter(th.empty(out_features))

        # Raw Gaussian samples and the factorised noise derived from them
        self.register_buffer("epsilon_in", th.zeros(in_features))
        self.register_buffer("epsilon_out", th.zeros(out_features))
        self.register_buffer("weight_epsilon", th.zeros(out_features, in_features))
        self.register_buffer("bias_epsilon", th.zeros(out_features))

        self.reset_parameters()
        self.reset_noise()

    @staticmethod
    def scale_noise(x: th.Tensor) -> th.Tensor:
        """
        Noise transformation of factorised noisy networks.

        :param x: Gaussian samples
        :return: ``sign(x) * sqrt(|x|)``
        """
        return x.sign() * x.abs().sqrt()

    def reset_parameters(self) -> None:
        """
        Initialise the mean weights from ``U(-1/sqrt(p), 1/sqrt(p))`` and the noise scales
        to ``std_init / sqrt(p)``.
        """
        bound = 1.0 / math.sqrt(self.in_features)
        sigma = self.std_init / math.sqrt(self.in_features)
        with th.no_grad():
            self.weight_mu.uniform_(-bound, bound)
            self.bias_mu.uniform_(-bound, bound)
            self.weight_sigma.fill_(sigma)
            self.bias_sigma.fill_(sigma)

    def reset_noise(self) -> None:
        """Draw a new factorised noise sample."""
        with th.no_grad():
            self.epsilon_in.normal_()
            self.epsilon_out.normal_()
            f_in = self.scale_noise(self.epsilon_in)
            f_out = self.scale_noise(self.epsilon_out)
            self.weight_epsilon.copy_(th.outer(f_out, f_in))
            self.bias_epsilon.copy_(f_out)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        :param x: Input of shape ``(..., in_features)``
        :return: Output of shape ``(..., out_features)``, with noise if ``noise_enabled``
        """
        if self.noise_enabled:
            weight = self.weight_mu + self.weight_sigma * self.weight_epsilon
            bias = self.bias_mu + self.bias_sigma * self.bias_epsilon
            return F.linear(x, weight, bias)
        return F.linear(x, self.weight_mu, self.bias_mu)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, std_init={self.std_init}"


def noisy_layers(module: nn.Module) -> List[NoisyLinear]:
    """
    :param module: Any module
    :return: All :class:`NoisyLinear` layers contained in ``module`` (including itself)
    """
    return [layer for layer in module.modules() if isinstance(layer, NoisyLinear)]


def reset_noise(module: nn.Module) -> None:
    """
    Draw new noise for every :class:`NoisyLinear` layer in ``module``.

    :param module: Any module
    """
    for layer in noisy_layers(module):
        layer.reset_noise()


@contextmanager
def no_noise(module: nn.Module) -> Iterator[None]:
    """
    Context manager that switches off the noise of every :class:`NoisyLinear` layer in ``module``
    and restores each layer's previous setting on exit.

    :param module: Any module
    """
    layers = noisy_layers(module)
    previous = [layer.noise_enabled for layer in layers]
    for layer in layers:
        layer.noise_enabled = False
    try:
        yield
    finally:
        for layer, enabled in zip(layers, previous):
            layer.noise_enabled = enabled


def create_q_head(
    input_dim: int,
    output_dim: int,
    net_arch: List[int],
    activation_fn: Type[nn.Module] = nn.ReLU,
    noisy: bool = False,
    noisy_std_init: float = 0.5,
) -> nn.Sequential:
    """
    Build an MLP head. Without noise it is exactly SB3's ``create_mlp``;
    with noise every ``nn.Linear`` is replaced by a :class:`NoisyLinear` at the same position.

    :param input_dim: Dimension of the input vector
    :param output_dim: Dimension of the output
    :param net_arch: Number of units per hidden layer
    :param activation_fn: Activation function after each hidden layer
    :param noisy: Whether to use :class:`NoisyLinear` layers
    :param noisy_std_init: Initial noise scale ``sigma_0`` of the noisy layers
    :return: The head
    """
    if not noisy:
        return nn.Sequential(*create_mlp(input_dim, output_dim, net_arch, activation_fn))

    layers: List[nn.Module] = []
    last_dim = input_dim
    for units in net_arch:
        layers.append(NoisyLinear(last_dim, units, std_init=noisy_std_init))
        layers.append(activation_fn())
        last_dim = units
    layers.append(NoisyLinear(last_dim, output_dim, std_init=noisy_std_init))
    return nn.Sequential(*layers)


class DuelingHead(nn.Module):
    """
    Dueling combination of a state-value stream and an advantage stream:
    ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')``.

    :param value_net: Maps features to ``V(s)``, shape ``(batch, 1)``
    :param advantage_net: Maps features to ``A(s, a)``, shape ``(batch, n_actions)``
    """

    def __init__(self, value_net: nn.Module, advantage_net: nn.Module) -> None:
        super().__init__()
        self.value_net = value_net
        self.advantage_net = advantage_net

    def streams(self, features: th.Tensor) -> Tuple[th.Tensor, th.Tensor]:
        """
        :param features: Extracted features
        :return: The state values ``(batch, 1)`` and the advantages ``(batch, n_actions)``
        """
        return self.value_net(features), self.advantage_net(features)

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: Extracted features
        :return: The Q-values ``(batch, n_actions)``
        """
        value, advantage = self.streams(features)
        return value + advantage - advantage.mean(dim=1, keepdim=True)


class ForgERQNetwork(QNetwork):
    """
    Action-Value (Q-Value) network for ForgER, with optional dueling head and noisy layers.

    With ``dueling=False`` and ``noisy=False`` this is SB3's ``QNetwork``.
    See the module docstring for when the noisy layers use noise.

    :param observation_space: Observation space
    :param action_space: Action space
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param net_arch: The specification of the Q head (of each stream when dueling)
    :param activation_fn: Activation function
    :param normalize_images: Whether to normalize images or not,
         dividing by 255.0 (True by default)
    :param dueling: Whether to use a dueling head
    :param noisy: Whether to use factorised noisy linear layers in the Q head
    :param noisy_std_init: Initial noise scale ``sigma_0`` of the noisy layers
    """

    q_net: nn.Module  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: Optional[List[int]] = None,
        activation_fn: Type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        dueling: bool = False,
        noisy: bool = False,
        noisy_std_init: float = 0.5,
    ) -> None:
        # The parent builds the plain ``create_mlp`` head, which is kept when both options are off
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            features_dim=features_dim,
            net_arch=net_arch,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
        )
        self.dueling = dueling
        self.noisy = noisy
        self.noisy_std_init = noisy_std_init

        if dueling or noisy:
            action_dim = int(self.action_space.n)

            def head(output_dim: int) -> nn.Sequential:
                return create_q_head(self.features_dim, output_dim, self.net_arch, self.activation_fn, noisy, noisy_std_init)

            self.q_net = DuelingHead(head(1), head(action_dim)) if dueling else head(action_dim)

    def forward(self, obs: TensorObs) -> th.Tensor:
        """
        Predict the q-values.

        :param obs: Observation
        :return: The estimated Q-Value for each action, shape ``(batch, n_actions)``.
        """
        return self.q_net(self.extract_features(obs, self.features_extractor))

    def _predict(self, observation: TensorObs, deterministic: bool = True) -> th.Tensor:
        """
        Greedy action. Deterministic prediction uses the mean weights of the noisy layers,
        stochastic prediction uses the current noise sample (if noise is enabled).

        :param observation: Observation
        :param deterministic: Whether to switch the noise off
        :return: The greedy actions
        """
        if deterministic:
            with no_noise(self):
                q_values = self(observation)
        else:
            q_values = self(observation)
        return q_values.argmax(dim=1).reshape(-1)

    def _get_constructor_parameters(self) -> Dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update({"dueling": self.dueling, "noisy": self.noisy, "noisy_std_init": self.noisy_std_init})
        return data


FUSED_ADAM_OPTIMIZERS = (th.optim.Adam, th.optim.AdamW)
_FUSED_ON_CPU = tuple(int(part) for part in th.__version__.split("+")[0].split(".")[:2]) >= (2, 4)


def with_fused_adam(
    optimizer_class: Type[th.optim.Optimizer], optimizer_kwargs: Optional[Dict[str, Any]]
) -> Optional[Dict[str, Any]]:
    """
    Ask Adam/AdamW for their fused implementation unless the user chose one.

    The fused kernel applies the same update as PyTorch's default single-tensor loop in one call per parameter,
    instead of about ten tensor operations each: on small Q-networks that loop costs as much as the backward pass.
    PyTorch only picks a multi-tensor implementation on its own for CUDA, so on CPU the choice is made here.

    :param optimizer_class: The optimizer class of the policy.
    :param optimizer_kwargs: The user's optimizer keyword arguments (not modified).
    :return: The keyword arguments to use: ``fused=True`` added for Adam and AdamW when neither ``fused`` nor
        ``foreach`` is given and the installed PyTorch has fused CPU kernels (2.4 and later); otherwise unchanged.
        Pass ``optimizer_kwargs=dict(fused=False)`` to get PyTorch's default.
    """
    kwargs = dict(optimizer_kwargs or {})
    if optimizer_class in FUSED_ADAM_OPTIMIZERS and _FUSED_ON_CPU and not {"fused", "foreach"} & kwargs.keys():
        kwargs["fused"] = True
    return kwargs or optimizer_kwargs


class ForgERPolicy(DQNPolicy):
    """
    Policy class with Q-Value Net and target net for ForgER, with optional dueling head and noisy layers.

    With ``noisy=True``, the algorithm should call :meth:`reset_noise` once per gradient step;
    see the module docstring for when noise is used.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the Q head (of each stream when dueling)
    :param activation_fn: Activation function
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments
        to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not,
         dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use,
        ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments,
        excluding the learning rate, to pass to the optimizer (Adam and AdamW get ``fused=True`` unless
        ``fused`` or ``foreach`` is given, see :func:`with_fused_adam`)
    :param dueling: Whether to use a dueling head
    :param noisy: Whether to use factorised noisy linear layers in the Q head
    :param noisy_std_init: Initial noise scale ``sigma_0`` of the noisy layers
    """

    q_net: ForgERQNetwork
    q_net_target: ForgERQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: Optional[List[int]] = None,
        activation_fn: Type[nn.Module] = nn.ReLU,
        features_extractor_class: Type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: Optional[Dict[str, Any]] = None,
        normalize_images: bool = True,
        optimizer_class: Type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: Optional[Dict[str, Any]] = None,
        dueling: bool = False,
        noisy: bool = False,
        noisy_std_init: float = 0.5,
    ) -> None:
        optimizer_kwargs = with_fused_adam(optimizer_class, optimizer_kwargs)
        # Needed by ``make_q_net``, which the parent constructor calls
        self.dueling = dueling
        self.noisy = noisy
        self.noisy_std_init = noisy_std_init
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    def make_q_net(self) -> ForgERQNetwork:
        # Make sure we always have separate networks for features extractors etc
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return ForgERQNetwork(
            **net_args,
            dueling=self.dueling,
            noisy=self.noisy,
            noisy_std_init=self.noisy_std_init,
        ).to(self.device)

    def reset_noise(self) -> None:
        """Draw new, independent noise for the online and the target network (no-op without noisy layers)."""
        reset_noise(self)

    def _get_constructor_parameters(self) -> Dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update({"dueling": self.dueling, "noisy": self.noisy, "noisy_std_init": self.noisy_std_init})
        return data


MlpPolicy = ForgERPolicy


class CnnPolicy(ForgERPolicy):
    """
    Policy class for ForgER when using images as input.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the Q head (of each stream when dueling)
    :param activation_fn: Activation function
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments
        to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not,
         dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use,
        ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments,
        excluding the learning rate, to pass to the optimizer (Adam and AdamW get ``fused=True`` unless
        ``fused`` or ``foreach`` is given, see :func:`with_fused_adam`)
    :param dueling: Whether to use a dueling head
    :param noisy: Whether to use factorised noisy linear layers in the Q head
    :param noisy_std_init: Initial noise scale ``sigma_0`` of the noisy layers
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: Optional[List[int]] = None,
        activation_fn: Type[nn.Module] = nn.ReLU,
        features_extractor_class: Type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: Optional[Dict[str, Any]] = None,
        normalize_images: bool = True,
        optimizer_class: Type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: Optional[Dict[str, Any]] = None,
        dueling: bool = False,
        noisy: bool = False,
        noisy_std_init: float = 0.5,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            dueling=dueling,
            noisy=noisy,
            noisy_std_init=noisy_std_init,
        )


class MultiInputPolicy(ForgERPolicy):
    """
    Policy class for ForgER when using dict observations as input.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: The specification of the Q head (of each stream when dueling)
    :param activation_fn: Activation function
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments
        to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not,
         dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use,
        ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments,
        excluding the learning rate, to pass to the optimizer (Adam and AdamW get ``fused=True`` unless
        ``fused`` or ``foreach`` is given, see :func:`with_fused_adam`)
    :param dueling: Whether to use a dueling head
    :param noisy: Whether to use factorised noisy linear layers in the Q head
    :param noisy_std_init: Initial noise scale ``sigma_0`` of the noisy layers
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: Optional[List[int]] = None,
        activation_fn: Type[nn.Module] = nn.ReLU,
        features_extractor_class: Type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: Optional[Dict[str, Any]] = None,
        normalize_images: bool = True,
        optimizer_class: Type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: Optional[Dict[str, Any]] = None,
        dueling: bool = False,
        noisy: bool = False,
        noisy_std_init: float = 0.5,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            dueling=dueling,
            noisy=noisy,
            noisy_std_init=noisy_std_init,
        )
