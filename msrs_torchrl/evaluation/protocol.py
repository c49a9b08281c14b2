"""The paper's test protocol: rounds of start/goal pairs, every action-selection mode on the
same pairs, success statistics, and the optimal number of moves from the exact planner."""

from __future__ import annotations

import time

import torch
import tqdm

from msrs_torchrl import lattice
from msrs_torchrl.evaluation.pairs import draw_pairs
from msrs_torchrl.evaluation.rollout import run_episodes
from msrs_torchrl.evaluation.statistics import mean, summarise_mode
from msrs_torchrl.planning import moves_lower_bound, shortest_path

__all__ = ["EVALUATION_FORMAT", "OptimalLengths", "evaluate_policy"]

#: ``format`` field of the JSON written by ``evaluate.py``.
EVALUATION_FORMAT = "msrs-torchrl/evaluation-v1"


def _cell_set_key(cells: torch.Tensor) -> tuple[int, ...]:
    return tuple(lattice.cell_keys(cells).sort().values.tolist())


class OptimalLengths:
    """Shortest plan lengths from the exact planner (``planner.shortest_path``), cached per
    distinct (start cell set, goal cell set): with module 0 at the origin, the length
    depends on the cell sets only, not on the labels of modules 1..n-1. ``plan_times``:
    the wall time of every plan actually computed."""

    def __init__(self):
        self.cache: dict[tuple, int] = {}
        self.plan_times: list[float] = []

    def length(self, start: torch.Tensor, goal: torch.Tensor) -> int:
        key = (_cell_set_key(start), _cell_set_key(goal))
        if key not in self.cache:
            began = time.perf_counter()
            self.cache[key] = len(shortest_path(start, goal))
            self.plan_times.append(time.perf_counter() - began)
        return self.cache[key]

    def lengths(self, starts: torch.Tensor, goals: torch.Tensor) -> list[int]:
        return [self.length(s, g) for s, g in zip(starts, goals)]


def evaluate_policy(
    policy,
    num_modules: int,
    max_steps: int,
    rounds: int = 20,
    goals: int = 100,
    seed: int = 0,
    goal_sampler: str = "growth",
    start: str = "line",
    pairs: tuple[torch.Tensor, torch.Tensor] | None = None,
    modes=("sampled", "greedy"),
    planner: bool = True,
    latency_goals: int = 10,
    invalid_action: str = "raise",
    device: str = "cpu",
    progress: bool = False,
    beam_width: int = 512,
) -> dict:
    """The paper's test protocol: ``rounds`` rounds of ``goals`` goals, each run with every
    action-selection mode in ``modes`` on the same goals, optionally next to the exact
    planner. Returns a JSON-ready dict (``evaluate.py`` adds the checkpoint and figures):

    * ``rounds``: per round its ``seed`` (of the sampled actions), ``starts``, ``goals``,
      ``optimal_moves`` (or None), ``lower_bound_moves`` (without the planner:
      :func:`~msrs_torchrl.planning.moves_lower_bound`, else None), and per mode ``success``, ``steps`` and ``moves`` per goal
      (steps/moves are None for failures), ``success_rate`` and ``time_s`` (batched run);
    * ``summary``: per mode the per-round rates, their mean, std (ddof 1) and 95 %
      t-interval over rounds, the pooled rate with its 95 % Wilson interval over all
      episodes, steps and moves on successes, the optimality gap against the planner (or
      moves over the lower bound, an upper bound on moves / optimum), and time per goal;
    * ``planner``: distinct plans computed, time per plan;
    * ``latency``: single-goal plan time of the policy (one goal per batch) per mode.

    ``pairs`` (``starts, goals`` of ``(P, n, 3)``) replaces the generated goals: every round
    runs all pairs (rounds then differ only in the sampled actions). ``modes`` may be any of
    :data:`~msrs_torchrl.config.MODES`: besides the default two, ``loop_free`` and its rule variants
    (``guarded``, ``opening``, ``loop_free_sampled``, ``guarded_sampled``, ``opening_sampled``) and ``search`` (policy-guided beam search of ``beam_width``; see
    :func:`~msrs_torchrl.evaluation.run_episodes`).
    """
    generator = torch.Generator().manual_seed(int(seed))
    cache = OptimalLengths() if planner else None
    round_info: list[dict] = []
    per_mode: dict[str, list[dict]] = {m: [] for m in modes}
    bar = tqdm.tqdm(range(rounds), desc="rounds", disable=not progress)
    for r in bar:
        if pairs is not None:
            starts, round_goals = pairs
        else:
            starts, round_goals = draw_pairs(num_modules, goals, generator, goal_sampler, start)
        round_seed = int(seed) * 1000 + r + 1
        info = {
            "round": r,
            "seed": round_seed,
            "starts": starts.tolist(),
            "goals": round_goals.tolist(),
            "optimal_moves": cache.lengths(starts, round_goals) if cache is not None else None,
            # without the exact planner, a lower bound on the optimum bounds moves / optimum
            "lower_bound_moves": moves_lower_bound(starts, round_goals).tolist() if cache is None else None,
        }
        for mode in modes:
            began = time.perf_counter()
            result = run_episodes(
                policy, starts, round_goals, max_steps, mode=mode, seed=round_seed,
                device=device, invalid_action=invalid_action, beam_width=beam_width,
            )
            elapsed = time.perf_counter() - began
            ok = result.success.tolist()
            entry = {
                "success": ok,
                "steps": [int(s) if o else None for s, o in zip(result.steps.tolist(), ok)],
                "moves": [int(m) if o else None for m, o in zip(result.moves.tolist(), ok)],
                "actions": result.actions.tolist(),
                "success_rate": result.success_rate,
                "time_s": elapsed,
            }
            per_mode[mode].append(entry)
            info[mode] = entry
        round_info.append(info)
        bar.set_postfix({m: f"{per_mode[m][-1]['success_rate']:.3f}" for m in modes})
    bar.close()

    summary = {m: summarise_mode(per_mode[m], round_info, max_steps) for m in modes}
    latency = {}
    if latency_goals:
        first = round_info[0]
        count = min(latency_goals, len(first["goals"]))
        for mode in modes:
            times = []
            for i in range(count):
                s = torch.tensor(first["starts"][i])[None]
                g = torch.tensor(first["goals"][i])[None]
                began = time.perf_counter()
                run_episodes(policy, s, g, max_steps, mode=mode, seed=i,
                             device=device, invalid_action=invalid_action, beam_width=beam_width)
                times.append(time.perf_counter() - began)
            times.sort()
            latency[mode] = {"goals": count, "mean_s": mean(times), "median_s": times[len(times) // 2]}
    planner_info = None
    if cache is not None:
        optimal_all = [m for info in round_info for m in info["optimal_moves"]]
        planner_info = {
            "distinct_plans": len(cache.plan_times),
            "time_per_plan_s": mean(cache.plan_times),
            "total_time_s": sum(cache.plan_times),
            "mean_optimal_moves": mean(optimal_all),
            "max_optimal_moves": max(optimal_all),
            "optimal_exceeds_max_steps": sum(m > max_steps for m in optimal_all),
        }
    return {
        "rounds": round_info,
        "summary": summary,
        "planner": planner_info,
        "latency": latency,
    }
