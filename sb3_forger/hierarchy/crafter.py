"""
Crafter's side of the hierarchy: its action ids, its inventory items and its vital statistics, in the forms the
generic subgoal code takes (``keys``, ``ignore``, ``craft_actions``). They come from :mod:`sb3_forger.envs.crafter`,
which holds them without importing crafter. :class:`~sb3_forger.envs.crafter.CrafterEnv` also declares its items and
vitals, so ``HierarchicalForgER`` on a Crafter env needs neither.
"""

from typing import Dict, FrozenSet, Tuple

from sb3_forger.envs.crafter import ACTION_NAMES, INVENTORY_KEYS, VITALS

__all__ = ["CRAFTER_ACTIONS", "CRAFTER_CRAFT_ACTIONS", "CRAFTER_ITEMS", "CRAFTER_VITALS"]

CRAFTER_ACTIONS: Tuple[str, ...] = ACTION_NAMES
CRAFTER_CRAFT_ACTIONS: Dict[int, str] = {
    i: name for i, name in enumerate(CRAFTER_ACTIONS) if name.startswith(("place_", "make_"))
}
"""Crafter's place / make actions, ``{action id: name}``: the ``craft_actions`` argument for Crafter demonstrations."""
CRAFTER_ITEMS: Tuple[str, ...] = INVENTORY_KEYS
CRAFTER_VITALS: FrozenSet[str] = VITALS
"""Crafter's vital statistics, kept in its inventory but not items to collect: the usual ``ignore`` set."""
