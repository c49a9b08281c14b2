"""Env steps per second of MSRSEnv with random valid actions, automatic resets included.

    python benchmarks/env_throughput.py                 # n in {4, 6, 8}, B in {1, 256, 4096}
    python benchmarks/env_throughput.py --modules 6 --batch 4096 --steps 200

Actions are drawn uniformly among the valid ones (from ``action_mask``) and each step goes
through ``step_and_maybe_reset``, the call TorchRL collectors make, so finished
environments are reset (new start, new goal) inside the timed loop.
"""

from __future__ import annotations

import argparse
import time

import torch

from msrs_torchrl.envs import MSRSEnv, default_max_steps


def measure(num_modules: int, batch: int, steps: int, warmup: int = 5) -> tuple[float, float]:
    env = MSRSEnv(num_modules=num_modules, batch_size=(batch,), max_steps=default_max_steps(num_modules), seed=0)
    generator = torch.Generator().manual_seed(0)
    td = env.reset()

    def one_step(td):
        # argmax of uniform noise over the valid entries: a uniform valid action, far cheaper
        # than torch.multinomial at large batches.
        noise = torch.rand(td["action_mask"].shape, generator=generator)
        td["action"] = noise.masked_fill_(~td["action_mask"], -1.0).argmax(-1)
        _, td = env.step_and_maybe_reset(td)
        return td

    for _ in range(warmup):
        td = one_step(td)
    start = time.perf_counter()
    for _ in range(steps):
        td = one_step(td)
    elapsed = time.perf_counter() - start
    return batch * steps / elapsed, elapsed / steps * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, nargs="+", default=[4, 6, 8])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 256, 4096])
    parser.add_argument("--steps", type=int, default=0, help="timed steps per case (0: about 2 s each)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"{'modules':>7} {'batch':>6} {'env steps/s':>13} {'ms/step':>9}")
    for n in args.modules:
        for b in args.batch:
            steps = args.steps or max(20, min(2000, int(2000 / max(1, b // 64))))
            rate, ms = measure(n, b, steps)
            print(f"{n:>7} {b:>6} {rate:>13,.0f} {ms:>9.3f}", flush=True)


if __name__ == "__main__":
    main()
