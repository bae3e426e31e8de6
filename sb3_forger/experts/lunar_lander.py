"""A scripted, optionally noisy demonstrator for gymnasium's LunarLander."""

from types import SimpleNamespace
from typing import Any, Callable, Optional, Union

import gymnasium as gym
import numpy as np

from sb3_forger.common.checks import check_range

__all__ = ["LunarLanderExpert", "lunar_lander_env_id"]


def lunar_lander_env_id() -> str:
    """
    Id of the newest LunarLander version registered in the installed gymnasium.

    gymnasium 0.29 registers ``LunarLander-v2``; gymnasium 1.x replaced it with ``LunarLander-v3``.

    :return: ``"LunarLander-v3"`` when it is registered, else ``"LunarLander-v2"``
    """
    return "LunarLander-v3" if "LunarLander-v3" in gym.registry else "LunarLander-v2"


def _load_heuristic() -> Callable[[Any, np.ndarray], Union[int, np.ndarray]]:
    try:
        from gymnasium.envs.box2d.lunar_lander import heuristic
    except (ImportError, gym.error.DependencyNotInstalled) as err:
        raise ImportError(
            "LunarLanderExpert needs gymnasium's Box2D environments: pip install sb3-forger[box2d] "
            "(or pip install 'gymnasium[box2d]')"
        ) from err
    return heuristic


class LunarLanderExpert:
    """
    Gymnasium's built-in LunarLander heuristic as a callable policy ``obs -> action``, with optional noise.

    With probability ``epsilon`` the expert ignores the observation and returns a uniformly random action
    (a uniform choice among the 4 discrete actions, or a uniform point of ``[-1, 1]^2`` for ``continuous=True``);
    otherwise it returns ``gymnasium.envs.box2d.lunar_lander.heuristic``'s action. Raising ``epsilon``
    degrades it smoothly into an imperfect demonstrator, which is what ForgER is designed to learn from.

    Mean return over 20 episodes on ``LunarLander-v2`` (discrete; gymnasium 0.29.1, episode seeds 0..19,
    expert ``seed=0``), measured with::

        python -c "import gymnasium as gym, numpy as np
        from sb3_forger.experts.rollouts import collect_episodes
        from sb3_forger.experts import LunarLanderExpert
        env = gym.make('LunarLander-v2')
        for eps in (0.0, 0.1, 0.3, 0.5):
            demos = collect_episodes(env, LunarLanderExpert(epsilon=eps, seed=0), 20, seed=0)
            r = [float(d.rews.sum()) for d in demos]
            print(eps, np.mean(r), np.std(r))"

    ==========  ===============  ============
    epsilon     mean return      std
    ==========  ===============  ============
    0.0         260.5            65.8
    0.1         181.2            151.6
    0.3         -18.6            59.2
    0.5         -45.1            30.5
    ==========  ===============  ============

    On the same setup ``epsilon=1`` (uniformly random actions) scores -136.7 +- 96.3; with ``continuous=True``
    (``gym.make('LunarLander-v2', continuous=True)``) ``epsilon=0`` scores 283.1 +- 17.1 and ``epsilon=0.3`` 58.6 +- 108.4.
    With ``epsilon=0``, 19 of the 20 discrete episodes end in a landing or crash; one is truncated at the 1000-step limit.

    :param env: Optional LunarLander environment (wrapped or not); only used to read ``continuous``.
    :param continuous: Whether the environment has the continuous action space. Taken from ``env`` when
        ``env`` is given; defaults to ``False`` (discrete) otherwise.
    :param epsilon: Probability, in ``[0, 1]``, of returning a uniformly random action instead of the heuristic's.
    :param seed: Seed of the numpy random Generator that draws the random actions.
    """

    N_DISCRETE_ACTIONS = 4

    def __init__(
        self,
        env: Optional[gym.Env] = None,
        continuous: Optional[bool] = None,
        epsilon: float = 0.0,
        seed: Optional[int] = None,
    ) -> None:
        check_range("epsilon", epsilon, 0.0, 1.0, "a number in [0, 1] (the share of random actions)")
        if env is not None:
            env_continuous = bool(getattr(env.unwrapped, "continuous", False))
            if continuous is not None and bool(continuous) != env_continuous:
                raise ValueError(f"continuous={continuous} contradicts the environment's continuous={env_continuous}")
            continuous = env_continuous
        self.continuous = bool(continuous) if continuous is not None else False
        self.epsilon = float(epsilon)
        self._heuristic = _load_heuristic()
        # The heuristic only reads the environment's `continuous` flag (as `env.continuous` in gymnasium 0.29,
        # `env.unwrapped.continuous` in 1.x): give it exactly that, so that no environment has to be passed.
        self._heuristic_env = SimpleNamespace(continuous=self.continuous)
        self._heuristic_env.unwrapped = self._heuristic_env
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: Optional[int] = None) -> None:
        """
        Re-seed the Generator that draws the random actions.

        :param seed: The new seed.
        """
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> Union[int, np.ndarray]:
        """
        Choose an action.

        :param obs: The 8-dimensional LunarLander observation.
        :return: An ``int`` in ``[0, 4)`` for the discrete environment, a float32 array of shape ``(2,)``
            in ``[-1, 1]`` for the continuous one.
        """
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            if self.continuous:
                return self.rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
            return int(self.rng.integers(self.N_DISCRETE_ACTIONS))
        action = self._heuristic(self._heuristic_env, np.asarray(obs))
        if self.continuous:
            return np.asarray(action, dtype=np.float32)
        return int(action)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(continuous={self.continuous}, epsilon={self.epsilon})"
