"""Continuous Box2D environments behind a nearest-action discretizer (registered by :func:`sb3_forger.register_envs`)."""

from typing import Any, Dict, Optional, Sequence

import gymnasium as gym

from sb3_forger.envs.discretize import DiscreteActionWrapper


def first_registered(env_ids: Sequence[str]) -> str:
    """
    The first of ``env_ids`` that the installed gymnasium registers (gymnasium 1.x renamed several ``-v2`` to ``-v3``).

    :param env_ids: Candidate ids, newest first.
    :return: The registered one.
    :raises gym.error.Error: If none is registered.
    """
    for env_id in env_ids:
        if env_id in gym.registry:
            return env_id
    raise gym.error.Error(f"none of {list(env_ids)} is registered in gymnasium {gym.__version__}")


def make_env(env_id: str, env_kwargs: Optional[Dict[str, Any]] = None) -> gym.Env:
    """
    ``gym.make`` with a clear message when an optional dependency (Box2D) is missing.

    :param env_id: Registered id.
    :param env_kwargs: Keyword arguments.
    :return: The environment.
    """
    try:
        return gym.make(env_id, **(env_kwargs or {}))
    except gym.error.DependencyNotInstalled as err:
        raise ImportError(f"{env_id} needs an optional dependency ({err}): pip install sb3-forger[box2d]") from err


def make_discretized(env_ids: Sequence[str], discretizer: str, env_kwargs: Dict[str, Any], **make_kwargs: Any) -> gym.Env:
    """
    Build a continuous environment (whichever version of it the installed gymnasium registers) and give it the
    discrete action set of ``discretizer``.

    :param env_ids: Candidate ids of the continuous environment, newest first.
    :param discretizer: Name of a registered discretizer (see :func:`sb3_forger.envs.discretize.get_discretizer`).
    :param env_kwargs: ``gym.make`` keyword arguments of the continuous environment (``continuous=True``, ...).
    :param make_kwargs: Extra ``gym.make`` keyword arguments (``render_mode``, ...).
    :return: The wrapped environment (``Discrete(n)`` actions, the time limit of the inner env).
    """
    return DiscreteActionWrapper(make_env(first_registered(env_ids), {**env_kwargs, **make_kwargs}), discretizer)
