"""
Subgoal chains extracted from demonstrations (the hierarchical ForgER of Skrynnik et al. 2020, section 4.3).

The hierarchical agent learns one policy per subgoal. Subgoals are read off the demonstrations' inventories: every
step that raises the count of an item is a *gain*; runs of gains of one item, uninterrupted by gains of another
item, become one subgoal ``item x count``. The sequences of all demonstrations form a weighted transition graph,
turned into a chain by a topological order that breaks cycles deterministically. :func:`slice_demonstrations` then
cuts each demonstration into one segment per subgoal, with a pseudo-reward of +1 per unit of the subgoal's item.

The exact rules (what "consecutive" means, how cycles and ties are broken, why targets are cumulative) are listed
in ``docs/hierarchy.md`` and in the docstrings below.
"""

import dataclasses
import json
import numbers
import os
from collections.abc import Mapping
from typing import Any, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union, overload

import numpy as np

from sb3_forger.common.checks import is_integral
from sb3_forger.common.type_aliases import PathType
from sb3_forger.demonstrations import Episode, load_demonstrations
from sb3_forger.hierarchy.survival import NO_OPTION, SurvivalOption, survival_route

__all__ = [
    "CHAIN_FORMAT",
    "GainEvent",
    "Subgoal",
    "SubgoalChain",
    "SubgoalGraph",
    "SubgoalRun",
    "build_subgoal_graph",
    "collected_counts",
    "decrease_penalties",
    "decrease_weights",
    "extract_chain",
    "gain_events",
    "inventories",
    "slice_demonstrations",
    "slice_survival_demonstrations",
    "trajectory_subgoals",
]

Node = Tuple[str, int]
"""A node of the transition graph: ``(item, occurrence)``, occurrence 1 for the item's first run in a trajectory."""
ActionSpec = Union[Mapping, Iterable[int], None]

CHAIN_FORMAT = "sb3_forger.subgoal_chain/1"
"""Value of the ``format`` entry of the files written by :meth:`SubgoalChain.save`."""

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


# ----------------------------------------------------------------------------------------------------------------
# Extraction per trajectory
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GainEvent:
    """
    One step's increase of one item's count.

    :param item: The item.
    :param amount: By how much its count rose (> 0).
    :param step: The step whose action produced it: the count rose between inventory rows ``step`` and ``step + 1``.
    """

    item: str
    amount: int
    step: int


@dataclasses.dataclass(frozen=True)
class SubgoalRun:
    """
    A run of consecutive gains of one item in one trajectory: a subgoal as it happened there.

    :param item: The item.
    :param occurrence: 1 for the item's first run in the trajectory, 2 for the next one, ...
    :param amount: Total gained in the run.
    :param target: The item's collected count (:func:`collected_counts`) after the run: the cumulative target.
    :param start_step: The step of the run's first gain.
    :param end_step: The step of the run's last gain.
    :param craft_actions: Craft actions (ids) whose step gained this item within the run.
    :param place_actions: Craft/place actions (ids) that consumed items without gaining any, before this run
        started and after the previous run started (they serve the next subgoal, e.g. ``place_table``).
    """

    item: str
    occurrence: int
    amount: int
    target: int
    start_step: int
    end_step: int
    craft_actions: Tuple[int, ...] = ()
    place_actions: Tuple[int, ...] = ()

    @property
    def node(self) -> Node:
        """The run's node in the transition graph, ``(item, occurrence)``."""
        return (self.item, self.occurrence)

    @property
    def actions(self) -> Tuple[int, ...]:
        """All attached craft/place actions, sorted."""
        return tuple(sorted(set(self.craft_actions) | set(self.place_actions)))


def _gain_matrix(counts: np.ndarray, names: Sequence[str], ignore: Iterable[str]) -> np.ndarray:
    """Per-step gains, shape ``(T, n_items)``: positive diffs, zero for ignored items (one vectorised pass)."""
    ignored = set(ignore)
    keep = np.array([name not in ignored for name in names], dtype=bool)
    diffs = np.diff(np.asarray(counts, dtype=np.int64), axis=0)
    return np.where(keep[None, :] & (diffs > 0), diffs, 0)


def gain_events(counts: np.ndarray, names: Sequence[str], ignore: Iterable[str] = ()) -> List[GainEvent]:
    """
    Every increase of a (not ignored) item's count, by step, and by item name within a step.

    Decreases (items consumed by crafting or placing) are not gains.

    :param counts: Inventories, shape ``(T+1, n_items)``.
    :param names: The item of each column.
    :param ignore: Items that never yield gains (e.g. :data:`sb3_forger.hierarchy.crafter.CRAFTER_VITALS`).
    :return: The gain events.
    """
    gains = _gain_matrix(counts, names, ignore)
    steps, cols = np.nonzero(gains)
    events = [GainEvent(names[c], int(gains[s, c]), int(s)) for s, c in zip(steps.tolist(), cols.tolist())]
    events.sort(key=lambda event: (event.step, event.item))
    return events


def _action_ids(craft_actions: ActionSpec) -> np.ndarray:
    """Craft/place action ids from a ``{id: name}`` mapping or an iterable of ids."""
    if craft_actions is None:
        return np.zeros(0, dtype=np.int64)
    ids = list(craft_actions.keys()) if isinstance(craft_actions, Mapping) else list(craft_actions)
    return np.array([int(i) for i in ids], dtype=np.int64)


def _runs(
    counts: np.ndarray,
    names: Sequence[str],
    acts: Optional[np.ndarray],
    ignore: Iterable[str],
    craft_ids: np.ndarray,
) -> List[SubgoalRun]:
    """Merge the gain events of one trajectory into runs and attach the craft/place actions to them."""
    ignore = set(ignore)
    events = gain_events(counts, names, ignore)
    # Merging: events are visited step by step. Within one step, the item of the run still open goes first so that
    # it extends that run (two items gained at once do not split a run), the others follow by name.
    merged: List[Dict[str, Any]] = []
    runs_at_step: Dict[int, List[int]] = {}
    i = 0
    while i < len(events):
        j = i
        while j < len(events) and events[j].step == events[i].step:
            j += 1
        open_item = merged[-1]["item"] if merged else None
        for event in sorted(events[i:j], key=lambda e: (e.item != open_item, e.item)):
            if merged and merged[-1]["item"] == event.item:
                merged[-1]["amount"] += event.amount
                merged[-1]["end_step"] = event.step
            else:
                merged.append(dict(item=event.item, amount=event.amount, start_step=event.step, end_step=event.step))
            runs_at_step.setdefault(event.step, []).append(len(merged) - 1)
        i = j

    crafts: List[set] = [set() for _ in merged]
    places: List[set] = [set() for _ in merged]
    if craft_ids.size and acts is not None and merged:
        acts = np.asarray(acts)
        if acts.ndim != 1 or not (np.issubdtype(acts.dtype, np.integer) or np.all(acts == np.round(acts))):
            raise ValueError(
                f"craft_actions needs discrete actions (acts of shape (T,) with integer ids), got acts of shape "
                f"{acts.shape} and dtype {acts.dtype}: discretize the actions first (sb3_forger.envs.discretize)"
            )
        acts = acts.astype(np.int64)
        keep = np.array([name not in ignore for name in names], dtype=bool)
        consumed = np.any((np.diff(counts, axis=0) < 0) & keep[None, :], axis=1)
        starts = np.array([run["start_step"] for run in merged], dtype=np.int64)
        for t in np.flatnonzero(np.isin(acts, craft_ids)).tolist():
            action = int(acts[t])
            if t in runs_at_step:
                # crafting: the action's own step gained an item, it serves the run holding that gain
                for r in runs_at_step[t]:
                    crafts[r].add(action)
            elif consumed[t]:
                # placing: items were used up and nothing gained, it serves the next subgoal to start
                r = int(np.searchsorted(starts, t, side="right"))
                if r < len(merged):
                    places[r].add(action)
            # otherwise nothing changed: a failed attempt (no table nearby, missing material), not attached

    collected = collected_counts(counts)
    column = {name: c for c, name in enumerate(names)}
    occurrences: Dict[str, int] = {}
    runs = []
    for r, run in enumerate(merged):
        occurrences[run["item"]] = occurrences.get(run["item"], 0) + 1
        runs.append(
            SubgoalRun(
                item=run["item"],
                occurrence=occurrences[run["item"]],
                amount=int(run["amount"]),
                target=int(collected[run["end_step"] + 1, column[run["item"]]]),
                start_step=int(run["start_step"]),
                end_step=int(run["end_step"]),
                craft_actions=tuple(sorted(crafts[r])),
                place_actions=tuple(sorted(places[r])),
            )
        )
    return runs


def trajectory_subgoals(
    episode: Episode,
    keys: Optional[Sequence[str]] = None,
    obs_key: Optional[str] = "inventory",
    ignore: Iterable[str] = (),
    craft_actions: ActionSpec = None,
    initial: Optional[Mapping] = None,
) -> List[SubgoalRun]:
    """
    The subgoals of one demonstration, in the order they happened.

    - A *gain event* is a step ``t`` at which the count of a not-ignored item rises (``inventory[t+1] >
      inventory[t]``); decreases (items consumed by crafting or placing) are not gains.
    - Gain events of one item are *consecutive* when no gain event of another not-ignored item lies between them
      (steps without gains, decreases and gains of ignored items do not interrupt a run). Consecutive gains merge
      into one run: ``item x amount``. Two items gained in the same step: the one whose run is open goes first.
    - Craft/place actions (``craft_actions``, discrete action ids) are attached: an action whose step gained an item
      to that item's run (crafting); one whose step gained nothing but consumed a not-ignored item to the next run
      to start after it (placing a table or furnace serves the next subgoal); one that changed nothing (a failed
      attempt) to none.

    :param episode: One demonstration episode.
    :param keys: Item names, see :func:`inventories`.
    :param obs_key: Inventory key of a dict observation, see :func:`inventories`.
    :param ignore: Items that are not subgoals (e.g. :data:`sb3_forger.hierarchy.crafter.CRAFTER_VITALS`).
    :param craft_actions: Craft/place action ids, as ``{id: name}`` (e.g. Crafter's,
        :data:`sb3_forger.hierarchy.crafter.CRAFTER_CRAFT_ACTIONS`) or ids.
    :param initial: Inventory before the first step when it comes from infos, see :func:`inventories`.
    :return: The runs, in time order.
    """
    counts, names = inventories(episode, keys=keys, obs_key=obs_key, initial=initial)
    return _runs(counts, names, episode.acts, ignore, _action_ids(craft_actions))


# ----------------------------------------------------------------------------------------------------------------
# Subgoals and chains
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Subgoal:
    """
    One subgoal of a chain: have collected at least ``count`` of ``item``.

    ``count`` is a **cumulative** target on the item's collected count (:func:`collected_counts`: the starting
    inventory plus everything gained so far, consumption not subtracted). When an item appears twice in a chain,
    the later subgoal has the larger count: ``wood x 1``, ..., ``wood x 3`` means "2 more wood".

    :param item: The item.
    :param count: The target count (a positive integer, checked by :meth:`SubgoalChain.validate`).
    :param actions: Craft/place action ids that serve this subgoal (sorted, duplicates removed).
    :param name: Optional display name.
    """

    item: str
    count: int
    actions: Tuple[int, ...] = ()
    name: Optional[str] = None

    def __post_init__(self) -> None:
        if not isinstance(self.item, str) or not self.item:
            raise ValueError(f"Subgoal item must be a non-empty string, got {self.item!r}")
        if not is_integral(self.count):
            raise ValueError(f"Subgoal {self.item!r}: count must be an integer, got {self.count!r}")
        object.__setattr__(self, "count", int(self.count))
        actions = []
        for action in self.actions:
            if not is_integral(action):
                raise ValueError(f"Subgoal {self.item!r}: actions must be integer action ids, got {action!r}")
            actions.append(int(action))
        object.__setattr__(self, "actions", tuple(sorted(set(actions))))

    def __str__(self) -> str:
        target = f"{self.item} x {self.count}"
        return f"{self.name} ({target})" if self.name else target


def _entry(entry: Any, field: str, required: Sequence[str], optional: Sequence[str]) -> Mapping:
    """An entry of a chain file: an object with the ``required`` fields and no others than ``optional``."""
    if not isinstance(entry, Mapping) or any(key not in entry for key in required):
        fields = " and ".join(map(repr, required))
        raise ValueError(f"{field} must be an object with {fields} (optional: {', '.join(optional)})")
    unknown = set(entry) - set(required) - set(optional)
    if unknown:
        raise ValueError(f"{field} has unknown fields {sorted(unknown)}: allowed are {', '.join([*required, *optional])}")
    return entry


def _action_ids_of(entry: Mapping, field: str, by_name: Mapping[str, int]) -> Tuple[int, ...]:
    """The ``actions`` of a chain-file entry as ids: each an id, or a name of the file's ``action_names``."""
    actions = []
    for action in entry.get("actions") or []:
        if isinstance(action, str) and action in by_name:
            actions.append(by_name[action])
        elif isinstance(action, int) and not isinstance(action, bool):
            actions.append(action)
        else:
            raise ValueError(
                f"{field}.actions: unknown action {action!r}: use an action id or a name of action_names {sorted(by_name)}"
            )
    return tuple(actions)


class SubgoalChain(Sequence[Subgoal]):
    """
    A sequence of subgoals, followed in order, and the survival options that may interrupt them.

    As a sequence it holds the subgoals only (``len(chain)`` subgoals); :attr:`survival` holds the options.

    :param subgoals: The subgoals.
    :param action_names: Optional ``{action id: name}``, used for printing and in saved files.
    :param survival: :class:`~sb3_forger.hierarchy.SurvivalOption` s, in priority order (see :meth:`route_indices`).
    """

    def __init__(
        self, subgoals: Iterable[Subgoal], action_names: Optional[Mapping] = None, survival: Iterable[SurvivalOption] = ()
    ) -> None:
        self.subgoals: Tuple[Subgoal, ...] = tuple(subgoals)
        self.action_names: Dict[int, str] = {int(i): str(name) for i, name in (action_names or {}).items()}
        self.survival: Tuple[SurvivalOption, ...] = tuple(survival)

    # Sequence protocol --------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.subgoals)

    @overload
    def __getitem__(self, index: int) -> Subgoal: ...

    @overload
    def __getitem__(self, index: slice) -> "SubgoalChain": ...

    def __getitem__(self, index: Union[int, slice]) -> Union[Subgoal, "SubgoalChain"]:
        if isinstance(index, slice):
            return SubgoalChain(self.subgoals[index], self.action_names, self.survival)
        return self.subgoals[index]

    def __iter__(self) -> Iterator[Subgoal]:
        return iter(self.subgoals)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SubgoalChain):
            return NotImplemented
        return self.subgoals == other.subgoals and self.action_names == other.action_names and self.survival == other.survival

    def __repr__(self) -> str:
        survival = f", survival={list(self.survival)!r}" if self.survival else ""
        return f"SubgoalChain({list(self.subgoals)!r}, action_names={self.action_names!r}{survival})"

    def __str__(self) -> str:
        lines = []
        for i, subgoal in enumerate(self.subgoals, start=1):
            line = f"{i}. {subgoal}"
            if subgoal.actions:
                line += "  [actions: " + ", ".join(self._action_label(a) for a in subgoal.actions) + "]"
            lines.append(line)
        lines += [f"survival {option}" for option in self.survival]
        return "\n".join(lines)

    def _action_label(self, action: int) -> str:
        return self.action_names.get(action, str(action))

    @property
    def items(self) -> List[str]:
        """The item of each subgoal, in chain order."""
        return [subgoal.item for subgoal in self.subgoals]

    def executed_actions(self, index: int, n_actions: int, noop_action: int) -> np.ndarray:
        """
        The action the environment executes for each action that model ``index`` (subgoal ``index``, or survival
        option ``index - len(chain)``) chooses when actions are restricted: a craft or place action of
        :attr:`action_names` that the model's entry does not list becomes ``noop_action``; any other action is itself.

        :param index: The model: a subgoal's index, or ``len(chain) + j`` for survival option ``j``.
        :param n_actions: The size of the (discrete) action space.
        :param noop_action: The action that does nothing.
        :return: int64 array of shape ``(n_actions,)``: the executed action, by chosen action.
        """
        n = len(self.subgoals)
        if not 0 <= index < n + len(self.survival):
            raise ValueError(f"model index {index}: the chain has {n} subgoals and {len(self.survival)} survival options")
        own = self.subgoals[index].actions if index < n else self.survival[index - n].actions
        executed = np.arange(n_actions, dtype=np.int64)
        forbidden = [action for action in self.action_names if action not in own and 0 <= action < n_actions]
        executed[forbidden] = noop_action
        return executed

    def with_survival(self, survival: Iterable[SurvivalOption]) -> "SubgoalChain":
        """
        The same subgoals with these survival options (replacing any it had).

        :param survival: The options, in priority order.
        :return: A new chain (not validated: see :meth:`validate`).
        """
        return SubgoalChain(self.subgoals, self.action_names, survival)

    # Checks and routing -------------------------------------------------------------------------------------------
    def validate(self, known_items: Optional[Iterable[str]] = None) -> None:
        """
        Check the chain; raise a ``ValueError`` that says what to fix.

        Errors: an empty chain; a count that is not positive; an item not in ``known_items`` (when given); an item
        repeated with a count not above its previous target (counts are cumulative, such a subgoal is met before it
        starts: write ``wood x 5`` then ``wood x 7`` for "2 more wood"); a survival option whose vital is not in
        ``known_items``, whose vital is an item of the chain, or whose name is used twice or is an item of the chain
        (names key ``subgoal_kwargs`` beside the items).

        :param known_items: The items the inventory has (e.g. the names from :func:`inventories`).
        """
        if not self.subgoals:
            raise ValueError("the subgoal chain is empty: it needs at least one subgoal (item x count)")
        known = None if known_items is None else set(known_items)
        last_target: Dict[str, Tuple[int, int]] = {}
        for i, subgoal in enumerate(self.subgoals, start=1):
            if subgoal.count <= 0:
                raise ValueError(
                    f"subgoal {i} ({subgoal.item} x {subgoal.count}) has a non-positive count: counts are targets on "
                    f"the item's collected count and must be >= 1"
                )
            if known is not None and subgoal.item not in known:
                raise ValueError(
                    f"subgoal {i} names the unknown item {subgoal.item!r}: known items are {sorted(known)} "
                    f"(check the spelling, or the keys / ignore given to the extraction)"
                )
            if subgoal.item in last_target and subgoal.count <= last_target[subgoal.item][1]:
                j, previous = last_target[subgoal.item]
                raise ValueError(
                    f"subgoal {i} ({subgoal.item} x {subgoal.count}) does not raise subgoal {j} ({subgoal.item} x "
                    f"{previous}): counts are cumulative targets, so a repeated item needs a larger count "
                    f"(e.g. {subgoal.item} x {previous + subgoal.count} for {subgoal.count} more)"
                )
            last_target[subgoal.item] = (i, subgoal.count)
        names: Dict[str, int] = {}
        for j, option in enumerate(self.survival):
            where = f"survival option {j} ({option})"
            if known is not None and option.vital not in known:
                raise ValueError(f"{where} names the unknown inventory entry {option.vital!r}: known are {sorted(known)}")
            if option.vital in last_target:
                raise ValueError(
                    f"{where} serves {option.vital!r}, an item of the chain's subgoals: a survival option serves a vital "
                    "statistic the chain does not collect"
                )
            if option.label in names or option.label in last_target:
                raise ValueError(
                    f"{where}: the name {option.label!r} is already used by "
                    + (f"survival option {names[option.label]}" if option.label in names else "a subgoal's item")
                    + ': give it a distinct "name"'
                )
            names[option.label] = j

    def _targets(self, names: Sequence[str]) -> Tuple[np.ndarray, np.ndarray]:
        """Column of each subgoal's item in ``names`` (-1 when absent) and the target counts."""
        column = {name: c for c, name in enumerate(names)}
        cols = np.array([column.get(subgoal.item, -1) for subgoal in self.subgoals], dtype=np.int64)
        targets = np.array([subgoal.count for subgoal in self.subgoals], dtype=np.int64)
        return cols, targets

    def active_index(
        self, inventory: Union[Mapping, np.ndarray, Sequence[float]], names: Optional[Sequence[str]] = None
    ) -> int:
        """
        Route by inventory: the index of the first subgoal whose target is not met, ``len(chain)`` when all are.

        A subgoal is met when ``counts[item] >= count``; items absent from ``inventory`` count 0. Targets are
        cumulative, so with ``wood x 1`` ... ``wood x 3`` in the chain, 2 wood meet the first but not the second.
        When items of the chain are consumed (wood turned into a pickaxe), pass the collected counts
        (:func:`collected_counts`, or a running sum of the gains) rather than the current inventory, or routing
        falls back to subgoals already done.

        :param inventory: ``{item: count}``, or a count vector with ``names``.
        :param names: The item of each entry of a vector ``inventory``.
        :return: The active subgoal's index.
        """
        if isinstance(inventory, Mapping):
            names = [str(item) for item in inventory]
            vector = np.array([inventory[item] for item in inventory], dtype=np.float64)
        else:
            if names is None:
                raise ValueError("active_index(vector) needs names=[item of entry 0, ...], or pass a dict {item: count}")
            vector = np.asarray(inventory, dtype=np.float64).reshape(-1)
        return int(self.active_indices(vector[None, :], names)[0])

    def active_indices(self, counts: np.ndarray, names: Sequence[str]) -> np.ndarray:
        """
        :meth:`active_index` for every row of a ``(T, n_items)`` count array at once.

        :param counts: One count vector per row.
        :param names: The item of each column.
        :return: int64 array of shape ``(T,)``.
        """
        counts = np.asarray(counts, dtype=np.float64)
        if counts.ndim != 2 or counts.shape[1] != len(names):
            raise ValueError(f"counts has shape {counts.shape}: expected (T, {len(names)}), one column per name")
        cols, targets = self._targets(names)
        padded = np.concatenate([counts, np.zeros((counts.shape[0], 1))], axis=1)  # column -1: absent items, 0
        met = padded[:, cols] >= targets[None, :]
        met = np.concatenate([met, np.zeros((met.shape[0], 1), dtype=bool)], axis=1)  # sentinel: len(chain)
        return np.argmin(met, axis=1).astype(np.int64)

    def route_indices(
        self, collected: np.ndarray, inventory: np.ndarray, previous: np.ndarray, names: Sequence[str]
    ) -> np.ndarray:
        """
        Who is in control of each row: survival option ``j`` (returned as ``len(chain) + 1 + j``) where
        :func:`~sb3_forger.hierarchy.survival.survival_route` says so, else :meth:`active_indices` (``len(chain)``
        once every subgoal is met).

        :param collected: Collected counts, one row per env, shape ``(N, len(names))`` (subgoal targets are on these).
        :param inventory: The current inventory, same shape (survival conditions are on these).
        :param previous: Per row, what this method returned at the previous step (any value ``<= len(chain)`` when
            no survival option was in control, e.g. at an episode's start).
        :param names: The inventory entry of each column.
        :return: int64 array of shape ``(N,)``.
        """
        n = len(self.subgoals)
        previous = np.asarray(previous, dtype=np.int64).reshape(-1)
        chain_index = self.active_indices(collected, names)
        if not self.survival:
            return chain_index
        option = survival_route(inventory, np.where(previous > n, previous - n - 1, NO_OPTION), self.survival, names)
        return np.where(option == NO_OPTION, chain_index, n + 1 + option)

    # Files --------------------------------------------------------------------------------------------------------
    def to_dict(self) -> Dict[str, Any]:
        """The chain as plain data (the content of :meth:`save`'s file); actions by name where one is known."""
        subgoals = []
        for subgoal in self.subgoals:
            entry: Dict[str, Any] = {"item": subgoal.item, "count": subgoal.count}
            entry["actions"] = [self.action_names.get(a, a) for a in subgoal.actions]
            if subgoal.name:
                entry["name"] = subgoal.name
            subgoals.append(entry)
        return {
            "format": CHAIN_FORMAT,
            "action_names": {str(i): name for i, name in sorted(self.action_names.items())},
            "subgoals": subgoals,
            "survival": [option.to_dict(self.action_names) for option in self.survival],
        }

    @classmethod
    def from_dict(cls, data: Mapping, source: str = "chain") -> "SubgoalChain":
        """
        Build a chain from :meth:`to_dict`'s data. Actions may be given by id or by a name of ``action_names``. A
        ``survival`` list is optional (chains saved before survival options existed have none).

        :param data: The data.
        :param source: What to call it in error messages (e.g. the file name).
        :return: The chain (not validated: see :meth:`validate`).
        """
        if not isinstance(data, Mapping) or not isinstance(data.get("subgoals"), list):
            raise ValueError(f"{source}: expected an object with a 'subgoals' list (written by SubgoalChain.save)")
        if data.get("format", CHAIN_FORMAT) != CHAIN_FORMAT:
            raise ValueError(f"{source}: format {data.get('format')!r} is not {CHAIN_FORMAT!r}")
        try:
            action_names = {int(i): str(name) for i, name in dict(data.get("action_names") or {}).items()}
        except (TypeError, ValueError) as err:
            raise ValueError(f'{source}: action_names must map action ids to names, e.g. {{"8": "place_table"}}') from err
        by_name = {name: i for i, name in action_names.items()}
        subgoals = []
        for i, entry in enumerate(data["subgoals"]):
            field = f"{source}: subgoals[{i}]"
            entry = _entry(entry, field, required=("item", "count"), optional=("actions", "name"))
            actions = _action_ids_of(entry, field, by_name)
            try:
                subgoals.append(Subgoal(str(entry["item"]), entry["count"], actions, entry.get("name")))
            except (TypeError, ValueError) as err:
                raise ValueError(f"{field}: {err}") from err
        survival = []
        if not isinstance(data.get("survival", []), list):
            raise ValueError(f"{source}: survival must be a list of options (vital, below, until, actions, name)")
        for j, entry in enumerate(data.get("survival", [])):
            field = f"{source}: survival[{j}]"
            entry = _entry(entry, field, required=("vital", "below"), optional=("until", "actions", "name"))
            actions = _action_ids_of(entry, field, by_name)
            try:
                survival.append(
                    SurvivalOption(str(entry["vital"]), entry["below"], entry.get("until"), actions, entry.get("name"))
                )
            except (TypeError, ValueError) as err:
                raise ValueError(f"{field}: {err}") from err
        return cls(subgoals, action_names, survival)

    def save(self, path: PathType) -> None:
        """
        Write the chain as a JSON file meant to be edited by hand (the paper's ForgER++): one line per subgoal,
        in order, then one per survival option; reorder, delete or add lines, change counts or thresholds; actions
        are written by name where known.

        :param path: The file to write.
        """
        data = self.to_dict()
        lines = ["{", f'  "format": {json.dumps(data["format"])},', f'  "action_names": {json.dumps(data["action_names"])},']
        for key in ("subgoals", "survival"):
            entries = [json.dumps(entry) for entry in data[key]]
            end = "," if key == "subgoals" else ""
            lines.append(f'  "{key}": [' + ("" if entries else "]" + end))
            lines += [f"    {entry}" + ("," if i + 1 < len(entries) else "") for i, entry in enumerate(entries)]
            if entries:
                lines.append("  ]" + end)
        lines.append("}")
        with open(path, "w", encoding="utf-8") as file:
            file.write("\n".join(lines) + "\n")

    @classmethod
    def load(cls, path: PathType, known_items: Optional[Iterable[str]] = None) -> "SubgoalChain":
        """
        Read a chain written by :meth:`save` (possibly edited by hand) and :meth:`validate` it.

        :param path: The file.
        :param known_items: When given, every item must be one of these.
        :return: The chain.
        """
        name = os.fspath(path)
        with open(path, encoding="utf-8") as file:
            try:
                data = json.load(file)
            except json.JSONDecodeError as err:
                raise ValueError(f"{name} is not valid JSON ({err}): check commas and quotes after editing") from err
        chain = cls.from_dict(data, source=str(name))
        chain.validate(known_items)
        return chain


# ----------------------------------------------------------------------------------------------------------------
# The transition graph and the chain
# ----------------------------------------------------------------------------------------------------------------

COUNT_REDUCERS = ("median", "max", "min")


def _reduce(values: Sequence[int], how: str) -> int:
    ordered = np.sort(np.asarray(values, dtype=np.int64))
    if how == "median":
        # the lower median is a value some demonstration really had, and at least half of them reached it
        return int(ordered[(len(ordered) - 1) // 2])
    return int(ordered[-1] if how == "max" else ordered[0])


@dataclasses.dataclass
class SubgoalGraph:
    """
    The weighted transition graph of the subgoals of several demonstrations.

    Nodes are ``(item, occurrence)``: the item's 1st, 2nd, ... run in a trajectory (so collecting wood, crafting,
    then collecting wood again gives two nodes, not a wood <-> pickaxe cycle; and demonstrations that collected
    different amounts still share a node). Edge ``(a, b)`` weighs the number of trajectories in which run ``a`` is
    directly followed by run ``b``.

    :param n_trajectories: Number of demonstrations.
    :param nodes: The nodes, in order of first appearance.
    :param edges: ``{(a, b): weight}``.
    :param starts: ``{node: number of trajectories starting with it}``.
    :param support: ``{node: number of trajectories holding it}``.
    :param mean_first_step: ``{node: mean step of its first gain over the trajectories holding it}``.
    :param amounts: ``{node: the amount gained in each trajectory holding it}``.
    :param actions: ``{node: the craft/place actions attached to it in any trajectory}``.
    :param initial_counts: ``{item: its count before the first step, in each trajectory}`` (0 where untracked).
    """

    n_trajectories: int
    nodes: List[Node]
    edges: Dict[Tuple[Node, Node], int]
    starts: Dict[Node, int]
    support: Dict[Node, int]
    mean_first_step: Dict[Node, float]
    amounts: Dict[Node, List[int]]
    actions: Dict[Node, Tuple[int, ...]]
    initial_counts: Dict[str, List[int]]

    def order(self) -> Tuple[List[Node], List[Tuple[Node, Node, int]]]:
        """
        A topological order of the nodes, with cycles broken deterministically.

        Repeatedly, among the nodes not yet placed, the candidates are those with the least total weight of
        incoming edges from other unplaced nodes: zero (no unplaced predecessor) unless every node left is on or
        behind a cycle, in which case the cycle is broken where its edges are lightest and those edges are
        dropped. Ties between candidates: the larger total weight first (the number of trajectories holding the
        node, which is the weight of all its incoming edges), then the earlier mean first-appearance step, then
        the item name, then the occurrence.

        :return: ``(order, dropped)``: the nodes, and the edges ``(a, b, weight)`` the order goes against.
        """
        remaining = list(self.nodes)
        incoming: Dict[Node, Dict[Node, int]] = {node: {} for node in self.nodes}
        for (a, b), weight in self.edges.items():
            incoming[b][a] = incoming[b].get(a, 0) + weight
        order: List[Node] = []
        dropped: List[Tuple[Node, Node, int]] = []
        while remaining:
            unplaced = set(remaining)
            pending = {node: sum(w for a, w in incoming[node].items() if a in unplaced) for node in remaining}
            least = min(pending.values())
            candidates = [node for node in remaining if pending[node] == least]
            chosen = min(candidates, key=lambda n: (-self.support[n], self.mean_first_step[n], n[0], n[1]))
            dropped += [(a, chosen, w) for a, w in sorted(incoming[chosen].items()) if a in unplaced]
            order.append(chosen)
            remaining.remove(chosen)
        return order, dropped

    def to_chain(self, count_reduce: str = "median", action_names: Optional[Mapping] = None) -> SubgoalChain:
        """
        The chain: the nodes in :meth:`order`, each with a cumulative target count.

        A node's amount is ``count_reduce`` over the trajectories holding it of what its run gained: ``"median"``
        (the lower median, default), ``"max"`` or ``"min"``. The target of an item's first subgoal in the chain is
        the reduced starting count of the item plus that amount; each later subgoal of the item adds its own amount
        to the previous target, so targets of a repeated item always increase.

        :param count_reduce: ``"median"``, ``"max"`` or ``"min"``.
        :param action_names: ``{action id: name}`` for printing and saving.
        :return: The chain.
        """
        if count_reduce not in COUNT_REDUCERS:
            raise ValueError(f"count_reduce={count_reduce!r}: expected one of {COUNT_REDUCERS}")
        if not self.nodes:
            raise ValueError(
                "no subgoal: no item count increased in any demonstration (check the inventory source and the ignore "
                "set, or lower min_trajectories)"
            )
        order, _ = self.order()
        targets: Dict[str, int] = {}
        subgoals = []
        for node in order:
            item = node[0]
            if item not in targets:
                targets[item] = _reduce(self.initial_counts.get(item, [0]), count_reduce)
            targets[item] += _reduce(self.amounts[node], count_reduce)
            subgoals.append(Subgoal(item, targets[item], self.actions[node]))
        return SubgoalChain(subgoals, action_names)


def _episodes(episodes: Sequence[Any]) -> List[Episode]:
    episodes = list(episodes)
    if all(isinstance(episode, Episode) for episode in episodes):
        return episodes
    return load_demonstrations(episodes)  # imitation trajectories and look-alikes


def build_subgoal_graph(
    episodes: Sequence[Any],
    keys: Optional[Sequence[str]] = None,
    obs_key: Optional[str] = "inventory",
    ignore: Iterable[str] = (),
    craft_actions: ActionSpec = None,
    initial: Optional[Mapping] = None,
    min_trajectories: int = 1,
) -> SubgoalGraph:
    """
    The weighted transition graph of the demonstrations' subgoals (see :class:`SubgoalGraph`).

    Nodes held by fewer than ``min_trajectories`` demonstrations are dropped before the edges are counted (their
    neighbours become linked); their place actions move to the next kept node of the trajectory.

    :param episodes: The demonstrations (:class:`~sb3_forger.demonstrations.Episode` or imitation trajectories).
    :param keys: Item names, see :func:`inventories`.
    :param obs_key: Inventory key of a dict observation, see :func:`inventories`.
    :param ignore: Items that are not subgoals (e.g. :data:`sb3_forger.hierarchy.crafter.CRAFTER_VITALS`).
    :param craft_actions: Craft/place action ids, see :func:`trajectory_subgoals`.
    :param initial: Inventory before the first step when it comes from infos, see :func:`inventories`.
    :param min_trajectories: Keep only nodes seen in at least this many demonstrations.
    :return: The graph.
    """
    episodes = _episodes(episodes)
    if not episodes:
        raise ValueError("no demonstrations: give at least one episode")
    craft_ids = _action_ids(craft_actions)
    per_trajectory: List[List[SubgoalRun]] = []
    starting: List[Dict[str, int]] = []
    for i, episode in enumerate(episodes):
        try:
            counts, names = inventories(episode, keys=keys, obs_key=obs_key, initial=initial)
        except ValueError as err:
            raise ValueError(f"demonstrations[{i}]: {err}") from err
        per_trajectory.append(_runs(counts, names, episode.acts, ignore, craft_ids))
        starting.append(dict(zip(names, counts[0].tolist())))

    support: Dict[Node, int] = {}
    nodes: List[Node] = []
    for runs in per_trajectory:
        for run in runs:
            if run.node not in support:
                nodes.append(run.node)
            support[run.node] = support.get(run.node, 0) + 1
    kept = {node for node in nodes if support[node] >= min_trajectories}
    nodes = [node for node in nodes if node in kept]

    edges: Dict[Tuple[Node, Node], int] = {}
    starts: Dict[Node, int] = {}
    first_steps: Dict[Node, List[int]] = {node: [] for node in nodes}
    amounts: Dict[Node, List[int]] = {node: [] for node in nodes}
    actions: Dict[Node, set] = {node: set() for node in nodes}
    for runs in per_trajectory:
        previous: Optional[Node] = None
        carried: set = set()
        for run in runs:
            if run.node not in kept:
                carried |= set(run.place_actions)  # placing served what comes next: the next kept subgoal
                continue
            node = run.node
            if previous is None:
                starts[node] = starts.get(node, 0) + 1
            else:
                edges[(previous, node)] = edges.get((previous, node), 0) + 1
            first_steps[node].append(run.start_step)
            amounts[node].append(run.amount)
            actions[node] |= set(run.actions) | carried
            carried = set()
            previous = node

    items = sorted({node[0] for node in nodes})
    return SubgoalGraph(
        n_trajectories=len(episodes),
        nodes=nodes,
        edges=edges,
        starts=starts,
        support={node: support[node] for node in nodes},
        mean_first_step={node: float(np.mean(first_steps[node])) for node in nodes},
        amounts=amounts,
        actions={node: tuple(sorted(actions[node])) for node in nodes},
        initial_counts={item: [int(start.get(item, 0)) for start in starting] for item in items},
    )


def extract_chain(
    episodes: Sequence[Any],
    keys: Optional[Sequence[str]] = None,
    obs_key: Optional[str] = "inventory",
    ignore: Iterable[str] = (),
    craft_actions: ActionSpec = None,
    initial: Optional[Mapping] = None,
    min_trajectories: int = 1,
    count_reduce: str = "median",
) -> SubgoalChain:
    """
    Extract the subgoal chain of a set of demonstrations: :func:`build_subgoal_graph` then
    :meth:`SubgoalGraph.to_chain`. A ``{id: name}`` ``craft_actions`` also names the actions in the chain.

    :param episodes: The demonstrations.
    :param keys: Item names, see :func:`inventories`.
    :param obs_key: Inventory key of a dict observation, see :func:`inventories`.
    :param ignore: Items that are not subgoals (e.g. :data:`sb3_forger.hierarchy.crafter.CRAFTER_VITALS`).
    :param craft_actions: Craft/place action ids, see :func:`trajectory_subgoals`.
    :param initial: Inventory before the first step when it comes from infos, see :func:`inventories`.
    :param min_trajectories: Keep only subgoals seen in at least this many demonstrations.
    :param count_reduce: How amounts are combined over demonstrations, see :meth:`SubgoalGraph.to_chain`.
    :return: The chain.
    """
    graph = build_subgoal_graph(
        episodes,
        keys=keys,
        obs_key=obs_key,
        ignore=ignore,
        craft_actions=craft_actions,
        initial=initial,
        min_trajectories=min_trajectories,
    )
    action_names = craft_actions if isinstance(craft_actions, Mapping) else None
    return graph.to_chain(count_reduce=count_reduce, action_names=action_names)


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
    episodes = _episodes(episodes)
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
    episodes = _episodes(episodes)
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
