"""Cost of the networks: one gradient step and one collection epoch per network and width.

    python benchmarks/network_speed.py                       # 6 modules: the MLP, factorised widths 32 / 64 / 128
    python benchmarks/network_speed.py --modules 8 --widths 64 --repeats 10

For each network, the preset's environment, buffer, loss and ``SACUpdate`` exactly as
``train(cfg)`` builds them (untrained networks, 1 thread): the time of one collection epoch
(the preset's ``episodes_per_epoch`` environments for ``max_steps`` steps, the second of two)
and the median of ``--repeats`` gradient steps (sample + update, actor and critic steps
alternating), all in one run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from timing import preset_update, update_steps

from msrs_torchrl.allocator import keep_freed_memory
from msrs_torchrl.config.cli import module_preset


def measure(overrides: list[str], repeats: int) -> tuple[float, float]:
    """(collection epoch in s, gradient step in ms) of one configuration."""
    def clock():
        return (time.perf_counter(),)

    update, buffer, epochs = preset_update(overrides, clock)
    steps = update_steps(update, buffer, repeats + repeats % 2, clock)
    return epochs[-1][0], statistics.median(t for (t,) in steps) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=module_preset, default=6, help="a preset of conf/modules/")
    parser.add_argument("--widths", type=int, nargs="+", default=[32, 64, 128], help="factorised network widths")
    parser.add_argument("--layers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(1)
    print(f"{args.modules} modules (preset), 1 thread, torch {torch.__version__}")
    print(f"{'network':<32} {'collection epoch (s)':>21} {'gradient step (ms)':>19}")
    cases = [("mlp (the paper's)", [])] + [
        (f"factorised, width {w}, {args.layers} layers", ["network.kind=factorised", f"network.width={w}", f"network.layers={args.layers}"])
        for w in args.widths
    ]
    for name, overrides in cases:
        collection, step = measure([f"modules={args.modules}", *overrides], args.repeats)
        print(f"{name:<32} {collection:>21.2f} {step:>19.1f}", flush=True)


if __name__ == "__main__":
    main()
