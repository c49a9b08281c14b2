"""What hindsight relabelling costs next to one discrete-SAC gradient step.

    python benchmarks/her_cost.py                       # n = 6, batch 512, 50 repeats
    python benchmarks/her_cost.py --modules 4 --batch 256 --threads 1

Fills a ``make_her_replay_buffer`` from ``MSRSEnv(num_modules=n, batch_size=(64,))`` with a
``Collector`` whose policy is an untrained masked actor (valid actions, nearly uniform), then
times, as medians over ``--repeats``:

- ``sample``: one ``rb.sample()`` without relabelling (``her_ratio=0``: slice sampling only);
- ``sample + HER``: the same with ``her_ratio=0.8``;
- ``HindsightRelabel``: the transform alone on a sampled batch (goal choice, ``reward_fn``,
  write-back);
- ``reward_fn``: ``MSRSEnv.compute_reward`` alone on the relabelled transitions;
- ``SAC step``: one gradient step of ``DiscreteSACLoss`` (actor, twin Q and alpha losses,
  backward, Adam, soft target update) on a sampled batch, with the project's networks: 3 hidden
  layers of 256 with LayerNorm over the flattened positions and goal (6 n inputs), 48 n + 1
  actions, a ``MaskedCategorical`` actor with ``neg_inf=-1e9``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.collectors import Collector
from torchrl.envs import ActionMask, TransformedEnv
from torchrl.objectives import DiscreteSACLoss, SoftUpdate

from msrs_torchrl.env import MSRSEnv
from msrs_torchrl.her import HindsightRelabel, make_her_replay_buffer
from msrs_torchrl.models import make_actor, make_qvalue


def median_ms(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=int, default=6)
    parser.add_argument("--batch", type=int, default=512, help="transitions per sample / gradient step")
    parser.add_argument("--slice-len", type=int, default=16)
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--collector-batches", type=int, default=4, help="collector batches stored")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    n = args.modules
    max_steps = 16 if n <= 4 else 25

    env = TransformedEnv(MSRSEnv(num_modules=n, batch_size=(args.envs,), max_steps=max_steps, seed=args.seed), ActionMask())
    num_actions = env.action_spec.space.n
    actor = make_actor(n, num_actions, env.action_spec)
    qvalue = make_qvalue(n, num_actions)

    frames = args.envs * max_steps
    collector = Collector(
        env, actor, frames_per_batch=frames, total_frames=frames * args.collector_batches,
        auto_register_policy_transforms=False,
    )
    buffers = {
        ratio: make_her_replay_buffer(
            frames * args.collector_batches, args.batch, args.slice_len, env.base_env.compute_reward,
            her_ratio=ratio, generator=torch.Generator().manual_seed(args.seed),
        )
        for ratio in (0.0, 0.8)
    }
    for data in collector:
        flat = data.reshape(-1)
        for rb in buffers.values():
            rb.extend(flat)
    collector.shutdown()

    plain, her = buffers[0.0], buffers[0.8]
    relabel = HindsightRelabel(env.base_env.compute_reward, generator=torch.Generator().manual_seed(args.seed))
    batch = plain.sample()
    copies = iter([batch.clone() for _ in range(args.repeats + 5)])
    relabelled = relabel(batch.clone())
    rel = (relabelled["desired_goal"] != batch["desired_goal"]).flatten(1).any(-1)
    sub = relabelled[rel]

    loss = DiscreteSACLoss(
        actor_network=actor, qvalue_network=qvalue, action_space="categorical",
        num_actions=num_actions, num_qvalue_nets=2, loss_function="l2",
    )
    loss.make_value_estimator(gamma=0.98)
    updater = SoftUpdate(loss, tau=0.005)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)

    def sac_step():
        out = loss(her.sample())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        optim.zero_grad()
        total.backward()
        optim.step()
        updater.step()

    rows = [
        ("sample", median_ms(plain.sample, args.repeats)),
        ("sample + HER", median_ms(her.sample, args.repeats)),
        ("HindsightRelabel", median_ms(lambda: relabel(next(copies)), args.repeats)),
        (f"reward_fn ({int(rel.sum())} rows)", median_ms(lambda: env.base_env.compute_reward(sub), args.repeats)),
        ("SAC step (sample + update)", median_ms(sac_step, args.repeats)),
    ]
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; n={n}, {num_actions} actions, "
        f"{len(her)} stored transitions, batch {args.batch} (sampled: {batch.numel()}), "
        f"slice_len {args.slice_len}, median of {args.repeats}"
    )
    width = max(len(name) for name, _ in rows)
    print(f"{'':<{width}}  {'ms':>8}  {'x SAC step':>10}")
    sac = rows[-1][1]
    for name, ms in rows:
        print(f"{name:<{width}}  {ms:>8.3f}  {ms / sac:>10.2f}")


if __name__ == "__main__":
    main()
