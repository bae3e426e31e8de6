"""
Extracting a subgoal chain from demonstrations (the hierarchical ForgER of Skrynnik et al. 2020, section 4.3).

The hierarchical agent learns one policy per subgoal. Subgoals are read off the demonstrations' inventories: every
step that raises the count of an item is a *gain*; runs of gains of one item, uninterrupted by gains of another
item, become one subgoal ``item x count``. The sequences of all demonstrations form a weighted transition graph,
turned into a chain by a topological order that breaks cycles deterministically. :func:`slice_demonstrations` then
cuts each demonstration into one segment per subgoal, with a pseudo-reward of +1 per unit of the subgoal's item.

The exact rules (what "consecutive" means, how cycles and ties are broken, why targets are cumulative) are listed
in ``docs/hierarchy.md`` and in the docstrings below.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np

from sb3_forger.demonstrations import Episode
from sb3_forger.hierarchy.chain import Subgoal, SubgoalChain
from sb3_forger.hierarchy.inventories import as_episodes, collected_counts, inventories

__all__ = [
    "COUNT_REDUCERS",
    "GainEvent",
    "SubgoalGraph",
    "SubgoalRun",
    "build_subgoal_graph",
    "extract_chain",
    "gain_events",
    "trajectory_subgoals",
]

Node = Tuple[str, int]
"""A node of the transition graph: ``(item, occurrence)``, occurrence 1 for the item's first run in a trajectory."""
ActionSpec = Union[Mapping, Iterable[int], None]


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
    episodes = as_episodes(episodes)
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
