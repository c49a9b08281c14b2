"""The evaluation summary: success per round per mode and extra moves over the optimum."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from msrs_torchrl.figures.style import save_figure


def plot_evaluation_summary(result: dict, out_path="evaluation.png") -> Path:
    """Success rate per round per mode (with the mean and its 95 % t-interval), and, when the
    planner ran, the distribution of the policy's extra moves over the optimum on its
    successes. ``result``: the dict of ``evaluate.py``'s JSON."""
    summary = result["summary"]
    rounds = result["rounds"]
    has_optimal = rounds and rounds[0].get("optimal_moves") is not None
    fig, axes = plt.subplots(1, 2 if has_optimal else 1, figsize=(11 if has_optimal else 6, 4), squeeze=False)
    ax = axes[0][0]
    colors = {"sampled": "#1f77b4", "greedy": "#d62728", "loop_free": "#ff7f0e", "search": "#2ca02c"}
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
    return save_figure(fig, out_path)
