"""Goal matching and the Hungarian-matched distance between configurations and goals."""

from __future__ import annotations

import torch

from msrs_torchrl.lattice.geometry import cell_keys, flatten_batch
from msrs_torchrl.lattice.reference import scipy_assignment_distance
from msrs_torchrl.lattice.tables import (
    DP_MAX_MODULES,
    MAX_TABLE_SPAN,
    SubsetDP,
    batch_last_keys,
    coordinate_span,
    distance_lengths,
    key_centre,
    subset_dp,
)

__all__ = ["matches_goal", "assignment_distance", "costs_from_keys", "subset_dp_distance"]


def matches_goal(positions: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Whether the occupied set equals the goal set (labels ignored), ``(*batch,)``."""
    a = cell_keys(positions).sort(dim=-1).values
    b = cell_keys(goals).sort(dim=-1).values
    return (a == b).all(-1)


def costs_from_keys(lengths: torch.Tensor, keys: torch.Tensor, goal_keys: torch.Tensor) -> torch.Tensor:
    """Batch-last costs ``(n * n, B)``, row ``i * n + j`` = ``|p_i - g_j|``, from span keys
    ``(n, B)`` of the configurations and of the goals less the centre (``keys - centre``),
    and the lengths table of that span (:func:`~msrs_torchrl.lattice.tables.distance_lengths`)."""
    n, B = keys.shape
    return lengths.index_select(0, (keys[:, None, :] - goal_keys[None, :, :]).view(-1)).view(n * n, B)


def subset_dp_distance(dp: SubsetDP, cost: torch.Tensor) -> torch.Tensor:
    """Minimum assignment cost ``(B,)`` of batch-last costs ``(n * n, B)``, ``n <= 12``.

    The reference's dynamic programme with the batch last, so that every gather copies whole
    rows of ``B`` values: level l assigns module l to one cell j of each (l + 1)-subset S,
    ``best[S] = min over j in S of best[S - j] + cost[l, j]``. The same additions in the same
    order as the reference, hence bit-equal results.
    """
    rows = cost.index_select(0, dp.cost_rows)
    best = cost[: dp.n]  # level 0: the singletons {j}, in order j = 0 .. n - 1
    for level, (previous, (start, stop)) in enumerate(zip(dp.previous, dp.spans, strict=True), start=1):
        candidates = best.index_select(0, previous).add_(rows[start:stop])
        best = candidates.view(len(previous) // (level + 1), level + 1, cost.shape[1]).amin(1)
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
    span = coordinate_span(n, flat_p, flat_g)
    if span <= MAX_TABLE_SPAN:
        lengths = distance_lengths(span, dtype, positions.device)
        keys_g = batch_last_keys(flat_g, span) - key_centre(span)
        cost = costs_from_keys(lengths, batch_last_keys(flat_p, span), keys_g)
    else:  # the direct formula, batch last
        diff = flat_p.permute(1, 0, 2)[:, None] - flat_g.permute(1, 0, 2)[None, :]  # (n, n, B, 3)
        cost = diff.to(dtype).pow(2).sum(-1).sqrt().view(n * n, -1)
    return subset_dp_distance(subset_dp(n, positions.device), cost).reshape(batch_shape)
