"""
ForgERDQN as an algorithm of the RL Baselines3 Zoo (``rl_zoo3``).

:func:`register_zoo` adds three algorithm names to the zoo:

- ``forger_dqn``: ForgER (:class:`sb3_forger.ForgERDQN`: two buffers, the forgetting schedule ``demo_ratio``);
- ``forger_qrdqn``: ForgER on QR-DQN (:class:`sb3_forger.ForgERQRDQN`);
- ``dqfd``: the DQfD baseline, ForgERDQN with ``buffer_mode: dqfd`` (set in its hyperparameter file, and by default).

It also adds their optuna samplers (``-optimize``) and makes the default hyperparameter file the package's own
``sb3_forger/zoo/hyperparams/<algo>.yml`` instead of a file in rl_zoo3's own package folder. ``python -m
sb3_forger.zoo.train`` and ``python -m sb3_forger.zoo.enjoy`` call it, then run the zoo's own ``train()`` /
``enjoy()``, so every zoo flag works.

Namespaced environment ids such as ``sb3_forger/CarRacingDiscretized-v0`` work as they are in rl-zoo3 2.2.1: the zoo
names log folders after ``huggingface_sb3.EnvironmentName`` (``/`` becomes ``-``, e.g.
``logs/forger_dqn/sb3_forger-CarRacingDiscretized-v0_1``), looks the hyperparameters up by the original id (the yaml
key keeps its ``/``) and makes the environment from the original id.
"""

import inspect
import os
import sys
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple, Type

from stable_baselines3.common.base_class import BaseAlgorithm

try:
    import optuna
    import rl_zoo3
    import rl_zoo3.enjoy
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.train
    import rl_zoo3.utils
    from rl_zoo3.exp_manager import ExperimentManager
except ImportError as error:  # the zoo is an optional extra
    raise ImportError(f"sb3_forger.zoo needs rl-zoo3 (>= 2.2.1): pip install 'sb3-forger[zoo]' ({error})") from error

from sb3_forger.datasets import ensure_dataset, is_dataset_name
from sb3_forger.dqn import ForgERDQN
from sb3_forger.qrdqn import ForgERQRDQN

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

ZOO_ALGOS: Dict[str, Type[BaseAlgorithm]] = {"forger_dqn": ForgERDQN, "forger_qrdqn": ForgERQRDQN, "dqfd": ForgERDQN}
"""Algorithm names added to ``rl_zoo3.ALGOS``."""

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
"""Where the default hyperparameter files are: ``sb3_forger/zoo/hyperparams/``, installed with the package (the
repository's top-level ``zoo_hyperparams/`` links to it)."""

# Search spaces of the samplers. Module constants so that a study (or a test) can narrow them before optimizing.
LEARNING_RATE_RANGE = (1e-5, 1e-2)
BATCH_SIZES = (16, 32, 64, 128, 256)
TARGET_UPDATE_INTERVALS = (100, 500, 1000, 5000, 10000)
# d of the paper: episodes after which the demonstrations are forgotten (down to the floor)
FORGETTING_EPISODES_RANGE = (5, 500)
# categorical rather than a float range so that the paper's setting, a floor of exactly 0, keeps its probability
DEMO_FLOORS = (0.0, 0.01, 0.05, 0.1, 0.2)
MARGIN_RANGE = (0.05, 1.0)
N_STEPS = (1, 3, 5, 10, 20)
PRETRAIN_STEPS = (0, 1000, 2000, 5000, 10000)


def _demo_ratio_string(episodes: int, floor: float) -> str:
    """
    The forgetting schedule as the string :func:`sb3_forger.forger.schedules.parse_demo_ratio` reads.

    :param episodes: Episodes over which the demo share falls linearly from 1 to ``floor`` (``d`` in the paper).
    :param floor: Demo share kept from then on.
    :return: ``"linear(d)"``, or ``"linear(d, end=floor)"`` when the floor is not 0.
    """
    return f"linear({episodes})" if floor == 0 else f"linear({episodes}, end={floor!r})"


def _sample_common(trial: optuna.Trial) -> Dict[str, Any]:
    """
    The hyperparameters sampled for both ``forger_dqn`` and ``dqfd``.

    The network architecture is not sampled: the zoo replaces the file's ``policy_kwargs`` by the sampled ones as a
    whole, which would drop e.g. the CarRacing entry's ``noisy=True``.

    :param trial: The optuna trial.
    :return: ``learning_rate``, ``batch_size``, ``target_update_interval``, ``margin``, ``n_step``, ``pretrain_steps``.
    """
    return {
        "learning_rate": trial.suggest_float("learning_rate", *LEARNING_RATE_RANGE, log=True),
        "batch_size": trial.suggest_categorical("batch_size", list(BATCH_SIZES)),
        "target_update_interval": trial.suggest_categorical("target_update_interval", list(TARGET_UPDATE_INTERVALS)),
        "margin": trial.suggest_float("margin", *MARGIN_RANGE),
        "n_step": trial.suggest_categorical("n_step", list(N_STEPS)),
        "pretrain_steps": trial.suggest_categorical("pretrain_steps", list(PRETRAIN_STEPS)),
    }


def sample_forger_dqn_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> Dict[str, Any]:
    """
    Sampler for ForgERDQN hyperparameters (``-optimize`` with ``--algo forger_dqn``).

    Samples ForgER's forgetting speed ``d`` (``forgetting_episodes``) and the demo share kept after it
    (``demo_floor``), given to the model as ``demo_ratio: "linear(d, end=floor)"``, and the knobs of
    :func:`sample_dqfd_params`.

    :param trial: The optuna trial.
    :param n_actions: Size of the action space (unused, part of the zoo's sampler signature).
    :param n_envs: Number of environments (unused).
    :param additional_args: The zoo's extra arguments (unused: ForgERDQN has no HER buffer).
    :return: Keyword arguments of ForgERDQN.
    """
    hyperparams = _sample_common(trial)
    episodes = trial.suggest_int("forgetting_episodes", *FORGETTING_EPISODES_RANGE, log=True)
    floor = trial.suggest_categorical("demo_floor", list(DEMO_FLOORS))
    hyperparams["demo_ratio"] = _demo_ratio_string(episodes, floor)
    return hyperparams


def sample_dqfd_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> Dict[str, Any]:
    """
    Sampler for the DQfD baseline (``-optimize`` with ``--algo dqfd``): ForgER's knobs without the forgetting ones.

    Samples ``learning_rate``, ``batch_size``, ``target_update_interval``, the large-margin loss's ``margin``,
    ``n_step`` and the imitating phase's ``pretrain_steps``.

    :param trial: The optuna trial.
    :param n_actions: Size of the action space (unused, part of the zoo's sampler signature).
    :param n_envs: Number of environments (unused).
    :param additional_args: The zoo's extra arguments (unused).
    :return: Keyword arguments of ForgERDQN.
    """
    return _sample_common(trial)


ZOO_SAMPLERS: Dict[str, Callable[[optuna.Trial, int, int, dict], Dict[str, Any]]] = {
    "forger_dqn": sample_forger_dqn_params,
    # ForgERQRDQN takes the same ForgER knobs; QR-DQN's own (n_quantiles) stays the file's, in policy_kwargs
    "forger_qrdqn": sample_forger_dqn_params,
    "dqfd": sample_dqfd_params,
}
"""Samplers added to ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``."""


def default_conf_file(algo: str) -> str:
    """
    The default hyperparameter file of one of :data:`ZOO_ALGOS`: ``<algo>.yml`` in :data:`HYPERPARAMS_DIR`.

    :param algo: ``"forger_dqn"``, ``"forger_qrdqn"`` or ``"dqfd"``.
    :return: Its path.
    :raises FileNotFoundError: If there is no such file (an algorithm registered without one); the message says to
        pass ``-conf``.
    """
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(
            f"No default hyperparameter file for --algo {algo}: {path} does not exist. Pass the file with "
            f"-conf/--conf-file, e.g. `-conf path/to/{algo}.yml`."
        )
    return str(path)


class ForgERExperimentManager(ExperimentManager):
    """
    rl_zoo3's ``ExperimentManager`` with ForgERDQN's defaults; other algorithms are left as the zoo handles them.

    For ``forger_dqn`` and ``dqfd``:

    - without ``config`` (``-conf``), the hyperparameters come from :func:`default_conf_file`, and the resolved path is
      written into ``args.conf_file`` so the run's ``args.yml`` records it;
    - ``demonstrations`` may name a dataset of :data:`sb3_forger.datasets.DATASETS`: it is recorded on first use and
      the model is given its path;
    - ``dqfd`` always runs ``buffer_mode="dqfd"``: the default when the file has no ``buffer_mode``, ``forger`` is refused;
    - with ``-optimize``, a trial whose Q-network diverges is pruned like the zoo's NaN trials: the buffer's
      :class:`~sb3_forger.forger.transition_store.DivergenceError` is a ``ValueError``.

    The arguments are those of ``rl_zoo3.exp_manager.ExperimentManager``.
    """

    def __init__(self, args: Any, algo: str, env_id: str, *positional: Any, **kwargs: Any) -> None:
        # binding finds `config` however it was given (rl_zoo3.train passes it by keyword, it is also positional)
        bound = inspect.signature(ExperimentManager.__init__).bind(self, args, algo, env_id, *positional, **kwargs)
        if algo in ZOO_ALGOS and not bound.arguments.get("config"):
            bound.arguments["config"] = default_conf_file(algo)
            if hasattr(args, "conf_file"):
                args.conf_file = bound.arguments["config"]
        super().__init__(*bound.args[1:], **bound.kwargs)

    def _preprocess_hyperparams(
        self, hyperparams: Dict[str, Any]
    ) -> Tuple[Dict[str, Any], Optional[Callable], List[Any], Optional[Callable]]:
        if self.algo in ZOO_ALGOS:
            hyperparams = dict(hyperparams)
            demonstrations = hyperparams.get("demonstrations")
            if isinstance(demonstrations, str) and is_dataset_name(demonstrations) and not os.path.exists(demonstrations):
                # a named dataset (recorded on first use); the model keeps its path
                hyperparams["demonstrations"] = ensure_dataset(demonstrations, progress_bar=self.verbose >= 1)
            if self.algo == "dqfd":
                mode = hyperparams.setdefault("buffer_mode", "dqfd")
                if mode != "dqfd":
                    raise ValueError(
                        f"--algo dqfd with buffer_mode={mode!r} (from {self.config} or -params): the DQfD baseline is "
                        "buffer_mode: dqfd. Use --algo forger_dqn for ForgER, or drop buffer_mode (dqfd is the default)."
                    )
        return super()._preprocess_hyperparams(hyperparams)


def _zoo_modules() -> List[Any]:
    # rl-zoo3 2.2.1 has a single ALGOS dict that these modules import by name; should a later version give one of
    # them its own copy, registering into each keeps every entry point in agreement
    return [rl_zoo3, rl_zoo3.utils, rl_zoo3.hyperparams_opt, rl_zoo3.train, rl_zoo3.exp_manager, rl_zoo3.enjoy]


def register_zoo() -> None:
    """
    Make ``forger_dqn``, ``forger_qrdqn`` and ``dqfd`` algorithms of the RL Zoo (idempotent).

    Adds them to ``rl_zoo3.ALGOS`` (the dict that ``rl_zoo3.train``, ``rl_zoo3.exp_manager`` and ``rl_zoo3.enjoy``
    use), adds their samplers to ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``, and has ``rl_zoo3.train.train()``
    use :class:`ForgERExperimentManager` (default hyperparameter file, ``dqfd`` mode), which changes nothing for the
    zoo's other algorithms.
    """
    for module in _zoo_modules():
        for name, entries in (("ALGOS", ZOO_ALGOS), ("HYPERPARAMS_SAMPLER", ZOO_SAMPLERS)):
            registry = getattr(module, name, None)
            if isinstance(registry, dict):
                registry.update(entries)
    if rl_zoo3.train.ExperimentManager is ExperimentManager:
        rl_zoo3.train.ExperimentManager = ForgERExperimentManager  # type: ignore[misc]


def zoo_log_name(env_id: str) -> str:
    """
    The name rl_zoo3 gives an environment's log folders and saved model (``/`` becomes ``-``).

    :param env_id: A gymnasium id, e.g. ``"sb3_forger/CarRacingDiscretized-v0"``.
    :return: e.g. ``"sb3_forger-CarRacingDiscretized-v0"``: the model of run ``N`` is
        ``<log folder>/<algo>/<name>_N/<name>.zip``.
    """
    from huggingface_sb3 import EnvironmentName

    return str(EnvironmentName(env_id))


def run_zoo_script(script: Callable[[], Any], argv: Optional[List[str]], program: str) -> None:
    """
    Register the algorithms, then run one of rl_zoo3's scripts (``train``, ``enjoy``), which parse ``sys.argv``.

    :param script: The zoo's entry function, e.g. ``rl_zoo3.train.train``.
    :param argv: Command-line arguments without the program name (``None``: the process's own ``sys.argv``).
    :param program: Program name put in front of ``argv``.
    """
    register_zoo()
    if argv is None:
        script()
        return
    saved = sys.argv
    sys.argv = [saved[0] if saved else program, *argv]
    try:
        script()
    finally:
        sys.argv = saved
