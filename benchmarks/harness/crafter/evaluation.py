"""Acting in the evaluation worlds: epsilon-greedy actors and the agreement with the demonstrator."""

from typing import Any, Callable, Dict, List, Sequence

import numpy as np
import torch as th

# ----------------------------------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------------------------------


def epsilon_greedy(
    greedy: Callable[[Dict[str, np.ndarray], bool], int], epsilon: float, n_actions: int, seed: int
) -> Callable[[Dict[str, np.ndarray], bool], int]:
    """
    An actor that takes ``greedy``'s action, or with probability ``epsilon`` a uniformly random one (the evaluation
    protocol's exploration).

    :param greedy: ``greedy(obs, episode_start) -> action``; asked at every step, so a routing state stays up to date.
    :param epsilon: Probability of a random action.
    :param n_actions: Number of discrete actions.
    :param seed: Seed of the random draws.
    :return: ``act(obs, episode_start) -> action``.
    """
    rng = np.random.default_rng(seed)

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        action = greedy(obs, episode_start)  # always asked, so a routing state stays up to date
        if epsilon > 0 and rng.random() < epsilon:
            return int(rng.integers(n_actions))
        return action

    return act


def model_actor(model: Any) -> Callable[[Dict[str, np.ndarray], bool], int]:
    """The greedy actor of an SB3 model: ``act(obs, episode_start)`` is ``model.predict(obs, deterministic=True)``."""

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        action, _ = model.predict(obs, deterministic=True)
        return int(action)

    return act


def greedy_agreement(model: Any, episodes: Sequence[Any], chunk: int = 2048) -> float:
    """
    The share of the episodes' steps at which the model's greedy action is the recorded one.

    :param model: An SB3 DQN-family model with a Dict observation space.
    :param episodes: :class:`~sb3_forger.demonstrations.Episode` s (their images are matched to the model's layout).
    :param chunk: Observations per forward pass.
    :return: The share, in [0, 1].
    """
    from sb3_forger.demonstrations import match_image_layout

    episodes = match_image_layout(episodes, model.observation_space)
    keys = list(episodes[0].obs)
    observations = {key: np.concatenate([episode.obs[key][:-1] for episode in episodes]) for key in keys}
    actions = np.concatenate([episode.acts for episode in episodes])
    hits = 0
    for start in range(0, len(actions), chunk):
        part = {key: value[start : start + chunk] for key, value in observations.items()}
        with th.no_grad():
            q_values = model.policy.q_net(model.policy.obs_to_tensor(part)[0])
        hits += int((q_values.argmax(dim=1).cpu().numpy() == actions[start : start + chunk]).sum())
    return hits / len(actions)


def hierarchy_actor(hierarchy: Any) -> Callable[[Dict[str, np.ndarray], bool], int]:
    state: List[Any] = [None]

    def act(obs: Dict[str, np.ndarray], episode_start: bool) -> int:
        action, state[0] = hierarchy.predict(
            obs, state=None if episode_start else state[0], episode_start=np.array([episode_start]), deterministic=True
        )
        return int(action)

    return act
