"""Cost of one replay sample (slices + HER) as the preset's buffer fills up.

    python benchmarks/sample_vs_fill.py --modules 6 --threads 1

Collects one epoch with an untrained policy, then writes it again and again (each copy
tagged as a new epoch, as training's ``tag_rows`` does) until the buffer holds what the
preset ever stores (``buffer.size`` or all the preset's frames, whichever is less), timing
``buffer.sample()`` on the way: the median of 50 samples and the first sample after an
``extend`` (when ``SliceSampler`` rebuilds its cached trajectory bounds). Short benchmark runs (``train_speed.py``) see a nearly empty buffer; a
full preset spends most of its epochs with a full one.
"""

from __future__ import annotations

import argparse
import time

import torch
from timing import time_ms

from msrs_torchrl.config import compose_config
from msrs_torchrl.config.cli import module_preset
from msrs_torchrl.training import (
    make_buffer,
    make_collector,
    make_env,
    make_models,
    shutdown_collector,
    tag_rows,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=module_preset, default=6, help="a preset of conf/modules/")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--points", type=int, default=5, help="fill levels timed")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = compose_config("config", [f"modules={args.modules}"])
    torch.manual_seed(0)
    env = make_env(cfg, cfg.collector.episodes_per_epoch, seed=0)
    policy, _, _ = make_models(cfg, env.action_spec)
    buffer = make_buffer(cfg, env.base_env.reward_function(), cfg.buffer.size, seed=0)
    collector = make_collector(cfg, env, policy, epochs=1)
    data = next(iter(collector))
    shutdown_collector(collector)
    stored = min(cfg.buffer.size, cfg.epochs * data.numel())  # the most the preset's buffer holds
    epochs = -(-stored // data.numel())
    timed = {round(epochs * k / max(args.points - 1, 1)) for k in range(args.points)} | {1}
    print(f"{args.modules} modules, buffer of {cfg.buffer.size:,} transitions ({stored:,} stored at most), "
          f"batch {cfg.buffer.batch_size}, {torch.get_num_threads()} thread(s)")
    print(f"{'stored':>10} {'first sample after extend (ms)':>31} {'sample (ms, median of 50)':>26}")
    for epoch in range(1, epochs + 1):
        buffer.extend(tag_rows(data, epoch).reshape(-1))
        if epoch in timed:
            start = time.perf_counter()
            buffer.sample()
            first = (time.perf_counter() - start) * 1e3
            print(f"{len(buffer):>10,} {first:>31.2f} {time_ms(buffer.sample, 50, warmup=5):>26.2f}", flush=True)


if __name__ == "__main__":
    main()
