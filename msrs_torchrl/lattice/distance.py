"""Goal matching and the Hungarian-matched distance between configurations and goals."""

from __future__ import annotations

import torch

from msrs_torchrl.lattice.geometry import cell_keys, flatten_batch
from msrs_torchrl.lattice.reference import DP_MAX_MODULES, scipy_assignment_distance
from msrs_torchrl.lattice.tables import (
    MAX_TABLE_SPAN,
    coordinate_span,
    distance_table,
    span_keys,
    subset_dp_tables_on,
)

__all__ = ["matches_goal", "assignment_distance", "batch_last_costs", "subset_dp_distance"]


def matches_goal(positions: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Whether the occupied set equals the goal set (labels ignored), ``(*batch,)``."""
    a = cell_keys(positions).sort(dim=-1).values
    b = cell_keys(goals).sort(dim=-1).values
    return (a == b).all(-1)


def batch_last_costs(
    flat_p: torch.Tensor, flat_g: torch.Tensor, dtype: torch.dtype, span: int | None = None
) -> torch.Tensor:
    """``cost[i, j, b] = |p[b, i] - g[b, j]|`` ``(n, n, B)`` for ``(B, n, 3)`` cells within
    ``span`` (found from the data when None): a key difference and one gather of the lengths
    table, or the direct formula beyond ``MAX_TABLE_SPAN``. Bit-equal to the reference's costs."""
    if span is None:
        span = coordinate_span(flat_p.shape[1], flat_p, flat_g)
    if span > MAX_TABLE_SPAN:
        diff = flat_p.transpose(0, 1)[:, None] - flat_g.transpose(0, 1)[None, :]  # (n, n, B, 3)
        return diff.to(dtype).pow(2).sum(-1).sqrt()
    lengths, centre = distance_table(span, dtype, flat_p.device)
    keys_p = (span_keys(flat_p, span) + centre).transpose(0, 1)  # (n, B)
    keys_g = span_keys(flat_g, span).transpose(0, 1)
    return lengths[keys_p[:, None, :] - keys_g[None, :, :]]


def subset_dp_distance(cost: torch.Tensor) -> torch.Tensor:
    """Minimum assignment cost ``(B,)`` of batch-last costs ``(n, n, B)``, ``n <= 12``.

    The reference's dynamic programme with the batch last, so that every gather copies
    whole rows of ``B`` values: level l assigns module l - 1 to one cell j of each l-subset
    S, ``best_l[S] = min over j in S of best_{l-1}[S - j] + cost[l - 1, j]``. The same
    additions in the same order as the reference, hence bit-equal results.
    """
    n, _, B = cost.shape
    tables = subset_dp_tables_on(n, cost.device)
    best = cost[0]  # level 1: the singletons {j} in order j = 0 .. n - 1
    for level in range(1, n):
        previous, cell = tables[level]
        candidates = best.index_select(0, previous) + cost[level].index_select(0, cell)
        best = candidates.view(previous.numel() // (level + 1), level + 1, B).amin(1)
    return best[0]


def assignment_distance(
    positions: torch.Tensor, goals: torch.Tensor, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Hungarian distance: min over one-to-one assignments of summed Euclidean distances.

    ``positions (*batch, n, 3)``, ``goals`` of the same shape or one ``(n, 3)``. Exact for
    every batch element: for ``n <= 12`` a batched dynamic programme over subsets of goal
    cells (``O(n 2^n)`` per configuration, batch last, costs from a lengths table) runs in
    torch; above that scipy's ``linear_sum_assignment`` solves each configuration.
    """
    n = positions.shape[-2]
    flat_p, batch_shape = flatten_batch(positions)
    flat_g = goals.expand(*batch_shape, n, 3).reshape(-1, n, 3)
    if n > DP_MAX_MODULES:
        cost = (flat_p[:, :, None, :] - flat_g[:, None, :, :]).to(dtype).pow(2).sum(-1).sqrt()
        return scipy_assignment_distance(cost).to(positions.device).reshape(batch_shape)
    return subset_dp_distance(batch_last_costs(flat_p, flat_g, dtype)).reshape(batch_shape)
