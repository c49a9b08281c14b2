"""Training throughput of the presets: env steps and gradient steps per second.

    python benchmarks/train_speed.py                    # 4 and 6 modules, 20 epochs each
    python benchmarks/train_speed.py --modules 4 --epochs 50 --threads 1
    python benchmarks/train_speed.py --threads 1 --variants "" compile=true threads=2   # side by side

Runs ``train.py modules=N epochs=E`` in a temporary directory and reads its CSV log:
``env_steps_per_s`` is collection (policy + env + collector) only, ``gradient_steps_per_s``
the update phase (sampling, HER relabelling, loss, optimisers) only; the epoch time covers
both. The first epoch is left out (start-up, and ``compile=true``'s compilation, whose time is
printed separately as the first epoch's excess over the median). ``--variants``: one run per
preset and variant, each a space-separated list of extra overrides ("" = none).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from msrs_torchrl.config import compose_config
from msrs_torchrl.config.cli import module_preset

ROOT = Path(__file__).resolve().parents[1]


def read(run_dir: Path, name: str) -> list[float]:
    path = next(run_dir.glob(f"*/scalars/{name}.csv"))
    return [float(line.split(",")[1]) for line in path.read_text().splitlines()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", nargs="+", type=module_preset, default=[4, 6], help="presets of conf/modules/")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--variants", nargs="+", default=[""], help='extra overrides per run, e.g. "" compile=true')
    args = parser.parse_args()
    print(f"{'preset':>6} {'variant':<22} {'epochs':>6} {'env steps/s':>12} {'grad steps/s':>13} {'s/epoch':>8} "
          f"{'1st epoch extra s':>17} {'preset epochs':>13} {'est. preset time':>17}")
    for preset in args.modules:
        for variant in args.variants:
            with tempfile.TemporaryDirectory() as tmp:
                run_dir = Path(tmp) / "run"
                cmd = [sys.executable, str(ROOT / "train.py"), f"modules={preset}", f"epochs={args.epochs}",
                       f"threads={args.threads}", "eval.goals=0", "logger.progress=false", f"hydra.run.dir={run_dir}",
                       *variant.split()]
                subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
                env_rates, grad_rates = read(run_dir, "env_steps_per_s"), read(run_dir, "gradient_steps_per_s")
                env_rate, grad_rate = statistics.median(env_rates[1:]), statistics.median(grad_rates[1:])
                frames_per_epoch = read(run_dir, "frames")[0]
                cfg = compose_config("config", [f"modules={preset}"])
                epoch_s = frames_per_epoch / env_rate + cfg.gradient_steps_per_epoch / grad_rate
                first_s = frames_per_epoch / env_rates[0] + cfg.gradient_steps_per_epoch / grad_rates[0]
                print(f"{preset:>6} {variant or '-':<22} {args.epochs:>6} {env_rate:>12,.0f} {grad_rate:>13,.1f} {epoch_s:>8.2f} "
                      f"{first_s - epoch_s:>17.1f} {cfg.epochs:>13} {epoch_s * cfg.epochs / 60:>14.1f} min", flush=True)


if __name__ == "__main__":
    main()
