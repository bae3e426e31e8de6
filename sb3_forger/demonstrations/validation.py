"""
Checking demonstrations against an agent's spaces (shapes, dtypes, values, finiteness) and matching their image
layout to the agent's.
"""

import dataclasses
import itertools
import warnings
from typing import Any, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_forger.demonstrations.episode import Episode, ObsType, check_alignment

# ----------------------------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------------------------


def _first_bad_row(bad: np.ndarray) -> int:
    """Index of the first row (time step) with a ``True`` entry."""
    return int(np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1))[0])


def _check_numeric(array: np.ndarray, field: str) -> None:
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise ValueError(
            f"{field} has dtype {array.dtype}: expected numbers (a ragged list of per-step arrays of different shapes, "
            "or non-numeric values, gives an object array)"
        )


def _check_finite(array: np.ndarray, field: str) -> None:
    if np.issubdtype(array.dtype, np.inexact) and array.size:
        bad = ~np.isfinite(array)
        if bad.any():
            raise ValueError(
                f"{field} contains NaN or inf (first at step {_first_bad_row(bad)}): remove or repair those steps"
            )


def _check_fits(array: np.ndarray, dtype: Any, field: str) -> None:
    """
    Refuse finite values that become inf once stored as the floating ``dtype`` (e.g. 1e39 as float32): the replay
    buffers hold rewards as float32 and observations and actions in their space's dtype.
    """
    target = np.dtype(dtype)
    if not np.issubdtype(target, np.floating) or not array.size:
        return
    largest = float(np.finfo(target).max)
    if np.issubdtype(array.dtype, np.floating):
        can_overflow = float(np.finfo(array.dtype).max) > largest
    elif np.issubdtype(array.dtype, np.integer):
        can_overflow = float(np.iinfo(array.dtype).max) > largest
    else:
        can_overflow = False
    if not can_overflow:
        return
    with np.errstate(over="ignore"):
        bad = ~np.isfinite(array.astype(target))
    if bad.any():
        row = _first_bad_row(bad)
        value = array.reshape(array.shape[0], -1)[row][bad.reshape(bad.shape[0], -1)[row]][0]
        raise ValueError(
            f"{field} has {value:g} at step {row}, beyond the range of {target} (largest {largest:.4g}): it would be "
            f"stored as inf in the {target} replay buffer; rescale or clip those values"
        )


def _layout_hint(shape: Tuple[int, ...], expected: Tuple[int, ...]) -> str:
    """
    How to turn arrays of ``shape`` into ``expected`` (both with the steps first): a transpose when the per-step sizes
    are the same in another order (image frames in another layout), a reshape when only the number of values matches.
    """
    step_shape, target = tuple(shape[1:]), tuple(expected[1:])
    if int(np.prod(step_shape)) != int(np.prod(target)):
        return ""
    orders = []
    if len(step_shape) == len(target):
        orders = [o for o in itertools.permutations(range(len(target))) if tuple(step_shape[a] for a in o) == target]
        orders = [order for order in orders if list(order) != sorted(order)]
    if orders:
        # when several orders fit (square frames), prefer the one that keeps most axes in their order: (H, W, C) -> (C, H, W)
        order = min(orders, key=lambda o: sum(o[i] > o[j] for i in range(len(o)) for j in range(i + 1, len(o))))
        axes = (0, *(axis + 1 for axis in order))
        return (
            f" (the same sizes in another order: the frames are laid out differently, e.g. channel-last; transpose them, "
            f"np.transpose(obs, {axes}) gives {expected}; do not reshape, which scrambles the pixels)"
        )
    return f" (same number of values per step: reshape to {expected})"


def _non_integral(array: np.ndarray) -> Optional[np.ndarray]:
    """Boolean mask of non-integral entries of a float array (``None`` if the array holds integers)."""
    if not np.issubdtype(array.dtype, np.inexact) or not array.size:
        return None
    bad = array != np.round(array)
    return bad if bad.any() else None


def _expected_shape(n_rows: int, shape: Tuple[int, ...]) -> Tuple[int, ...]:
    return (n_rows, *shape)


def _check_obs_array(array: np.ndarray, space: gym.Space, field: str, n_rows: int) -> None:
    """Check one observation array (``n_rows`` time steps) against a non-Dict observation space."""
    _check_numeric(array, field)
    _check_finite(array, field)
    if isinstance(space, spaces.Box):
        expected = _expected_shape(n_rows, space.shape)
        if array.shape != expected:
            hint = _layout_hint(array.shape, expected) if array.ndim >= 1 else ""
            raise ValueError(f"{field} has shape {array.shape}, expected {expected} for observation space {space}{hint}")
        _check_fits(array, space.dtype, field)
        if np.issubdtype(space.dtype, np.integer) or space.dtype == np.bool_:
            bad = _non_integral(array)
            if bad is not None:
                raise ValueError(
                    f"{field} holds non-integral values (first at step {_first_bad_row(bad)}) but the observation space "
                    f"{space} has dtype {space.dtype}: record the raw {space.dtype} observations (e.g. undo a /255 scaling)"
                )
            if array.size and not np.issubdtype(array.dtype, np.bool_):
                info = np.iinfo(space.dtype) if space.dtype != np.bool_ else None  # type: ignore[type-var]
                low = np.maximum(space.low, info.min) if info is not None else 0
                high = np.minimum(space.high, info.max) if info is not None else 1
                bad = (array < low) | (array > high)
                if bad.any():
                    raise ValueError(
                        f"{field} has values outside the bounds of the {space.dtype} observation space {space} "
                        f"(first at step {_first_bad_row(bad)})"
                    )
    elif isinstance(space, spaces.Discrete):
        if array.shape not in ((n_rows,), (n_rows, 1)):
            raise ValueError(f"{field} has shape {array.shape}, expected ({n_rows},) for observation space {space}")
        _check_discrete_values(array, int(space.start), int(space.n), field, "observation")
    elif isinstance(space, (spaces.MultiDiscrete, spaces.MultiBinary)):
        _check_multi_space(array, space, n_rows, field, "observation")
    else:
        raise ValueError(
            f"{field}: unsupported observation space {space} (supported: Box, Discrete, MultiDiscrete, MultiBinary, Dict)"
        )


def _check_discrete_values(array: np.ndarray, start: int, n: int, field: str, what: str) -> None:
    bad = _non_integral(array)
    if bad is not None:
        if what == "action":
            raise ValueError(
                f"{field} holds continuous (non-integral) actions (first at step {_first_bad_row(bad)}) but the agent's "
                f"action space is Discrete({n}): record in the agent's action space or map them with a discretizer, "
                "e.g. a nearest-action mapping"
            )
        raise ValueError(f"{field} holds non-integral values (first at step {_first_bad_row(bad)}) for a Discrete({n}) space")
    if array.size:
        bad = (array < start) | (array >= start + n)
        if bad.any():
            step = _first_bad_row(bad)
            raise ValueError(
                f"{field} has {what} {array.reshape(array.shape[0], -1)[step][0]} at step {step}, outside "
                f"[{start}, {start + n}) of Discrete({n}{', start=' + str(start) if start else ''}): "
                f"demonstrations must use the environment's {what} indices"
            )


def _check_multidiscrete_values(array: np.ndarray, space: spaces.MultiDiscrete, field: str, what: str) -> None:
    bad = _non_integral(array)
    if bad is not None:
        raise ValueError(
            f"{field} holds non-integral values (first at step {_first_bad_row(bad)}) for the {what} space {space}: "
            "record in the agent's space or map them with a discretizer, e.g. a nearest-action mapping"
        )
    if array.size:
        start = np.asarray(getattr(space, "start", 0))
        bad = (array < start) | (array >= start + space.nvec)
        if bad.any():
            raise ValueError(f"{field} has {what}s outside the ranges of {space} (first at step {_first_bad_row(bad)})")


def _check_binary_values(array: np.ndarray, field: str) -> None:
    if array.size:
        bad = (array != 0) & (array != 1)
        if bad.any():
            raise ValueError(
                f"{field} has values other than 0 and 1 (first at step {_first_bad_row(bad)}) for a MultiBinary space"
            )


def _check_multi_space(array: np.ndarray, space: gym.Space, n_rows: int, field: str, what: str) -> None:
    """Shape and values of ``n_rows`` entries of a MultiDiscrete or MultiBinary ``what`` (observation/action) space."""
    expected = _expected_shape(n_rows, space.shape or ())
    if array.shape != expected:
        raise ValueError(f"{field} has shape {array.shape}, expected {expected} for {what} space {space}")
    if isinstance(space, spaces.MultiDiscrete):
        _check_multidiscrete_values(array, space, field, what)
    else:
        _check_binary_values(array, field)


def _check_obs(obs: ObsType, space: gym.Space, field: str, n_rows: int) -> None:
    if isinstance(space, spaces.Dict):
        if not isinstance(obs, dict):
            raise ValueError(
                f"{field} is a single array but the observation space is a Dict with keys {sorted(space.spaces)}: "
                "give a dict of arrays (or imitation DictObs), one per key"
            )
        missing = sorted(set(space.spaces) - set(obs))
        extra = sorted(set(obs) - set(space.spaces))
        if missing or extra:
            raise ValueError(
                f"{field} keys {sorted(obs)} do not match the observation space keys {sorted(space.spaces)} "
                f"(missing: {missing}, unexpected: {extra})"
            )
        for key, subspace in space.spaces.items():
            if isinstance(subspace, spaces.Dict):
                raise ValueError(f"{field}[{key!r}]: nested Dict observation spaces are not supported")
            _check_obs_array(obs[key], subspace, f"{field}[{key!r}]", n_rows)
    else:
        if isinstance(obs, dict):
            raise ValueError(
                f"{field} is a dict (keys {sorted(obs)}) but the observation space is {space}: demonstrations were "
                "recorded in a different environment or with a different wrapper stack"
            )
        _check_obs_array(obs, space, field, n_rows)


def _check_acts(acts: np.ndarray, space: gym.Space, field: str) -> Optional[str]:
    """Raise on invalid actions; return a description of out-of-bounds ``Box`` actions (tolerated), if any."""
    n_acts = acts.shape[0]
    if n_acts == 0:
        return None  # a zero-length episode carries no action, whatever the empty array's shape
    _check_numeric(acts, field)
    _check_finite(acts, field)
    if isinstance(space, spaces.Discrete):
        if acts.shape not in ((n_acts,), (n_acts, 1)):
            hint = ""
            if acts.ndim == 2 and acts.shape[1] == space.n:
                hint = " (one-hot or per-action scores? convert with argmax over the last axis)"
            raise ValueError(
                f"{field} has shape {acts.shape}, expected ({n_acts},) for action space {space}{hint}: "
                "record in the agent's action space or map them with a discretizer, e.g. a nearest-action mapping"
            )
        _check_discrete_values(acts, int(space.start), int(space.n), field, "action")
    elif isinstance(space, spaces.Box):
        expected = _expected_shape(n_acts, space.shape)
        if acts.shape != expected:
            raise ValueError(f"{field} has shape {acts.shape}, expected {expected} for action space {space}")
        # Stable-Baselines3's replay buffers store float64 actions as float32
        _check_fits(acts, np.float32 if space.dtype == np.float64 else space.dtype, field)
        outside = (acts < space.low) | (acts > space.high)
        if outside.any():
            return f"{field} (first at step {_first_bad_row(outside)})"
    elif isinstance(space, (spaces.MultiDiscrete, spaces.MultiBinary)):
        _check_multi_space(acts, space, n_acts, field, "action")
    else:
        raise ValueError(f"{field}: unsupported action space {space} (supported: Discrete, Box, MultiDiscrete, MultiBinary)")
    return None


def _space_dtype(space: gym.Space) -> np.dtype:
    if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete)):
        return np.dtype(np.int64)
    return np.dtype(space.dtype)


def _cast_obs(obs: ObsType, space: gym.Space) -> ObsType:
    if isinstance(space, spaces.Dict):
        return {key: _cast_obs_array(obs[key], subspace) for key, subspace in space.spaces.items()}  # type: ignore[index]
    return _cast_obs_array(obs, space)  # type: ignore[arg-type]


def _cast_obs_array(array: np.ndarray, space: gym.Space) -> np.ndarray:
    if isinstance(space, spaces.Discrete):
        array = array.reshape(array.shape[0])
    dtype = _space_dtype(space)
    if np.issubdtype(dtype, np.integer) and np.issubdtype(array.dtype, np.inexact):
        array = np.round(array)
    return array.astype(dtype, copy=False)


def _cast_acts(acts: np.ndarray, space: gym.Space) -> np.ndarray:
    n_acts = acts.shape[0]
    if isinstance(space, spaces.Discrete):
        shape: Tuple[int, ...] = (n_acts,)
    else:
        shape = (n_acts, *(space.shape or ()))
    acts = acts.reshape(shape)
    dtype = _space_dtype(space)
    if np.issubdtype(dtype, np.integer) and np.issubdtype(acts.dtype, np.inexact):
        acts = np.round(acts)
    return acts.astype(dtype, copy=False)


def validate_demonstrations(
    episodes: Sequence[Episode],
    observation_space: gym.Space,
    action_space: gym.Space,
    cast: bool = True,
    name: str = "demonstrations",
) -> None:
    """
    Check demonstrations against the environment's spaces, before any training.

    Raises a ``ValueError`` naming the offending field (e.g. ``demonstrations[3].obs``) and the fix for:

    - an empty dataset, or one whose episodes all have zero length;
    - misalignment: ``obs`` not exactly one entry longer than ``acts``, ``rews`` not as long as ``acts``,
      ``infos`` (when present) not as long as ``acts``;
    - NaN or inf in observations, rewards or actions, and values that would become inf once stored in the replay
      buffers' dtype (rewards above float32's range, e.g. 1e39; float64 observations beyond a float32 space's);
    - observations whose shape (or, for ``Dict`` spaces, keys and per-key shapes) differs from the observation
      space, or whose values do not fit its dtype (non-integral or out-of-range values for an integer space such
      as a ``uint8`` image, values outside ``[0, n)`` for a ``Discrete`` observation space);
    - continuous (non-integral) actions for a ``Discrete`` agent, discrete actions outside ``[0, n)``;
    - action shapes that differ from ``Box`` / ``MultiDiscrete`` / ``MultiBinary`` action spaces, and
      out-of-range ``MultiDiscrete`` / non-binary ``MultiBinary`` actions.

    ``Box`` actions outside the space's bounds only give a warning. The checks are vectorised per episode.

    When every check passes and ``cast`` is true, each episode is converted **in place** to the spaces' dtypes:
    observations to the observation space's dtype (imitation datasets come back as float64), actions to int64 of
    shape ``(T,)`` for ``Discrete``, int64 for ``MultiDiscrete`` and the space's dtype otherwise, rewards to float32.
    If any check fails, no episode is modified.

    :param episodes: The demonstrations (from :func:`load_demonstrations`).
    :param observation_space: The agent's observation space.
    :param action_space: The agent's action space.
    :param cast: Whether to convert the arrays to the spaces' dtypes once validated.
    :param name: What the errors call the dataset (e.g. the argument it was given as).
    """
    episodes = list(episodes)
    out_of_bounds_fields: List[str] = []
    if not episodes:
        raise ValueError(f"{name} is empty: give at least one episode with at least one transition")
    for i, episode in enumerate(episodes):
        if not isinstance(episode, Episode):
            raise ValueError(
                f"{name}[{i}] is a {type(episode).__name__}, not an Episode: convert the dataset with "
                "load_demonstrations() first"
            )
        field = f"{name}[{i}]"
        check_alignment(episode, i, name)
        _check_numeric(episode.rews, f"{field}.rews")
        _check_finite(episode.rews, f"{field}.rews")
        _check_fits(episode.rews, np.float32, f"{field}.rews")
        _check_obs(episode.obs, observation_space, f"{field}.obs", len(episode) + 1)
        out_of_bounds = _check_acts(episode.acts, action_space, f"{field}.acts")
        if out_of_bounds is not None:
            out_of_bounds_fields.append(out_of_bounds)
    if sum(len(episode) for episode in episodes) == 0:
        raise ValueError(
            f"{name}: all {len(episodes)} episodes have zero length (no actions): there are no transitions to learn from"
        )
    if out_of_bounds_fields:
        shown = ", ".join(out_of_bounds_fields[:3]) + (", ..." if len(out_of_bounds_fields) > 3 else "")
        warnings.warn(
            f"{len(out_of_bounds_fields)} demonstration episode(s) have actions outside the bounds of {action_space}: "
            f"{shown}; they are kept as they are",
            stacklevel=2,
        )
    if cast:
        for episode in episodes:
            episode.obs = _cast_obs(episode.obs, observation_space)
            episode.acts = _cast_acts(episode.acts, action_space)
            episode.rews = episode.rews.astype(np.float32, copy=False)


# ----------------------------------------------------------------------------------------------------------------
# Image layouts
# ----------------------------------------------------------------------------------------------------------------


def _channel_first_like(array: np.ndarray, space: gym.Space) -> np.ndarray:
    if not (isinstance(space, spaces.Box) and len(space.shape) == 3 and array.ndim == 4):
        return array
    channels, height, width = space.shape
    if array.shape[1:] == (height, width, channels) and array.shape[1:] != space.shape:
        return np.transpose(array, (0, 3, 1, 2))
    return array


def match_image_layout(episodes: Sequence[Episode], observation_space: gym.Space) -> List[Episode]:
    """
    Transpose channel-last image observations ``(T+1, H, W, C)`` to the channel-first layout of
    ``observation_space`` ``(C, H, W)``.

    Stable-Baselines3 wraps image environments in ``VecTransposeImage``, so a model's observation space is
    channel-first while demonstrations recorded from the raw environment are channel-last. Arrays that
    already match, and non-image observations, are returned as they are.

    :param episodes: Episodes (see :class:`Episode`).
    :param observation_space: The model's observation space.
    :return: Episodes whose image observations follow the space's layout.
    """
    matched = []
    for episode in episodes:
        if isinstance(episode.obs, dict) and isinstance(observation_space, spaces.Dict):
            obs: ObsType = {
                key: _channel_first_like(value, observation_space.spaces[key]) if key in observation_space.spaces else value
                for key, value in episode.obs.items()
            }
        elif isinstance(episode.obs, np.ndarray):
            obs = _channel_first_like(episode.obs, observation_space)
        else:
            obs = episode.obs
        matched.append(episode if obs is episode.obs else dataclasses.replace(episode, obs=obs))
    return matched
