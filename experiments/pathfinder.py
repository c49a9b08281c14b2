"""Pathfinder (Modular-Robotics-Group/modular-robotics, the SoCG 2025 media exposition) beside
this project's exact planners on the same start/goal pairs: first a rule check (do its optimal
plan lengths equal ours?), then expansions and time per plan.

    python experiments/pathfinder.py check --pathfinder /work/peers/pathfinder/build/Pathfinder \\
        --modules 4 5 6 7 8 --pairs 30 --out docs/results-data/pathfinder/check.json
    python experiments/pathfinder.py compare --pathfinder /work/peers/pathfinder/build/Pathfinder \\
        --modules 6 8 9 10 --pairs 10 --protocols line:growth random:uniform --time-limit 60 \\
        --out docs/results-data/pathfinder/compare.json

This script builds nothing: ``--pathfinder`` is the path of an already built Pathfinder binary
(``docs/scaling.md`` says how it was built here). It runs unmodified, one process per plan,
under ``--time-limit`` seconds and ``--memory-gb`` of address space, with the binary's
directory as working directory (Pathfinder loads its colour property from ``Module
Properties/`` there) and with a move folder that this script writes: one file, the same two
moves as Pathfinder's own ``Moves/Pivot.json`` (:data:`PIVOT_MOVES`). Pathfinder expands each
2-D pattern into all its rotations and reflections in 3-D, and the two patterns are exactly the
spec's 90-degree pivot (displacement ``D``; pivot ``m+P`` and support ``m+P+D`` occupied;
``m-P``, ``m-P+D``, ``m+D`` free) and 180-degree pivot (displacement ``P+D``; ``m+P`` occupied;
``m-P``, ``m-P+D``, ``m+D``, ``m+2D``, ``m+P+2D``, ``m+P+D`` free). Its movable modules are the
non-articulation points of the face-adjacency graph, our type-C rule.

What differs is the frame and the identity of the modules. Our state is the cell set *in module
0's frame* (module 0 is the reference, its cell is the origin) and a goal is one such set;
Pathfinder's state is a set of absolute cells (with ``--ignore-colors`` or no colours: modules
indistinguishable) and its goal one absolute set. The problems are the same once module 0 has a
colour of its own (red, the others black: Pathfinder then tracks which cell is module 0's) and
the goal is put where module 0 ends: our optimum is the minimum over translations ``t`` of
Pathfinder's optimum to ``goal + t`` with module 0 on the goal's origin cell at ``t``. Each
Pathfinder run is given one ``t``; the variants (``--variants``):

* ``colour_tstar``: module 0 red, goal at ``t*`` = module 0's net displacement in our optimal
  plan (a BFS plan, :func:`msrs_torchrl.planning.shortest_path`). If the move rules match, its
  optimum equals ours exactly: ``<=`` because our plan is a legal Pathfinder plan to that goal,
  ``>=`` because any Pathfinder plan to it is one of ours. The rule check.
* ``colour_t0``: module 0 red, goal at ``t = 0`` (module 0 back on its own start cell): equal to
  ours when some optimal plan of ours returns module 0 home, else longer.
* ``plain_t0``: no colours (``-i``), goal at ``t = 0``: Pathfinder's natural reading of the
  pair; shorter than ours when a plan may leave another module on module 0's cell, longer when
  ours needs to shift the whole shape.
* ``static0``: module 0 static (a ``static`` module in Pathfinder's files, never moves), goal at
  ``t = 0``: the problem restricted to plans that never move module 0. Run with
  ``--static-search`` (BFS by default): with a static module Pathfinder's A* often stops with
  ``HeuristicExcept`` (its heuristic's "help limits" call some reachable cells unreachable, 999).

Start and goal are both translated by one vector so that their union's minimum corner is 0
(Pathfinder places modules at given coordinates plus a margin of ``n`` cells inside a bounded
cube whose side is the union's extent plus ``2 n``); a plan needing more room than that would
show up as a length above ours in ``colour_tstar``.

``check``: per n, ``--pairs`` random starts to uniform goals and ``--pairs`` line starts to
random-growth goals (``draw_pairs``, seeded by ``--seed`` and n); every variant with
Pathfinder's A* (MRSH-1 heuristic; ``--search`` to change), our BFS as the reference. Prints
one table (pairs, and per variant: equal / shorter / longer / failed) and writes every record.

``compare``: per n and ``--protocols`` entry (``START:GOAL``, the start and goal samplers; the
line to random-growth goals by default), ``--pairs`` pairs; on each, our A*
(:func:`msrs_torchrl.planning.astar.astar_search`, weight 1, one thread; its ``seconds`` and
``nodes_expanded``) and Pathfinder's A* on ``colour_tstar`` (``t*`` from our A* plan; add
``--variants colour_tstar colour_t0`` for the goal at ``t = 0`` too). Pathfinder's time is its own "Search completed in N ms" (the search, including
the build of its heuristic's cache, to the millisecond) and the wall time of its process
(start-up, move generation and output included); its expansions are its final "States
Processed". Medians and maxima are over the pairs that both solved with equal lengths.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from msrs_torchrl import lattice
from msrs_torchrl.evaluation.pairs import draw_pairs
from msrs_torchrl.lattice.geometry import MOVE_DISPLACEMENTS, MOVES_PER_MODULE
from msrs_torchrl.planning.astar import SearchBudgetExceeded, astar_search, heuristic_lower_bounds
from msrs_torchrl.planning.exact import shortest_path

#: Pathfinder's own ``Moves/Pivot.json`` (commit fc8e6ad), written to the move folder it is given.
#: Per 2-D pattern (rows y, columns x): ``?`` the module, ``!`` where it ends (must be free),
#: ``x`` must be free, ``#`` must be occupied; ``permGen`` adds every rotation and reflection.
PIVOT_MOVES = {
    "moves": [
        {"name": "Corner Pivot", "order": 2, "def": [["xx", "?xx", "#!x"]], "permGen": True,
         "animSeq": [["pivot+y", [1, 1, 0]]]},
        {"name": "Pivot", "order": 2, "def": [["xx", "?!", "##"]], "permGen": True,
         "animSeq": [["pivot+y", [1, 0, 0]]]},
    ]
}

VARIANTS = ("colour_tstar", "colour_t0", "plain_t0", "static0")


def module0_displacement(start: torch.Tensor, actions: list[int]) -> list[int]:
    """Module 0's net displacement in world coordinates along a plan of global actions
    (our configurations are re-centred on module 0 after every move)."""
    shift = torch.zeros(3, dtype=torch.int64)
    for a in actions:
        if a // MOVES_PER_MODULE == 0:
            shift += MOVE_DISPLACEMENTS[a % MOVES_PER_MODULE].long()
    return shift.tolist()


def world_goal(start: torch.Tensor, actions: list[int]) -> torch.Tensor:
    """The world cells (start's frame) after a plan: replays the actions without re-centring."""
    cells = start.clone().long()
    for a in actions:
        i, k = divmod(a, MOVES_PER_MODULE)
        if i < cells.shape[0]:
            cells[i] += MOVE_DISPLACEMENTS[k].long()
    return cells


def _module(cell, static=False, colour=None) -> dict:
    out = {"position": [int(c) for c in cell], "static": bool(static)}
    if colour is not None:
        out["properties"] = {"colorProperty": {"color": colour}}
    return out


def pathfinder_files(start: torch.Tensor, goal: torch.Tensor, t: list[int], variant: str) -> tuple[dict, dict]:
    """Pathfinder's initial and final JSON for our ``start`` (module 0 first, at the origin) and
    ``goal`` (cells in module 0's frame) placed at world shift ``t``."""
    start = start.long()
    goal_world = goal.long() + torch.tensor(t)
    origin = torch.cat([start, goal_world]).min(0).values  # one translation for both files
    s, g = (start - origin).tolist(), (goal_world - origin).tolist()
    home = [int(x) for x in (torch.tensor(t) - origin).tolist()]  # module 0's goal cell
    coloured = variant.startswith("colour")
    static = variant == "static0"
    init = [_module(c, static=static and i == 0, colour=(("red" if i == 0 else "black") if coloured else None))
            for i, c in enumerate(s)]
    fin = [_module(c, static=static and c == home,
                   colour=(("red" if c == home else "black") if coloured else None)) for c in g]
    return {"order": 3, "modules": init}, {"order": 3, "modules": fin}


_DEPTH = re.compile(r"(?:A\*|BDA\*|BFS|BDBFS) Final Depth: (\d+)")
_PROCESSED = re.compile(r"States Processed: (\d+)")
_DISCOVERED = re.compile(r"States Discovered: (\d+)")
_MS = re.compile(r"Search completed in (\d+) ms")
_ESTIMATE = re.compile(r"Estimated Final Depth(?: from Start)?: (\d+)")


def _limit_memory(gb: float):
    def apply():
        limit = int(gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    return apply


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_pathfinder(binary: Path, start, goal, t, variant, search, time_limit, memory_gb, workdir: Path) -> dict:
    """One Pathfinder process on one pair; returns its length, expansions and times."""
    init, fin = pathfinder_files(start, goal, t, variant)
    (workdir / "pair_initial.json").write_text(json.dumps(init))
    (workdir / "pair_final.json").write_text(json.dumps(fin))
    cmd = [str(binary), "-I", str(workdir / "pair_initial.json"), "-F", str(workdir / "pair_final.json"),
           "-e", str(workdir / "pair.scen"), "-a", str(workdir / "pair_analysis.json"),
           "-m", str(workdir / "moves"), "-s", search]
    if variant == "plain_t0":
        cmd.insert(1, "-i")
    began, cpu = time.perf_counter(), _children_cpu()
    try:
        done = subprocess.run(cmd, cwd=binary.parent, capture_output=True, timeout=time_limit,
                              preexec_fn=_limit_memory(memory_gb))
    except subprocess.TimeoutExpired:
        return {"solved": False, "reason": "time limit", "wall": time.perf_counter() - began}
    wall = time.perf_counter() - began
    text = done.stdout.decode("utf-8", "replace") + done.stderr.decode("utf-8", "replace")
    depth = _DEPTH.findall(text)
    record = {"wall": wall, "cpu": _children_cpu() - cpu, "rc": done.returncode}
    ms = _MS.findall(text)
    if ms:
        record["search_s"] = int(ms[-1]) / 1000
    if not depth:
        tail = " ".join(line for line in text.splitlines()[-3:] if line.strip())
        if "HeuristicExcept" in text or "non-consistent" in text:
            reason = "HeuristicExcept: its heuristic rose above the true distance (not admissible here)"
        elif "bad_alloc" in text:
            reason = "memory limit"
        elif "exhausted" in text:
            reason = "search exhausted without a path"
        else:
            reason = f"exit {done.returncode}: {tail[-200:]}"
        record.update(solved=False, reason=reason)
        return record
    record.update(solved=True, length=int(depth[-1]))
    estimates = _ESTIMATE.findall(text)
    if estimates:  # the first: depth 0 + h(start), its heuristic's value at the start
        record["h_start"] = int(estimates[0])
    processed, discovered = _PROCESSED.findall(text), _DISCOVERED.findall(text)
    if processed:
        record["expanded"] = int(processed[-1])
    if discovered:
        record["discovered"] = int(discovered[-1])
    return record


def ours_bfs(start, goal) -> dict:
    wall = time.perf_counter()
    actions = shortest_path(start, goal)
    return {"solved": True, "length": len(actions), "wall": time.perf_counter() - wall,
            "t_star": module0_displacement(start, actions), "actions": actions}


def ours_astar(start, goal, time_limit, max_nodes) -> dict:
    h_start = int(heuristic_lower_bounds(start, goal))
    wall, cpu = time.perf_counter(), time.process_time()
    try:
        result = astar_search(start, goal, 1.0, time_limit=time_limit, max_nodes=max_nodes)
    except SearchBudgetExceeded as err:
        return {"solved": False, "reason": str(err), "wall": time.perf_counter() - wall,
                "cpu": time.process_time() - cpu, "expanded": err.nodes_expanded, "lower_bound": err.lower_bound,
                "h_start": h_start}
    return {"solved": True, "length": result.certificate.length, "wall": time.perf_counter() - wall,
            "cpu": time.process_time() - cpu, "h_start": h_start,
            "search_s": result.seconds, "expanded": result.nodes_expanded, "stored": result.nodes_stored,
            "t_star": module0_displacement(start, result.actions), "actions": result.actions}


def _stats(values) -> dict:
    values = [v for v in values if v is not None]
    if not values:
        return {}
    return {"median": statistics.median(values), "max": max(values), "count": len(values)}


def _protocols(args) -> list[tuple[str, str]]:
    if args.command == "check":
        return [("random", "uniform"), ("line", "growth")]
    out = []
    for item in args.protocols:
        start, _, goal = item.partition(":")
        if start not in lattice.START_SAMPLERS or goal not in lattice.GOAL_SAMPLERS:
            sys.exit(f"--protocols takes START:GOAL with START in {lattice.START_SAMPLERS} and GOAL in "
                     f"{lattice.GOAL_SAMPLERS}, got {item!r}")
        out.append((start, goal))
    return out


def _check_plan(start, goal, actions) -> None:
    """Our plan replays legally to the goal, and its world end is goal + t*."""
    cells = start[None]
    for a in actions:
        assert bool(lattice.valid_action_mask(cells)[0, a]), "illegal action in our plan"
        cells = lattice.apply_actions(cells, torch.tensor([a]))
    assert bool(lattice.matches_goal(cells, goal[None])[0]), "our plan misses the goal"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=("check", "compare"))
    parser.add_argument("--pathfinder", type=Path, required=True, help="path of a built Pathfinder binary")
    parser.add_argument("--modules", type=int, nargs="+", default=[4, 5, 6])
    parser.add_argument("--pairs", type=int, default=10, help="pairs per n (check: per n and protocol)")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=None,
                        help="check: all four by default; compare: colour_tstar")
    parser.add_argument("--search", default="A*", help="Pathfinder's search (A*, BDA*, BFS, BDBFS)")
    parser.add_argument("--static-search", default="BFS",
                        help="Pathfinder's search for static0 (its A* stops on a HeuristicExcept there)")
    parser.add_argument("--protocols", nargs="+", default=["line:growth"], metavar="START:GOAL",
                        help="compare's pairs: start and goal samplers, e.g. line:growth random:uniform")
    parser.add_argument("--time-limit", type=float, default=60.0, help="seconds per plan and planner")
    parser.add_argument("--memory-gb", type=float, default=6.0, help="Pathfinder's address-space limit")
    parser.add_argument("--max-nodes", type=int, default=4_000_000, help="our A*'s node budget")
    parser.add_argument("--give-up", type=int, default=3,
                        help="per n and variant, stop running Pathfinder after this many time-outs "
                             "(or memory-outs) in a row")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="JSON file for every record")
    args = parser.parse_args()
    torch.set_num_threads(1)
    binary = args.pathfinder.resolve()
    if not binary.is_file() or not os.access(binary, os.X_OK):
        sys.exit(f"no Pathfinder binary at {binary}")
    variants = args.variants or (list(VARIANTS) if args.command == "check" else ["colour_tstar"])
    report = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
              "variants": variants, "modules": {}}
    with tempfile.TemporaryDirectory(prefix="pathfinder_") as tmp:
        workdir = Path(tmp)
        (workdir / "moves").mkdir()
        (workdir / "moves" / "Pivot.json").write_text(json.dumps(PIVOT_MOVES, indent=1))
        for n in args.modules:
            per_n = {}
            for start_kind, goal_kind in _protocols(args):
                generator = torch.Generator().manual_seed(args.seed * 1000 + n)
                starts, goals = draw_pairs(n, args.pairs, generator, goal_kind, start_kind)
                if args.command == "compare":  # warm-up: tables, imports
                    astar_search(starts[0], lattice.apply_actions(
                        starts[0][None], lattice.valid_action_mask(starts[0][None])[0, :-1].nonzero()[:1, 0])[0])
                records, failures = [], dict.fromkeys(variants, 0)
                for i, (start, goal) in enumerate(zip(starts, goals)):
                    if args.command == "check":
                        ours = ours_bfs(start, goal)
                    else:
                        ours = ours_astar(start, goal, args.time_limit, args.max_nodes)
                    record = {"pair": i, "start": start.tolist(), "goal": goal.tolist(), "ours": ours}
                    if ours["solved"]:
                        _check_plan(start, goal, ours["actions"])
                    for variant in variants:
                        if variant == "colour_tstar" and not ours["solved"]:
                            record[variant] = {"solved": False, "reason": "no t* (ours unsolved)"}
                            continue
                        if failures[variant] >= args.give_up:
                            record[variant] = {"solved": False, "reason": f"not run: {args.give_up} time-outs in a row"}
                            continue
                        t = ours["t_star"] if variant == "colour_tstar" else [0, 0, 0]
                        search = args.static_search if variant == "static0" else args.search
                        record[variant] = run_pathfinder(binary, start, goal, t, variant, search,
                                                         args.time_limit, args.memory_gb, workdir)
                        out_of_budget = record[variant].get("reason") in ("time limit", "memory limit")
                        failures[variant] = failures[variant] + 1 if out_of_budget else 0
                    ours.pop("actions", None)
                    records.append(record)
                    line = " | ".join(f"{v} {record[v].get('length', '-')} ({record[v].get('wall', 0):.2f}s)"
                                      for v in variants)
                    print(f"n={n} {start_kind}->{goal_kind} pair {i}: ours {ours.get('length', '-')} "
                          f"({ours['wall']:.2f}s) t*={ours.get('t_star')} | {line}", flush=True)
                per_n[f"{start_kind}->{goal_kind}"] = {"records": records, "summary": summarise(records, variants)}
            report["modules"][n] = per_n
            if args.out is not None:
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(report, indent=1))
    print_tables(report, args.command)


def summarise(records: list[dict], variants: list[str]) -> dict:
    out = {"pairs": len(records), "ours_solved": sum(r["ours"]["solved"] for r in records)}
    for v in variants:
        both = [r for r in records if r["ours"]["solved"] and r[v].get("solved")]
        s = {
            "solved": sum(bool(r[v].get("solved")) for r in records),
            "equal": sum(r[v]["length"] == r["ours"]["length"] for r in both),
            "shorter": sum(r[v]["length"] < r["ours"]["length"] for r in both),
            "longer": sum(r[v]["length"] > r["ours"]["length"] for r in both),
            "failed": [r[v].get("reason") for r in records if not r[v].get("solved")],
        }
        same = [r for r in both if r[v]["length"] == r["ours"]["length"]]
        s["pathfinder_expanded"] = _stats([r[v].get("expanded") for r in same])
        s["pathfinder_search_s"] = _stats([r[v].get("search_s") for r in same])
        s["pathfinder_wall_s"] = _stats([r[v].get("wall") for r in same])
        s["ours_expanded"] = _stats([r["ours"].get("expanded") for r in same])
        s["ours_search_s"] = _stats([r["ours"].get("search_s", r["ours"].get("wall")) for r in same])
        s["ours_wall_s"] = _stats([r["ours"].get("wall") for r in same])
        s["pathfinder_cpu_s"] = _stats([r[v].get("cpu") for r in same])
        s["ours_cpu_s"] = _stats([r["ours"].get("cpu") for r in same])
        both_h = [r for r in same if r["ours"].get("h_start") is not None and r[v].get("h_start") is not None]
        if both_h:
            s["h_start_mean"] = {"ours": statistics.fmean(r["ours"]["h_start"] for r in both_h),
                                 "pathfinder": statistics.fmean(r[v]["h_start"] for r in both_h),
                                 "optimum": statistics.fmean(r["ours"]["length"] for r in both_h),
                                 "ours_higher": sum(r["ours"]["h_start"] > r[v]["h_start"] for r in both_h),
                                 "pathfinder_higher": sum(r["ours"]["h_start"] < r[v]["h_start"] for r in both_h),
                                 "pairs": len(both_h)}
        out[v] = s
    return out


def _f(stats: dict, key: str, digits: int = 3) -> str:
    if not stats:
        return "-"
    value = stats[key]
    return f"{value:,.0f}" if digits == 0 else f"{value:.{digits}f}"


def print_tables(report: dict, command: str) -> None:
    variants = report["variants"]
    if command == "check":
        print("\n| modules | pairs | variant | solved | equal to ours | shorter | longer |")
        print("|---|---|---|---|---|---|---|")
        for n, per_n in report["modules"].items():
            for proto, block in per_n.items():
                s = block["summary"]
                for v in variants:
                    print(f"| {n} | {s['pairs']} {proto} | {v} | {s[v]['solved']} | {s[v]['equal']} | "
                          f"{s[v]['shorter']} | {s[v]['longer']} |")
        return
    print("\n| modules | pairs | planner | solved | equal length | expanded, median / max | "
          "search s, median / max | CPU s, median / max | process wall s, median / max |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, per_n in report["modules"].items():
        for proto, block in per_n.items():
            s = block["summary"]
            for v in variants:
                t = s[v]
                for who, name, solved, equal in (("ours", f"ours A* (on the {t['equal']} equal)", s["ours_solved"], "-"),
                                                 ("pathfinder", f"Pathfinder A*, {v}", t["solved"], t["equal"])):
                    cells = " | ".join(f"{_f(t[f'{who}_{key}'], 'median', d)} / {_f(t[f'{who}_{key}'], 'max', d)}"
                                       for key, d in (("expanded", 0), ("search_s", 3), ("cpu_s", 3), ("wall_s", 3)))
                    print(f"| {n} | {s['pairs']} {proto} | {name} | {solved} | {equal} | {cells} |")


if __name__ == "__main__":
    main()
