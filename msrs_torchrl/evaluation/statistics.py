"""Statistics of an evaluation: confidence intervals and the per-mode summary of rounds."""

from __future__ import annotations

import math

import scipy.stats

__all__ = ["wilson_interval", "t_interval", "mean", "std", "summarise_mode"]


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (all episodes pooled): always inside
    ``[0, 1]``, ``0`` exactly at no successes and ``1`` exactly at all (the normal-approximation
    interval ``p ± z·se`` leaves ``[0, 1]`` near the bounds, and is empty at them)."""
    if trials <= 0:
        return (float("nan"), float("nan"))
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, trials={trials}], got {successes}")
    z = float(scipy.stats.norm.ppf(0.5 + confidence / 2))
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return (low, high)


def t_interval(values, confidence: float = 0.95, bounds: tuple[float, float] | None = None) -> tuple[float, float] | None:
    """Student-t interval for the mean of per-round values (None for fewer than 2 rounds).

    ``bounds``: the range the mean cannot leave, ``(0, 1)`` for a share such as the per-round
    success rates; the interval is cut to it (``[0.996, 1.001]`` becomes ``[0.996, 1.0]``).
    The cut keeps the coverage: a true mean inside the bounds lies in the cut interval exactly
    when it lies in the whole one."""
    values = [float(v) for v in values]
    if len(values) < 2:
        return None
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
    half = float(scipy.stats.t.ppf(0.5 + confidence / 2, len(values) - 1)) * std / math.sqrt(len(values))
    low, high = mean - half, mean + half
    if bounds is not None:
        low, high = max(bounds[0], low), min(bounds[1], high)
    return (low, high)


def mean(values) -> float | None:
    values = list(values)
    return float(sum(values) / len(values)) if values else None


def std(values) -> float | None:
    values = [float(v) for v in values]
    if len(values) < 2:
        return 0.0 if values else None
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


def summarise_mode(per_round: list[dict], rounds: list[dict], max_steps: int) -> dict:
    """One mode's summary over rounds: success statistics, steps and moves on successes, the
    optimality gap against the planner's lengths (when the rounds hold them), moves over the
    rounds' lower bounds (when they hold those) and timing."""
    rates = [r["success_rate"] for r in per_round]
    successes = sum(sum(r["success"]) for r in per_round)
    episodes = sum(len(r["success"]) for r in per_round)
    steps, moves, optimal, ratios, optimal_hits, bounds = [], [], [], [], [], []
    for result, info in zip(per_round, rounds):
        for i, ok in enumerate(result["success"]):
            if not ok:
                continue
            steps.append(result["steps"][i])
            moves.append(result["moves"][i])
            if info.get("optimal_moves") is not None:
                best = info["optimal_moves"][i]
                optimal.append(best)
                ratios.append(result["moves"][i] / best)
                optimal_hits.append(result["moves"][i] == best)
            if info.get("lower_bound_moves") is not None:
                bounds.append(info["lower_bound_moves"][i])
    t_ci = t_interval(rates, bounds=(0.0, 1.0))  # a share: the interval stays in [0, 1]
    summary = {
        "round_success_rates": rates,
        "success_rate": {
            "mean": mean(rates),
            "std": std(rates),
            "ci95_t": list(t_ci) if t_ci is not None else None,
            "pooled": successes / episodes,
            "ci95_wilson": list(wilson_interval(successes, episodes)),
            "successes": successes,
            "episodes": episodes,
        },
        "steps_on_success": {"mean": mean(steps), "max": max(steps) if steps else None},
        "moves_on_success": {"mean": mean(moves), "max": max(moves) if moves else None},
        "timing": {
            "batch_time_s": [r["time_s"] for r in per_round],
            "per_goal_s": sum(r["time_s"] for r in per_round) / episodes,
        },
    }
    if optimal:
        summary["optimality"] = {
            "successes_compared": len(optimal),
            "mean_ratio": mean(ratios),
            "max_ratio": max(ratios),
            "mean_moves": mean(moves),
            "mean_optimal": mean(optimal),
            "optimal_fraction": mean(optimal_hits),
        }
    else:
        summary["optimality"] = None
    # moves / lower bound >= moves / optimum: an upper bound on the gap where the optimum is unknown
    summary["lower_bound"] = {
        "successes_compared": len(bounds),
        "mean_moves": mean(moves),
        "mean_lower_bound": mean(bounds),
        "mean_ratio": mean(m / max(b, 1) for m, b in zip(moves, bounds)),
    } if bounds else None
    return summary
