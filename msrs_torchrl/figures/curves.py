"""Training curves of one or several ``train.py`` runs (the paper's figures 5 and 6)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from msrs_torchrl.figures.style import save_figure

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
    return save_figure(fig, out_path)
