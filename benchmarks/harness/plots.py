"""
Learning-curve plots of benchmark runs, in the style of the ForgER paper.

One PNG per ``(experiment, env, demos)`` group: x is env steps, y the evaluation return. Every method that acts in
the environment is drawn as the mean over its seeds with a shaded 95% percentile bootstrap band of that mean (with
one seed, the line alone); offline methods (BC, whose curve is a single point before any env step) as a dotted
horizontal line at their IQM; the demonstrations' mean return as a dashed horizontal line. The legend gives each
method's number of seeds.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot), so plotting needs no display, does not change
the caller's matplotlib backend and leaks no global figure state.
"""

import os
import re
from typing import Any, Dict, List, Mapping, Optional, Sequence

from harness.aggregate import (
    DEFAULT_CONFIDENCE,
    DEFAULT_REPS,
    DEFAULT_SEED,
    GroupKey,
    aggregate_curve,
    group_keys,
    group_runs,
    iqm,
    loss_version,
    tier_name,
)

__all__ = ["COLOR_ORDER", "legend_label", "method_color", "plot_all", "plot_filename", "plot_group", "plot_item_success"]

COLOR_ORDER = (
    "forger",
    "forger-d500",
    "forger-d2500",
    "forget-at-once",
    "constant-0.5",
    "constant-0.1",
    "dqfd",
    "dqn",
    "sqil",
    "bc",
    "gail",
    # added later: at the end, so that the methods above keep the colours of the plots made before
    "forger-no-demos",
    "forger-imitation-fix",
    "forger-weights-fix",
    "forger-neither-fix",
)
"""The order in which methods take the colours of tab20."""


def method_color(method: str) -> Any:
    """
    :param method: A method name.
    :return: Its colour, the same in every plot (tab20 by :data:`COLOR_ORDER`, other methods after).
    """
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    index = COLOR_ORDER.index(method) if method in COLOR_ORDER else len(COLOR_ORDER) + sum(map(ord, method)) % 8
    # even entries of tab20 are its saturated colours: use them first
    return cmap((2 * index) % 20 + (2 * index) // 20)


def plot_filename(group: GroupKey) -> str:
    """
    :param group: ``(experiment, env, demos)``.
    :return: A file name safe on every OS, e.g. ``tiers__LunarLander-v2__lunarlander-high.png``.
    """
    parts = [group[0], group[1], group[2] or "no-demos"]
    return "__".join(re.sub(r"[^A-Za-z0-9._-]+", "_", part) for part in parts) + ".png"


def legend_label(method: str, runs: Sequence[Mapping[str, Any]]) -> str:
    """
    :param method: A method name.
    :param runs: Its runs in the plot (one cell).
    :return: ``"<label> (<n> seeds)"``, with the loss version for ForgER-family methods:
        ``"DQfD (5 seeds, loss v1)"``.
    """
    versions = sorted({v for v in (loss_version(r) for r in runs) if v is not None})
    loss = f", loss {'/'.join(f'v{v}' for v in versions)}" if versions else ""
    return f"{runs[0].get('method_label') or method} ({len(runs)} seed{'s' if len(runs) != 1 else ''}{loss})"


def plot_group(
    group: GroupKey,
    runs_by_method: Mapping[str, Sequence[Mapping[str, Any]]],
    path: str,
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
) -> str:
    """
    Draw the learning curves of one group and save them as a PNG.

    :param group: ``(experiment, env, demos)``, for the title.
    :param runs_by_method: Method name to its runs (see :func:`harness.aggregate.group_runs`).
    :param path: Where to write the PNG (its folder is created).
    :param reps: Bootstrap resamples of the bands.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the bands.
    :return: ``path``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    demo_return: Optional[float] = None
    for method, runs in runs_by_method.items():
        if not runs:
            continue
        color = method_color(method)
        label = legend_label(method, runs)
        if any(r.get("offline") for r in runs):
            ax.axhline(
                iqm([r["final_return"] for r in runs]), color=color, linestyle=":", linewidth=2.0, label=f"{label}, IQM"
            )
        else:
            curve = aggregate_curve(runs, reps=reps, seed=seed, confidence=confidence)
            ax.plot(curve["timesteps"], curve["mean"], color=color, linewidth=1.8, label=label)
            if len(runs) > 1:
                ax.fill_between(curve["timesteps"], curve["ci_low"], curve["ci_high"], color=color, alpha=0.2, linewidth=0)
        for run in runs:
            if demo_return is None and run.get("demo_return") and run.get("demos") == group[2]:
                demo_return = float(run["demo_return"]["mean"])
    if demo_return is not None:
        ax.axhline(demo_return, color="black", linestyle="--", linewidth=1.2, label=f"demonstrations ({demo_return:.1f})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(f"{group[1]}, {tier_name(group[2])} ({group[0]})")
    ax.grid(True, alpha=0.3)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    if ax.get_legend_handles_labels()[0]:
        # outside the axes: with eight or more methods an inside legend hides the curves
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    return path


def plot_all(
    runs: Sequence[Mapping[str, Any]],
    out_dir: str,
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    confidence: float = DEFAULT_CONFIDENCE,
) -> Dict[GroupKey, str]:
    """
    One PNG per ``(experiment, env, demos)`` group of ``runs``.

    :param runs: Runs (from :func:`harness.aggregate.load_runs`).
    :param out_dir: Folder of the PNGs.
    :param reps: Bootstrap resamples of the bands.
    :param seed: Seed of the resampling.
    :param confidence: Coverage of the bands.
    :return: Group to the path of its PNG.
    """
    paths: Dict[GroupKey, str] = {}
    runs_list: List[Mapping[str, Any]] = list(runs)
    for group in group_keys(runs_list):
        path = os.path.join(out_dir, plot_filename(group))
        paths[group] = plot_group(group, group_runs(runs_list, group), path, reps=reps, seed=seed, confidence=confidence)
    return paths


def plot_item_success(
    rows: Sequence[Mapping[str, Any]],
    items: Sequence[str],
    labels: Sequence[str],
    path: str,
    title: str = "Crafter: episodes that obtained each item",
) -> str:
    """
    A grouped bar chart of per-item success: one group of bars per item, one bar per method (the Crafter table).

    :param rows: One per method: ``label`` (legend text), ``success`` (item -> episodes that obtained it) and
        ``n_episodes`` (the episodes those counts are out of).
    :param items: The items, in the order of the x axis (keys of each row's ``success``).
    :param labels: The x tick label of each item.
    :param path: Where to write the PNG (its folder is created).
    :param title: The title.
    :return: ``path``.
    """
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if len(items) != len(labels):
        raise ValueError(f"{len(items)} items but {len(labels)} labels: give one label per item")
    fig = Figure(figsize=(9.0, 4.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    cmap = colormaps["tab10"]
    width = 0.8 / max(1, len(rows))
    for k, row in enumerate(rows):
        n = max(1, int(row["n_episodes"]))
        shares = [100.0 * float(row["success"].get(item, 0)) / n for item in items]
        positions = [i - 0.4 + width * (k + 0.5) for i in range(len(items))]
        ax.bar(positions, shares, width=width, color=cmap(k % 10), label=f"{row['label']} (n={n})")
    ax.set_xticks(list(range(len(items))))
    ax.set_xticklabels(list(labels), rotation=30, ha="right")
    ax.set_ylabel("episodes that obtained the item (%)")
    ax.set_ylim(0, 105)
    ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)
    if rows:
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    return path
