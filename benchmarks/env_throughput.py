"""Env steps per second of MSRSEnv with random valid actions, automatic resets included:
the reference lattice ("old") and the table-driven one ("new") side by side.

    python benchmarks/env_throughput.py --threads 1     # n in {4, 6, 8}, B in {1, 256, 4096}
    python benchmarks/env_throughput.py --modules 6 --batch 4096 --steps 200
    python benchmarks/env_throughput.py --path new      # only the table-driven path
    python benchmarks/env_throughput.py --modules 6 --batch 500 --transforms --episodes-per-goal 15
                                                        # as training collects (make_env)

Actions are drawn uniformly among the valid ones (from ``action_mask``) and each step goes
through ``step_and_maybe_reset``, the call TorchRL collectors make, so finished
environments are reset (new start, new goal) inside the timed loop. "env" counts only the
time inside ``step_and_maybe_reset``; "+pick" adds the action pick. Both paths run the same
seeds and so the very same rollouts (checked: the final states must agree), and alternate
``--repeats`` times per case, each keeping its best run.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import torch
from torchrl.envs import ActionMask, Compose, RewardSum, TransformedEnv

from msrs_torchrl.envs import MSRSEnv, default_max_steps

PATHS = {"old": True, "new": False}  # name -> reference_lattice


@dataclass
class Timing:
    env_rate: float  # env steps per second, env only
    rate: float  # env steps per second, action pick included
    ms_per_step: float  # one batched step, action pick included
    final: torch.Tensor  # final positions and goals, to check both paths did the same work


def measure(
    num_modules: int,
    batch: int,
    steps: int,
    warmup: int = 5,
    reference_lattice: bool = False,
    transforms: bool = False,
    episodes_per_goal: int = 1,
) -> Timing:
    env = MSRSEnv(
        num_modules=num_modules,
        batch_size=(batch,),
        max_steps=default_max_steps(num_modules),
        episodes_per_goal=episodes_per_goal,
        seed=0,
        reference_lattice=reference_lattice,
    )
    if transforms:  # the training environment's wrapping (training.factories.make_env)
        env = TransformedEnv(env, Compose(ActionMask(), RewardSum()))
    generator = torch.Generator().manual_seed(0)
    td = env.reset()
    env_time = 0.0

    def one_step(td):
        nonlocal env_time
        # argmax of uniform noise over the valid entries: a uniform valid action, far cheaper
        # than torch.multinomial at large batches.
        noise = torch.rand(td["action_mask"].shape, generator=generator)
        td["action"] = noise.masked_fill_(~td["action_mask"], -1.0).argmax(-1)
        start = time.perf_counter()
        _, td = env.step_and_maybe_reset(td)
        env_time += time.perf_counter() - start
        return td

    for _ in range(warmup):
        td = one_step(td)
    env_time = 0.0
    start = time.perf_counter()
    for _ in range(steps):
        td = one_step(td)
    elapsed = time.perf_counter() - start
    final = torch.cat([td["positions"].flatten(1), td["desired_goal"].flatten(1)], dim=1)
    return Timing(batch * steps / env_time, batch * steps / elapsed, elapsed / steps * 1e3, final)


def _best(runs: list[Timing]) -> Timing:
    return Timing(
        max(r.env_rate for r in runs), max(r.rate for r in runs), min(r.ms_per_step for r in runs), runs[0].final
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, nargs="+", default=[4, 6, 8])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 256, 4096])
    parser.add_argument("--steps", type=int, default=0, help="timed steps per case (0: two episodes or about 1 s, the more)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--path", choices=["both", *PATHS], default="both", help="which lattice path(s) to time")
    parser.add_argument("--repeats", type=int, default=2, help="alternating runs per path and case (best kept)")
    parser.add_argument("--transforms", action="store_true", help="wrap in ActionMask and RewardSum, as training does")
    parser.add_argument("--episodes-per-goal", type=int, default=1, help="episodes before a new goal (presets: 10, 15)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    paths = list(PATHS) if args.path == "both" else [args.path]
    wrapped = ", ActionMask + RewardSum" if args.transforms else ""
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, episodes_per_goal {args.episodes_per_goal}"
        f"{wrapped}; env steps/s (env only | with the action pick)"
    )
    header = f"{'modules':>7} {'batch':>6}"
    for name in paths:
        header += f" {name + ' env':>12} {name + ' +pick':>12} {name + ' ms':>8}"
    if len(paths) == 2:
        header += f" {'x env':>6} {'x +pick':>7}"
    print(header)
    for n in args.modules:
        for b in args.batch:
            # At least two episodes, so that the timed window holds the resets of a whole batch.
            steps = args.steps or max(2 * default_max_steps(n), min(1000, 1000 // max(1, b // 64)))
            runs = {name: [] for name in paths}
            for _ in range(max(1, args.repeats)):
                for name in paths:
                    runs[name].append(
                        measure(
                            n,
                            b,
                            steps,
                            reference_lattice=PATHS[name],
                            transforms=args.transforms,
                            episodes_per_goal=args.episodes_per_goal,
                        )
                    )
            best = {name: _best(r) for name, r in runs.items()}
            line = f"{n:>7} {b:>6}"
            for name in paths:
                t = best[name]
                line += f" {t.env_rate:>12,.0f} {t.rate:>12,.0f} {t.ms_per_step:>8.3f}"
            if len(paths) == 2:
                old, new = best["old"], best["new"]
                if not torch.equal(old.final, new.final):
                    raise SystemExit(f"n={n} B={b}: the two paths ended in different states")
                line += f" {new.env_rate / old.env_rate:>6.2f} {new.rate / old.rate:>7.2f}"
            print(line, flush=True)


if __name__ == "__main__":
    main()
