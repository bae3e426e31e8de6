"""
How well the imitating phase imitates: agreement with the demonstrated actions and greedy return right after
``pretrain(k)``, next to behavioural cloning (BC) trained with the same network, optimizer, batch size and number of
gradient steps on the same demonstrations.

    python benchmarks/imitation_agreement.py                        # the quickstart's demonstrations, seeds 0 and 1
    python benchmarks/imitation_agreement.py --settings default paper --seeds 0 1 2
    python benchmarks/imitation_agreement.py --grid-datasets --seeds 0 # every dataset of the benchmark grid
    python benchmarks/imitation_agreement.py --grid-datasets --seeds 1 2 --datasets acrobot-low cartpole-low
    python benchmarks/imitation_agreement.py --grid-datasets --datasets acrobot-low --forger-set lambda_margin=5
    python benchmarks/imitation_agreement.py --grid-datasets --learner qrdqn --datasets lunarlander-high lunarlander-low

With ``--grid-datasets`` each demonstration dataset of the benchmark grid (CarRacing's excepted: its CNN imitating
phase alone takes hours here) is measured with its environment's settings from ``zoo_hyperparams/forger_dqn.yml``
(the imitating phase's length, network, learning rate, batch size and target period), and BC with the same network,
learning rate, batch size and number of gradient steps. ``--learner qrdqn`` measures ForgERQRDQN instead, with
``zoo_hyperparams/forger_qrdqn.yml``.

Settings: ``default`` (ForgERDQN's defaults: ``reward_scale="auto"``, the smooth margin), ``paper`` (``reward_scale=1``
and ``margin_temperature=0``, the hard max; the margin and weights at the paper's values, which assume rewards clipped
to [-1, 1]). The demonstrations are 20 episodes of
gymnasium's LunarLander heuristic with epsilon 0.2 random actions (the quickstart's). Results are appended run by run
to ``--out`` (JSON).
"""

import argparse
import json
import os
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
import torch as th

from sb3_forger import ForgERDQN
from sb3_forger.common.files import write_file_atomically
from sb3_forger.demonstrations import Episode, demonstrations_summary
from sb3_forger.experts import LunarLanderExpert, lunar_lander_env_id
from sb3_forger.experts.rollouts import collect_episodes

SETTINGS: Dict[str, Dict[str, Any]] = {
    "default": {},
    "paper": {"reward_scale": 1.0, "margin_temperature": 0.0},
}
# the quickstart's ForgERDQN settings that the imitating phase uses
QUICKSTART = dict(
    learning_rate=6.3e-4,
    batch_size=64,
    buffer_size=50_000,
    target_update_interval=1_000,
    policy_kwargs=dict(net_arch=[256, 256]),
)


def agreement(predict: Any, episodes: Sequence[Episode]) -> float:
    """Share of demonstration steps whose demonstrated action the greedy policy also takes."""
    obs = np.concatenate([np.asarray(episode.obs)[:-1] for episode in episodes])
    acts = np.concatenate([np.asarray(episode.acts) for episode in episodes])
    return float(np.mean(predict(obs) == acts))


def greedy_return(predict: Any, env_id: str, n_episodes: int, seed: int) -> float:
    """Mean return of the greedy policy over episodes seeded ``seed * 1000 + i``."""
    env = gym.make(env_id)
    returns = []
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed * 1000 + i)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(int(predict(obs[None])[0]))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def train_bc(
    episodes: Sequence[Episode],
    n_actions: int,
    steps: int,
    seed: int,
    net_arch: Sequence[int] = (256, 256),
    learning_rate: float = QUICKSTART["learning_rate"],  # type: ignore[assignment]
    batch_size: int = QUICKSTART["batch_size"],  # type: ignore[assignment]
) -> Any:
    """Cross-entropy BC with an MLP of ``net_arch`` (ReLU), Adam and the given batch size; returns ``predict``."""
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    obs = th.as_tensor(np.concatenate([np.asarray(e.obs)[:-1] for e in episodes]), dtype=th.float32)
    acts = th.as_tensor(np.concatenate([np.asarray(e.acts) for e in episodes]), dtype=th.long)
    layers: List[th.nn.Module] = []
    width = obs.shape[1]
    for units in net_arch:
        layers += [th.nn.Linear(width, units), th.nn.ReLU()]
        width = units
    net = th.nn.Sequential(*layers, th.nn.Linear(width, n_actions))
    optimizer = th.optim.Adam(net.parameters(), lr=learning_rate)
    for _ in range(steps):
        rows = th.as_tensor(rng.integers(0, len(acts), batch_size))
        loss = th.nn.functional.cross_entropy(net(obs[rows]), acts[rows])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    def predict(batch: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return net(th.as_tensor(batch, dtype=th.float32)).argmax(dim=1).numpy()

    return predict


def quickstart_demonstrations(env_id: str) -> List[Episode]:
    """The quickstart's demonstrations: 20 heuristic episodes with epsilon 0.2, seed 0."""
    env = gym.make(env_id)
    return collect_episodes(env, LunarLanderExpert(epsilon=0.2, seed=0), 20, seed=0)


# the learners by name (harness.methods.learner_class): the prefix of their runs' method
LEARNERS: Dict[str, str] = {"dqn": "forger", "qrdqn": "forger-qrdqn"}
# the ForgER settings of a yaml entry that the imitating phase uses
IMITATION_KEYS = ("policy", "learning_rate", "batch_size", "gamma", "target_update_interval", "policy_kwargs", "n_step")


def grid_datasets() -> List[Tuple[str, str]]:
    """(env, dataset) pairs of the paper grid's cells with demonstrations, CarRacing's left out."""
    from harness.grids import GRIDS

    pairs = {(cell.env, cell.demos) for cell in GRIDS["paper"] if cell.demos is not None and "CarRacing" not in cell.env}
    return sorted(pairs)  # type: ignore[arg-type]


def measure_grid(
    seeds: Sequence[int],
    record: Callable[[Dict[str, Any]], None],
    done: Sequence[Dict[str, Any]] = (),
    datasets: Optional[Sequence[str]] = None,
    overrides: Optional[Dict[str, Any]] = None,
    learner: str = "dqn",
) -> None:
    """
    The imitating phase against BC on every dataset of :func:`grid_datasets` (or on ``datasets`` of them), with the
    env's yaml settings, dataset by dataset and seed by seed; runs already in ``done`` are not measured again.

    :param overrides: ForgERDQN settings that replace the yaml's (e.g. ``{"lambda_margin": 5.0}``). The run's method
        is ``forger:key=value,...``: the overrides and always the margin's temperature, whose default changed (0,
        the hard max, before loss version 3), so that a run of the earlier default is never taken for one of today's.
    :param learner: ``"dqn"`` (ForgERDQN, ``forger_dqn.yml``) or ``"qrdqn"`` (ForgERQRDQN, ``forger_qrdqn.yml``; the
        method is ``forger-qrdqn:...`` and also names ``margin_per_quantile``, whose default changed with it).
    """
    from harness.methods import LOSS_SETTINGS_WHEN_SET, forger_hyperparams, learner_class, learner_defaults, make_env_fn

    from sb3_forger.datasets import ensure_dataset
    from sb3_forger.demonstrations import load_demonstrations

    pairs = grid_datasets()
    unknown = sorted(set(datasets or ()) - {dataset for _, dataset in pairs})
    if unknown:
        raise ValueError(f"Not datasets of the grid: {', '.join(unknown)}; choose from {', '.join(d for _, d in pairs)}")
    overrides = dict(overrides or {})
    model_class, prefix = learner_class(learner), LEARNERS[learner]
    # the method always names the loss settings whose defaults changed with loss version 3, at today's defaults
    defaults = learner_defaults(learner)
    named = {**{name: defaults[name] for name in LOSS_SETTINGS_WHEN_SET[learner]}, **overrides}
    method = f"{prefix}:" + ",".join(f"{key}={value}" for key, value in sorted(named.items()))
    measured = {(run["dataset"], run["seed"], run["method"]) for run in done}
    for env, dataset in pairs:
        if datasets is not None and dataset not in datasets:
            continue
        todo = [seed for seed in seeds if {(dataset, seed, "bc"), (dataset, seed, method)} - measured]
        if not todo:
            continue
        settings = forger_hyperparams(env, learner=learner)
        steps = int(settings["pretrain_steps"])
        model_settings = {key: settings[key] for key in IMITATION_KEYS if key in settings} | overrides
        episodes = load_demonstrations(ensure_dataset(dataset))
        venv_factory = make_env_fn(env)
        n_actions = int(venv_factory().action_space.n)  # type: ignore[attr-defined]
        net_arch = dict(settings.get("policy_kwargs") or {}).get("net_arch", [64, 64])
        for seed in todo:
            if (dataset, seed, "bc") not in measured:
                started = time.time()
                bc = train_bc(episodes, n_actions, steps, seed, net_arch, settings["learning_rate"], settings["batch_size"])
                record(dict(env=env, dataset=dataset, method="bc", seed=seed, steps=steps,
                            agreement=agreement(bc, episodes), seconds=time.time() - started))  # fmt: skip
            if (dataset, seed, method) in measured:
                continue
            started = time.time()
            model = model_class(env=venv_factory(), demonstrations=episodes, seed=seed, buffer_size=1000, **model_settings)
            model.pretrain(steps)

            def predict(batch: np.ndarray, model: Any = model) -> np.ndarray:
                return model.predict(batch, deterministic=True)[0]

            record(dict(env=env, dataset=dataset, method=method, seed=seed, steps=steps,
                        reward_scale=model.effective_reward_scale, agreement=agreement(predict, episodes),
                        seconds=time.time() - started))  # fmt: skip


def parse_overrides(pairs: Sequence[str]) -> Dict[str, Any]:
    """``["lambda_margin=5", "margin_normalization=demo"]`` -> ``{"lambda_margin": 5, "margin_normalization": "demo"}``
    (values read as JSON, and as text where they are not JSON)."""
    overrides: Dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--forger-set takes KEY=VALUE pairs (e.g. lambda_margin=5), got {pair!r}")
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value
    return overrides


def main(argv: Sequence[str] = ()) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--settings", nargs="+", choices=sorted(SETTINGS), default=["default", "paper"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=5_000, help="gradient steps of pretrain and of BC")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--grid-datasets", action="store_true", help="every dataset of the benchmark grid instead")
    parser.add_argument("--datasets", nargs="+", help="with --grid-datasets: only these datasets of the grid")
    parser.add_argument("--forger-set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="with --grid-datasets: ForgERDQN settings that replace the yaml's")  # fmt: skip
    parser.add_argument("--learner", choices=sorted(LEARNERS), default="dqn", help="with --grid-datasets: the learner")
    parser.add_argument("--out", help="results file (default benchmarks/results/imitation_agreement[_grid[_qrdqn]].json)")
    args = parser.parse_args(list(argv) or None)
    grid_only = [flag for flag, given in (("--learner", args.learner != "dqn"), ("--forger-set", args.forger_set),
                                          ("--datasets", args.datasets)) if given]  # fmt: skip
    if grid_only and not args.grid_datasets:
        parser.error(f"{', '.join(grid_only)}: only with --grid-datasets (add it, or leave them out)")
    overrides = parse_overrides(args.forger_set)
    results_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
    grid_file = "imitation_agreement_grid.json" if args.learner == "dqn" else f"imitation_agreement_grid_{args.learner}.json"
    out = args.out or os.path.join(results_dir, grid_file if args.grid_datasets else "imitation_agreement.json")

    if args.grid_datasets:
        # a stopped measurement resumes: the pairs of the file so far are kept and not measured again
        grid_result: Dict[str, Any] = {"settings": f"zoo_hyperparams/forger_{args.learner}.yml", "runs": []}
        if os.path.exists(out):
            with open(out) as file:
                grid_result = json.load(file)

        def record_grid(run: Dict[str, Any]) -> None:
            grid_result["runs"].append(run)
            print(json.dumps(run), flush=True)
            text = json.dumps(grid_result, indent=1)
            write_file_atomically(out, lambda file: file.write(text.encode()))

        measure_grid(
            args.seeds, record_grid, list(grid_result["runs"]), args.datasets, overrides=overrides, learner=args.learner
        )
        return 0

    env_id = lunar_lander_env_id()
    episodes = quickstart_demonstrations(env_id)
    result: Dict[str, Any] = {
        "env": env_id,
        "demonstrations": {
            "source": "LunarLander heuristic, epsilon 0.2, 20 episodes, seed 0",
            **demonstrations_summary(episodes),
        },
        "steps": args.steps,
        "eval_episodes": args.eval_episodes,
        "runs": [],
    }

    def record(run: Dict[str, Any]) -> None:
        result["runs"].append(run)
        print(json.dumps(run), flush=True)
        text = json.dumps(result, indent=1)
        write_file_atomically(out, lambda file: file.write(text.encode()))

    for seed in args.seeds:
        started = time.time()
        bc = train_bc(episodes, 4, args.steps, seed)
        record(
            dict(
                method="bc",
                seed=seed,
                agreement=agreement(bc, episodes),
                greedy_return=greedy_return(bc, env_id, args.eval_episodes, seed),
                seconds=time.time() - started,
            )
        )
        for name in args.settings:
            started = time.time()
            model = ForgERDQN("MlpPolicy", env_id, demonstrations=episodes, seed=seed, **QUICKSTART, **SETTINGS[name])
            model.pretrain(args.steps)

            def predict(batch: np.ndarray, model: ForgERDQN = model) -> np.ndarray:
                return model.predict(batch, deterministic=True)[0]

            record(
                dict(
                    method=f"forger:{name}",
                    settings=SETTINGS[name],
                    reward_scale=model.effective_reward_scale,
                    margin_temperature=model.margin_temperature,
                    seed=seed,
                    agreement=agreement(predict, episodes),
                    greedy_return=greedy_return(predict, env_id, args.eval_episodes, seed),
                    seconds=time.time() - started,
                )
            )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
