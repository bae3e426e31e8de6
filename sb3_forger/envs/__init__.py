"""
Environments: Crafter with ``Dict`` observations, of pixels or symbolic, and its episode loop
(:mod:`sb3_forger.envs.crafter`, :mod:`sb3_forger.envs.crafter_symbolic`, :mod:`sb3_forger.envs.crafter_episodes`),
nearest-action discretizers (:mod:`sb3_forger.envs.discretize`) and the continuous Box2D environments behind them
(:mod:`sb3_forger.envs.discretized`). Their gymnasium ids are registered by ``import sb3_forger`` with string entry
points (:data:`sb3_forger.registration.GYM_IDS`), so nothing here is imported before ``gym.make``.
"""
