"""What hindsight relabelling costs next to one discrete-SAC gradient step, as training runs them.

    python benchmarks/her_cost.py                       # the 6-module preset, 50 repeats
    python benchmarks/her_cost.py --modules 4 --batch 256 --threads 1

Builds the preset's replay buffer, networks, loss and update exactly as ``train(cfg)`` does
(``msrs_torchrl.training.make_buffer``: strict slices of collector rows, ``HindsightRelabel``),
fills it from a ``Collector`` whose policy is the untrained masked actor (valid actions,
nearly uniform), then times, as medians over ``--repeats``:

- ``sample``: one ``rb.sample()`` without relabelling (``her.enabled=false``: slice sampling only);
- ``sample + HER``: the same with the preset's ``her.ratio``;
- ``HindsightRelabel``: the transform alone on a sampled batch (goal choice, ``reward_fn``,
  write-back);
- ``reward_fn``: ``MSRSEnv.compute_reward`` alone on the relabelled transitions;
- ``SAC step``: one gradient step of training's ``SACUpdate`` (actor, twin Q and alpha losses,
  backward, Adam, delayed actor and target updates) on a sampled batch.
"""

from __future__ import annotations

import argparse

import torch
from timing import time_ms

from msrs_torchrl.checkpoint import Counters
from msrs_torchrl.config import compose_config
from msrs_torchrl.config.cli import module_preset
from msrs_torchrl.training import (
    HindsightRelabel,
    SACUpdate,
    make_buffer,
    make_collector,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    tag_rows,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=module_preset, default=6, help="a preset of conf/modules/")
    parser.add_argument("--batch", type=int, default=0, help="transitions per sample / gradient step (0: the preset's)")
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--collector-batches", type=int, default=4, help="collector batches stored")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    overrides = [f"modules={args.modules}", f"seed={args.seed}", f"collector.episodes_per_epoch={args.envs}"]
    cfg = compose_config("config", overrides + ([f"buffer.batch_size={args.batch}"] if args.batch else []))
    torch.manual_seed(cfg.seed)
    n = cfg.env.num_modules

    env = make_env(cfg, args.envs, seed=cfg.seed)
    reward_fn = env.base_env.reward_function()
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    num_actions = env.action_spec.space.n
    frames = args.envs * cfg.env.max_steps * args.collector_batches
    plain_cfg = cfg.copy()
    plain_cfg.her.enabled = False
    plain, her = (make_buffer(c, reward_fn, frames, cfg.seed) for c in (plain_cfg, cfg))
    collector = make_collector(cfg, env, policy, args.collector_batches)
    for epoch, data in enumerate(collector):
        rows = tag_rows(data, epoch).reshape(-1)
        plain.extend(rows)
        her.extend(rows)
    collector.shutdown()

    relabel = HindsightRelabel(reward_fn, her_ratio=cfg.her.ratio, generator=torch.Generator().manual_seed(args.seed))
    batch = plain.sample()
    copies = iter([batch.clone() for _ in range(args.repeats + 5)])
    relabelled = relabel(batch.clone())
    rel = (relabelled["desired_goal"] != batch["desired_goal"]).flatten(1).any(-1)
    sub = relabelled[rel]

    loss, target_updater = make_loss(cfg, loss_actor, qvalue, num_actions)
    update = SACUpdate(loss, make_optimizers(cfg, loss), target_updater, Counters(),
                       cfg.loss.actor_update_every, cfg.loss.target_update_every)
    steps = iter(range(10**9))

    def sac_step():
        update(her.sample(), next(steps))

    rows = [
        ("sample", time_ms(plain.sample, args.repeats)),
        ("sample + HER", time_ms(her.sample, args.repeats)),
        ("HindsightRelabel", time_ms(lambda: relabel(next(copies)), args.repeats)),
        (f"reward_fn ({int(rel.sum())} rows)", time_ms(lambda: reward_fn(sub), args.repeats)),
        ("SAC step (sample + update)", time_ms(sac_step, args.repeats)),
    ]
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; n={n}, {num_actions} actions, "
        f"{len(her)} stored transitions, batch {cfg.buffer.batch_size} (sampled: {batch.numel()}), "
        f"slice_len {cfg.buffer.slice_len}, median of {args.repeats}"
    )
    width = max(len(name) for name, _ in rows)
    print(f"{'':<{width}}  {'ms':>8}  {'x SAC step':>10}")
    sac = rows[-1][1]
    for name, ms in rows:
        print(f"{name:<{width}}  {ms:>8.3f}  {ms / sac:>10.2f}")


if __name__ == "__main__":
    main()
