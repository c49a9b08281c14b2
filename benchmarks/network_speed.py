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

from msrs_torchrl.allocator import keep_freed_memory
from msrs_torchrl.checkpoint import Counters
from msrs_torchrl.config import compose_config
from msrs_torchrl.training import (
    SACUpdate,
    make_buffer,
    make_collector,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    tag_rows,
)


def measure(overrides: list[str], repeats: int) -> tuple[float, float]:
    """(collection epoch in s, gradient step in ms) of one configuration."""
    torch.manual_seed(0)
    cfg = compose_config("config", overrides)
    envs = cfg.collector.episodes_per_epoch
    env = make_env(cfg, envs, seed=0)
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    buffer = make_buffer(cfg, env.base_env.reward_function(), 2 * envs * cfg.env.max_steps, seed=0)
    collector = make_collector(cfg, env, policy, epochs=2)
    start = time.perf_counter()
    for epoch, data in enumerate(collector):
        buffer.extend(tag_rows(data, epoch).reshape(-1))
        collection, start = time.perf_counter() - start, time.perf_counter()
    collector.shutdown()
    loss, target = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    update = SACUpdate(loss, make_optimizers(cfg, loss), target, Counters(),
                       cfg.loss.actor_update_every, cfg.loss.target_update_every)
    for step in range(4):
        update(buffer.sample(), step)
    times = []
    for step in range(repeats + repeats % 2):
        began = time.perf_counter()
        update(buffer.sample(), step)
        times.append(time.perf_counter() - began)
    return collection, statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, default=6)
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
