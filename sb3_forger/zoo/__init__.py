"""
ForgER's learners as algorithms of the RL Baselines3 Zoo (``rl_zoo3``): their registration, the ``train`` and
``enjoy`` entry points (``python -m sb3_forger.zoo.train``, ``python -m sb3_forger.zoo.enjoy``) and the hyperparameter
files, shipped with the package in ``sb3_forger/zoo/hyperparams/``. See ``docs/zoo.md``.
"""

from sb3_forger.zoo.registration import (
    HYPERPARAMS_DIR,
    ZOO_ALGOS,
    ZOO_SAMPLERS,
    ForgERExperimentManager,
    default_conf_file,
    register_zoo,
    run_zoo_script,
    sample_dqfd_params,
    sample_forger_dqn_params,
    zoo_log_name,
)

__all__ = [
    "HYPERPARAMS_DIR",
    "ZOO_ALGOS",
    "ZOO_SAMPLERS",
    "ForgERExperimentManager",
    "default_conf_file",
    "register_zoo",
    "run_zoo_script",
    "sample_dqfd_params",
    "sample_forger_dqn_params",
    "zoo_log_name",
]
