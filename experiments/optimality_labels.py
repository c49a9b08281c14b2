"""Exact optima of the evaluation protocol's pairs, by A*, where breadth-first search cannot
finish (10 modules and more), and the learned planner's plans measured against them.

    python experiments/optimality_labels.py --modules 10 --rounds 2 --out docs/results-data/optimality/m10_paper.json
    python experiments/optimality_labels.py --modules 10 --rounds 1 --protocol general --out docs/results-data/optimality/m10_general.json
    python experiments/optimality_labels.py --labels docs/results-data/optimality/m10_paper.json --checkpoint pretrained/factorised10_paper.pt

The pairs are the protocol's own: ``evaluate.py``'s generator (``--seed``) draws ``--rounds``
rounds of ``--goals`` pairs, so the first two rounds are the goals of ``evaluate.py
checkpoint=... rounds=2``. Each pair gets its optimum from
:func:`msrs_torchrl.planning.astar.astar_search` (``--time-limit`` seconds; a pair past it is
recorded with its proven lower bound and no optimum). With ``--labels FILE --checkpoint CKPT``
the stored pairs are planned by policy search (``--beam``) and its plans compared with the
optima: success, moves / optimum (mean, max), plans of optimal length, and the bound's
tightness (optimum / ``moves_lower_bound``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
import tqdm

from msrs_torchrl.config.schema import PROTOCOLS
from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.evaluation import draw_pairs
from msrs_torchrl.planning import PathNotFoundError, moves_lower_bound, policy_search
from msrs_torchrl.planning.astar import SearchBudgetExceeded, astar_search


def label(args) -> dict:
    start_sampler, goal_sampler = PROTOCOLS[args.protocol]
    generator = torch.Generator().manual_seed(args.seed)
    rounds = [draw_pairs(args.modules, args.goals, generator, goal_sampler, start_sampler) for _ in range(args.rounds)]
    starts = torch.cat([s for s, _ in rounds])
    goals = torch.cat([g for _, g in rounds])
    bounds = moves_lower_bound(starts, goals).tolist()
    pairs = []
    for i in tqdm.trange(len(starts), desc="A*"):
        began = time.perf_counter()
        try:
            result = astar_search(starts[i], goals[i], 1.0, time_limit=args.time_limit)
            optimum, proven = len(result.actions), len(result.actions)
        except SearchBudgetExceeded as err:
            optimum, proven = None, int(err.lower_bound)
        pairs.append({"start": starts[i].tolist(), "goal": goals[i].tolist(), "optimum": optimum,
                      "lower_bound_proven": proven, "moves_lower_bound": int(bounds[i]),
                      "seconds": round(time.perf_counter() - began, 3)})
    solved = [p for p in pairs if p["optimum"] is not None]
    summary = {
        "pairs": len(pairs), "solved": len(solved),
        "optimum_mean": statistics.mean(p["optimum"] for p in solved),
        "optimum_over_bound_mean": statistics.mean(p["optimum"] / max(p["moves_lower_bound"], 1) for p in solved),
        "bound_equals_optimum": sum(p["optimum"] == p["moves_lower_bound"] for p in solved) / len(solved),
        "seconds_median": statistics.median(p["seconds"] for p in pairs),
        "seconds_max": max(p["seconds"] for p in pairs),
    }
    return {"command": vars(args) | {"out": str(args.out)}, "summary": summary, "pairs": pairs}


def measure(args) -> dict:
    from msrs_torchrl import load_policy

    data = json.loads(Path(args.labels).read_text())
    pairs = [p for p in data["pairs"] if p["optimum"] is not None]
    n = len(pairs[0]["start"])
    policy = load_policy(args.checkpoint, num_modules=n)
    depth = args.max_depth or default_max_steps(n)
    ratios, times, solved = [], [], 0
    for p in tqdm.tqdm(pairs, desc="policy search"):
        began = time.perf_counter()
        try:
            plan = policy_search(policy, torch.tensor(p["start"]), torch.tensor(p["goal"]), beam_width=args.beam, max_depth=depth)
        except PathNotFoundError:
            plan = None
        times.append(time.perf_counter() - began)
        if plan is not None:
            solved += 1
            ratios.append(len(plan) / max(p["optimum"], 1))
    return {"labels": str(args.labels), "checkpoint": args.checkpoint, "beam": args.beam, "max_depth": depth,
            "pairs": len(pairs), "solved": solved, "moves_over_optimum_mean": statistics.mean(ratios),
            "moves_over_optimum_max": max(ratios), "optimal_share": sum(r == 1 for r in ratios) / len(ratios),
            "seconds_median": statistics.median(times), "seconds_max": max(times)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, default=10)
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default="paper")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--goals", type=int, default=100, help="pairs per round (the protocol's 100)")
    parser.add_argument("--seed", type=int, default=0, help="evaluate.py's seed")
    parser.add_argument("--time-limit", type=float, default=120.0, help="seconds of A* per pair")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--labels", type=Path, default=None, help="measure policy search against these labels")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--beam", type=int, default=512)
    parser.add_argument("--max-depth", type=int, default=0, help="0: default_max_steps(n)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.labels is not None:
        if args.checkpoint is None:
            parser.error("--labels needs --checkpoint")
        if not args.labels.is_file():
            parser.error(f"--labels {args.labels}: no such file")
        print(json.dumps(measure(args), indent=2))
        return
    result = label(args)
    print(json.dumps(result["summary"], indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
