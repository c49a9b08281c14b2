"""Success against the swept value of a Hydra multirun (:mod:`msrs_torchrl.evaluation.sweep`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from msrs_torchrl.figures.style import plt, save_figure


def _number(value: str) -> float | None:
    try:
        return float(value)
    except ValueError:
        return None


def plot_sweep(keys: Sequence[str], rows: Sequence, out_path="sweep.png") -> Path:
    """One line per evaluation mode: success (mean over seeds, error bars one standard
    deviation) against the swept value; with several swept keys, against their combinations."""
    labels = [", ".join(f"{k}={row.setting[k]}" for k in keys) or "(all runs)" for row in rows]
    numeric = len(keys) == 1 and all(_number(row.setting[keys[0]]) is not None for row in rows)
    order = sorted(range(len(rows)), key=lambda i: _number(rows[i].setting[keys[0]]) if numeric else i)
    xs = [_number(rows[i].setting[keys[0]]) for i in order] if numeric else list(range(len(rows)))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    modes = list(rows[0].success) if rows else []
    for mode in modes:
        means = [100 * rows[i].success[mode][0] for i in order]
        stds = [100 * rows[i].success[mode][1] for i in order]
        ax.errorbar(xs, means, yerr=stds, marker="o", capsize=3, label=mode)
    if numeric:
        ax.set_xlabel(keys[0])
    else:
        ax.set_xticks(xs, [labels[i] for i in order], rotation=20, ha="right")
    seeds = sorted({len(row.seeds) for row in rows})
    ax.set_ylabel("success (%)")
    ax.set_title(f"sweep: mean ± std over {'/'.join(map(str, seeds))} seed(s) per setting")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, out_path)
