"""Wall time of the exact planner (``msrs_torchrl.planning.shortest_path``).

For each number of modules: plan from the paper's line to ``--goals`` random-growth goals
(seeded, goals equal to the line redrawn) and print per-plan wall time (mean / median /
max) and plan length (mean / max).

    python benchmarks/planner_speed.py                 # n = 4, 6, 8; 100 goals each
    python benchmarks/planner_speed.py --modules 4 6 7 --goals 50 --seed 1
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from msrs_torchrl import lattice
from msrs_torchrl.planning import shortest_path


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--modules", type=int, nargs="+", default=[4, 6, 8], help="numbers of modules"
    )
    parser.add_argument("--goals", type=int, default=100, help="random-growth goals per n")
    parser.add_argument("--seed", type=int, default=0, help="seed of the goal generator")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads during each search (the planner's default 1; 0: torch's setting)",
    )
    args = parser.parse_args(argv)
    num_threads = args.threads if args.threads > 0 else None

    header = f"{'n':>3} {'goals':>6} {'mean s':>9} {'median s':>9} {'max s':>9} {'mean len':>9} {'max len':>8}"
    print(
        f"exact planner, line -> random-growth goals, seed {args.seed}, torch threads {args.threads or torch.get_num_threads()}"
    )
    print(header)
    print("-" * len(header))
    for n in args.modules:
        start = lattice.line_configuration(n)
        generator = torch.Generator().manual_seed(args.seed)
        goals = lattice.random_growth_goals(n, args.goals, generator=generator, avoid=start)
        shortest_path(
            start, goals[0], num_threads=num_threads
        )  # warm-up (encoder tables, first-call overheads)
        times, lengths = [], []
        for goal in goals:
            t0 = time.perf_counter()
            plan = shortest_path(start, goal, num_threads=num_threads)
            times.append(time.perf_counter() - t0)
            lengths.append(len(plan))
        print(
            f"{n:>3} {len(goals):>6} {statistics.mean(times):>9.4f} {statistics.median(times):>9.4f} "
            f"{max(times):>9.4f} {statistics.mean(lengths):>9.2f} {max(lengths):>8}"
        )


if __name__ == "__main__":
    main()
