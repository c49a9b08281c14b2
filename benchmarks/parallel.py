"""What a second process (or core) buys: collection with 1 and 2 worker processes, a 2-seed
sweep with the joblib launcher against one job after the other, and a training epoch with 1
thread, with 2 threads, and with collection overlapped with the updates.

    python benchmarks/parallel.py                       # both, 6 modules for collection
    python benchmarks/parallel.py --only collection --modules 6 --batches 8
    python benchmarks/parallel.py --only sweep --sweep-epochs 30
    python benchmarks/parallel.py --only overlap --modules 6 --overlap-epochs 20

Collection: the preset's collector (``episodes_per_epoch`` environments x ``max_steps`` steps
a batch, an untrained masked policy, reset at each batch) with ``collector.workers=1`` and
``=2``; env steps per second over ``--batches`` batches after one warm-up batch. With 1
worker the collection runs in this process on 1 torch thread; with 2, each worker process
steps half of the environments on 1 thread. Sweep: ``train.py -m seed=0,1 modules=4
epochs=E`` with Hydra's basic launcher (one job after the other, threads=1) and with
``hydra/launcher=local2`` (joblib, 2 jobs at once, 1 thread each), wall time of the whole
command. Needs the ``[sweep]`` extra for the second. Overlap: ``train.py modules=N
epochs=E`` with ``threads=1``, ``threads=2``, and ``threads=1 collector.sync=false`` (one
worker process collects the next epoch while this one updates), training wall time per
epoch from ``results.json`` (start-up included, the final check excluded). Run on an
otherwise idle machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from msrs_torchrl.config import compose_config
from msrs_torchrl.config.cli import module_preset
from msrs_torchrl.training.factories import (
    as_rows,
    make_collector,
    make_env,
    make_models,
    shutdown_collector,
)

ROOT = Path(__file__).resolve().parents[1]


def collection_rate(modules: int, workers: int, batches: int) -> float:
    torch.set_num_threads(1)
    cfg = compose_config("config", [f"modules={modules}", f"collector.workers={workers}"])
    env = make_env(cfg, cfg.collector.episodes_per_epoch, seed=0)
    torch.manual_seed(0)
    policy, _, _ = make_models(cfg, env.action_spec)
    collector = make_collector(cfg, env, policy, epochs=batches + 1)
    frames, began = 0, None
    for i, data in enumerate(collector):
        data = as_rows(data)
        if i == 0:  # warm-up: worker start, first resets
            began = time.perf_counter()
            continue
        frames += data.numel()
    seconds = time.perf_counter() - began
    shutdown_collector(collector)
    return frames / seconds


def sweep_seconds(launcher: list[str], epochs: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(ROOT / "train.py"), "-m", *launcher, "seed=0,1", "modules=4", f"epochs={epochs}",
               "eval.goals=0", "logger.progress=false", f"hydra.sweep.dir={tmp}/sweep"]
        began = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
        return time.perf_counter() - began


def epoch_seconds(modules: int, epochs: int, overrides: list[str]) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(ROOT / "train.py"), f"modules={modules}", f"epochs={epochs}", "eval.goals=0",
               "logger.progress=false", f"hydra.run.dir={tmp}/run", *overrides]
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
        import json

        return json.loads((Path(tmp) / "run" / "results.json").read_text())["train_wall_time_s"] / epochs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=("collection", "sweep", "overlap"))
    parser.add_argument("--overlap-epochs", type=int, default=20)
    parser.add_argument("--modules", type=module_preset, default=6, help="a preset of conf/modules/")
    parser.add_argument("--batches", type=int, default=6)
    parser.add_argument("--sweep-epochs", type=int, default=30)
    args = parser.parse_args()
    if args.only in (None, "collection"):
        rates = {w: collection_rate(args.modules, w, args.batches) for w in (1, 2)}
        print(f"collection, {args.modules} modules (preset batch), env steps/s:")
        print("| workers | env steps/s | vs 1 worker |")
        print("|---|---|---|")
        for w, rate in rates.items():
            print(f"| {w} | {rate:,.0f} | {rate / rates[1]:.2f}x |")
    if args.only in (None, "overlap"):
        settings = {"1 thread": ["threads=1"], "2 threads": ["threads=2"],
                    "1 thread + overlapped collection (collector.sync=false)": ["threads=1", "collector.sync=false"]}
        seconds = {name: epoch_seconds(args.modules, args.overlap_epochs, o) for name, o in settings.items()}
        epochs = compose_config("config", [f"modules={args.modules}"]).epochs
        print(f"training, {args.modules}-module preset, {args.overlap_epochs} epochs, wall time per epoch:")
        print("| setting | s / epoch | vs 1 thread | preset estimate |")
        print("|---|---|---|---|")
        base = seconds["1 thread"]
        for name, sec in seconds.items():
            print(f"| {name} | {sec:.2f} | {base / sec:.2f}x | {sec * epochs / 60:.1f} min |")
    if args.only in (None, "sweep"):
        one_by_one = sweep_seconds(["threads=1"], args.sweep_epochs)
        parallel = sweep_seconds(["hydra/launcher=local2"], args.sweep_epochs)
        print(f"sweep of 2 seeds, 4 modules, {args.sweep_epochs} epochs each, wall time:")
        print("| launcher | wall time | vs one after the other |")
        print("|---|---|---|")
        print(f"| basic (one after the other, 1 thread) | {one_by_one:.1f} s | 1.00x |")
        print(f"| joblib, local2 (2 at once, 1 thread each) | {parallel:.1f} s | {one_by_one / parallel:.2f}x faster |")


if __name__ == "__main__":
    main()
