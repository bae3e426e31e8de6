"""
Small scripted controllers for gymnasium's classic-control tasks: CartPole-v1, MountainCar-v0, Acrobot-v1.

Each expert is a callable ``obs -> action`` (use :func:`sb3_forger.experts.rollout_policy` to hand it to
``imitation.data.rollout``) with optional epsilon-random noise, like :class:`~sb3_forger.experts.LunarLanderExpert`.
``MEAN_RETURN`` / ``STD_RETURN`` give the return each one reaches without noise (gymnasium 0.29.1, 50 episodes,
first reset seeded with 0), measured with::

    python -c "import gymnasium as gym
    from sb3_forger.experts import CartPoleExpert, evaluate_expert
    print(evaluate_expert(CartPoleExpert(), gym.make('CartPole-v1'), n_episodes=50, seed=0))"

(and likewise for the other two).
"""

from typing import Optional

import numpy as np

from sb3_forger.common.checks import check_range

__all__ = ["AcrobotExpert", "CartPoleExpert", "MountainCarExpert", "ScriptedExpert"]


class ScriptedExpert:
    """
    Base class of the scripted discrete-action experts: the controller's action, or with probability ``epsilon``
    a uniformly random one.

    :param epsilon: Probability, in ``[0, 1]``, of a uniformly random action instead of the controller's.
    :param seed: Seed of the numpy Generator that draws the random actions.
    """

    ENV_ID: str = ""
    N_ACTIONS: int = 0
    MEAN_RETURN: float = float("nan")
    STD_RETURN: float = float("nan")

    def __init__(self, epsilon: float = 0.0, seed: Optional[int] = None) -> None:
        check_range("epsilon", epsilon, 0.0, 1.0, "a number in [0, 1] (the share of random actions)")
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: Optional[int] = None) -> None:
        """
        Re-seed the Generator that draws the random actions.

        :param seed: The new seed.
        """
        self.rng = np.random.default_rng(seed)

    def control(self, obs: np.ndarray) -> int:
        """
        The noiseless controller.

        :param obs: One observation.
        :return: The action.
        """
        raise NotImplementedError

    def __call__(self, obs: np.ndarray) -> int:
        """
        Choose an action.

        :param obs: One observation.
        :return: An ``int`` in ``[0, N_ACTIONS)``.
        """
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.N_ACTIONS))
        return int(self.control(np.asarray(obs, dtype=np.float64)))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(epsilon={self.epsilon})"


class CartPoleExpert(ScriptedExpert):
    """
    CartPole-v1: a linear state-feedback controller, push right when
    ``angle + 0.5 * angular_velocity + 0.05 * position + 0.2 * velocity > 0``.

    It balances the pole for the whole 500-step episode: return **500.0 +- 0.0** (50 seeded episodes).

    :param epsilon: Probability of a uniformly random action.
    :param seed: Seed of the random actions.
    """

    ENV_ID = "CartPole-v1"
    N_ACTIONS = 2
    MEAN_RETURN = 500.0
    STD_RETURN = 0.0
    GAINS = np.array([0.05, 0.2, 1.0, 0.5])

    def control(self, obs: np.ndarray) -> int:
        return int(float(obs @ self.GAINS) > 0.0)


class MountainCarExpert(ScriptedExpert):
    """
    MountainCar-v0: energy pumping. Accelerate in the direction of the velocity; while the car is (almost) at
    rest, push right when it stands left of ``x = -0.45`` and left otherwise, which starts the swing the right
    way.

    Return **-110.3 +- 13.3** (50 seeded episodes, worst -122); the 200-step time limit is never reached.

    :param epsilon: Probability of a uniformly random action.
    :param seed: Seed of the random actions.
    """

    ENV_ID = "MountainCar-v0"
    N_ACTIONS = 3
    MEAN_RETURN = -110.3
    STD_RETURN = 13.3
    REST_SPEED = 1e-3
    REST_POSITION = -0.45

    def control(self, obs: np.ndarray) -> int:
        position, velocity = obs[0], obs[1]
        if abs(velocity) <= self.REST_SPEED:
            return 2 if position < self.REST_POSITION else 0
        return 2 if velocity > 0 else 0


class AcrobotExpert(ScriptedExpert):
    """
    Acrobot-v1: energy pumping. Apply the torque against ``dtheta1 - 0.5 * dtheta2`` (torque -1 when it is
    positive, +1 otherwise), which pumps energy into the swing until the tip clears the bar.

    Return **-81.3 +- 12.6** (50 seeded episodes, worst -137).

    :param epsilon: Probability of a uniformly random action.
    :param seed: Seed of the random actions.
    """

    ENV_ID = "Acrobot-v1"
    N_ACTIONS = 3
    MEAN_RETURN = -81.3
    STD_RETURN = 12.6
    COUPLING = -0.5

    def control(self, obs: np.ndarray) -> int:
        return 0 if obs[4] + self.COUPLING * obs[5] > 0 else 2
