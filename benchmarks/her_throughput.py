"""Relabelling throughput: HindsightRelabel against torchrl's HERReplayBuffer, same data, same
batch size, same reward function, one thread.

The storage holds Fetch-shaped episodes (FetchPush-v4: observation 25, goals 3, action 4, 50
steps ended by the time limit) as ``examples/fetch_her.py`` stores them, and the reward is
Fetch's own rule, vectorised NumPy, through :class:`GoalEnvReward` (no MuJoCo needed). Timed:

- ``plain``: a ``TensorDictReplayBuffer`` with a ``RandomSampler``, no relabelling (the floor);
- ``torchrl``, ``torchrl-next``: ``HERReplayBuffer`` (default keys; ``("next",
  "achieved_goal")``), 256 single transitions, 80% relabelled;
- ``ours``: the example's buffer, a ``ReplayBuffer`` whose ``SliceSampler`` draws 32 whole
  episodes (1,600 steps) and :class:`HindsightRelabel` keeps 256 of them, 80% relabelled;
- ``ours (no cache)``: the same with ``SliceSampler(cache_values=False)``, which re-reads every
  trajectory id in the storage on each sample;
- ``ours, paired``: a ``ReplayBuffer`` whose :class:`HindsightSampler` draws 256 transitions
  and a future step of each one's trajectory (512 rows), relabelled by
  ``HindsightRelabel(paired=True)``, which returns the 256;
- ``ours, slices of 8``: a ``TensorDictReplayBuffer`` of 32 slices of 8 steps, relabelled in
  place (no ``keep``).

Two timings each (medians of ``--repeats`` rounds): ``sample`` (storage unchanged between
samples) and ``cycle``: one ``extend`` of a 50-step episode then 25 samples, per sample, as in
training at 0.5 updates per env step (HERReplayBuffer rebuilds its episode index after each
write; so does a caching SliceSampler).

    python benchmarks/her_throughput.py --threads 1                    # 100,000 transitions
    python benchmarks/her_throughput.py --threads 1 --size 1000000 --json docs/results-data/fetch/her_throughput_1M.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import (
    HERReplayBuffer,
    LazyTensorStorage,
    RandomSampler,
    ReplayBuffer,
    SliceSampler,
    TensorDictReplayBuffer,
)

from msrs_torchrl.training.her import GoalEnvReward, HindsightRelabel
from msrs_torchrl.training.her_sampler import HindsightSampler

STEPS = 50
TRAJ = ("collector", "traj_ids")


class FetchRule:
    """gymnasium-robotics' Fetch ``compute_reward`` / ``compute_terminated`` (sparse, 5 cm)."""

    def compute_reward(self, achieved_goal, goal, info):
        d = np.linalg.norm(achieved_goal - goal, axis=-1)
        return -(d > 0.05).astype(np.float32)

    def compute_terminated(self, achieved_goal, desired_goal, info):
        return False


def episodes(n: int, first_id: int = 0, gen: torch.Generator | None = None) -> TensorDict:
    """``n`` Fetch-shaped episodes of 50 steps, flat, as a collector batch per episode."""
    t = n * STEPS
    ag = (torch.randn(n, STEPS + 1, 3, generator=gen) * 0.01).cumsum(1) + 1.0
    last = torch.arange(STEPS).eq(STEPS - 1).expand(n, STEPS).reshape(t, 1)
    goal = (torch.rand(n, 1, 3, generator=gen) * 0.3 + 1.0).expand(n, STEPS, 3).reshape(t, 3)
    td = TensorDict(
        {
            "observation": torch.randn(t, 25, generator=gen),
            "achieved_goal": ag[:, :-1].reshape(t, 3),
            "desired_goal": goal,
            "action": torch.rand(t, 4, generator=gen) * 2 - 1,
            "collector": {"traj_ids": torch.arange(first_id, first_id + n).repeat_interleave(STEPS)},
            "next": {
                "observation": torch.randn(t, 25, generator=gen),
                "achieved_goal": ag[:, 1:].reshape(t, 3),
                "desired_goal": goal,
                "reward": torch.zeros(t, 1),
                "terminated": torch.zeros(t, 1, dtype=torch.bool),
                "truncated": last,
                "done": last,
            },
        },
        [t],
    )
    td["next", "reward"] = GoalEnvReward(FetchRule(), terminated=False)(td)
    return td


def buffers(capacity: int, batch: int, slices: int) -> dict[str, ReplayBuffer]:
    rule = FetchRule()
    reward = GoalEnvReward(rule, terminated=False)
    return {
        "plain": TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=RandomSampler(), batch_size=batch),
        "torchrl": HERReplayBuffer(reward, her_ratio=0.8, storage=LazyTensorStorage(capacity), batch_size=batch),
        "torchrl-next": HERReplayBuffer(
            reward, her_ratio=0.8, achieved_goal_key=("next", "achieved_goal"), storage=LazyTensorStorage(capacity), batch_size=batch
        ),
        "ours": ReplayBuffer(
            storage=LazyTensorStorage(capacity),
            sampler=SliceSampler(slice_len=STEPS, traj_key=TRAJ, truncated_key=None, strict_length=False, cache_values=True),
            batch_size=slices * STEPS,
            transform=HindsightRelabel(GoalEnvReward(rule), keep=batch),
        ),
        "ours (no cache)": ReplayBuffer(
            storage=LazyTensorStorage(capacity),
            sampler=SliceSampler(slice_len=STEPS, traj_key=TRAJ, truncated_key=None, strict_length=False),
            batch_size=slices * STEPS,
            transform=HindsightRelabel(GoalEnvReward(rule), keep=batch),
        ),
        "ours, paired": ReplayBuffer(
            storage=LazyTensorStorage(capacity),
            sampler=HindsightSampler(),
            batch_size=batch,
            transform=HindsightRelabel(GoalEnvReward(rule), paired=True),
        ),
        "ours, slices of 8": TensorDictReplayBuffer(
            storage=LazyTensorStorage(capacity),
            sampler=SliceSampler(slice_len=8, traj_key=TRAJ, truncated_key=None, strict_length=False, cache_values=True),
            batch_size=batch,
            transform=HindsightRelabel(GoalEnvReward(rule)),
        ),
    }


def time_sample(rb, k: int) -> float:
    rb.sample()
    t = time.perf_counter()
    for _ in range(k):
        rb.sample()
    return (time.perf_counter() - t) / k * 1e3


def time_cycle(rb, new: list[TensorDict], per_extend: int) -> float:
    t = time.perf_counter()
    for ep in new:
        rb.extend(ep)
        for _ in range(per_extend):
            rb.sample()
    return (time.perf_counter() - t) / (len(new) * per_extend) * 1e3


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=100_000, help="transitions in the storage")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--slices", type=int, default=32)
    p.add_argument("--samples", type=int, default=50, help="samples per round")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    n_ep = args.size // STEPS
    data = episodes(n_ep, gen=gen)
    cycles = args.repeats * 2
    new = [episodes(1, n_ep + i, gen) for i in range(cycles)]
    capacity = args.size + cycles * STEPS
    rbs = buffers(capacity, args.batch, args.slices)
    for rb in rbs.values():
        rb.extend(data)
    sample = {name: [] for name in rbs}
    cycle = {name: [] for name in rbs}
    for r in range(args.repeats):  # interleaved, so load changes hit every variant alike
        for name, rb in rbs.items():
            sample[name].append(time_sample(rb, args.samples))
            cycle[name].append(time_cycle(rb, new[2 * r : 2 * r + 2], 25))
    rows = {name: {"sample_ms": statistics.median(sample[name]), "cycle_ms": statistics.median(cycle[name])} for name in rbs}
    ref = rows["torchrl"]
    print(f"storage {args.size:,} transitions, batch {args.batch}, {args.threads} thread(s), medians of {args.repeats} rounds")
    print("| buffer | sample (ms) | x torchrl | extend + 25 samples, per sample (ms) | x torchrl |")
    print("|---|---|---|---|---|")
    for name, row in rows.items():
        print(f"| {name} | {row['sample_ms']:.2f} | {row['sample_ms'] / ref['sample_ms']:.2f} | "
              f"{row['cycle_ms']:.2f} | {row['cycle_ms'] / ref['cycle_ms']:.2f} |")
    record = {"size": args.size, "batch": args.batch, "slices": args.slices, "threads": args.threads,
              "repeats": args.repeats, "samples": args.samples, "rows": rows}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(record, indent=1))
    return record


if __name__ == "__main__":
    main()
