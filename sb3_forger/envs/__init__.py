"""
Environments registered with gymnasium when ``sb3_forger`` is imported.

- ``sb3_forger/LunarLanderContinuousDiscretized-v0``: continuous LunarLander driven through the 4 actions of the
  ``lunar-lander-4`` discretizer (the paper's discretization experiment);
- ``sb3_forger/CarRacingDiscretized-v0``: CarRacing driven through the 4 actions of ``car-racing-4``;
- ``sb3_forger/CrafterObtainDiamond-v0`` and ``sb3_forger/Crafter-v0``: the Crafter open world (``pip install
  crafter``) with ``Dict`` observations, an ObtainDiamond-like reward or Crafter's own (see
  :mod:`sb3_forger.envs.crafter`).

Their demonstrations are recorded by the continuous expert and relabelled with the same discretizer (see
:mod:`sb3_forger.datasets`), so the agent and its demonstrations share one action set.
"""

from sb3_forger.envs.crafter import CRAFTER_ENV_IDS, CrafterEnv, register_crafter_envs
from sb3_forger.envs.discretized import DISCRETIZED_ENVS, make_discretized, register_envs

__all__ = ["CRAFTER_ENV_IDS", "DISCRETIZED_ENVS", "CrafterEnv", "make_discretized", "register_crafter_envs", "register_envs"]

register_envs()
register_crafter_envs()
