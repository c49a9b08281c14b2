"""Identities of configurations as single int64 hashes, for the "visited" sets of searches and
loop-free rollouts: batched, exact up to 64-bit hash collisions (negligible at these sizes)."""

from __future__ import annotations

import functools

import torch

from msrs_torchrl import lattice

__all__ = ["configuration_hash"]


@functools.lru_cache(maxsize=32)
def _weights(num_modules: int) -> torch.Tensor:
    # Fixed odd multipliers, one per slot: the hash is the wrapping int64 sum over slots of the
    # mixed cell key x multiplier.
    generator = torch.Generator().manual_seed(0x5EED + num_modules)
    return torch.randint(1, 2**62, (num_modules,), generator=generator, dtype=torch.int64) * 2 + 1


def configuration_hash(positions: torch.Tensor, labelled: bool = True) -> torch.Tensor:
    """``(*batch, n, 3)`` configurations -> ``(*batch,)`` int64 hashes.

    ``labelled=True``: the labelled configuration (which module is where: the state a policy
    sees); ``False``: the cell set only (the shape, as the exact planner and goals see it).
    Equal configurations always get equal hashes.
    """
    keys = lattice.cell_keys(positions)  # (*batch, n)
    if not labelled:
        keys = keys.sort(dim=-1).values
    mixed = keys * _weights(positions.shape[-2]).to(positions.device)
    mixed = mixed ^ (mixed >> 29)  # spread the high bits into the low ones before summing
    return mixed.sum(-1)
