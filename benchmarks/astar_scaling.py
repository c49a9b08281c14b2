"""Exact BFS against A* and weighted (focal) A* by module count: time per plan and nodes expanded.

    nice -n 19 python benchmarks/astar_scaling.py --modules 8 9 10 --goals 20 \
        --methods bfs astar wastar --time-limit 120 --out /tmp/astar.json

For each n: ``--goals`` goals from ``--goal-sampler`` (random growth by default, the paper's
protocol) for starts from ``--start`` (the line by default), drawn with ``--seed``; every method
plans the same pairs, one at a time, on one thread:

* ``bfs``: ``planning.shortest_path`` (bidirectional BFS), in a worker process killed at
  ``--time-limit`` seconds; it does not count nodes;
* ``astar``: ``planning.astar.astar_search`` (optimal), stopped by its own ``time_limit``;
* ``wastar``: the same with ``weight = --weight`` (1.1 by default): a plan within ``w`` of the
  optimum and its certificate (``length / proven lower bound``).

Each method is warmed up per n (tables, imports) by an untimed one-move plan. Times are wall
seconds and CPU seconds of the planning process (on a loaded machine the two differ: CPU time
is what the plan cost, wall time what it took). Plans whose length differs from BFS's, where
both finished, are counted as errors. Prints a Markdown table per n; ``--out`` writes every
plan's record and the summaries as JSON.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import time
from pathlib import Path

import torch

from msrs_torchrl import lattice
from msrs_torchrl.evaluation.pairs import draw_pairs
from msrs_torchrl.planning.astar import SearchBudgetExceeded, astar_search
from msrs_torchrl.planning.exact import shortest_path

METHODS = ("bfs", "astar", "wastar")


def _bfs_worker(start, goal):
    torch.set_num_threads(1)
    wall, cpu = time.perf_counter(), time.process_time()
    plan = shortest_path(start, goal)
    return len(plan), time.perf_counter() - wall, time.process_time() - cpu


class BFSPlanner:
    """``shortest_path`` in a worker process, killed at ``time_limit`` seconds."""

    def __init__(self, time_limit: float):
        self.time_limit = time_limit
        self.ctx = mp.get_context("spawn")
        self.pool = self.ctx.Pool(1)
        self.warm: set[int] = set()

    def __call__(self, start, goal) -> dict:
        n = start.shape[0]
        if n not in self.warm:
            self.pool.apply_async(_bfs_worker, (start, _one_move_goal(start))).get()
            self.warm.add(n)
        job = self.pool.apply_async(_bfs_worker, (start, goal))
        began = time.perf_counter()
        try:
            length, wall, cpu = job.get(timeout=self.time_limit)
        except mp.TimeoutError:
            self.pool.terminate()  # the only way to stop a search in flight
            self.pool = self.ctx.Pool(1)
            self.warm.clear()
            return {"solved": False, "wall": time.perf_counter() - began, "cpu": None, "reason": "time limit"}
        return {"solved": True, "length": length, "wall": wall, "cpu": cpu}

    def close(self):
        self.pool.terminate()


def _one_move_goal(start: torch.Tensor) -> torch.Tensor:
    action = int(lattice.valid_action_mask(start[None])[0, :-1].nonzero()[0, 0])
    return lattice.apply_actions(start[None], torch.tensor([action]))[0]


def _astar(start, goal, weight: float, time_limit: float, max_nodes: int) -> dict:
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        result = astar_search(start, goal, weight, time_limit=time_limit, max_nodes=max_nodes)
    except SearchBudgetExceeded as err:
        return {
            "solved": False,
            "wall": time.perf_counter() - wall,
            "cpu": time.process_time() - cpu,
            "expanded": err.nodes_expanded,
            "stored": err.nodes_stored,
            "lower_bound": err.lower_bound,
            "reason": str(err),
        }
    cert = result.certificate
    return {
        "solved": True,
        "length": cert.length,
        "lower_bound": cert.lower_bound,
        "ratio": cert.ratio,
        "wall": time.perf_counter() - wall,
        "cpu": time.process_time() - cpu,
        "expanded": result.nodes_expanded,
        "stored": result.nodes_stored,
    }


def _summary(records: list[dict], key: str) -> dict:
    solved = [r for r in records if r["solved"]]
    out = {"plans": len(records), "solved": len(solved)}
    for field in ("wall", "cpu", "expanded", "stored", "ratio"):
        values = [r[field] for r in solved if r.get(field) is not None]
        if values:
            out[f"{field}_median"] = statistics.median(values)
            out[f"{field}_max"] = max(values)
    if key == "bfs" and len(solved) < len(records):
        out["note"] = "median and max over solved plans only"
    # over all plans, unsolved ones counted at their time (a lower bound on what they need)
    out["wall_median_all"] = statistics.median(r["wall"] for r in records) if records else None
    return out


def _fmt(value, digits=2):
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, nargs="+", default=[6, 8, 9])
    parser.add_argument("--goals", type=int, default=10)
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--weight", type=float, default=1.1, help="the weighted search's bound")
    parser.add_argument("--time-limit", type=float, default=120.0, help="seconds per plan and method")
    parser.add_argument("--max-nodes", type=int, default=4_000_000, help="A*'s node budget")
    parser.add_argument("--start", choices=lattice.START_SAMPLERS, default="line")
    parser.add_argument("--goal-sampler", choices=lattice.GOAL_SAMPLERS, default="growth")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="JSON file for every record")
    args = parser.parse_args()
    torch.set_num_threads(1)

    bfs = BFSPlanner(args.time_limit) if "bfs" in args.methods else None
    report = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "modules": {}}
    try:
        for n in args.modules:
            generator = torch.Generator().manual_seed(args.seed * 1000 + n)
            starts, goals = draw_pairs(n, args.goals, generator, args.goal_sampler, args.start)
            warm_goal = _one_move_goal(starts[0])
            for weight in (1.0, args.weight):
                astar_search(starts[0], warm_goal, weight)
            records: dict[str, list[dict]] = {m: [] for m in args.methods}
            for i, (start, goal) in enumerate(zip(starts, goals)):
                line = []
                for method in args.methods:
                    if method == "bfs":
                        record = bfs(start, goal)
                    else:
                        weight = 1.0 if method == "astar" else args.weight
                        record = _astar(start, goal, weight, args.time_limit, args.max_nodes)
                    record["pair"] = i
                    records[method].append(record)
                    line.append(f"{method} {_fmt(record.get('length'))} {_fmt(record['wall'])}s")
                print(f"n={n} pair {i}: " + " | ".join(line), flush=True)
            # lengths against BFS (and A*'s optimum) where both finished
            optimum = {}
            for method in ("bfs", "astar"):
                for r in records.get(method, []):
                    if r["solved"]:
                        optimum.setdefault(r["pair"], r["length"])
            mismatches = sum(
                1
                for method in ("astar",)
                for r in records.get(method, [])
                if r["solved"] and "bfs" in records and records["bfs"][r["pair"]]["solved"]
                and records["bfs"][r["pair"]]["length"] != r["length"]
            )
            over = sum(
                1
                for r in records.get("wastar", [])
                if r["solved"] and r["pair"] in optimum and r["length"] > args.weight * optimum[r["pair"]] + 1e-9
            )
            summaries = {m: _summary(rs, m) for m, rs in records.items()}
            report["modules"][n] = {"summaries": summaries, "records": records,
                                    "astar_length_errors": mismatches, "wastar_bound_violations": over}
            print(f"\n### n = {n}: {args.start} -> {args.goal_sampler}, {args.goals} goals, "
                  f"limit {args.time_limit:g} s, w = {args.weight:g}\n")
            print("| method | solved | wall median | wall max | CPU median | CPU max | expanded median | expanded max | ratio max |")
            print("|---|---|---|---|---|---|---|---|---|")
            for method, s in summaries.items():
                print(f"| {method} | {s['solved']}/{s['plans']} | {_fmt(s.get('wall_median'))} | {_fmt(s.get('wall_max'))} | "
                      f"{_fmt(s.get('cpu_median'))} | {_fmt(s.get('cpu_max'))} | {_fmt(s.get('expanded_median'))} | "
                      f"{_fmt(s.get('expanded_max'))} | {_fmt(s.get('ratio_max'), 3)} |")
            print(f"\nA* lengths different from BFS: {mismatches}; weighted plans above w x optimum: {over}\n", flush=True)
            if args.out is not None:
                args.out.write_text(json.dumps(report, indent=1))
    finally:
        if bfs is not None:
            bfs.close()


if __name__ == "__main__":
    main()
