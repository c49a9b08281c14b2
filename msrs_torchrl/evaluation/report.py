"""The terminal table of an evaluation."""

from __future__ import annotations

__all__ = ["format_table"]


def format_table(result: dict) -> str:
    """The terminal table of an evaluation result (``evaluate_policy``'s dict, or the JSON)."""
    settings = result.get("settings", {})
    lines = []
    if settings:
        lines.append(
            f"{settings.get('num_modules')} modules, {settings.get('rounds')} rounds x "
            f"{settings.get('goals_per_round')} goals, max_steps={settings.get('max_steps')}, "
            f"goals={settings.get('goal_source')}, seed={settings.get('seed')}"
        )
    header = (
        f"{'mode':<9} {'success mean +- std':>20} {'95% CI (t, rounds)':>20} {'95% CI (Wilson)':>17} "
        f"{'steps':>6} {'moves/opt':>10} {'=opt':>6} {'ms/goal':>8} {'ms/1 goal':>10}"
    )
    lines += [header, "-" * len(header)]
    for mode, s in result["summary"].items():
        rate = s["success_rate"]
        t_ci = rate["ci95_t"]
        t_text = f"[{t_ci[0]:.3f}, {t_ci[1]:.3f}]" if t_ci else "n/a"
        w = rate["ci95_wilson"]
        opt = s.get("optimality")
        ratio = f"{opt['mean_ratio']:.3f}" if opt else "n/a"
        hits = f"{opt['optimal_fraction']:.2f}" if opt else "n/a"
        steps = s["steps_on_success"]["mean"]
        latency = result.get("latency", {}).get(mode)
        latency_text = f"{1000 * latency['median_s']:.2f}" if latency else "n/a"
        steps_text = "n/a" if steps is None else f"{steps:.2f}"
        wilson_text = f"[{w[0]:.3f}, {w[1]:.3f}]"
        lines.append(
            f"{mode:<9} {rate['mean']:>11.4f} +- {rate['std']:<6.4f} {t_text:>20} "
            f"{wilson_text:>17} {steps_text:>6} "
            f"{ratio:>10} {hits:>6} {1000 * s['timing']['per_goal_s']:>8.3f} {latency_text:>10}"
        )
    for mode, s in result["summary"].items():
        opt = s.get("optimality")
        if opt:
            lines.append(
                f"{mode}: mean moves {opt['mean_moves']:.3f} vs mean optimal {opt['mean_optimal']:.3f} "
                f"over {opt['successes_compared']} successes (ratio max {opt['max_ratio']:.2f})"
            )
        bound = s.get("lower_bound")
        if bound:
            lines.append(
                f"{mode}: mean moves {bound['mean_moves']:.3f} vs lower bound {bound['mean_lower_bound']:.3f} "
                f"over {bound['successes_compared']} successes: moves / optimum at most {bound['mean_ratio']:.3f}"
            )
        lines.append(f"{mode} per-round success: " + " ".join(f"{r:.2f}" for r in s["round_success_rates"]))
    planner = result.get("planner")
    if planner:
        lines.append(
            f"planner: {planner['distinct_plans']} distinct plans, {1000 * planner['time_per_plan_s']:.2f} ms/plan, "
            f"mean optimal {planner['mean_optimal_moves']:.3f} moves (max {planner['max_optimal_moves']})"
        )
    return "\n".join(lines)
