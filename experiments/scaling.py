"""Exact, heuristic and learned planning by module count: time per plan, success, moves.

    python experiments/scaling.py --modules 4 6 8 9 10 11 --goals 20 --time-limit 30 \
        --checkpoint 4=pretrained/factorised10_paper.pt 6=pretrained/factorised10_paper.pt ...

For each n: ``--goals`` random-growth goals from the line (the paper's protocol, seeded). The
planners that prove their plan (``--methods``, all three by default):

* ``bfs``: the exact planner (``msrs_torchrl.planning.shortest_path``, bidirectional BFS), in
  a worker process that is killed at ``--time-limit`` seconds;
* ``astar``: A* (``msrs_torchrl.planning.astar.astar_search``, weight 1: optimal plans), in
  this process, stopped by its own ``time_limit``;
* ``wastar``: the same search with ``weight = --weight`` (1.1): focal search, a plan within
  ``w`` times the optimum with its certificate.

Once ``--give-up`` plans of one of them in a row hit the limit, the remaining goals of that n
(and every larger n) are not tried by it, and the table says so. A policy given for n by
``--checkpoint n=PATH`` plans every goal by loop-free greedy rollout and by policy-guided beam
search (``--beam-width``, at most the preset's horizon of moves), one goal at a time (latency,
not batch throughput). Moves are compared with the optimum where BFS or A* finished; where
neither did, with the best plan any method found (an upper bound on the optimum, so the ratio
there is a lower bound), and with ``planning.moves_lower_bound`` (a lower bound on the optimum,
so that ratio is an upper bound): the true moves / optimum lies between the two. Times are wall
seconds per plan, a plan that hit the limit counted at the limit (so a median or max that
includes one is a lower bound). Prints a Markdown table, writes ``--out``/scaling.json and
scaling.png (median and max time per plan against n, log scale).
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
from msrs_torchrl.checkpoint import load_policy
from msrs_torchrl.config.cli import existing_file
from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.evaluation import replay_states
from msrs_torchrl.figures.style import plt, save_figure
from msrs_torchrl.planning import (
    PathNotFoundError,
    moves_lower_bound,
    policy_rollout,
    policy_search,
    shortest_path,
)
from msrs_torchrl.planning.astar import SearchBudgetExceeded, astar_search

ROOT = Path(__file__).resolve().parents[1]
PROVEN = ("bfs", "astar", "wastar")
#: Legacy method names of older scaling.json files, read by --replot.
LEGACY_NAMES = {"exact": "BFS"}


def method_name(method: str, weight: float) -> str:
    return {"bfs": "BFS", "astar": "A*", "wastar": f"focal A*, w = {weight:g}"}[method]


def is_proven(name: str) -> bool:
    """Rows of a planner with a time limit (BFS, A*, focal A*): a time-out counts at the limit."""
    return name in ("BFS", "exact", "A*") or name.startswith("focal A*")


class AStarPlanner:
    """A* (or focal search with ``weight > 1``) in this process, stopped at ``time_limit``;
    returns ``(plan or None, seconds, nodes expanded)``."""

    def __init__(self, weight: float, time_limit: float):
        self.weight, self.time_limit = weight, time_limit
        self.warm: set[int] = set()

    def __call__(self, start, goal):
        n = start.shape[0]
        if n not in self.warm:
            astar_search(start, _one_move_goal(start), self.weight)
            self.warm.add(n)
        began = time.perf_counter()
        try:
            result = astar_search(start, goal, self.weight, time_limit=self.time_limit)
        except SearchBudgetExceeded as err:
            return None, max(time.perf_counter() - began, self.time_limit), err.nodes_expanded
        return result.actions, time.perf_counter() - began, result.nodes_expanded


def _exact_worker(start, goal):
    torch.set_num_threads(1)
    began = time.perf_counter()
    plan = shortest_path(start, goal)
    return plan, time.perf_counter() - began


def _one_move_goal(start: torch.Tensor) -> torch.Tensor:
    action = int(lattice.valid_action_mask(start[None])[0, :-1].nonzero()[0, 0])
    return lattice.apply_actions(start[None], torch.tensor([action]))[0]


class ExactPlanner:
    """Exact plans in a worker process, each killed at ``time_limit`` seconds. The worker is
    warmed up (imports, the n-module tables) by an untimed one-move plan first."""

    def __init__(self, time_limit: float):
        self.time_limit = time_limit
        self.ctx = mp.get_context("spawn")
        self.pool = self.ctx.Pool(1)
        self.warm: set[int] = set()

    def __call__(self, start, goal):
        n = start.shape[0]
        if n not in self.warm:
            self.pool.apply_async(_exact_worker, (start, _one_move_goal(start))).get()
            self.warm.add(n)
        job = self.pool.apply_async(_exact_worker, (start, goal))
        try:
            return job.get(timeout=self.time_limit)
        except mp.TimeoutError:
            self.pool.terminate()  # the only way to stop a search in flight
            self.pool = self.ctx.Pool(1)
            self.warm.clear()
            return None, self.time_limit

    def close(self):
        self.pool.terminate()


def _timed(fn):
    began = time.perf_counter()
    try:
        result = fn()
    except PathNotFoundError:
        result = None
    return result, time.perf_counter() - began


def _valid(start, goal, plan) -> bool:
    """Every move of ``plan`` valid (``replay_states`` raises otherwise) and the last state the goal."""
    try:
        return bool(lattice.matches_goal(replay_states(start, plan)[-1], goal))
    except ValueError:
        return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, nargs="+", default=[4, 6, 8, 9, 10])
    parser.add_argument("--goals", type=int, default=20)
    parser.add_argument("--methods", nargs="+", choices=PROVEN, default=list(PROVEN),
                        help="the planners that prove their plans: BFS, A*, focal A* (weight --weight)")
    parser.add_argument("--weight", type=float, default=1.1, help="focal search's bound w (plans <= w x optimum)")
    parser.add_argument("--time-limit", type=float, default=30.0, help="seconds per plan of BFS, A* and focal A*")
    parser.add_argument("--give-up", type=int, default=3, help="stop a planner after this many time-outs in a row")
    parser.add_argument("--checkpoint", nargs="*", default=[], metavar="N=PATH")
    parser.add_argument("--beam-width", type=int, default=512)
    parser.add_argument("--label", default="", help="appended to the learned methods' names, e.g. the checkpoint's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    parser.add_argument("--replot", type=existing_file, nargs="+", metavar="JSON",
                        help="redraw the figure from scaling.json files (a later file's rows replace an earlier one's "
                             "for the same n and method) into --out, nothing else")
    args = parser.parse_args()
    if args.replot:
        merged, limits = {}, set()
        for path in args.replot:
            saved = json.loads(path.read_text())
            limits.add(float(saved["settings"]["time_limit"]))
            for r in saved["rows"]:
                r["method"] = LEGACY_NAMES.get(r["method"], r["method"])
                merged[(r["n"], r["method"])] = r
        if len(limits) != 1:
            parser.error(f"--replot: the files used different --time-limit values {sorted(limits)}")
        rows, limit = sorted(merged.values(), key=lambda r: r["n"]), limits.pop()
        args.out.mkdir(parents=True, exist_ok=True)
        if len(args.replot) > 1:  # the merged rows, so that the figure can be redrawn from one file
            merged_from = [str(path) for path in args.replot]
            settings = {"time_limit": str(limit), "merged_from": merged_from}
            (args.out / "scaling.json").write_text(json.dumps({"settings": settings, "rows": rows}, indent=1))
        print(f"wrote {draw(rows, limit, args.out / 'scaling.png')}")
        return
    torch.set_num_threads(1)
    checkpoints = {}
    for item in args.checkpoint:
        n, _, path = item.partition("=")
        if not n.isdigit() or not path:
            parser.error(f"--checkpoint takes N=PATH, got {item!r}")
        if not Path(path).is_file():
            parser.error(f"--checkpoint {item}: no such file {path}")
        checkpoints[int(n)] = load_policy(path, num_modules=int(n))

    planners = {}
    for method in args.methods:
        planners[method] = ExactPlanner(args.time_limit) if method == "bfs" else \
            AStarPlanner(1.0 if method == "astar" else args.weight, args.time_limit)
    rows, gave_up = [], set()
    for n in args.modules:
        gen = torch.Generator().manual_seed(args.seed + n)
        start = lattice.line_configuration(n)
        goals = lattice.sample_goals("growth", n, args.goals, gen, avoid=start.expand(args.goals, -1, -1))
        horizon = default_max_steps(n)
        methods: dict[str, dict] = {}
        for method, planner in planners.items():
            times, plans, expanded, timeouts = [], [], [], 0
            if method not in gave_up:
                for goal in goals:
                    plan, seconds, *nodes = planner(start, goal)
                    times.append(seconds)
                    plans.append(plan)
                    expanded.append(nodes[0] if nodes else None)
                    timeouts = timeouts + 1 if plan is None else 0
                    if timeouts >= args.give_up:
                        gave_up.add(method)
                        break
            name = method_name(method, args.weight)
            methods[name] = {"tried": len(plans), "solved": sum(p is not None for p in plans), "times": times,
                             "moves": [len(p) if p is not None else None for p in plans],
                             "expanded": [e for e, p in zip(expanded, plans) if e is not None and p is not None]}
            print(f"n={n}: {name} {methods[name]['solved']}/{len(plans)} within {args.time_limit:g} s", flush=True)
        policy = checkpoints.get(n)
        if policy is not None:
            policy_search(policy, start, _one_move_goal(start), beam_width=args.beam_width, max_depth=1)  # warm-up
            label = f" ({args.label})" if args.label else ""
            search = f"policy search (beam {args.beam_width}){label}"
            for name in (f"loop-free greedy{label}", search):
                def fn(g, beam=name == search, policy=policy, start=start, horizon=horizon):
                    if beam:
                        return policy_search(policy, start, g, beam_width=args.beam_width, max_depth=horizon)
                    return policy_rollout(policy, start, g, max_steps=horizon, loop_free=True)

                out = [_timed(lambda g=g: fn(g)) for g in goals]
                found = [p if p is not None and _valid(start, g, p) else None for (p, _), g in zip(out, goals)]
                methods[name] = {"tried": len(goals), "solved": sum(p is not None for p in found),
                                 "times": [t for _, t in out], "moves": [len(p) if p is not None else None for p in found]}
                print(f"n={n}: {name} {methods[name]['solved']}/{len(goals)}", flush=True)
        # Reference length per goal: the optimum (BFS or A*), else the shortest plan any method found.
        reference, exact_ref = [], []
        for i in range(len(goals)):
            optima = [methods[m]["moves"][i] for m in ("BFS", "A*")
                      if m in methods and i < len(methods[m]["moves"]) and methods[m]["moves"][i] is not None]
            found = [m["moves"][i] for m in methods.values() if i < len(m["moves"]) and m["moves"][i] is not None]
            reference.append(optima[0] if optima else (min(found) if found else None))
            exact_ref.append(bool(optima))
        lower = moves_lower_bound(start.expand_as(goals), goals).tolist()
        for name, m in methods.items():
            pairs = [(mv, ref) for mv, ref in zip(m["moves"], reference) if mv is not None and ref]
            ratio = statistics.fmean(mv / ref for mv, ref in pairs) if pairs else None
            over_bound = [mv / lb for mv, lb in zip(m["moves"], lower) if mv is not None]
            tried_refs = exact_ref[: m["tried"]]
            rows.append({"n": n, "method": name, "tried": m["tried"], "goals": len(goals), "solved": m["solved"],
                         "median_s": statistics.median(m["times"]) if m["times"] else None,
                         "mean_s": statistics.fmean(m["times"]) if m["times"] else None,
                         "max_s": max(m["times"]) if m["times"] else None,
                         "expanded_median": statistics.median(m["expanded"]) if m.get("expanded") else None,
                         "moves_over_reference": ratio,
                         "reference": "exact" if tried_refs and all(tried_refs) else "best found",
                         "moves_over_lower_bound": statistics.fmean(over_bound) if over_bound else None})
    for planner in planners.values():
        if isinstance(planner, ExactPlanner):
            planner.close()

    print(f"\n{args.goals} random-growth goals from the line per n, 1 thread, BFS / A* / focal plans stopped at "
          f"{args.time_limit:g} s:\n")
    print("| modules | method | success | time per plan, median / max | nodes expanded, median | moves / optimum "
          "| moves / lower bound |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        if r["tried"] == 0:
            print(f"| {r['n']} | {r['method']} | not tried (gave up at a smaller n) | – | – | – | – |")
            continue
        note = "" if r["tried"] == r["goals"] else f" (stopped after {r['tried']}: {args.give_up} time-outs in a row)"
        ratio = "–" if r["moves_over_reference"] is None else f"{r['moves_over_reference']:.3f}" + ("" if r["reference"] == "exact" else " (vs best found)")
        bound = "–" if r["moves_over_lower_bound"] is None else f"{r['moves_over_lower_bound']:.3f}"
        lim = " (time-outs counted at the limit)" if r["solved"] < r["tried"] and is_proven(r["method"]) else ""
        nodes = "–" if r.get("expanded_median") is None else f"{r['expanded_median']:,.0f}"
        print(f"| {r['n']} | {r['method']} | {r['solved']}/{r['tried']}{note} | {r['median_s']:.3g} s / {r['max_s']:.3g} s{lim} "
              f"| {nodes} | {ratio} | {bound} |")

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scaling.json").write_text(json.dumps({"settings": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=1))
    print(f"\nwrote {args.out / 'scaling.json'} and {draw(rows, args.time_limit, args.out / 'scaling.png')}")


def draw(rows: list[dict], time_limit: float, path: Path) -> Path:
    """Median (solid) and max (dashed) time per plan against n, log scale. For BFS, A* and focal
    A* a plan that ran into the time limit counts at the limit: a max that includes one (or a
    median, when half the plans or more did) is a lower bound, drawn hollow with an arrow up and
    not joined to the measured points. Rows of older files without a median draw their mean."""
    stat = "median_s" if all(r.get("median_s") is not None for r in rows if r["tried"]) else "mean_s"
    word = "median" if stat == "median_s" else "mean"
    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    for i, name in enumerate(dict.fromkeys(r["method"] for r in rows)):
        pts = [r for r in rows if r["method"] == name and r["tried"]]
        proven = is_proven(name)
        for key, marker, ls, alpha, label in ((stat, "o", "-", 1.0, word), ("max_s", "^", "--", 0.6, "max")):
            def bound(r, key=key, proven=proven):
                timeouts = r["tried"] - r["solved"]
                return proven and timeouts > 0 and (key != "median_s" or 2 * timeouts >= r["tried"])
            measured = [r for r in pts if not bound(r)]
            if measured:
                ax.plot([r["n"] for r in measured], [r[key] for r in measured], marker=marker, ls=ls, color=f"C{i}",
                        alpha=alpha, label=f"{name}, {label}")
            for r in (r for r in pts if bound(r)):
                ax.plot([r["n"]], [r[key]], marker=marker, mfc="none", color=f"C{i}", ls="none", alpha=alpha)
                ax.annotate("", xy=(r["n"], r[key] * 3), xytext=(r["n"], r[key]),
                            arrowprops={"arrowstyle": "->", "color": f"C{i}", "alpha": alpha})
        for r in pts:  # failures: time-outs (proven planners) or plans not found (learned ones)
            if r["solved"] < r["tried"]:
                ax.annotate(f"{r['solved']}/{r['tried']}", (r["n"], r[stat]), fontsize=6, color=f"C{i}",
                            xytext=(4, -9), textcoords="offset points")
    ax.axhline(time_limit, color="grey", ls=":", lw=0.8, label=f"time limit ({time_limit:g} s)")
    ax.plot([], [], marker="o", mfc="none", color="grey", ls="none", label="hollow, arrow: lower bound (time-outs)")
    ax.set_yscale("log")
    if any(r["solved"] < r["tried"] and is_proven(r["method"]) for r in rows):
        ax.set_ylim(top=time_limit * 6)  # room for the arrows
    ax.set_xlabel("modules")
    ax.set_ylabel("time per plan (s, log scale)")
    ax.set_title(f"Time per plan: BFS, A*, focal A*, policy search ({word} and max, 1 thread)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return save_figure(fig, path)


if __name__ == "__main__":
    main()
