"""Subgoals, the chain they form with its survival options, routing on inventories, and the chain file."""

import dataclasses
import json
import os
from collections.abc import Mapping
from typing import Any, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union, overload

import numpy as np

from sb3_forger.common.checks import is_integral
from sb3_forger.common.type_aliases import PathType
from sb3_forger.hierarchy.survival import NO_OPTION, SurvivalOption, survival_route

__all__ = [
    "CHAIN_FORMAT",
    "Subgoal",
    "SubgoalChain",
]

CHAIN_FORMAT = "sb3_forger.subgoal_chain/1"
"""Value of the ``format`` entry of the files written by :meth:`SubgoalChain.save`."""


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
