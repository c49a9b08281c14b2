"""Exact planning against learned planning by module count: time per plan, success, moves.

    python experiments/scaling.py --modules 4 6 8 9 10 --goals 20 --time-limit 30 \
        --checkpoint 4=pretrained/mlp4_paper.pt 6=pretrained/mlp6_paper.pt 8=pretrained/mlp8_paper.pt

For each n: ``--goals`` random-growth goals from the line (the paper's protocol, seeded). The
exact planner (``msrs_torchrl.planning.shortest_path``, bidirectional BFS) plans each in a
worker process that is killed at ``--time-limit`` seconds; once ``--give-up`` plans in a row
hit the limit, the remaining goals of that n (and every larger n) are not tried, and the table
says so. A policy given for n by ``--checkpoint n=PATH`` plans every goal by loop-free greedy
rollout and by policy-guided beam search (``--beam-width``, at most the preset's horizon of
moves), one goal at a time (latency, not batch throughput). Moves are compared with the
optimum where the exact planner finished; where it did not, with the best plan any method
found (an upper bound on the optimum, so the ratio there is a lower bound), and with
``planning.moves_lower_bound`` (a lower bound on the optimum, so that ratio is an upper
bound): the true moves / optimum lies between the two. Prints a
Markdown table, writes ``--out``/scaling.json and scaling.png (time per plan against n, log
scale).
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

ROOT = Path(__file__).resolve().parents[1]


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
    parser.add_argument("--time-limit", type=float, default=30.0, help="seconds per exact plan")
    parser.add_argument("--give-up", type=int, default=3, help="stop exact planning after this many time-outs in a row")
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
            merged.update({(r["n"], r["method"]): r for r in saved["rows"]})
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

    exact = ExactPlanner(args.time_limit)
    rows, exact_gave_up = [], False
    for n in args.modules:
        gen = torch.Generator().manual_seed(args.seed + n)
        start = lattice.line_configuration(n)
        goals = lattice.sample_goals("growth", n, args.goals, gen, avoid=start.expand(args.goals, -1, -1))
        horizon = default_max_steps(n)
        methods: dict[str, dict] = {}
        times, plans, timeouts = [], [], 0
        tried = 0
        if not exact_gave_up:
            for goal in goals:
                plan, seconds = exact(start, goal)
                tried += 1
                times.append(seconds)
                plans.append(plan)
                timeouts = timeouts + 1 if plan is None else 0
                if timeouts >= args.give_up:
                    exact_gave_up = True
                    break
        methods["exact"] = {"tried": tried, "solved": sum(p is not None for p in plans), "times": times,
                            "moves": [len(p) if p is not None else None for p in plans]}
        print(f"n={n}: exact {methods['exact']['solved']}/{tried} within {args.time_limit:g} s", flush=True)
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
        # Reference length per goal: the exact optimum, else the shortest plan any method found.
        reference, exact_ref = [], []
        for i in range(len(goals)):
            exact_moves = methods["exact"]["moves"][i] if i < len(methods["exact"]["moves"]) else None
            found = [m["moves"][i] for m in methods.values() if i < len(m["moves"]) and m["moves"][i] is not None]
            reference.append(exact_moves if exact_moves is not None else (min(found) if found else None))
            exact_ref.append(exact_moves is not None)
        lower = moves_lower_bound(start.expand_as(goals), goals).tolist()
        for name, m in methods.items():
            pairs = [(mv, ref) for mv, ref in zip(m["moves"], reference) if mv is not None and ref]
            ratio = statistics.fmean(mv / ref for mv, ref in pairs) if pairs else None
            over_bound = [mv / lb for mv, lb in zip(m["moves"], lower) if mv is not None]
            rows.append({"n": n, "method": name, "tried": m["tried"], "goals": len(goals), "solved": m["solved"],
                         "mean_s": statistics.fmean(m["times"]) if m["times"] else None,
                         "max_s": max(m["times"]) if m["times"] else None,
                         "moves_over_reference": ratio, "reference": "exact" if all(exact_ref) else "best found",
                         "moves_over_lower_bound": statistics.fmean(over_bound) if over_bound else None})
    exact.close()

    print(f"\n{args.goals} random-growth goals from the line per n, 1 thread, exact plans killed at "
          f"{args.time_limit:g} s:\n")
    print("| modules | method | success | time per plan, mean / max | moves / optimum | moves / lower bound |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if r["tried"] == 0:
            print(f"| {r['n']} | {r['method']} | not tried (gave up at a smaller n) | – | – | – |")
            continue
        note = "" if r["tried"] == r["goals"] else f" (stopped after {r['tried']}: {args.give_up} time-outs in a row)"
        ratio = "–" if r["moves_over_reference"] is None else f"{r['moves_over_reference']:.3f}" + ("" if r["reference"] == "exact" else " (vs best found)")
        bound = "–" if r["moves_over_lower_bound"] is None else f"{r['moves_over_lower_bound']:.3f}"
        print(f"| {r['n']} | {r['method']} | {r['solved']}/{r['tried']}{note} | {r['mean_s']:.3g} s / {r['max_s']:.3g} s "
              f"| {ratio} | {bound} |")

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scaling.json").write_text(json.dumps({"settings": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=1))
    print(f"\nwrote {args.out / 'scaling.json'} and {draw(rows, args.time_limit, args.out / 'scaling.png')}")


def draw(rows: list[dict], time_limit: float, path: Path) -> Path:
    """Time per plan against n, log scale. Where some plans of an n ran into the time limit
    the mean and max count them at the limit, so they are lower bounds: drawn hollow, with an
    arrow up, and not joined to the measured points."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, name in enumerate(dict.fromkeys(r["method"] for r in rows)):
        pts = [r for r in rows if r["method"] == name and r["tried"]]
        # exact: a plan that ran into the limit counts at the limit; a learned method's times
        # are real whether or not it found a plan
        bounds = [r for r in pts if r["solved"] < r["tried"] and name == "exact"]
        measured = [r for r in pts if r not in bounds]
        if measured:
            ns = [r["n"] for r in measured]
            ax.plot(ns, [r["mean_s"] for r in measured], marker="o", color=f"C{i}", label=f"{name}, mean")
            ax.plot(ns, [r["max_s"] for r in measured], marker="^", ls="--", color=f"C{i}", alpha=0.6, label=f"{name}, max")
        for r in bounds:
            ax.plot([r["n"]], [r["mean_s"]], marker="o", mfc="none", color=f"C{i}", ls="none",
                    label=f"{name}: {r['tried'] - r['solved']} of {r['tried']} past the limit (lower bound)")
            ax.annotate("", xy=(r["n"], r["mean_s"] * 4), xytext=(r["n"], r["mean_s"]),
                        arrowprops={"arrowstyle": "->", "color": f"C{i}"})
        partial = [r for r in pts if r["solved"] < r["tried"] and name != "exact"]
        for r in partial:  # learned methods: failures are plans not found, the times are real
            ax.annotate(f"{r['solved']}/{r['tried']}", (r["n"], r["mean_s"]), fontsize=6, color=f"C{i}",
                        xytext=(3, -8), textcoords="offset points")
    ax.axhline(time_limit, color="grey", ls=":", lw=0.8, label=f"exact time limit ({time_limit:g} s)")
    ax.set_yscale("log")
    if any(r["solved"] < r["tried"] and r["method"] == "exact" for r in rows):
        ax.set_ylim(top=time_limit * 8)  # room for the arrows
    ax.set_xlabel("modules")
    ax.set_ylabel("time per plan (s, log scale)")
    ax.set_title("Exact against learned planning (1 thread)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


if __name__ == "__main__":
    main()
