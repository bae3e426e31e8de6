"""
The methods of the benchmark: how each one is built from its hyperparameters, trained for an env-step budget and
evaluated on the same protocol.

Every method is evaluated with its deterministic policy every ``eval_freq`` env steps (and at step 0, after any
imitating phase) on ``eval_episodes`` episodes whose start states are fixed by the run's seed, so all methods of a
seed see the same evaluation episodes. The ForgER family (ForgER with any forgetting schedule, fixed shares, DQfD)
starts from the environment's entry in ``zoo_hyperparams/forger_dqn.yml``; DQN from scratch and SQIL's DQN use
rl-zoo3's tuned DQN settings for the environment.
"""

import ast
import dataclasses
import os
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecTransposeImage

from sb3_forger.datasets import ensure_dataset
from sb3_forger.datasets.presets import resolve_env
from sb3_forger.datasets.storage import read_metadata
from sb3_forger.envs.discretized import make_env

__all__ = [
    "IMITATING_FAMILIES",
    "LOSS_SETTINGS",
    "LOSS_SETTINGS_WHEN_SET",
    "LOSS_VERSION",
    "METHODS",
    "EvaluationCurve",
    "Method",
    "forger_hyperparams",
    "make_env_fn",
    "train_and_evaluate",
    "zoo_dqn_hyperparams",
]

ZOO_HYPERPARAMS_DIR = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "zoo_hyperparams"
)
# offset of evaluation seeds from training seeds, so no evaluation episode starts where a training episode did
EVAL_SEED_OFFSET = 1_000_000


@dataclasses.dataclass(frozen=True)
class Method:
    """
    A benchmark method.

    :param name: Short name used in run ids and tables (``"forger"``, ``"dqfd"``, ...).
    :param label: Human-readable name for plots and the report.
    :param family: How it is trained: ``"forger"`` (a ForgER learner), ``"dqn"``, ``"qrdqn"`` (sb3-contrib's, from
        scratch), ``"sqil"``, ``"bc"`` or ``"gail"``.
    :param overrides: For the ForgER family, the settings that differ from the environment's ForgER entry.
    :param needs_demos: Whether the method learns from demonstrations.
    :param offline: Whether it never acts in the environment while learning (its curve is one point at step 0).
    :param learner: For the ForgER family, the learner: ``"dqn"`` (ForgERDQN, settings from ``forger_dqn.yml``) or
        ``"qrdqn"`` (ForgERQRDQN, settings from ``forger_qrdqn.yml``).
    """

    name: str
    label: str
    family: str
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    needs_demos: bool = True
    offline: bool = False
    learner: str = "dqn"


_DROP = object()  # an override that removes the key from the base settings

IMITATING_FAMILIES = ("forger", "bc")
"""Method families whose runs record ``agreement_after_imitation``."""
LOSS_VERSION = 3
"""Version of the ForgER family's loss: 2 has ``reward_scale``, per-buffer weights and beta over the whole forging; 3
has the smooth margin (``margin_temperature``) and, in ForgERQRDQN, the margin counted once per quantile
(``margin_per_quantile``). A run whose :data:`LOSS_SETTINGS_WHEN_SET` are all at their earlier values computes
version 2's loss exactly and records version 2."""
LOSS_SETTINGS = ("importance_weights", "margin_normalization", "reward_scale")
"""The ForgERDQN settings that select the loss's variant, recorded in every ForgER-family run's spec."""
LOSS_SETTINGS_WHEN_SET: Dict[str, Dict[str, Any]] = {
    "dqn": {"margin_temperature": 0.0},
    "qrdqn": {"margin_temperature": 0.0, "margin_per_quantile": False},
}
"""Loss settings added with :data:`LOSS_VERSION` 3, by learner, with the value every version-2 run trained with (the
hard max, the margin counted once: no longer the defaults). They are recorded in a run's spec only when they differ
from it, so a version-2 run stays current for a spec that sets them to it (the ablation's hard-margin arms) and stale
for one that does not."""

METHODS: Dict[str, Method] = {
    method.name: method
    for method in (
        Method("forger", "ForgER (linear forgetting, budget-matched d)", "forger"),
        Method("forger-d500", "ForgER (linear to episode 500)", "forger", {"demo_ratio": "linear(500)"}),
        Method("forger-d2500", "ForgER (linear to episode 2500)", "forger", {"demo_ratio": "linear(2500)"}),
        Method("forget-at-once", "Forget at once", "forger", {"demo_ratio": "forget_at_once"}),
        Method("constant-0.5", "Constant share 0.5", "forger", {"demo_ratio": "constant(0.5)"}),
        Method("constant-0.1", "Constant share 0.1", "forger", {"demo_ratio": "constant(0.1)"}),
        Method("dqfd", "DQfD", "forger", {"buffer_mode": "dqfd", "demo_ratio": _DROP}),
        # ForgERDQN's replay machinery (prioritized n-step double DQN) without demonstrations
        Method("forger-no-demos", "ForgERDQN without demonstrations", "forger", {"pretrain_steps": 0}, needs_demos=False),
        # the ablation of the two levers: the imitation (reward_scale, margin_temperature) and the importance weights
        Method(
            "forger-neither-fix",
            "ForgER, mixture weights, margin over demo items, unscaled rewards, hard-max margin",
            "forger",
            {"importance_weights": "mixture", "margin_normalization": "demo", "reward_scale": 1.0, "margin_temperature": 0.0},
        ),
        Method(
            "forger-imitation-fix",
            "ForgER, scaled rewards and smooth margin only (mixture weights, margin over demo items)",
            "forger",
            {"importance_weights": "mixture", "margin_normalization": "demo"},
        ),
        Method(
            "forger-weights-fix",
            "ForgER, per-buffer weights and batch margin only (unscaled rewards, hard-max margin)",
            "forger",
            {"reward_scale": 1.0, "margin_temperature": 0.0},
        ),
        Method("dqn", "DQN (rl-zoo settings, no demonstrations)", "dqn", needs_demos=False),
        # the second learner: ForgER on QR-DQN, against sb3-contrib's QR-DQN from scratch
        Method("forger-qrdqn", "ForgER on QR-DQN (ForgERQRDQN)", "forger", learner="qrdqn"),
        Method("qrdqn", "QR-DQN (rl-zoo settings, no demonstrations)", "qrdqn", needs_demos=False),
        Method("sqil", "SQIL (imitation)", "sqil"),
        Method("bc", "BC (imitation)", "bc", offline=True),
        Method("gail", "GAIL + PPO (imitation)", "gail"),
    )
}
"""Every method by name."""


# ----------------------------------------------------------------------------------------------------------------
# Hyperparameters
# ----------------------------------------------------------------------------------------------------------------


def _read_zoo_entry(path: str, env: str) -> Dict[str, Any]:
    try:
        import yaml
    except ImportError as err:
        raise ImportError("reading hyperparameter files needs PyYAML: pip install sb3-forger[bench]") from err
    with open(path) as file:
        entries = yaml.safe_load(file)
    if env not in entries:
        raise ValueError(f"{path} has no entry for {env!r}: add one (entries: {', '.join(entries)})")
    settings = dict(entries[env])
    unsupported = sorted(set(settings) & {"normalize", "env_wrapper", "frame_stack", "callback", "n_envs"})
    if unsupported:
        raise ValueError(f"{path} [{env}]: the benchmark does not apply {unsupported}; remove them or extend methods.py")
    settings.pop("n_timesteps", None)
    # rl-zoo3 evaluates these strings; only literal dicts are used here, so a restricted evaluation suffices
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if isinstance(settings.get(key), str):
            settings[key] = _literal_dict(settings[key], f"{path} [{env}] {key}")
    return settings


def _literal_dict(text: str, where: str) -> Dict[str, Any]:
    tree = ast.parse(text.strip(), mode="eval").body
    if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args:
        return {keyword.arg: ast.literal_eval(keyword.value) for keyword in tree.keywords if keyword.arg is not None}
    if isinstance(tree, ast.Dict):
        return dict(ast.literal_eval(tree))
    raise ValueError(f"{where}: expected dict(...) or {{...}} of literals, got {text!r}")


def forger_hyperparams(
    env: str, overrides: Optional[Mapping[str, Any]] = None, directory: Optional[str] = None, learner: str = "dqn"
) -> Dict[str, Any]:
    """
    ForgER settings for ``env``: its entry in ``zoo_hyperparams/forger_<learner>.yml`` with ``overrides`` applied.

    :param env: The yaml key (environment id as rl-zoo3 names it, e.g. ``"LunarLander-v2"``).
    :param overrides: Settings to replace; the value ``METHODS["dqfd"].overrides["demo_ratio"]`` removes a key.
    :param directory: Folder of the yaml files (default: the repository's ``zoo_hyperparams/``).
    :param learner: ``"dqn"`` (ForgERDQN) or ``"qrdqn"`` (ForgERQRDQN).
    :return: Constructor keyword arguments, ``policy`` included.
    """
    settings = _read_zoo_entry(os.path.join(directory or ZOO_HYPERPARAMS_DIR, f"forger_{learner}.yml"), env)
    for key, value in (overrides or {}).items():
        if value is _DROP:
            settings.pop(key, None)
        else:
            settings[key] = value
    return settings


def zoo_dqn_hyperparams(env: str, algo: str = "dqn") -> Dict[str, Any]:
    """
    rl-zoo3's tuned settings for ``env`` (from the installed rl-zoo3's ``hyperparams/<algo>.yml``), as written there
    (see :func:`with_zoo_schedules` for a ``lin_<value>`` learning rate).

    :param env: The yaml key (``"LunarLander-v2"``, ``"CartPole-v1"``, ...).
    :param algo: ``"dqn"`` or ``"qrdqn"``.
    :return: Constructor keyword arguments, ``policy`` included.
    """
    try:
        import rl_zoo3
    except ImportError as err:
        raise ImportError("the dqn, qrdqn and sqil methods use rl-zoo3's tuned settings: pip install sb3-forger[zoo]") from err
    return _read_zoo_entry(os.path.join(os.path.dirname(rl_zoo3.__file__), "hyperparams", f"{algo}.yml"), env)


def with_zoo_schedules(settings: Mapping[str, Any]) -> Dict[str, Any]:
    """
    The settings with a learning rate written ``lin_<value>`` replaced by rl-zoo3's linear schedule from that value
    to 0, as the zoo reads it.

    :param settings: Settings from :func:`zoo_dqn_hyperparams`.
    :return: Constructor keyword arguments.
    """
    from rl_zoo3.utils import linear_schedule

    converted = dict(settings)
    rate = converted.get("learning_rate")
    if isinstance(rate, str) and rate.startswith("lin_"):
        converted["learning_rate"] = linear_schedule(float(rate[len("lin_") :]))
    return converted


# ----------------------------------------------------------------------------------------------------------------
# Environments and evaluation
# ----------------------------------------------------------------------------------------------------------------


def make_env_fn(env: str, seed: Optional[int] = None) -> Callable[[], gym.Env]:
    """
    A factory of Monitor-wrapped environments for ``env`` (a preset name with any version suffix, or a registered id).

    :param env: Environment name.
    :param seed: Seed of the action space.
    :return: The factory.
    """
    env_id, env_kwargs, _ = resolve_env(env)

    def factory() -> gym.Env:
        environment: gym.Env = Monitor(make_env(env_id, env_kwargs))
        if seed is not None:
            environment.action_space.seed(seed)
        return environment

    return factory


class EvaluationCurve:
    """
    The evaluation protocol: ``n_episodes`` episodes of the deterministic policy, run side by side, starting from
    the same ``n_episodes`` seeded states at every evaluation point.

    :param env: Environment name.
    :param n_episodes: Episodes per evaluation point.
    :param seed: Run seed; the evaluation episodes use seeds ``EVAL_SEED_OFFSET + 1000 * seed + i``.
    """

    def __init__(self, env: str, n_episodes: int, seed: int) -> None:
        self.venv = DummyVecEnv([make_env_fn(env)] * n_episodes)
        self.n_episodes = n_episodes
        self.first_seed = EVAL_SEED_OFFSET + 1000 * seed
        self.points: List[Dict[str, Any]] = []

    def evaluate(self, policy: Any, timesteps: int) -> float:
        """
        Evaluate ``policy`` (anything with SB3's ``predict``) and record the point.

        :param policy: Model or policy.
        :param timesteps: Env steps of training so far.
        :return: The mean return.
        """
        self.venv.seed(self.first_seed)  # DummyVecEnv seeds env i with first_seed + i at the next reset
        returns, _ = evaluate_policy(
            policy, self.venv, n_eval_episodes=self.n_episodes, deterministic=True, return_episode_rewards=True
        )
        episode_returns = [float(r) for r in np.atleast_1d(returns)]
        mean = float(np.mean(episode_returns))
        self.points.append({"timesteps": int(timesteps), "returns": episode_returns, "mean": mean})
        return mean

    def close(self) -> None:
        self.venv.close()


def learner_class(learner: str) -> type:
    """
    The ForgER class a method's ``learner`` names.

    :param learner: ``"dqn"`` (:class:`~sb3_forger.ForgERDQN`) or ``"qrdqn"`` (:class:`~sb3_forger.qrdqn.ForgERQRDQN`).
    :return: The class.
    :raises ValueError: For another name.
    """
    from sb3_forger import ForgERDQN
    from sb3_forger.qrdqn import ForgERQRDQN

    classes: Dict[str, type] = {"dqn": ForgERDQN, "qrdqn": ForgERQRDQN}
    if learner not in classes:
        raise ValueError(f"Unknown ForgER learner {learner!r}: choose from {', '.join(sorted(classes))}")
    return classes[learner]


def learner_defaults(learner: str) -> Dict[str, Any]:
    """
    The keyword defaults of a ForgER learner's constructor (:func:`learner_class`).

    :param learner: ``"dqn"`` or ``"qrdqn"``.
    :return: Each argument's default, by name.
    """
    import inspect

    parameters = inspect.signature(learner_class(learner).__init__).parameters
    return {name: parameter.default for name, parameter in parameters.items()}


def loss_settings(method: Method, env: str, overrides: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """
    The loss variant a ForgER-family run trains with: :data:`LOSS_SETTINGS` as its learner resolves them (its defaults,
    the env's yaml entry, the method's and the cell's overrides), those of :data:`LOSS_SETTINGS_WHEN_SET` that are
    not at the earlier runs' value, and the version: :data:`LOSS_VERSION`, or the one before where none is.

    :param method: A method of the ``"forger"`` family.
    :param env: The yaml key.
    :param overrides: The cell's overrides.
    :return: JSON-ready settings.
    """
    defaults = learner_defaults(method.learner)
    settings = forger_hyperparams(env, {**method.overrides, **(overrides or {})}, learner=method.learner)
    loss = {name: settings.get(name, defaults[name]) for name in LOSS_SETTINGS}
    for name, earlier in LOSS_SETTINGS_WHEN_SET[method.learner].items():
        value = settings.get(name, defaults[name])
        if value != earlier:
            loss[name] = value
    version = LOSS_VERSION if set(loss) - set(LOSS_SETTINGS) else LOSS_VERSION - 1
    return {"version": version, **loss}


def imitation_agreement(policy: Any, demos_path: str) -> float:
    """
    Share of the demonstrations' steps whose action ``policy``'s greedy action matches.

    :param policy: Anything with SB3's ``predict``.
    :param demos_path: The dataset.
    :return: The agreement, in [0, 1].
    """
    from sb3_forger.demonstrations import load_demonstrations

    matches, steps = 0, 0
    for episode in load_demonstrations(demos_path):
        actions, _ = policy.predict(np.asarray(episode.obs)[:-1], deterministic=True)
        matches += int(np.sum(np.asarray(actions).reshape(-1) == np.asarray(episode.acts).reshape(-1)))
        steps += len(episode.acts)
    return matches / max(steps, 1)


class _EvalEvery(BaseCallback):
    """
    Evaluate at the start of training (after any imitating phase), every ``eval_freq`` steps and at the end; at the
    start, also measure the agreement with the demonstrations when ``demos_path`` is given.
    """

    def __init__(self, curve: EvaluationCurve, eval_freq: int, demos_path: Optional[str] = None) -> None:
        super().__init__()
        self.curve = curve
        self.eval_freq = eval_freq
        self.next_eval = eval_freq
        self.demos_path = demos_path
        self.agreement: Optional[float] = None

    def _on_training_start(self) -> None:
        self.curve.evaluate(self.model, self.num_timesteps)
        if self.demos_path is not None:
            self.agreement = imitation_agreement(self.model, self.demos_path)

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.curve.evaluate(self.model, self.num_timesteps)
            self.next_eval += self.eval_freq
        return True

    def _on_training_end(self) -> None:
        if self.curve.points[-1]["timesteps"] < self.num_timesteps:
            self.curve.evaluate(self.model, self.num_timesteps)


# ----------------------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------------------


def _trajectories(demos_path: str, observation_space: Optional[gym.Space] = None) -> List[Any]:
    """The demonstrations as imitation trajectories, their images in the layout of ``observation_space`` if given."""
    from sb3_forger.datasets.storage import episodes_to_trajectories
    from sb3_forger.demonstrations import load_demonstrations, match_image_layout

    episodes = load_demonstrations(demos_path)
    if observation_space is not None:
        episodes = match_image_layout(episodes, observation_space)
    return episodes_to_trajectories(episodes)


def sb3_image_layout(venv: VecEnv) -> VecEnv:
    """
    ``venv`` as SB3's algorithms see it: wrapped in ``VecTransposeImage`` when it gives channel-last images.

    SB3 wraps such envs itself, but imitation's trainers (BC, GAIL, SQIL) hand observations of the env they are given
    and of the demonstrations straight to the policy: both must be channel-first already. SB3's ``predict`` transposes
    channel-last observations (of the evaluation env) for a policy built on the channel-first space.

    :param venv: The environment.
    :return: ``venv`` itself, or wrapped.
    """
    from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first

    space = venv.observation_space
    if isinstance(space, gym.spaces.Box) and is_image_space(space) and not is_image_space_channels_first(space):
        return VecTransposeImage(venv)
    return venv


def _bc_policy(venv: VecEnv, settings: Mapping[str, Any]) -> Any:
    """BC's policy, on the observation space of :func:`sb3_image_layout`."""
    from stable_baselines3.common.policies import ActorCriticCnnPolicy, ActorCriticPolicy

    policy_class = ActorCriticCnnPolicy if settings.get("policy") == "CnnPolicy" else ActorCriticPolicy
    net_arch = dict(settings.get("policy_kwargs") or {}).get("net_arch", [256, 256])
    observation_space = sb3_image_layout(venv).observation_space
    return policy_class(observation_space, venv.action_space, lambda _: 1e-3, net_arch=net_arch)


GAIL_SETTINGS: Dict[str, Any] = {
    "n_envs": 4,
    "n_steps": 256,
    "batch_size": 64,
    "n_epochs": 5,
    "learning_rate": 3e-4,
    "demo_batch_size": 512,
}
"""GAIL's settings: PPO's rollout and optimisation, and the discriminator's demonstration batch."""


def gail_trainer(
    env_fns: List[Callable[[], gym.Env]], demos_path: str, policy: str, seed: int, settings: Mapping[str, Any] = GAIL_SETTINGS
) -> Any:
    """
    imitation's GAIL with a PPO generator, on a ``DummyVecEnv`` of ``env_fns`` in :func:`sb3_image_layout`.

    :param env_fns: One env constructor per PPO env.
    :param demos_path: The demonstrations (their images are transposed to the env's layout).
    :param policy: PPO's policy (``"MlpPolicy"`` or ``"CnnPolicy"``).
    :param seed: PPO's seed.
    :param settings: See :data:`GAIL_SETTINGS`.
    :return: The trainer; ``trainer.gen_algo`` is the PPO model, ``trainer.venv`` the env to close.
    """
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util import logger as imitation_logger
    from imitation.util.networks import RunningNorm
    from stable_baselines3 import PPO

    gail_venv = sb3_image_layout(DummyVecEnv(env_fns))
    learner = PPO(
        policy,
        gail_venv,
        n_steps=settings["n_steps"],
        batch_size=settings["batch_size"],
        n_epochs=settings["n_epochs"],
        learning_rate=settings["learning_rate"],
        seed=seed,
        verbose=0,
    )
    reward_net = BasicRewardNet(gail_venv.observation_space, gail_venv.action_space, normalize_input_layer=RunningNorm)
    return GAIL(
        demonstrations=_trajectories(demos_path, gail_venv.observation_space),
        demo_batch_size=settings["demo_batch_size"],
        venv=gail_venv,
        gen_algo=learner,
        reward_net=reward_net,
        allow_variable_horizon=True,
        custom_logger=imitation_logger.configure(format_strs=[]),
    )


def train_and_evaluate(
    method: Method,
    env: str,
    demos: Optional[str],
    seed: int,
    budget: int,
    eval_freq: int,
    eval_episodes: int,
    data_dir: Optional[str] = None,
    overrides: Optional[Mapping[str, Any]] = None,
) -> Dict[str, Any]:
    """
    Train one method on one environment for ``budget`` env steps and evaluate it along the way.

    :param method: The method.
    :param env: Environment name (also its key in the hyperparameter files).
    :param demos: Dataset name (see :mod:`sb3_forger.datasets`), required when ``method.needs_demos``.
    :param seed: Seed of the model, the training env and the evaluation episodes.
    :param budget: Env steps of training (for BC: ignored, it never acts).
    :param eval_freq: Env steps between evaluations.
    :param eval_episodes: Episodes per evaluation.
    :param data_dir: Folder of the demonstration datasets (default :func:`sb3_forger.datasets.data_dir`).
    :param overrides: Hyperparameters replacing those of the ForgER family (other methods ignore them).
    :return: ``config`` (the settings used), ``curve`` (evaluation points), ``demo_return``, ``wall_seconds`` and,
        for methods that learn from demonstrations, ``agreement_after_imitation`` (the greedy policy's agreement with
        the demonstrated actions at the curve's first point: after the imitating phase, or for BC after training).
    """
    import torch as th

    th.set_num_threads(1)
    if method.needs_demos and demos is None:
        raise ValueError(f"method {method.name!r} learns from demonstrations: give a dataset name")
    demos_path = ensure_dataset(demos, data_dir) if demos is not None else None
    demo_return = None
    if demos_path is not None:
        metadata = read_metadata(demos_path)
        demo_return = {k: metadata[f"return_{k}"] for k in ("mean", "std")} | {"n_episodes": metadata["n_episodes"]}

    curve = EvaluationCurve(env, eval_episodes, seed)
    venv = DummyVecEnv([make_env_fn(env, seed)])
    start = time.time()
    try:
        config, trained, agreement = _train(method, env, venv, demos_path, seed, budget, curve, eval_freq, overrides or {})
    finally:
        venv.close()
        curve.close()
    del trained
    result = {"config": config, "curve": curve.points, "demo_return": demo_return, "wall_seconds": time.time() - start}
    if agreement is not None:
        result["agreement_after_imitation"] = agreement
    return result


def _train(
    method: Method,
    env: str,
    venv: DummyVecEnv,
    demos_path: Optional[str],
    seed: int,
    budget: int,
    curve: EvaluationCurve,
    eval_freq: int,
    overrides: Mapping[str, Any],
) -> Tuple[Dict[str, Any], Any, Optional[float]]:
    callback = _EvalEvery(curve, eval_freq, demos_path if method.needs_demos and method.family in IMITATING_FAMILIES else None)
    if method.family == "forger":
        # the run's dataset replaces the one the yaml names
        settings = forger_hyperparams(env, {**method.overrides, **overrides, "demonstrations": _DROP}, learner=method.learner)
        model = learner_class(method.learner)(env=venv, demonstrations=demos_path, seed=seed, verbose=0, **settings)
        model.learn(budget, callback=callback)
        return settings, model, callback.agreement
    if method.family == "dqn":
        from stable_baselines3 import DQN

        settings = zoo_dqn_hyperparams(env)
        dqn = DQN(env=venv, seed=seed, verbose=0, **settings)
        dqn.learn(budget, callback=callback)
        return settings, dqn, None
    if method.family == "qrdqn":
        from sb3_contrib import QRDQN

        settings = zoo_dqn_hyperparams(env, "qrdqn")
        qrdqn = QRDQN(env=venv, seed=seed, verbose=0, **with_zoo_schedules(settings))
        qrdqn.learn(budget, callback=callback)
        return settings, qrdqn, None

    from imitation.util import logger as imitation_logger

    quiet = imitation_logger.configure(format_strs=[])
    assert demos_path is not None
    if method.family == "bc":
        from imitation.algorithms.bc import BC
        from imitation.data import rollout

        base = forger_hyperparams(env)
        settings = {"batch_size": 64, "n_batches": 5_000, "policy": base["policy"], "net_arch": [256, 256]}
        policy = _bc_policy(venv, base)
        bc = BC(
            observation_space=policy.observation_space,
            action_space=venv.action_space,
            rng=np.random.default_rng(seed),
            policy=policy,
            demonstrations=rollout.flatten_trajectories(_trajectories(demos_path, policy.observation_space)),
            batch_size=settings["batch_size"],
            custom_logger=quiet,
        )
        bc.train(n_batches=settings["n_batches"], progress_bar=False, log_interval=10**9)
        curve.evaluate(bc.policy, 0)
        return settings, bc, imitation_agreement(bc.policy, demos_path)
    if method.family == "sqil":
        from imitation.algorithms.sqil import SQIL

        settings = zoo_dqn_hyperparams(env)
        rl_kwargs = {k: v for k, v in settings.items() if k != "policy"} | {"seed": seed}
        sqil_venv = sb3_image_layout(venv)
        sqil = SQIL(
            venv=sqil_venv,
            demonstrations=_trajectories(demos_path, sqil_venv.observation_space),
            policy=settings["policy"],
            rl_kwargs=rl_kwargs,
            custom_logger=quiet,
        )
        sqil.train(total_timesteps=budget, callback=callback)
        return settings, sqil, None
    if method.family == "gail":
        settings = dict(GAIL_SETTINGS)
        env_fns = [make_env_fn(env, seed + i) for i in range(settings["n_envs"])]
        trainer = gail_trainer(env_fns, demos_path, forger_hyperparams(env)["policy"], seed, settings)
        learner = trainer.gen_algo
        next_eval = [eval_freq]
        curve.evaluate(learner, 0)

        def after_round(_: int) -> None:
            if learner.num_timesteps >= next_eval[0]:
                curve.evaluate(learner, learner.num_timesteps)
                next_eval[0] += eval_freq

        trainer.train(budget, callback=after_round)
        if curve.points[-1]["timesteps"] < learner.num_timesteps:
            curve.evaluate(learner, learner.num_timesteps)
        trainer.venv.close()
        return settings, trainer, None
    raise ValueError(f"unknown method family {method.family!r}")
