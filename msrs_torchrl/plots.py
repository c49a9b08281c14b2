"""Figures: training curves (the paper's figures 5 and 6), reconfigurations step by step as
3D cubes (figure 7) and as an animated GIF, and an evaluation summary.

Matplotlib with the Agg backend (no display needed). Command line::

    python -m msrs_torchrl.plots curves RUN_DIR [RUN_DIR ...] [--labels A B ...] [--smooth 5] --out fig.png
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

# Agg (files only, no display), unless the user already chose a backend (MPLBACKEND, or
# pyplot imported first, e.g. in a notebook).
if "matplotlib.pyplot" not in sys.modules and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

__all__ = [
    "CURVE_METRICS",
    "find_scalars_dir",
    "read_scalars",
    "plot_training_curves",
    "plot_reconfiguration",
    "animate_reconfiguration",
    "plot_evaluation_summary",
    "main",
]

#: Panels of :func:`plot_training_curves`, in order, with their axis labels.
CURVE_METRICS = {
    "success_rate": "success rate (training episodes)",
    "episode_reward": "episode reward",
    "loss_qvalue": "Q-value loss",
    "loss_actor": "actor loss",
    "alpha": "entropy temperature alpha",
    "entropy": "policy entropy",
}

# --------------------------------------------------------------------------- training curves


def find_scalars_dir(run_dir) -> Path:
    """The ``scalars`` folder of a training run: ``RUN_DIR/<exp_name>/scalars`` (train.py's
    CSVLogger), or ``RUN_DIR`` itself / ``RUN_DIR/scalars`` when given that directly."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory not found: {run_dir}")
    if run_dir.name == "scalars" and any(run_dir.glob("*.csv")):
        return run_dir
    if (run_dir / "scalars").is_dir():
        return run_dir / "scalars"
    found = sorted(p for p in run_dir.glob("*/scalars") if p.is_dir())
    if not found:
        raise FileNotFoundError(
            f"no training logs in {run_dir}: expected {run_dir}/<exp_name>/scalars/<metric>.csv "
            "(train.py with logger.backend=csv)"
        )
    if len(found) > 1:
        names = ", ".join(p.parent.name for p in found)
        raise ValueError(f"{run_dir} holds several experiments ({names}): pass {run_dir}/<exp_name> instead")
    return found[0]


def read_scalars(run_dir) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every ``<metric>.csv`` (lines ``step,value``) of a run: ``{metric: (steps, values)}``."""
    scalars = find_scalars_dir(run_dir)
    out = {}
    for path in sorted(scalars.glob("*.csv")):
        steps, values = [], []
        for line in path.read_text().splitlines():
            parts = line.strip().split(",")
            if len(parts) < 2:
                continue
            try:
                steps.append(float(parts[0]))
                values.append(float(parts[1]))
            except ValueError:  # a header line
                continue
        if steps:
            order = np.argsort(steps, kind="stable")
            out[path.stem] = (np.asarray(steps)[order], np.asarray(values)[order])
    return out


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` points (shorter at the start)."""
    if window <= 1 or len(values) < 2:
        return values
    cumulative = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (cumulative[idx] - cumulative[lo]) / (idx - lo)


def _default_labels(run_dirs: Sequence[Path]) -> list[str]:
    labels = [p.name or str(p) for p in run_dirs]
    if len(set(labels)) < len(labels):
        labels = [str(p) for p in run_dirs]
    return labels


def plot_training_curves(
    run_dirs,
    labels: Sequence[str] | None = None,
    out_path="training_curves.png",
    smooth: int = 1,
    metrics: Sequence[str] | None = None,
    title: str | None = None,
) -> Path:
    """Training curves of one or several runs, overlaid (ablations: the paper's figures 5, 6).

    ``run_dirs``: train.py run directories (or one). One panel per metric of ``metrics``
    (default :data:`CURVE_METRICS`) that any run logged; x is the epoch. ``smooth > 1``
    draws a trailing moving average over that many epochs on top of the faint raw curve.
    The end-of-training evaluation (``eval_success_greedy`` / ``_sampled``) is marked on the
    success panel. Returns the written path.
    """
    if isinstance(run_dirs, (str, os.PathLike)):
        run_dirs = [run_dirs]
    run_dirs = [Path(p) for p in run_dirs]
    if not run_dirs:
        raise ValueError("plot_training_curves needs at least one run directory")
    if labels is None:
        labels = _default_labels(run_dirs)
    labels = list(labels)
    if len(labels) != len(run_dirs):
        raise ValueError(f"got {len(labels)} labels for {len(run_dirs)} run directories")
    if isinstance(smooth, bool) or not isinstance(smooth, int) or smooth < 1:
        raise ValueError(f"smooth must be an int >= 1 (epochs in the moving average), got {smooth!r}")
    runs = [read_scalars(p) for p in run_dirs]
    wanted = list(metrics) if metrics is not None else list(CURVE_METRICS)
    present = [m for m in wanted if any(m in r for r in runs)]
    if not present:
        raise ValueError(f"none of the metrics {wanted} was logged in {[str(p) for p in run_dirs]}")
    cols = min(3, len(present))
    rows = math.ceil(len(present) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, metric in enumerate(present):
        ax = axes[k // cols][k % cols]
        for i, (run, label) in enumerate(zip(runs, labels)):
            if metric not in run:
                continue
            color = colors[i % len(colors)]
            x, y = run[metric]
            if smooth > 1:
                ax.plot(x, y, color=color, alpha=0.25, linewidth=0.8)
                ax.plot(x, _smooth(y, smooth), color=color, linewidth=1.6, label=label)
            else:
                ax.plot(x, y, color=color, linewidth=1.4, label=label)
            if metric == "success_rate":
                for key, marker, size in (("eval_success_sampled", "o", 45), ("eval_success_greedy", "*", 110)):
                    if key in run:
                        ex, ey = run[key]
                        ax.scatter(ex, ey, color=color, marker=marker, s=size, zorder=3, edgecolors="black",
                                   linewidths=0.5)
        ax.set_xlabel("epoch")
        ax.set_ylabel(CURVE_METRICS.get(metric, metric))
        ax.set_title(metric)
        ax.grid(alpha=0.3)
        if metric == "success_rate":
            ax.set_ylim(-0.02, 1.05)
    for k in range(len(present), rows * cols):
        axes[k // cols][k % cols].axis("off")
    handles, names = axes[0][0].get_legend_handles_labels()
    if any("eval_success_greedy" in r for r in runs) or any("eval_success_sampled" in r for r in runs):
        handles += [
            plt.Line2D([], [], marker="*", color="grey", linestyle="", markersize=10, markeredgecolor="black"),
            plt.Line2D([], [], marker="o", color="grey", linestyle="", markersize=7, markeredgecolor="black"),
        ]
        names += ["final eval, greedy", "final eval, sampled"]
    # As many legend columns as fit the figure's width (long labels wrap onto more rows).
    entry_inches = 0.6 + 0.075 * max(len(name) for name in names)
    ncol = max(1, min(len(names), 6, int(fig.get_figwidth() // entry_inches)))
    fig.legend(handles, names, loc="lower center", ncol=ncol, frameon=False, bbox_to_anchor=(0.5, 0.0))
    if title:
        fig.suptitle(title)
    legend_rows = -(-len(names) // ncol)  # leave room below the panels for every legend row
    fig.tight_layout(rect=(0, (0.07 if rows == 1 else 0.04) * legend_rows, 1, 1))
    return _save(fig, out_path)


def _save(fig, out_path, **kwargs) -> Path:
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=kwargs.pop("dpi", 120), **kwargs)
    plt.close(fig)
    return out_path


# --------------------------------------------------------------------------- 3D cubes

_MODULE_ON_GOAL = "#2ca02c"
_MODULE_OFF_GOAL = "#1f77b4"
_MODULE_MOVING = "#ff7f0e"
_GOAL_EMPTY = (0.84, 0.15, 0.16, 0.14)
_GOAL_EDGE = (0.70, 0.05, 0.05, 0.9)
_DIRECTIONS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def _face(cell, direction) -> list[tuple[float, float, float]]:
    """The unit square of ``cell``'s cube (spanning [c, c + 1]) facing ``direction``."""
    x, y, z = cell
    axis = next(i for i in range(3) if direction[i])
    offset = 1 if direction[axis] > 0 else 0
    others = [i for i in range(3) if i != axis]
    corners = []
    for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):
        point = [x, y, z]
        point[axis] += offset
        point[others[0]] += a
        point[others[1]] += b
        corners.append(tuple(float(v) for v in point))
    return corners


def _as_cells(configuration) -> list[tuple[int, int, int]]:
    array = np.asarray(configuration.tolist() if hasattr(configuration, "tolist") else configuration)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"a configuration must be a list of [x, y, z] cells, got shape {array.shape}")
    return [tuple(int(v) for v in row) for row in array]


def _moving_modules(states: list[list[tuple]], actions) -> list[int | None]:
    """Per state: the module that moved to reach it (None for the start / a no-op).

    From ``actions`` (``i * 48 + k``) when given, else inferred: the one module whose cell
    changed, or module 0 when every other module shifted by the same vector (re-centring)."""
    n = len(states[0])
    out: list[int | None] = [None]
    for t in range(1, len(states)):
        if actions is not None and t - 1 < len(actions) and 0 <= int(actions[t - 1]) < 48 * n:
            out.append(int(actions[t - 1]) // 48 if states[t] != states[t - 1] else None)
            continue
        changed = [i for i in range(n) if states[t][i] != states[t - 1][i]]
        if not changed:
            out.append(None)
        elif len(changed) == 1:
            out.append(changed[0])
        else:
            out.append(0)
    return out


def _limits(states, goal):
    cells = np.array([c for s in states for c in s] + list(goal))
    lo, hi = cells.min(0), cells.max(0) + 1
    centre = (lo + hi) / 2
    half = max((hi - lo).max() / 2, 1.0) + 0.25
    return [(centre[i] - half, centre[i] + half) for i in range(3)], lo, hi


def _draw_state(ax, cells, goal, moving, limits, lo, hi, title=None):
    occupied = set(cells)
    goal_set = set(goal)
    # One collection for every face, so mplot3d depth-sorts them all together (it reorders
    # face and edge colours with the polygons, but not per-face line styles or widths).
    polygons, faces, edges = [], [], []
    for index, cell in enumerate(cells):
        if index == moving:
            color = _MODULE_MOVING
        elif cell in goal_set:
            color = _MODULE_ON_GOAL
        else:
            color = _MODULE_OFF_GOAL
        for d in _DIRECTIONS:
            if (cell[0] + d[0], cell[1] + d[1], cell[2] + d[2]) in occupied:
                continue  # hidden between two modules
            polygons.append(_face(cell, d))
            faces.append(matplotlib.colors.to_rgba(color, 1.0))
            edges.append((0, 0, 0, 1))
    for cell in goal_set - occupied:
        for d in _DIRECTIONS:
            polygons.append(_face(cell, d))
            faces.append(_GOAL_EMPTY)
            edges.append(_GOAL_EDGE)
    collection = Poly3DCollection(polygons, facecolors=faces, edgecolors=edges, linewidths=0.9)
    ax.add_collection3d(collection)
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_zlim(*limits[2])
    ax.set_box_aspect((1, 1, 1), zoom=1.1)
    for axis, (a, b) in zip((ax.xaxis, ax.yaxis, ax.zaxis), zip(lo, hi)):
        ticks = np.arange(a, b) + 0.5  # cube centres, labelled with their cell coordinate
        axis.set_ticks(ticks)
        axis.set_ticklabels([str(int(t - 0.5)) for t in ticks])
    ax.set_xlabel("x", labelpad=-8)
    ax.set_ylabel("y", labelpad=-8)
    ax.set_zlabel("z", labelpad=-8)
    ax.tick_params(labelsize=7, pad=-2)
    ax.view_init(elev=24, azim=-58)
    if title:
        ax.set_title(title, fontsize=9)


def _legend_handles():
    return [
        Patch(facecolor=_MODULE_ON_GOAL, edgecolor="black", label="module on a goal cell"),
        Patch(facecolor=_MODULE_OFF_GOAL, edgecolor="black", label="module off the goal"),
        Patch(facecolor=_MODULE_MOVING, edgecolor="black", label="module that just moved"),
        Patch(facecolor=_GOAL_EMPTY, edgecolor=_GOAL_EDGE, label="empty goal cell (translucent)"),
    ]


def _step_titles(states, goal, moving, actions):
    goal_key = sorted(goal)
    titles = []
    for t, state in enumerate(states):
        done = sorted(state) == goal_key
        if t == 0:
            text = "start"
        else:
            text = f"step {t}"
            if moving[t] is not None:
                move = int(actions[t - 1]) % 48 if actions is not None and t - 1 < len(actions) else None
                angle = "" if move is None else (" 90°" if move < 24 else " 180°")
                text += f": module {moving[t]}{angle}"
            else:
                text += ": no-op"
        if done:
            text += " (goal)"
        titles.append(text)
    return titles


def _prepare(states, goal, actions):
    states = [_as_cells(s) for s in (states.tolist() if hasattr(states, "tolist") else states)]
    if not states:
        raise ValueError("states must hold at least one configuration")
    goal = _as_cells(goal)
    if any(len(s) != len(goal) for s in states):
        raise ValueError("every state must have as many modules as the goal has cells")
    if actions is not None:
        actions = [int(a) for a in (actions.tolist() if hasattr(actions, "tolist") else actions)]
        actions = [a for a in actions if a >= 0]
    moving = _moving_modules(states, actions)
    return states, goal, actions, moving


def plot_reconfiguration(
    states,
    goal,
    out_path="reconfiguration.png",
    actions=None,
    title: str | None = None,
    columns: int | None = None,
) -> Path:
    """A reconfiguration step by step as 3D cubes, one panel per configuration.

    ``states``: the configurations visited ``(T + 1, n, 3)`` (module 0's frame, e.g. from
    :func:`msrs_torchrl.evaluation.replay_states`); ``goal``: its ``n`` goal cells;
    ``actions``: the global actions taken (optional; names the moving module and the angle,
    otherwise the mover is inferred). Modules are solid cubes (green on a goal cell, blue
    off it, orange for the one that just moved); empty goal cells are translucent red with
    dashed edges. Returns the written path.
    """
    states, goal, actions, moving = _prepare(states, goal, actions)
    count = len(states)
    cols = columns or min(count, 5)
    rows = math.ceil(count / cols)
    top, bottom = (0.55 if title else 0.1), 0.45  # inches for the title and the legend
    height = 3.3 * rows + top + bottom
    fig = plt.figure(figsize=(3.3 * cols, height))
    limits, lo, hi = _limits(states, goal)
    titles = _step_titles(states, goal, moving, actions)
    for t, state in enumerate(states):
        ax = fig.add_subplot(rows, cols, t + 1, projection="3d")
        _draw_state(ax, state, goal, moving[t], limits, lo, hi, titles[t])
    fig.legend(handles=_legend_handles(), loc="lower center", ncol=4, frameon=False, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.02, right=0.98, top=1 - top / height, bottom=bottom / height,
                        wspace=0.12, hspace=0.12)
    return _save(fig, out_path)


def animate_reconfiguration(
    states,
    goal,
    out_path_gif="reconfiguration.gif",
    actions=None,
    title: str | None = None,
    fps: float = 1.5,
    hold_last: int = 2,
) -> Path:
    """The same reconfiguration as an animated GIF (matplotlib's ``PillowWriter``), one frame
    per configuration, the last held for ``hold_last`` extra frames."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    states, goal, actions, moving = _prepare(states, goal, actions)
    limits, lo, hi = _limits(states, goal)
    titles = _step_titles(states, goal, moving, actions)
    fig = plt.figure(figsize=(4.6, 5.0))
    ax = fig.add_subplot(projection="3d")
    fig.legend(handles=_legend_handles(), loc="lower center", ncol=2, frameon=False, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.0, right=1.0, top=0.9, bottom=0.1)
    frames = list(range(len(states))) + [len(states) - 1] * max(hold_last, 0)

    def draw(t):
        ax.cla()
        _draw_state(ax, states[t], goal, moving[t], limits, lo, hi, titles[t])
        return []

    animation = FuncAnimation(fig, draw, frames=frames, blit=False)
    out_path_gif = Path(out_path_gif)
    out_path_gif.parent.mkdir(parents=True, exist_ok=True)
    animation.save(out_path_gif, writer=PillowWriter(fps=fps), dpi=100)
    plt.close(fig)
    return out_path_gif


# --------------------------------------------------------------------------- evaluation summary


def plot_evaluation_summary(result: dict, out_path="evaluation.png") -> Path:
    """Success rate per round per mode (with the mean and its 95 % t-interval), and, when the
    planner ran, the distribution of the policy's extra moves over the optimum on its
    successes. ``result``: the dict of ``evaluate.py``'s JSON."""
    summary = result["summary"]
    rounds = result["rounds"]
    has_optimal = rounds and rounds[0].get("optimal_moves") is not None
    fig, axes = plt.subplots(1, 2 if has_optimal else 1, figsize=(11 if has_optimal else 6, 4), squeeze=False)
    ax = axes[0][0]
    colors = {"sampled": "#1f77b4", "greedy": "#d62728"}
    for mode, s in summary.items():
        rates = s["round_success_rates"]
        x = np.arange(1, len(rates) + 1)
        color = colors.get(mode)
        mean = s["success_rate"]["mean"]
        ax.plot(x, rates, marker="o", markersize=4, color=color, label=f"{mode} (mean {mean:.3f})")
        ax.axhline(mean, color=color, linestyle="--", linewidth=1)
        ci = s["success_rate"].get("ci95_t")
        if ci:
            ax.axhspan(ci[0], ci[1], color=color, alpha=0.12)
    ax.set_xlabel("round")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_ylabel("success rate")
    ax.set_title("success rate per round (band: 95% t-interval)")
    low = min(min(s["round_success_rates"]) for s in summary.values())
    ax.set_ylim(max(0.0, low - 0.05), 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    if has_optimal:
        ax = axes[0][1]
        width = 0.8 / max(len(summary), 1)
        all_extra = {}
        for mode in summary:
            extra = []
            for r in rounds:
                for ok, moves, best in zip(r[mode]["success"], r[mode]["moves"], r["optimal_moves"]):
                    if ok:
                        extra.append(moves - best)
            all_extra[mode] = extra
        top = max((max(e) for e in all_extra.values() if e), default=0)
        bins = np.arange(0, top + 1)
        for k, (mode, extra) in enumerate(all_extra.items()):
            counts = np.array([sum(1 for e in extra if e == b) for b in bins], dtype=float)
            fractions = counts / max(len(extra), 1)
            ax.bar(bins + (k - (len(all_extra) - 1) / 2) * width, fractions, width=width,
                   color=colors.get(mode), label=mode)
        ax.set_xticks(bins[:: -(-len(bins) // 12)])  # at most 12 labels, so they never overlap
        ax.set_xlabel("policy moves - optimal moves (successes)")
        ax.set_ylabel("fraction of successes")
        ax.set_title("optimality gap against the exact planner")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    settings = result.get("settings", {})
    if settings:
        fig.suptitle(
            f"{settings.get('num_modules')} modules, {settings.get('rounds')} rounds x "
            f"{settings.get('goals_per_round')} goals ({settings.get('goal_source')})", fontsize=10
        )
    fig.tight_layout()
    return _save(fig, out_path)


# --------------------------------------------------------------------------- command line


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m msrs_torchrl.plots", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    curves = sub.add_parser("curves", help="training curves of one or several train.py runs, overlaid")
    curves.add_argument("run_dirs", nargs="+", help="train.py run directories (holding <exp_name>/scalars/*.csv)")
    curves.add_argument("--labels", nargs="+", default=None, help="one legend label per run directory")
    curves.add_argument("--out", default="training_curves.png", help="output image (PNG, PDF, SVG)")
    curves.add_argument("--smooth", type=int, default=1, help="moving-average window in epochs (1: raw)")
    curves.add_argument("--metrics", nargs="+", default=None, help=f"panels (default: {' '.join(CURVE_METRICS)})")
    curves.add_argument("--title", default=None, help="figure title")
    args = parser.parse_args(argv)
    try:
        path = plot_training_curves(args.run_dirs, labels=args.labels, out_path=args.out, smooth=args.smooth,
                                    metrics=args.metrics, title=args.title)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
