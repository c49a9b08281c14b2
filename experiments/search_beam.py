"""Policy-guided search against its beam width: success, moves / optimum and time per plan.

    python experiments/search_beam.py                     # pretrained/mlp6_paper.pt, 200 general pairs
    python experiments/search_beam.py --checkpoint pretrained/mlp4_paper.pt --pairs 500 --widths 4 16 64

Draws random connected starts and uniform goals (the general protocol; start != goal), plans
each pair with ``msrs_torchrl.planning.policy_search`` at every ``--widths`` (at most
``--max-depth`` moves), checks every plan move by move, and compares its length with the exact
planner's. Prints a table and draws ``--out`` (success and moves / optimum against beam width).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import matplotlib.pyplot as plt
import torch

import msrs_torchrl.figures  # noqa: F401  (the Agg backend)
from msrs_torchrl import lattice, load_policy
from msrs_torchrl.evaluation import draw_pairs, replay_states
from msrs_torchrl.figures.style import save_figure
from msrs_torchrl.planning import PathNotFoundError, policy_search, shortest_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default="pretrained/mlp6_paper.pt")
    parser.add_argument("--pairs", type=int, default=200)
    parser.add_argument("--widths", nargs="+", type=int, default=[1, 4, 16, 64, 256, 1024])
    parser.add_argument("--max-depth", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="docs/figures/search_beam_m6.png")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    n = policy.num_modules
    starts, goals = draw_pairs(n, args.pairs, torch.Generator().manual_seed(args.seed), "uniform", "random")
    began = time.perf_counter()
    optimal = [len(shortest_path(s, g)) for s, g in zip(starts, goals)]
    exact_ms = (time.perf_counter() - began) / args.pairs * 1e3
    print(f"{args.checkpoint}: {n} modules, {args.pairs} pairs (random starts, uniform goals), max {args.max_depth} moves, "
          f"{torch.get_num_threads()} thread(s); exact planner {exact_ms:.1f} ms/plan, mean optimum {statistics.mean(optimal):.2f}")
    print(f"{'beam':>6} {'success':>8} {'moves/opt':>10} {'=opt':>6} {'ms/plan':>8}")
    rows = []
    for width in args.widths:
        lengths, times = [], []
        for start, goal in zip(starts, goals):
            began = time.perf_counter()
            try:
                plan = policy_search(policy, start, goal, beam_width=width, max_depth=args.max_depth)
            except PathNotFoundError:
                plan = None
            times.append(time.perf_counter() - began)
            if plan is not None:  # every plan is replayed: a forbidden move would raise
                assert bool(lattice.matches_goal(replay_states(start, plan)[-1], goal)), "a plan missed its goal"
            lengths.append(None if plan is None else len(plan))
        solved = [(length, best) for length, best in zip(lengths, optimal) if length is not None]
        success = len(solved) / args.pairs
        ratio = sum(length for length, _ in solved) / max(1, sum(best for _, best in solved))
        hits = sum(length == best for length, best in solved) / max(1, len(solved))
        ms = statistics.mean(times) * 1e3
        rows.append((width, success, ratio, ms))
        print(f"{width:>6} {success:>8.3f} {ratio:>10.3f} {hits:>6.2f} {ms:>8.1f}", flush=True)

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    widths = [r[0] for r in rows]
    left.plot(widths, [100 * r[1] for r in rows], "o-", color="#2ca02c")
    left.set(xscale="log", xlabel="beam width", ylabel="success (%)", title=f"{n} modules: success")
    right.plot(widths, [r[2] for r in rows], "o-", color="#1f77b4", label="moves / optimum")
    right.axhline(1.0, color="grey", linestyle=":", linewidth=1)
    right.set(xscale="log", xlabel="beam width", ylabel="moves / optimum (on successes)", title="plan length")
    twin = right.twinx()
    twin.plot(widths, [r[3] for r in rows], "s--", color="#ff7f0e", label="ms / plan")
    twin.axhline(exact_ms, color="#ff7f0e", linestyle=":", linewidth=1.5, label="ms / plan, exact planner")
    twin.set_ylim(bottom=0)
    twin.set_ylabel("ms per plan")
    handles = right.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    right.legend(handles=handles, loc="upper center", fontsize=8)
    fig.suptitle(f"policy-guided beam search, {Path(args.checkpoint).name}, {args.pairs} random start / uniform goal pairs")
    fig.tight_layout()
    print(save_figure(fig, args.out))


if __name__ == "__main__":
    main()
