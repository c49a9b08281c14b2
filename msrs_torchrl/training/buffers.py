"""Replay buffers of trajectory slices with hindsight relabelling: the one factory that
training, the benchmarks and the tests share."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.data.replay_buffers.storages import Storage

from msrs_torchrl.training.her import HindsightRelabel, RewardFn

__all__ = ["make_her_replay_buffer", "tag_rows", "ROW_KEY", "UNSTORED_KEYS"]

#: Key of the row ids written by :func:`tag_rows`.
ROW_KEY = "row_id"


#: Collector outputs no update reads, left out of the replay buffer: the policy's logits (43% of
#: a stored 4-module transition's bytes, and every sample copies them) and RewardSum's totals.
UNSTORED_KEYS = ("logits", "episode_reward", ("next", "episode_reward"))


def tag_rows(data: TensorDictBase, epoch: int, drop=UNSTORED_KEYS) -> TensorDictBase:
    """The rows of a ``[B, T]`` collector batch to store: without the ``drop`` keys, each row
    with an id unique over the run (``ROW_KEY``). ``data`` itself keeps its keys."""
    data = data.exclude(*drop)
    rows = torch.arange(data.shape[0], dtype=torch.int64) + epoch * data.shape[0]
    data.set(ROW_KEY, rows[:, None].expand(data.shape).clone())
    return data


def make_her_replay_buffer(
    capacity: int,
    batch_size: int,
    slice_len: int,
    reward_fn: RewardFn,
    *,
    her_ratio: float = 0.8,
    strategy: str = "future",
    storage: Storage | None = None,
    traj_key: NestedKey = ("collector", "traj_ids"),
    step_key: NestedKey | None = None,
    slice_key: NestedKey | None = None,
    generator: torch.Generator | None = None,
    relabel_generator: torch.Generator | None = None,
    relabel_kwargs: dict[str, Any] | None = None,
    **kwargs: Any,
) -> TensorDictReplayBuffer:
    """A replay buffer of slices of trajectories, relabelled by :class:`HindsightRelabel`.

    Extend it with collector batches flattened row major, ``rb.extend(data.reshape(-1))`` for a
    ``[B, T]`` batch from :class:`torchrl.collectors.Collector` (which writes ``traj_key``), or
    with any 1-D data in which each trajectory's steps are stored in order. Each sample is made
    of ``batch_size // slice_len`` slices, each a contiguous run of at most ``slice_len`` steps
    of one trajectory: runs shorter than ``slice_len`` (short episodes, and pieces of episodes
    cut by the end of a collector batch) are returned whole, so a batch can hold fewer than
    ``batch_size`` transitions (``SliceSampler(strict_length=False)``; a strict sampler would
    never return the short, successful episodes).

    With ``slice_key`` (training's layout, see :func:`tag_rows`), slices are cut from runs of
    that key instead: rows of a collector batch that each start fresh episodes and all hold
    ``T >= slice_len`` steps, so every slice has exactly ``slice_len`` steps and every batch
    exactly ``batch_size`` transitions (a strict sampler), while ``traj_key`` still keeps each
    relabelled goal inside its own episode.

    Args:
        capacity: transitions kept (``LazyTensorStorage(capacity)`` unless ``storage`` is given).
        batch_size: transitions per sample at most; a multiple of ``slice_len``.
        slice_len: longest slice. At least the episode length to see the whole remaining
            episode of every sampled step (with ``step_key``; without it, the rest of the
            episode's piece in its collector batch).
        reward_fn: see :class:`HindsightRelabel`.

    Keyword Args:
        her_ratio, strategy: see :class:`HindsightRelabel`.
        storage: a 1-D storage to use instead of ``LazyTensorStorage(capacity)``.
        traj_key: trajectory ids; the collector's by default.
        step_key: a step counter stored with the data (e.g. ``"step_count"``). When given, the
            sampler is ``SliceSampler(fragmented=True, step_key=step_key)``, which joins the
            pieces of a trajectory stored in different collector batches, and slices can span a
            whole episode. The ``(trajectory id, step)`` pairs must then be unique in the
            buffer: a new collector that restarts its ids at 0 while old data is stored makes
            sampling fail. Default ``None``: plain ``SliceSampler`` over storage runs.
        slice_key: the key whose runs are sliced, strictly (see above); default: ``traj_key``.
        generator: seeds the buffer's sampling (``rb.set_rng``) and, unless
            ``relabel_generator`` is given, through a seed drawn from it, the transform's own.
        relabel_generator: the transform's generator (goal choice, relabel draws).
        relabel_kwargs: further keyword arguments of :class:`HindsightRelabel` (key names).
        **kwargs: forwarded to :class:`~torchrl.data.TensorDictReplayBuffer` (e.g. ``prefetch``).
    """
    if slice_len < 1 or batch_size < slice_len or batch_size % slice_len:
        raise ValueError(
            f"batch_size must be a positive multiple of slice_len, got batch_size={batch_size}, slice_len={slice_len}"
        )
    transform_gen = relabel_generator
    if transform_gen is None and generator is not None:
        seed = int(torch.randint(0, 2**62, (), generator=generator, device=generator.device))
        transform_gen = torch.Generator(device=generator.device).manual_seed(seed)
    transform_kwargs: dict[str, Any] = {"traj_key": traj_key, "generator": transform_gen}
    sampler_kwargs: dict[str, Any] = {}
    if step_key is not None:
        transform_kwargs["step_key"] = step_key
        sampler_kwargs = {"fragmented": True, "step_key": step_key}
    transform_kwargs.update(relabel_kwargs or {})
    transform = HindsightRelabel(reward_fn, her_ratio=her_ratio, strategy=strategy, **transform_kwargs)
    sampler = SliceSampler(
        slice_len=slice_len,
        traj_key=traj_key if slice_key is None else slice_key,
        strict_length=slice_key is not None,
        truncated_key=None,
        cache_values=True,
        **sampler_kwargs,
    )
    return TensorDictReplayBuffer(
        # compilable: counters as tensors rather than multiprocessing values, whose semaphores the
        # resource tracker reports as leaked when a run is killed (this buffer is never shared).
        storage=storage if storage is not None else LazyTensorStorage(capacity, compilable=True),
        compilable=True,
        sampler=sampler,
        batch_size=batch_size,
        transform=transform,
        generator=generator,
        **kwargs,
    )
