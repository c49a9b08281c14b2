"""How tight ``planning.moves_lower_bound`` is where the optimum is known, per module count and protocol.

    python experiments/lower_bound.py --modules 4 6 8 --pairs 200 100 100

For each n: ``--pairs`` pairs of the paper's protocol (the line to random-growth goals) and of
the general one (random connected starts to uniform goals), the exact planner's optimum and
the lower bound of each; prints mean optimum, mean bound, mean optimum / bound, the share of
pairs where the bound is the optimum, and the bound's time per pair. Where exact search cannot
finish (10 modules), a plan's moves / bound is then an upper bound on its moves / optimum, and
these ratios say by how much it overstates it where both are known.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from msrs_torchrl.evaluation import draw_pairs
from msrs_torchrl.planning import moves_lower_bound, shortest_path_length

PROTOCOLS = {"paper": ("growth", "line"), "general": ("uniform", "random")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, nargs="+", default=[4, 6, 8])
    parser.add_argument("--pairs", type=int, nargs="+", default=[200, 200, 100], help="per n, in order")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if len(args.pairs) != len(args.modules):
        parser.error("--pairs takes one count per --modules entry")
    torch.set_num_threads(1)
    print("| modules | protocol | pairs | mean optimum | mean bound | optimum / bound | bound = optimum | bound ms / pair |")
    print("|---|---|---|---|---|---|---|---|")
    for n, count in zip(args.modules, args.pairs):
        for name, (goal_sampler, start) in PROTOCOLS.items():
            starts, goals = draw_pairs(n, count, torch.Generator().manual_seed(args.seed + n), goal_sampler, start)
            began = time.perf_counter()
            bound = moves_lower_bound(starts, goals).tolist()
            per_pair = (time.perf_counter() - began) / count
            optimum = [shortest_path_length(s, g) for s, g in zip(starts, goals)]
            if any(b > o for b, o in zip(bound, optimum)):
                raise SystemExit(f"n={n} {name}: a bound above the optimum (a bug)")
            ratio = statistics.fmean(o / b for o, b in zip(optimum, bound))
            tight = statistics.fmean(o == b for o, b in zip(optimum, bound))
            print(f"| {n} | {name} | {count} | {statistics.fmean(optimum):.2f} | {statistics.fmean(bound):.2f} "
                  f"| {ratio:.3f} | {100 * tight:.0f}% | {1000 * per_pair:.1f} |", flush=True)


if __name__ == "__main__":
    main()
