"""Inventory tables of demonstrations: the counts at every step, the collected counts, the decrease penalty."""

import numbers
from collections.abc import Mapping
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

from sb3_forger.demonstrations import Episode, load_demonstrations

__all__ = [
    "INVENTORY_INFO_KEY",
    "as_episodes",
    "collected_counts",
    "decrease_penalties",
    "decrease_weights",
    "inventories",
]

INVENTORY_INFO_KEY = "inventory"


# ----------------------------------------------------------------------------------------------------------------
# Inventories
# ----------------------------------------------------------------------------------------------------------------


def _as_counts(values: np.ndarray, field: str) -> np.ndarray:
    """Item counts as int64; non-finite or non-integral values are an error (not silently truncated)."""
    values = np.asarray(values)
    if values.dtype == np.bool_ or np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64, copy=False)
    if not np.issubdtype(values.dtype, np.number):
        raise ValueError(f"{field} has dtype {values.dtype}: expected numeric item counts")
    if not np.all(np.isfinite(values)) or not np.array_equal(values, np.round(values)):
        raise ValueError(f"{field} holds non-integral or non-finite values: expected item counts")
    return values.astype(np.int64)


def inventories(
    episode: Episode,
    keys: Optional[Sequence[str]] = None,
    obs_key: Optional[str] = "inventory",
    initial: Optional[Mapping] = None,
) -> Tuple[np.ndarray, List[str]]:
    """
    The inventory of an episode at every time step: row ``t`` is the inventory in which ``acts[t]`` was taken,
    row ``t + 1`` the one after it, so a gain between rows ``t`` and ``t + 1`` was produced by step ``t``.

    Two sources, tried in this order:

    1. **Observations** (exact): ``episode.obs`` is a dict with the key ``obs_key`` holding a ``(T+1, n_items)``
       count vector per step. ``keys`` must then name its columns, in order.
    2. **Infos**: every ``episode.infos[t]["inventory"]`` is a dict ``item -> count`` holding the inventory *after*
       step ``t`` (Crafter, MineRL). They give rows ``1 .. T``; the inventory before the first step is not recorded
       there, so **row 0 is ``initial``, by default an empty inventory** (all counts 0: true in MineRL and, apart
       from the vitals usually ignored, in Crafter). Pass the real starting inventory as ``initial`` otherwise, or
       record it in the observations. Items missing from a dict count 0. Without ``keys``, the items are those
       seen in the infos, in order of first appearance; with ``keys``, exactly those (others are left out).

    :param episode: One demonstration episode.
    :param keys: The item names: required for an observation vector (its columns), optional with infos.
    :param obs_key: The key of the inventory vector in a dict observation; ``None`` to read the infos only.
    :param initial: Only with infos: the inventory before the first step (``item -> count``; missing items 0).
    :return: ``(counts, names)``: an int64 array of shape ``(T+1, len(names))`` and the item of each column.
    """
    n_steps = len(episode)
    obs = episode.obs
    if obs_key is not None and isinstance(obs, dict) and obs_key in obs:
        if keys is None:
            raise ValueError(
                f"obs[{obs_key!r}] is an inventory vector with no item names: pass keys=[name of column 0, ...] "
                "(e.g. keys=sb3_forger.hierarchy.crafter.CRAFTER_ITEMS), or obs_key=None to read infos[t]['inventory'] "
                "instead"
            )
        names = [str(key) for key in keys]
        counts = _as_counts(obs[obs_key], f"obs[{obs_key!r}]")
        if counts.ndim == 1 and len(names) == 1:
            counts = counts[:, None]
        if counts.shape != (n_steps + 1, len(names)):
            raise ValueError(
                f"obs[{obs_key!r}] has shape {counts.shape}: expected ({n_steps + 1}, {len(names)}), one count vector "
                f"per observation with one column per item of keys"
            )
        return counts, names

    infos = episode.infos
    where = f"obs has no {obs_key!r} key" if obs_key is not None else "obs_key=None"
    fix = (
        "record them as infos[t]['inventory'] (a dict item -> count after step t, as Crafter and MineRL do, "
        "e.g. with collect_episodes or imitation's rollout(exclude_infos=False)) or as a dict observation key "
        f"{obs_key or 'inventory'!r} (a count vector, with keys=item names)"
    )
    if infos is None:
        raise ValueError(f"the episode has no inventories ({where} and infos is None): {fix}")
    if len(infos) != n_steps:
        raise ValueError(f"infos has {len(infos)} entries for {n_steps} actions: expected one info dict per action")
    dicts: List[Mapping] = []
    for t, info in enumerate(infos):
        inventory = info.get(INVENTORY_INFO_KEY) if isinstance(info, Mapping) else None
        if not isinstance(inventory, Mapping):
            raise ValueError(f"infos[{t}] has no 'inventory' dict ({where}): {fix}")
        dicts.append(inventory)
    if keys is not None:
        names = [str(key) for key in keys]
    else:
        # dict.fromkeys keeps the first-appearance order (the env's own item order) and removes duplicates
        names = list(dict.fromkeys(str(item) for inventory in dicts for item in inventory))
        if initial is not None:
            names += [str(item) for item in initial if str(item) not in names]
    initial = {} if initial is None else {str(item): value for item, value in initial.items()}
    table = [[initial.get(name, 0) for name in names]]
    table += [[inventory.get(name, 0) for name in names] for inventory in dicts]
    counts = _as_counts(np.array(table).reshape(n_steps + 1, len(names)), "infos[t]['inventory']")
    return counts, names


def collected_counts(counts: np.ndarray) -> np.ndarray:
    """
    Running *collected* counts: the inventory at row 0 plus every gain so far, ignoring decreases.

    Unlike the inventory, they never go down when an item is consumed (crafting, placing), so a subgoal target
    once met stays met. For an item that is never consumed they equal the inventory. Subgoal targets
    (:attr:`Subgoal.count`) are targets on these counts.

    :param counts: Inventories, shape ``(T+1, n_items)`` (from :func:`inventories`).
    :return: Array of the same shape, non-decreasing along axis 0.
    """
    counts = np.asarray(counts, dtype=np.int64)
    gains = np.maximum(np.diff(counts, axis=0), 0)
    collected = np.empty_like(counts)
    collected[0] = counts[0]
    np.cumsum(gains, axis=0, out=collected[1:])
    collected[1:] += counts[0]
    return collected


def decrease_weights(decrease_penalty: Optional[Mapping], names: Sequence[str]) -> np.ndarray:
    """
    A ``decrease_penalty`` mapping as one weight per inventory entry, checked.

    :param decrease_penalty: ``{inventory entry: reward subtracted per unit it decreases}``, e.g. ``{"health": 0.1}``
        so that losing health costs every subgoal reward; None or empty for none.
    :param names: The name of each inventory entry.
    :return: Shape ``(len(names),)``, float64, 0 for the entries not named.
    """
    weights = np.zeros(len(names), dtype=np.float64)
    if not decrease_penalty:
        return weights
    if not isinstance(decrease_penalty, Mapping):
        raise ValueError(
            f"decrease_penalty={decrease_penalty!r} must map inventory entries to penalties, e.g. {{'health': 0.1}}"
        )
    for name, value in decrease_penalty.items():
        if name not in names:
            raise ValueError(f"decrease_penalty names {name!r}, which is not an inventory entry: choose from {list(names)}")
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(float(value)) or value < 0:
            raise ValueError(f"decrease_penalty[{name!r}]={value!r} must be a finite number >= 0 (reward per unit lost)")
        weights[list(names).index(name)] = float(value)
    return weights


def decrease_penalties(counts: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """
    The penalty of each step of an inventory table: the sum over entries of weight x units the entry went down by.

    :param counts: Inventories, shape ``(T+1, n_items)`` (row ``t``: before step ``t``).
    :param weights: Per entry, from :func:`decrease_weights`.
    :return: Shape ``(T,)``, float32, non-negative.
    """
    counts = np.asarray(counts, dtype=np.float64)
    return (np.maximum(counts[:-1] - counts[1:], 0.0) @ weights).astype(np.float32)


def as_episodes(episodes: Sequence[Any]) -> List[Episode]:
    """
    Demonstrations as a list of :class:`~sb3_forger.demonstrations.Episode`: episodes as they are, imitation
    trajectories (and look-alikes) converted by :func:`~sb3_forger.demonstrations.load_demonstrations`.

    :param episodes: Episodes or trajectories.
    :return: The episodes.
    """
    episodes = list(episodes)
    if all(isinstance(episode, Episode) for episode in episodes):
        return episodes
    return load_demonstrations(episodes)
