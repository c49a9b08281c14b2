"""Goal matching and the Hungarian-matched distance between configurations and goals."""

from __future__ import annotations

import functools

import torch

from msrs_torchrl.lattice.moves import _flatten_batch, cell_keys


def matches_goal(positions: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Whether the occupied set equals the goal set (labels ignored), ``(*batch,)``."""
    a = cell_keys(positions).sort(dim=-1).values
    b = cell_keys(goals).sort(dim=-1).values
    return (a == b).all(-1)


# Above this many modules the subset dynamic programme (2^n states) is replaced by scipy.
_DP_MAX_MODULES = 12


@functools.cache
def _subset_dp_tables(n: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per level l = 1..n, for every l-subset S of goal cells (in a fixed order) and every
    cell j in S: the position of S without j in level l - 1's order, and j."""
    levels, position = [], {0: 0}
    for level in range(1, n + 1):
        masks = [m for m in range(1 << n) if bin(m).count("1") == level]
        cells = [[j for j in range(n) if m >> j & 1] for m in masks]
        previous = torch.tensor([[position[m & ~(1 << j)] for j in js] for m, js in zip(masks, cells)])
        levels.append((previous.flatten(), torch.tensor(cells).flatten()))
        position = {m: i for i, m in enumerate(masks)}
    return levels


def assignment_distance(
    positions: torch.Tensor, goals: torch.Tensor, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Hungarian distance: min over one-to-one assignments of summed Euclidean distances.

    ``positions (*batch, n, 3)``, ``goals`` of the same shape or one ``(n, 3)``. Exact for
    every batch element: for ``n <= 12`` a batched dynamic programme over subsets of goal
    cells (``O(n 2^n)`` per configuration, one gather and one min per module) runs in
    torch; above that scipy's ``linear_sum_assignment`` solves each configuration.
    """
    n = positions.shape[-2]
    flat_p, batch_shape = _flatten_batch(positions)
    flat_g = goals.expand(*batch_shape, n, 3).reshape(-1, n, 3)
    cost = (flat_p[:, :, None, :] - flat_g[:, None, :, :]).to(dtype).pow(2).sum(-1).sqrt()
    if n > _DP_MAX_MODULES:
        from scipy.optimize import linear_sum_assignment

        c = cost.cpu().numpy()
        out = [c[b][linear_sum_assignment(c[b])].sum() for b in range(c.shape[0])]
        return torch.tensor(out, dtype=dtype, device=positions.device).reshape(batch_shape)
    B = cost.shape[0]
    best = torch.zeros(B, 1, dtype=dtype, device=cost.device)
    # Level l assigns module l - 1 to one cell j of each l-subset S: best_l[S] = min over
    # j in S of best_{l-1}[S - j] + cost[l - 1, j].
    for level, (previous, cell) in enumerate(_subset_dp_tables(n)):
        previous, cell = previous.to(cost.device), cell.to(cost.device)
        candidates = best[:, previous] + cost[:, level, cell]
        best = candidates.view(B, -1, level + 1).amin(-1)
    return best[:, 0].reshape(batch_shape)


# --------------------------------------------------------------------------- starts and goals
