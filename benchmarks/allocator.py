"""Page faults and time of a gradient step and of a collection epoch, with glibc's default
allocator thresholds and with :func:`msrs_torchrl.allocator.keep_freed_memory`, in the same run.

    python benchmarks/allocator.py                  # the 4- and 6-module presets, and the factorised network at 6
    python benchmarks/allocator.py --cases 4 --repeats 40

Each case runs twice in a fresh process (the thresholds are per process): once with
``MSRS_KEEP_FREED_MEMORY=0`` and once with the default. Page faults (minor, from
``getrusage``) do not depend on what else runs on the machine; times do (medians; 1 thread).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

from timing import preset_update, update_steps

CASES = {
    "4": ["modules=4"],
    "6": ["modules=6"],
    "6-factorised": ["modules=6", "network.kind=factorised"],
}


def faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def counters() -> tuple[float, int]:
    return time.perf_counter(), faults()


def measure(overrides: list[str], repeats: int) -> dict:
    """One case in this process: a collection epoch, then ``repeats`` gradient steps."""
    import torch

    from msrs_torchrl.allocator import keep_freed_memory

    kept = keep_freed_memory()
    torch.set_num_threads(1)
    update, buffer, epochs = preset_update(overrides, counters)
    steps = update_steps(update, buffer, repeats, counters)
    return {"kept": kept, "collection_s": epochs[-1][0], "collection_faults": epochs[-1][1],
            "step_ms": statistics.median(t for t, _ in steps) * 1e3,
            "step_faults": statistics.fmean(f for _, f in steps)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(CASES[args.worker], args.repeats)))
        return
    print(f"{'case':<14} {'':<22} {'glibc default':>14} {'kept':>10} {'ratio':>7}")
    for case in args.cases:
        results = []
        for keep in ("0", "1"):
            out = subprocess.run([sys.executable, __file__, "--worker", case, "--repeats", str(args.repeats)],
                                 env={**os.environ, "MSRS_KEEP_FREED_MEMORY": keep}, capture_output=True, text=True, check=True)
            results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        default, kept = results
        for key, label in (("step_faults", "page faults / step"), ("step_ms", "gradient step (ms)"),
                           ("collection_faults", "page faults / epoch"), ("collection_s", "collection epoch (s)")):
            print(f"{case:<14} {label:<22} {default[key]:>14.4g} {kept[key]:>10.4g} {default[key] / max(kept[key], 1e-9):>7.2f}", flush=True)


if __name__ == "__main__":
    main()
