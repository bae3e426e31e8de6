"""Cutting demonstrations into each subgoal's and each survival option's segments, with their pseudo-rewards."""

import dataclasses
from collections.abc import Mapping
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np

from sb3_forger.demonstrations import Episode
from sb3_forger.hierarchy.chain import SubgoalChain
from sb3_forger.hierarchy.inventories import as_episodes, collected_counts, decrease_penalties, decrease_weights, inventories
from sb3_forger.hierarchy.survival import NO_OPTION, survival_route

__all__ = [
    "slice_demonstrations",
    "slice_survival_demonstrations",
]


# ----------------------------------------------------------------------------------------------------------------
# Demonstrations per subgoal and per survival option
# ----------------------------------------------------------------------------------------------------------------


def _inventory_tables(
    episodes: Sequence[Episode],
    chain: SubgoalChain,
    keys: Optional[Sequence[str]],
    obs_key: Optional[str],
    initial: Optional[Mapping],
    decrease_penalty: Optional[Mapping],
) -> List[Tuple[np.ndarray, List[str], np.ndarray]]:
    """
    Per episode: its inventories (:func:`inventories`), their names and each step's ``decrease_penalty``; the chain
    is validated against the items seen, and the penalty's entries checked, before any slicing.
    """
    tables = []
    known: set = set()
    for i, episode in enumerate(episodes):
        try:
            counts, names = inventories(episode, keys=keys, obs_key=obs_key, initial=initial)
        except ValueError as err:
            raise ValueError(f"demonstrations[{i}]: {err}") from err
        tables.append((counts, names))
        known |= set(names)
    chain.validate(known)
    decrease_weights(decrease_penalty, sorted(known))  # unknown entries and bad values fail before any slicing
    with_penalties = []
    for counts, names in tables:
        known_here = {name: value for name, value in (decrease_penalty or {}).items() if name in names}
        with_penalties.append((counts, names, decrease_penalties(counts, decrease_weights(known_here, names))))
    return with_penalties


def slice_demonstrations(
    episodes: Sequence[Any],
    chain: SubgoalChain,
    keys: Optional[Sequence[str]] = None,
    obs_key: Optional[str] = "inventory",
    initial: Optional[Mapping] = None,
    decrease_penalty: Optional[Mapping] = None,
) -> List[List[Episode]]:
    """
    Cut every demonstration into one segment per subgoal, to train each subgoal's policy on.

    Each demonstration is walked along the chain with a cursor ``start`` (initially step 0). For subgoal ``k``:

    - if its target is already met at ``start`` (collected count of the item ``>= count``: it was reached out of
      chain order, during an earlier subgoal's segment), it gets no segment from this demonstration and the cursor
      stays;
    - otherwise its segment runs from ``start`` to the first step ``t`` after which the target is met, that
      yielding step included: ``obs[start : t+2]`` (the final next observation included), ``acts`` and ``infos``
      ``[start : t+1]``, ``terminated=True`` (reaching the subgoal ends its sub-episode), and a pseudo-reward of
      +1 per unit of the subgoal's item gained at each step (0 at steps without a gain of it). The cursor moves
      to ``t + 1``;
    - if the target is never met, this subgoal and all later ones get nothing from the demonstration: the steps
      from ``start`` on are not used (which later subgoal they served is unknown).

    Steps after the last subgoal is reached are not used either. The environment rewards are replaced. With a
    ``decrease_penalty``, each step's pseudo-reward also loses :func:`decrease_penalties` (e.g. 0.1 per health point
    lost), in every subgoal's segments.

    :param episodes: The demonstrations.
    :param chain: The chain (validated against the demonstrations' items).
    :param keys: Item names, see :func:`inventories`.
    :param obs_key: Inventory key of a dict observation, see :func:`inventories`.
    :param initial: Inventory before the first step when it comes from infos, see :func:`inventories`.
    :param decrease_penalty: ``{inventory entry: reward subtracted per unit it decreases}`` (see
        :func:`decrease_weights`), or None.
    :return: ``segments[k]``: the list of :class:`~sb3_forger.demonstrations.Episode` of subgoal ``k``.
    """
    episodes = as_episodes(episodes)
    tables = _inventory_tables(episodes, chain, keys, obs_key, initial, decrease_penalty)
    segments: List[List[Episode]] = [[] for _ in chain]
    for episode, (counts, names, penalties) in zip(episodes, tables):
        collected = collected_counts(counts)
        gains = np.maximum(np.diff(counts, axis=0), 0)
        cols, targets = chain._targets(names)
        n_steps = len(episode)
        start = 0
        for k, (col, target) in enumerate(zip(cols.tolist(), targets.tolist())):
            if col < 0:
                break  # the item is not tracked in this demonstration: never reached
            reached = collected[:, col]
            if reached[start] >= target:
                continue  # met out of order, before this subgoal's turn
            # collected counts never decrease, so a binary search finds the first row meeting the target
            row = start + 1 + int(np.searchsorted(reached[start + 1 :], target, side="left"))
            if row > n_steps:
                break
            stop = row  # steps start .. row-1; the yielding step is row-1
            segments[k].append(
                dataclasses.replace(
                    episode.steps(start, stop),
                    rews=(gains[start:stop, col] - penalties[start:stop]).astype(np.float32),
                    terminated=True,
                )
            )
            start = stop
    return segments


def slice_survival_demonstrations(
    episodes: Sequence[Any],
    chain: SubgoalChain,
    keys: Optional[Sequence[str]] = None,
    obs_key: Optional[str] = "inventory",
    initial: Optional[Mapping] = None,
    decrease_penalty: Optional[Mapping] = None,
) -> List[List[Episode]]:
    """
    Cut out of every demonstration the segments in which each survival option of ``chain`` would have been in
    control: the demonstrator's own way of staying alive (drinking, eating, sleeping, fleeing), for the option's model.

    Each demonstration is routed step by step as :meth:`SubgoalChain.route_indices` routes the agent (the option in
    control at step ``t`` is decided on the inventory in which ``acts[t]`` was taken and on the option of step
    ``t - 1``). Every maximal run of steps under option ``j`` becomes one segment of option ``j``:

    - its pseudo-reward is the change of the option's vital at each step (minus the ``decrease_penalty``, as for the
      subgoals);
    - it is ``terminated`` when it ends with the vital back at ``until`` (the option's success, as online), or when
      it runs to the end of a terminated demonstration (death); otherwise (another option took over, or the
      demonstration was cut) it ends as a cut.

    The subgoal segments of :func:`slice_demonstrations` are not changed: they keep the demonstrator's survival
    steps too.

    :param episodes: The demonstrations.
    :param chain: The chain, with its survival options.
    :param keys: Item names, see :func:`inventories`.
    :param obs_key: Inventory key of a dict observation, see :func:`inventories`.
    :param initial: Inventory before the first step when it comes from infos, see :func:`inventories`.
    :param decrease_penalty: ``{inventory entry: reward subtracted per unit it decreases}``, or None.
    :return: ``segments[j]``: the list of :class:`~sb3_forger.demonstrations.Episode` of survival option ``j``.
    """
    episodes = as_episodes(episodes)
    tables = _inventory_tables(episodes, chain, keys, obs_key, initial, decrease_penalty)
    segments: List[List[Episode]] = [[] for _ in chain.survival]
    for episode, (counts, names, penalties) in zip(episodes, tables):
        missing = [option.vital for option in chain.survival if option.vital not in names]
        if missing:
            raise ValueError(f"a demonstration has no {missing} in its inventory: the survival options need them")
        n_steps = len(episode)
        in_control = np.full(n_steps, NO_OPTION, dtype=np.int64)
        previous = np.array([NO_OPTION])
        for t in range(n_steps):  # sequential: the hysteresis depends on the previous step's option
            previous = survival_route(counts[t : t + 1], previous, chain.survival, names)
            in_control[t] = previous[0]
        # maximal runs of one option: boundaries where the option changes
        changes = np.flatnonzero(np.diff(in_control)) + 1
        for start, stop in zip(np.r_[0, changes], np.r_[changes, n_steps]):
            j = int(in_control[start])
            if j == NO_OPTION:
                continue
            option = chain.survival[j]
            vital = counts[:, names.index(option.vital)]
            segment = episode.steps(int(start), int(stop))
            recovered = bool(vital[stop] >= option.until)
            segments[j].append(
                dataclasses.replace(
                    segment,
                    rews=(np.diff(vital[start : stop + 1]) - penalties[start:stop]).astype(np.float32),
                    terminated=recovered or segment.terminated,
                )
            )
    return segments
