"""
Survival options: conditions on the inventory that hand control to a model of their own before the chain's next
subgoal, so that an agent whose items are counted in the same inventory as its vital statistics (Crafter's health,
food, drink and energy) can be taught to stay alive.

A :class:`SurvivalOption` takes control when its vital falls below ``below`` and keeps it until the vital is back at
``until`` (a hysteresis: drinking once when thirst first shows would hand control back after one sip). Options are
part of the :class:`~sb3_forger.hierarchy.SubgoalChain` (and of its file); the first option of the list whose
condition holds wins, so the list is also their priority. Routing stays a function of the inventory and of which
option was in control one step earlier: :func:`survival_route`.
"""

import dataclasses
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np

from sb3_forger.common.checks import is_integral

__all__ = ["SurvivalOption", "survival_route"]

NO_OPTION = -1
"""What :func:`survival_route` returns for a row where no survival option is in control."""


@dataclasses.dataclass(frozen=True)
class SurvivalOption:
    """
    Take control while the inventory entry ``vital`` is low: from the step it is below ``below`` until it is back at
    ``until`` or above.

    The option's model earns a pseudo-reward of the vital's change at each step (``+1`` per unit regained, ``-1`` per
    unit lost), and its sub-episode ends (terminated, a success) at the step that brings the vital to ``until``.

    :param vital: The inventory entry the option serves (e.g. ``"drink"``).
    :param below: The option takes control when the entry is below this.
    :param until: It keeps control until the entry reaches this (``>= below``); None: ``below``, no hysteresis.
    :param actions: Action ids that serve the option (documentation for a reader of the chain file, as a
        subgoal's ``actions``), sorted, duplicates removed.
    :param name: Its name: in logs, saved files and ``subgoal_kwargs`` keys; None: the vital's name.
    """

    vital: str
    below: int
    until: Optional[int] = None
    actions: Tuple[int, ...] = ()
    name: Optional[str] = None

    def __post_init__(self) -> None:
        if not isinstance(self.vital, str) or not self.vital:
            raise ValueError(f"SurvivalOption vital must be the name of an inventory entry, got {self.vital!r}")
        for field in ("below", "until"):
            value = getattr(self, field)
            if field == "until" and value is None:
                continue
            if not is_integral(value):
                raise ValueError(f"SurvivalOption {self.vital!r}: {field} must be an integer, got {value!r}")
            object.__setattr__(self, field, int(value))
        if self.until is None:
            object.__setattr__(self, "until", self.below)
        assert self.until is not None
        if self.below < 1 or self.until < self.below:
            raise ValueError(
                f"SurvivalOption {self.vital!r}: below={self.below}, until={self.until} must satisfy 1 <= below <= until "
                "(it takes control below `below` and hands it back at `until`)"
            )
        actions = []
        for action in self.actions:
            if not is_integral(action):
                raise ValueError(f"SurvivalOption {self.vital!r}: actions must be integer action ids, got {action!r}")
            actions.append(int(action))
        object.__setattr__(self, "actions", tuple(sorted(set(actions))))
        if self.name is None:
            object.__setattr__(self, "name", self.vital)
        elif not isinstance(self.name, str) or not self.name:
            raise ValueError(f"SurvivalOption {self.vital!r}: name must be a non-empty string, got {self.name!r}")

    @property
    def label(self) -> str:
        """The option's name (never None once built)."""
        return str(self.name)

    def __str__(self) -> str:
        hysteresis = f" until {self.until}" if self.until != self.below else ""
        return f"{self.label}: {self.vital} < {self.below}{hysteresis}"

    def to_dict(self, action_names: Dict[int, str]) -> Dict[str, Any]:
        """The option as plain data, actions by name where one is known (an entry of the chain file)."""
        entry: Dict[str, Any] = {"vital": self.vital, "below": self.below, "until": self.until}
        entry["actions"] = [action_names.get(a, a) for a in self.actions]
        if self.name != self.vital:
            entry["name"] = self.name
        return entry


def survival_route(
    inventory: np.ndarray, previous: np.ndarray, options: Sequence[SurvivalOption], names: Sequence[str]
) -> np.ndarray:
    """
    Which survival option is in control of each row: the first option (in list order) whose vital is below its
    ``below``, or which was in control at the previous step and whose vital is still below its ``until``.

    :param inventory: The current inventory, one row per env: shape ``(N, len(names))``.
    :param previous: Per row, the option in control at the previous step (its index in ``options``), or
        :data:`NO_OPTION`.
    :param options: The options.
    :param names: The inventory entry of each column.
    :return: int64 array of shape ``(N,)``: an index into ``options``, or :data:`NO_OPTION`.
    """
    inventory = np.asarray(inventory)
    previous = np.asarray(previous, dtype=np.int64).reshape(-1)
    in_control = np.full(len(previous), NO_OPTION, dtype=np.int64)
    # the last option first, so that an earlier one overwrites it where both hold: list order is priority
    for j in reversed(range(len(options))):
        value = inventory[:, list(names).index(options[j].vital)]
        holds = (value < options[j].below) | ((previous == j) & (value < options[j].until))
        in_control[holds] = j
    return in_control
