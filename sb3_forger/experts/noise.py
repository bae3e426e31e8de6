"""
Noise of adjustable strength injected into an expert, to record demonstrations of a chosen quality.
"""

from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

NOISE_MODES = ("epsilon", "perturb", "broken")
"""How :class:`NoisyExpert` perturbs the expert."""


class NoisyExpert:
    """
    An expert with injected noise of adjustable strength ``level`` in ``[0, 1]`` (0: the expert itself).

    - ``"epsilon"``: with probability ``level`` a uniformly random action replaces the expert's;
    - ``"perturb"``: ``Box`` actions get Gaussian noise of standard deviation ``level * (high - low) / 2``
      (clipped to the bounds); ``Discrete`` actions become *sticky*: with probability ``level`` the previous
      action is repeated instead of the expert's;
    - ``"broken"``: with probability ``level`` an episode is broken: from a step drawn uniformly in
      ``[0, max_episode_steps / 2)`` to its end, the expert is replaced by uniformly random actions.

    Call :meth:`start_episode` before each episode (:func:`collect_in_band` does).

    :param expert: Callable ``obs -> action`` (noiseless).
    :param action_space: The environment's action space (random actions are drawn from it).
    :param mode: One of :data:`NOISE_MODES`.
    :param level: Noise strength in ``[0, 1]``.
    :param max_episode_steps: Episode length limit, used by ``"broken"``.
    :param seed: Seed of the noise.
    """

    def __init__(
        self,
        expert: Callable[[Any], Any],
        action_space: gym.Space,
        mode: str = "epsilon",
        level: float = 0.0,
        max_episode_steps: int = 1000,
        seed: Optional[int] = None,
    ) -> None:
        if mode not in NOISE_MODES:
            raise ValueError(f"Unknown noise mode {mode!r}: choose one of {', '.join(NOISE_MODES)}")
        if mode == "perturb" and not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"noise 'perturb' needs a Box or Discrete action space, got {action_space}")
        self.expert = expert
        self.action_space = action_space
        self.mode = mode
        self.level = float(level)
        self.max_episode_steps = int(max_episode_steps)
        self.rng = np.random.default_rng(seed)
        self.action_space.seed(int(self.rng.integers(2**31)))
        self._step = 0
        self._break_at: Optional[int] = None
        self._previous: Any = None

    def start_episode(self) -> None:
        """Reset the per-episode state (and draw whether / when a ``"broken"`` episode breaks)."""
        self._step = 0
        self._previous = None
        self._break_at = None
        if self.mode == "broken" and self.rng.random() < self.level:
            self._break_at = int(self.rng.integers(max(1, self.max_episode_steps // 2)))

    @property
    def broken(self) -> bool:
        """Whether the current episode is a broken one."""
        return self._break_at is not None

    def __call__(self, obs: Any) -> Any:
        action = self.expert(obs)
        if self.mode == "epsilon":
            if self.rng.random() < self.level:
                action = self.action_space.sample()
        elif self.mode == "perturb":
            if isinstance(self.action_space, spaces.Box):
                low, high = self.action_space.low, self.action_space.high
                noise = self.rng.normal(size=low.shape) * self.level * (high - low) / 2.0
                action = np.clip(np.asarray(action, dtype=np.float64) + noise, low, high).astype(self.action_space.dtype)
            elif self._previous is not None and self.rng.random() < self.level:
                action = self._previous
        elif self._break_at is not None and self._step >= self._break_at:
            action = self.action_space.sample()
        self._step += 1
        self._previous = action
        if isinstance(self.action_space, spaces.Discrete):
            return int(np.asarray(action).reshape(-1)[0])
        return action
