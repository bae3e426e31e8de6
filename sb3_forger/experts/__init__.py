"""Scripted demonstrators used to build demonstration datasets."""

from sb3_forger.experts.lunar_lander import LunarLanderExpert, lunar_lander_env_id

__all__ = ["LunarLanderExpert", "lunar_lander_env_id"]
