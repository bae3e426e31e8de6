"""
Command-line interface: ``sb3-forger collect-demos`` and ``sb3-forger inspect-demos``
(also ``python -m sb3_forger.datasets.cli ...``).

Examples::

    sb3-forger collect-demos --env LunarLander-v2 --quality medium --episodes 50 --out demos/ll-medium
    sb3-forger collect-demos --env LunarLanderContinuous-v2 --quality high --episodes 50 \\
        --discretize lunar-lander-4 --out demos/llc-high
    sb3-forger collect-demos --env CartPole-v1 --return-range 100 300 --episodes 20 --out demos/cp
    sb3-forger collect-demos --env CartPole-v1 --expert ppo_cartpole.zip --episodes 20 --out demos/cp-ppo
    sb3-forger collect-demos --env sb3_forger/CrafterObtainDiamond-v0 --quality high --episodes 20 \\
        --out demos/crafter-high.npz
    sb3-forger collect-demos --env CartPole-v1 --quality medium --episodes 20 --format minari \\
        --dataset-id sb3_forger/cartpole-medium-v0
    sb3-forger inspect-demos demos/ll-medium --plot ll-medium.png
    sb3-forger inspect-demos minari:sb3_forger/cartpole-medium-v0
"""

import argparse
import json
import os
import sys
import zipfile
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

__all__ = ["main"]


def _build_parser() -> argparse.ArgumentParser:
    from sb3_forger.datasets.presets import ENV_PRESETS, QUALITIES
    from sb3_forger.envs.discretize import DISCRETIZER_NAMES
    from sb3_forger.experts.noise import NOISE_MODES

    presets = "; ".join(
        f"{name}: " + ", ".join(f"{q} {lo:g}..{hi:g}" for q, (lo, hi) in preset.bands.items())
        for name, preset in ENV_PRESETS.items()
    )
    parser = argparse.ArgumentParser(prog="sb3-forger", description="ForgER (Forgetful Experience Replay) utilities.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.required = True

    collect = commands.add_parser(
        "collect-demos",
        help="record a demonstration dataset of a given quality",
        description=f"Record demonstrations whose episode returns fall in a band. Preset bands: {presets}.",
    )
    collect.add_argument(
        "--env",
        required=True,
        help="environment id, e.g. LunarLander-v2, CartPole-v1, CarRacing-v2, sb3_forger/CrafterObtainDiamond-v0",
    )
    collect.add_argument("--quality", choices=QUALITIES, help="return tier (the preset band of the environment)")
    collect.add_argument(
        "--return-range", nargs=2, type=float, metavar=("LO", "HI"), help="explicit return band instead of --quality"
    )
    collect.add_argument("--episodes", type=int, required=True, help="number of episodes in the dataset")
    collect.add_argument("--out", help="output folder (imitation format) or .npz path (not with --format minari)")
    collect.add_argument(
        "--dataset-id",
        help="with --format minari: the dataset id, (namespace/)name-v<version>, e.g. sb3_forger/cartpole-medium-v0, "
        "written to the local Minari root ($MINARI_DATASETS_PATH or ~/.minari/datasets)",
    )
    collect.add_argument(
        "--ref-episodes",
        type=int,
        default=10,
        help="with --format minari: episodes of a random policy and of the noise-free expert whose mean returns are the "
        "dataset's ref_min_score / ref_max_score, for minari.get_normalized_score (default 10; 0: none)",
    )
    collect.add_argument("--seed", type=int, default=0, help="seed of the first reset and of the noise (default 0)")
    collect.add_argument("--noise", choices=NOISE_MODES, default="epsilon", help="how the expert is degraded")
    collect.add_argument("--expert", help="a saved Stable-Baselines3 model (.zip) to use instead of the scripted expert")
    collect.add_argument("--expert-algo", help="algorithm of --expert (PPO, A2C, DQN, SAC, TD3, DDPG, ForgERDQN)")
    collect.add_argument("--discretize", choices=DISCRETIZER_NAMES, help="relabel continuous actions to this action set")
    collect.add_argument("--max-tries", type=int, help="most episodes to record before giving up (default 20 x episodes)")
    collect.add_argument(
        "--format",
        choices=("auto", "imitation", "npz", "minari"),
        default="auto",
        help="imitation (HuggingFace datasets folder), npz (sb3_forger's file), minari (a Minari dataset, --dataset-id; "
        "needs sb3-forger[minari]), auto: imitation if installed, npz for Dict observations (Crafter)",
    )
    collect.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    collect.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    inspect = commands.add_parser("inspect-demos", help="print a dataset's metadata and return histogram")
    inspect.add_argument("path", help="dataset folder, .npz file, or minari:<dataset_id> (a local Minari dataset)")
    inspect.add_argument("--bins", type=int, default=10, help="histogram bins (default 10)")
    inspect.add_argument("--plot", metavar="PNG", help="also write the histogram as a PNG (needs matplotlib)")
    return parser


class _UsageError(Exception):
    """An input that cannot be read or an output that cannot be written, found before or while working (exit status 2)."""


def _check_writable(path: str, option: str) -> None:
    """
    Fail before any work when ``path`` cannot be created: the nearest folder above it that exists must be a
    writable folder (the folders in between are created on writing).

    :param path: The file or folder to be written.
    :param option: The option that named it, for the message.
    """
    if os.path.isdir(path) and option == "--plot":
        raise _UsageError(f"{option} {path}: is a folder, expected a file name such as hist.png")
    ancestor = os.path.dirname(os.path.abspath(path))
    while not os.path.lexists(ancestor) and os.path.dirname(ancestor) != ancestor:
        ancestor = os.path.dirname(ancestor)
    if not os.path.isdir(ancestor):
        raise _UsageError(f"{option} {path}: cannot write there, {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise _UsageError(f"{option} {path}: cannot write there, the folder {ancestor} is not writable")


def _check_expert(args: argparse.Namespace) -> None:
    if args.expert is not None:
        if not os.path.isfile(args.expert):
            raise _UsageError(f"--expert {args.expert}: no such file (expected a saved Stable-Baselines3 model .zip)")
        if not zipfile.is_zipfile(args.expert):
            raise _UsageError(f"--expert {args.expert}: not a zip file (truncated or not a saved Stable-Baselines3 model)")


def _collect_minari(args: argparse.Namespace) -> int:
    from sb3_forger.datasets.minari import collect_minari_dataset
    from sb3_forger.demonstrations.minari import check_dataset_id

    try:
        check_dataset_id(args.dataset_id, "--dataset-id")
    except ValueError as err:
        raise _UsageError(str(err)) from err
    _check_expert(args)
    dataset, metadata = collect_minari_dataset(
        args.env, args.dataset_id, args.episodes, ref_episodes=args.ref_episodes, **_recording_settings(args)
    )
    folder = os.path.dirname(os.fspath(dataset.storage.data_path))
    print(f"{_recorded(metadata)} to the Minari dataset {args.dataset_id} ({folder}); read it as minari:{args.dataset_id}")
    return 0


def _recording_settings(args: argparse.Namespace) -> Dict[str, Any]:
    """The ``collect-demos`` options every output format records with."""
    return dict(
        quality=args.quality,
        return_range=tuple(args.return_range) if args.return_range else None,
        noise=args.noise,
        expert=args.expert,
        expert_algo=args.expert_algo,
        discretize=args.discretize,
        seed=args.seed,
        max_tries=args.max_tries,
        overwrite=args.overwrite,
        progress_bar=not args.no_progress,
    )


def _recorded(metadata: Dict[str, Any]) -> str:
    return (
        f"wrote {metadata['n_episodes']} episodes ({metadata['n_transitions']} transitions, return "
        f"{metadata['return_mean']:.1f} +- {metadata['return_std']:.1f}, {metadata['tries']} tries)"
    )


def _collect(args: argparse.Namespace) -> int:
    from sb3_forger.datasets.tiers import collect_demonstrations

    if args.format == "minari":
        return _collect_minari(args)
    _check_writable(args.out, "--out")
    _check_expert(args)
    path, metadata = collect_demonstrations(args.env, args.out, args.episodes, fmt=args.format, **_recording_settings(args))
    print(f"{_recorded(metadata)} to {path}")
    return 0


def _histogram_lines(returns: np.ndarray, bins: int, width: int = 40) -> List[str]:
    counts, edges = np.histogram(returns, bins=bins)
    top = max(int(counts.max()), 1)
    return [
        f"  [{edges[i]:9.1f}, {edges[i + 1]:9.1f}{']' if i == len(counts) - 1 else ')'} {count:5d} "
        + "#" * round(width * count / top)
        for i, count in enumerate(counts)
    ]


def _read_metadata(path: str, meta_path: str) -> Optional[Dict[str, Any]]:
    """The dataset's metadata, ``None`` when it has none; a broken metadata file is a :class:`_UsageError`."""
    from sb3_forger.datasets.storage import read_metadata

    try:
        metadata = read_metadata(path)
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise _UsageError(f"{meta_path}: bad metadata JSON ({err}); repair or delete it") from err
    if not isinstance(metadata, dict):
        raise _UsageError(f"{meta_path}: bad metadata, expected a JSON object, got a {type(metadata).__name__}")
    return metadata


def _episode_returns(path: str, metadata: Optional[Dict[str, Any]], meta_path: str) -> np.ndarray:
    """Episode returns from the metadata when it lists them (no need to read the data), else from the episodes."""
    if metadata is not None and "episode_returns" in metadata:
        try:
            returns = np.asarray(metadata["episode_returns"], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise _UsageError(f"{meta_path}: bad metadata, episode_returns is not a list of numbers ({err})") from err
        if returns.ndim != 1:
            raise _UsageError(f"{meta_path}: bad metadata, episode_returns is not a list of numbers")
        where = meta_path
    else:
        from sb3_forger.demonstrations import load_demonstrations

        returns = np.array([episode.episode_return for episode in load_demonstrations(path)], dtype=np.float64)
        where = path
    if not len(returns):
        raise _UsageError(f"{where}: the dataset has no episodes")
    if not np.all(np.isfinite(returns)):
        raise _UsageError(
            f"{where}: episode returns include NaN or inf (first at episode {np.flatnonzero(~np.isfinite(returns))[0]})"
        )
    return returns


def _inspect(args: argparse.Namespace) -> int:
    from sb3_forger.datasets.storage import dataset_paths
    from sb3_forger.demonstrations.minari import is_minari_source

    metadata: Optional[Dict[str, Any]]
    if is_minari_source(args.path):
        from sb3_forger.demonstrations.minari import MINARI_PREFIX, check_dataset_id, describe_minari_dataset

        try:
            check_dataset_id(args.path[len(MINARI_PREFIX) :], f"{args.path}: the dataset id")
        except ValueError as err:
            raise _UsageError(str(err)) from err
        if args.plot:
            _check_writable(args.plot, "--plot")
        metadata = describe_minari_dataset(args.path)
        meta_path = os.path.join(metadata["minari"]["data_path"], "metadata.json")
    else:
        if not os.path.exists(args.path):
            raise _UsageError(f"{args.path}: no such dataset (expected a dataset folder, a .npz file or minari:<dataset_id>)")
        if args.plot:
            _check_writable(args.plot, "--plot")
        meta_path = dataset_paths(args.path, "imitation" if os.path.isdir(args.path) else "npz")[1]
        metadata = _read_metadata(args.path, meta_path)
    returns = _episode_returns(args.path, metadata, meta_path)
    print(f"dataset: {args.path}")
    if metadata is None:
        print("  (no metadata file)")
    else:
        for key in sorted(metadata):
            if key == "episode_returns":
                continue
            value = metadata[key]
            if isinstance(value, dict):
                print(f"  {key}:")
                for sub_key in sorted(value):
                    print(f"    {sub_key}: {value[sub_key]}")
            else:
                print(f"  {key}: {value}")
    print(
        f"return histogram ({len(returns)} episodes, mean {returns.mean():.1f}, "
        f"min {returns.min():.1f}, max {returns.max():.1f}):"
    )
    for line in _histogram_lines(returns, args.bins):
        print(line)
    if args.plot:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError as err:
            raise ImportError("--plot needs matplotlib: pip install sb3-forger[plots]") from err
        figure, axes = plt.subplots(figsize=(6, 4))
        axes.hist(returns, bins=args.bins, color="tab:blue", edgecolor="black")
        band = metadata.get("return_band") if metadata else None
        if band:
            for bound in band:
                axes.axvline(bound, color="tab:red", linestyle="--")
        title = os.path.basename(os.path.normpath(args.path))
        if metadata:
            title = f"{metadata.get('env_id', '')} {metadata.get('tier') or ''} ({len(returns)} episodes)"
        axes.set_title(title)
        axes.set_xlabel("episode return")
        axes.set_ylabel("episodes")
        figure.tight_layout()
        figure.savefig(args.plot)
        plt.close(figure)
        print(f"histogram written to {args.plot}")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run the command line.

    :param argv: Arguments (default ``sys.argv[1:]``).
    :return: Exit status: 0 on success; 1 when the work itself fails (an unknown environment, a return band not
        reached, an existing dataset without ``--overwrite``, a missing package); 2 on a usage error, which includes
        input files that are missing, broken or unsafe to read and outputs that cannot be written. Each reported
        error is one line on stderr, without a traceback.
    """
    from sb3_forger.demonstrations import DemonstrationFileError

    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.command == "collect-demos":
        if args.episodes < 1:
            parser.error("--episodes must be at least 1")
        if args.format == "minari":
            if args.dataset_id is None:
                parser.error(
                    "--format minari needs --dataset-id (namespace/)name-v<version>, e.g. sb3_forger/cartpole-medium-v0"
                )
            if args.out is not None:
                parser.error("--format minari writes to the local Minari root by --dataset-id: drop --out")
            if args.ref_episodes < 0:
                parser.error("--ref-episodes must be at least 0")
        else:
            if args.out is None:
                parser.error("--out is required (or --format minari --dataset-id ID for a Minari dataset)")
            if args.dataset_id is not None:
                parser.error(f"--dataset-id is only for --format minari (this run writes --format {args.format} to --out)")
    if args.command == "inspect-demos" and args.bins < 1:
        parser.error("--bins must be at least 1")
    try:
        if args.command == "collect-demos":
            return _collect(args)
        return _inspect(args)
    except (_UsageError, DemonstrationFileError, zipfile.BadZipFile) as err:
        status, message = 2, str(err)
    except FileExistsError as err:  # an existing dataset without --overwrite (tiers says so)
        status, message = 1, str(err)
    except OSError as err:  # a file that cannot be read or written, found while working
        status, message = 2, str(err)
    except (ValueError, ImportError) as err:
        status, message = 1, str(err)
    # one line: the errors of some libraries span several
    print(f"sb3-forger {args.command}: error: {' '.join(message.split())}", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
