"""Any saved Stable-Baselines3 model as a demonstrator (bring your own trained expert, e.g. a PPO agent)."""

import json
import os
import zipfile
from typing import Any, List, Optional, Union

import numpy as np
from gymnasium import spaces

from sb3_forger.common.checks import check_range

__all__ = ["SB3ModelExpert", "load_sb3_model"]

_ALGORITHMS = ("PPO", "A2C", "DQN", "SAC", "TD3", "DDPG")


def _algorithm_class(name: str) -> Any:
    if name.lower() in ("forgerdqn", "forger_dqn", "forger"):
        from sb3_forger import ForgERDQN

        return ForgERDQN
    import stable_baselines3

    for candidate in _ALGORITHMS:
        if candidate.lower() == name.lower():
            return getattr(stable_baselines3, candidate)
    raise ValueError(f"Unknown algorithm {name!r}: choose one of {', '.join(_ALGORITHMS)} or ForgERDQN")


def _guess_order(path: str) -> List[str]:
    """Algorithms to try, most likely first, from the policy class recorded in the zip."""
    module = ""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        module = str(data.get("policy_class", {}).get("__module__", "")).lower()
    except (KeyError, ValueError, OSError, zipfile.BadZipFile, AttributeError):
        pass
    first = [name for name in ("sb3_forger", "dqn", "sac", "td3") if name in module]
    preferred = {"sb3_forger": "ForgERDQN", "dqn": "DQN", "sac": "SAC", "td3": "TD3"}
    order = [preferred[name] for name in first] + list(_ALGORITHMS)
    return list(dict.fromkeys(order))


def load_sb3_model(path: Union[str, "os.PathLike[str]"], algo: Optional[str] = None, device: str = "cpu") -> Any:
    """
    Load a model saved with ``model.save(path)``.

    :param path: The ``.zip`` file.
    :param algo: Its algorithm (``"PPO"``, ``"A2C"``, ``"DQN"``, ``"SAC"``, ``"TD3"``, ``"DDPG"``, ``"ForgERDQN"``).
        When omitted it is guessed from the policy class stored in the zip, then the others are tried in turn.
    :param device: Torch device.
    :return: The loaded model.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"No saved model at {path!r}: expected a .zip written by model.save()")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path!r} is not a Stable-Baselines3 model (.zip written by model.save())")
    names = [algo] if algo is not None else _guess_order(path)
    errors = []
    for name in names:
        cls = _algorithm_class(name)
        try:
            return cls.load(path, device=device)
        except Exception as err:  # noqa: BLE001 - try the next algorithm, report all failures below
            if algo is not None:
                raise
            errors.append(f"{name}: {type(err).__name__}: {err}")
    raise ValueError(f"Could not load {path!r} with any of {', '.join(names)}:\n" + "\n".join(errors))


class SB3ModelExpert:
    """
    A trained Stable-Baselines3 model as a callable policy ``obs -> action``, with optional epsilon-random noise.

    For ``imitation.data.rollout`` pass :attr:`model` itself (imitation accepts SB3 models directly).

    :param model: A loaded model, or the path of a saved ``.zip``.
    :param algo: The algorithm, when ``model`` is a path (see :func:`load_sb3_model`).
    :param deterministic: Whether to use the model's deterministic action.
    :param epsilon: Probability, in ``[0, 1]``, of a uniformly random action from the model's action space.
    :param seed: Seed of the random actions.
    """

    def __init__(
        self,
        model: Any,
        algo: Optional[str] = None,
        deterministic: bool = True,
        epsilon: float = 0.0,
        seed: Optional[int] = None,
    ) -> None:
        check_range("epsilon", epsilon, 0.0, 1.0, "a number in [0, 1] (the share of random actions)")
        self.source = os.fspath(model) if isinstance(model, (str, os.PathLike)) else type(model).__name__
        self.model = load_sb3_model(model, algo) if isinstance(model, (str, os.PathLike)) else model
        self.action_space: spaces.Space = self.model.action_space
        self.observation_space: spaces.Space = self.model.observation_space
        self.deterministic = bool(deterministic)
        self.epsilon = float(epsilon)
        self.seed(seed)

    def seed(self, seed: Optional[int] = None) -> None:
        """
        Re-seed the random actions.

        :param seed: The new seed.
        """
        self.rng = np.random.default_rng(seed)
        self.action_space.seed(None if seed is None else int(self.rng.integers(2**31)))

    def __call__(self, obs: Any) -> Any:
        """
        Choose an action.

        :param obs: One (unbatched) observation.
        :return: An ``int`` for ``Discrete`` action spaces, an array otherwise.
        """
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            action = self.action_space.sample()
        else:
            action, _ = self.model.predict(obs, deterministic=self.deterministic)
        if isinstance(self.action_space, spaces.Discrete):
            return int(np.asarray(action).reshape(-1)[0])
        return np.asarray(action)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.source!r}, epsilon={self.epsilon})"
