"""Where a finished training run's time went, from its own per-epoch log.

    python benchmarks/epoch_times.py RUN_DIR [RUN_DIR ...]

For each run directory of ``train.py``: every epoch's collection and update time (from the
logged ``env_steps_per_s`` and ``gradient_steps_per_s`` and the epoch's frames and gradient
steps), their sum over the run, the median epoch (the first left out: start-up and
compilation) and the median of the first ten, against ``results.json``'s wall time; what
the wall time holds beyond the two phases (buffer writes, logging, checkpoints) is the
difference.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path


def read(run_dir: Path, name: str) -> list[float]:
    path = next(run_dir.glob(f"*/scalars/{name}.csv"))
    return [float(line.split(",")[1]) for line in path.read_text().splitlines()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="train.py run directories")
    args = parser.parse_args()
    for run in args.runs:  # checked before the table starts: bad input is one line
        if not (run / "results.json").is_file():
            parser.exit(2, f"error: {run}: no results.json (not a finished train.py run directory)\n")
    print(f"{'run':<28} {'epochs':>6} {'phases (s)':>10} {'wall (s)':>9} {'outside (s)':>11} "
          f"{'median s/epoch':>14} {'epochs 2-10':>11} {'first (s)':>9} {'mean s/epoch':>12}")
    for run in args.runs:
        results = json.loads((run / "results.json").read_text())
        frames = read(run, "frames")
        env_rates, grad_rates = read(run, "env_steps_per_s"), read(run, "gradient_steps_per_s")
        steps_per_epoch = results["gradient_steps"] / results["epochs"]
        per_epoch_frames = [b - a for a, b in zip([0.0, *frames], frames)]
        epoch_s = [f / e + steps_per_epoch / g for f, e, g in zip(per_epoch_frames, env_rates, grad_rates)]
        wall = results["train_wall_time_s"]
        print(f"{run.name:<28} {len(epoch_s):>6} {sum(epoch_s):>10.0f} {wall:>9.0f} {wall - sum(epoch_s):>11.0f} "
              f"{statistics.median(epoch_s[1:]):>14.3f} {statistics.median(epoch_s[1:10]):>11.3f} "
              f"{epoch_s[0]:>9.1f} {wall / len(epoch_s):>12.3f}")


if __name__ == "__main__":
    main()
