"""What the larger module counts cost, before training at them: the environment step, the
start and goal samplers, the module-factorised network and the policy-guided search.

    python benchmarks/large_n.py                                  # 14, 20, 30 and 50 modules
    python benchmarks/large_n.py --modules 20 --search-goals 5 --beam 64
    python benchmarks/large_n.py --checkpoint pretrained/factorised10_paper.pt --out docs/figures/large_n.json

Per module count, 1 thread: environment steps per second at ``--batch`` environments (random
valid actions through ``ActionMask``, partial resets included), milliseconds per 1,000
growth goals and per 1,000 random starts, the network's forward time at the collector's batch
and at a training batch (``--train-batch``), and ``--search-goals`` policy searches from the
line to growth goals: success within ``--max-depth`` moves, time per plan and the process's
peak resident memory after them (a bound on what one search holds).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time
from pathlib import Path

import torch
from torchrl.envs import ActionMask, TransformedEnv

from msrs_torchrl import MSRSEnv, load_policy
from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.lattice import line_configuration
from msrs_torchrl.lattice.shapes import random_configurations, random_growth_goals
from msrs_torchrl.networks import actor_network
from msrs_torchrl.planning import PathNotFoundError, moves_lower_bound, policy_search


def _best_of(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls, in seconds (this host's speed moves; the minimum is
    the steadiest reading)."""
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return min(times)


def env_steps_per_s(n: int, batch: int, steps: int) -> float:
    env = TransformedEnv(MSRSEnv(num_modules=n, batch_size=(batch,), max_steps=4 * n, seed=0), ActionMask())
    env.rollout(2, break_when_any_done=False)  # warm-up: tables built, caches filled
    return batch * steps / _best_of(lambda: env.rollout(steps, break_when_any_done=False), 2)


def sampler_ms(n: int) -> tuple[float, float]:
    g = torch.Generator().manual_seed(0)
    goals = _best_of(lambda: random_growth_goals(n, 1000, generator=g), 3)
    starts = _best_of(lambda: random_configurations(n, 1000, generator=g), 3)
    return goals * 1e3, starts * 1e3


def network_ms(network: torch.nn.Module, n: int, batch: int) -> float:
    g = torch.Generator().manual_seed(1)
    goals = random_growth_goals(n, batch, generator=g)
    starts = random_configurations(n, batch, generator=g)
    with torch.no_grad():
        network(starts, goals)
        return _best_of(lambda: network(starts, goals), 5) * 1e3


def search_rows(policy, n: int, goals: int, beam: int, max_depth: int) -> dict:
    g = torch.Generator().manual_seed(2)
    targets = random_growth_goals(n, goals, generator=g)
    start = line_configuration(n)
    bounds = moves_lower_bound(start.expand(goals, -1, -1), targets).tolist()
    times, ratios, solved = [], [], 0
    for goal, bound in zip(targets, bounds, strict=True):
        began = time.perf_counter()
        try:
            plan = policy_search(policy, start, goal, beam_width=beam, max_depth=max_depth)
        except PathNotFoundError:
            plan = None
        times.append(time.perf_counter() - began)
        if plan is not None:
            solved += 1
            ratios.append(len(plan) / max(bound, 1))
    return {
        "search_solved": solved, "search_goals": goals, "search_beam": beam,
        "search_s_median": statistics.median(times), "search_s_max": max(times),
        "search_moves_over_bound_mean": statistics.mean(ratios) if ratios else None,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, nargs="+", default=[14, 20, 30, 50])
    parser.add_argument("--batch", type=int, default=250, help="environments stepped together (the 14-module preset's)")
    parser.add_argument("--steps", type=int, default=20, help="steps of the timed rollout")
    parser.add_argument("--train-batch", type=int, default=256, help="the network's batch in a gradient step")
    parser.add_argument("--checkpoint", default="pretrained/factorised10_paper.pt", help="a module-factorised policy")
    parser.add_argument("--search-goals", type=int, default=3)
    parser.add_argument("--beam", type=int, default=64)
    parser.add_argument("--max-depth", type=int, default=0, help="0: the horizon of msrs_torchrl.envs.default_max_steps(n)")
    parser.add_argument("--out", type=Path, default=None, help="also write the rows as JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    print("modules | env steps/s | growth goals ms/1000 | random starts ms/1000 | network ms (collect / train batch) | "
          "search solved | s per plan (median / max) | moves / bound | peak RSS MB")
    for n in args.modules:
        policy = load_policy(args.checkpoint, num_modules=n)
        network = actor_network(policy)
        row = {"modules": n, "env_steps_per_s": env_steps_per_s(n, args.batch, args.steps)}
        row["growth_goals_ms_per_1000"], row["random_starts_ms_per_1000"] = sampler_ms(n)
        row["network_ms_collect_batch"] = network_ms(network, n, args.batch)
        row["network_ms_train_batch"] = network_ms(network, n, args.train_batch)
        if args.search_goals:
            row.update(search_rows(policy, n, args.search_goals, args.beam, args.max_depth or default_max_steps(n)))
        rows.append(row)
        ratio = row.get("search_moves_over_bound_mean")
        print(f"{n} | {row['env_steps_per_s']:,.0f} | {row['growth_goals_ms_per_1000']:.1f} | "
              f"{row['random_starts_ms_per_1000']:.1f} | {row['network_ms_collect_batch']:.1f} / "
              f"{row['network_ms_train_batch']:.1f} | {row.get('search_solved', '-')}/{row.get('search_goals', '-')} | "
              f"{row.get('search_s_median', float('nan')):.2f} / {row.get('search_s_max', float('nan')):.2f} | "
              f"{ratio if ratio is None else round(ratio, 3)} | {row.get('peak_rss_mb', float('nan')):.0f}", flush=True)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
