"""A lower bound on the number of moves between two configurations, where exact search cannot
finish (10 modules and more): ``moves / lower bound`` bounds a plan's ``moves / optimum`` from
above."""

from __future__ import annotations

import itertools

import torch

from msrs_torchrl.lattice import MOVE_DISPLACEMENTS
from msrs_torchrl.lattice.distance import subset_dp_distance
from msrs_torchrl.lattice.reference import scipy_assignment_distance
from msrs_torchrl.lattice.tables import DP_MAX_MODULES, subset_dp

__all__ = ["moves_lower_bound", "module_moves_needed"]

# How far one move takes the moving module, in the L1 and L-infinity norms (2 and 1: a
# 90-degree pivot moves it by one face, a 180-degree pivot by one face plus one perpendicular).
_STEP_L1 = int(MOVE_DISPLACEMENTS.abs().sum(-1).max())
_STEP_LINF = int(MOVE_DISPLACEMENTS.abs().amax(-1).max())
_FORBIDDEN = 1e6  # an assignment cost no feasible one reaches


def module_moves_needed(displacement: torch.Tensor) -> torch.Tensor:
    """The fewest moves that can carry one module by ``displacement (..., 3)`` (integers),
    whatever the other modules do: each move changes its L1 offset by at most 2 and every
    coordinate by at most 1."""
    d = displacement.abs()
    by_l1 = (d.sum(-1) + _STEP_L1 - 1) // _STEP_L1
    by_linf = (d.amax(-1) + _STEP_LINF - 1) // _STEP_LINF
    return torch.maximum(by_l1, by_linf)


#: Cost-matrix entries held at once (pairs x shifts x n x n) while the bound is computed.
_MAX_ENTRIES = 1 << 22


def _cost_matrices(starts: torch.Tensor, goals: torch.Tensor, shifts: torch.Tensor) -> torch.Tensor:
    """``cost[p, t, i, j]`` ``(P, T, n, n)``: the moves module i needs to reach goal cell j
    shifted by ``shifts[p, t]``; module 0 defines the frame, so it must end on the goal's
    origin cell (shifted) and on no other."""
    offsets = starts[:, None, :, None, :] - goals[:, None, None, :, :] - shifts[:, :, None, None, :]
    cost = module_moves_needed(offsets).to(torch.float32)  # small integers: exact in float32
    elsewhere = goals.ne(0).any(-1)  # (P, n): goal cells other than the origin
    cost[:, :, 0, :] = cost[:, :, 0, :].masked_fill(elsewhere[:, None, :], _FORBIDDEN)
    return cost


def _relaxed_costs(starts: torch.Tensor, goals: torch.Tensor, shifts: torch.Tensor) -> torch.Tensor:
    """``(P, T)``: each module's cheapest goal cell, summed (no one-to-one assignment): a lower
    bound on :func:`_assignment_costs` that needs no assignment solver (tests/test_bounds.py
    checks it against the full cost matrices' row minima).

    Module i's cheapest cell under shift t is the goal's distance field at ``s_i - t``, so the
    field is computed once on the box those points span and read ``T n`` times, instead of
    ``T n^2`` cost entries (at 50 modules thousands of shifts matter: 10-50 times fewer
    operations, and no multi-gigabyte temporaries)."""
    P, n, _ = starts.shape
    # Module 0 must end on the goal's origin cell: its term is the moves to the shift itself.
    module0 = module_moves_needed(shifts.neg())  # starts[:, 0] is the origin
    points = starts[:, 1:, None, :] - shifts[:, None, :, :]  # (P, n-1, T, 3)
    low = points.flatten(1, 2).amin(1)  # (P, 3)
    extent = (points.flatten(1, 2).amax(1) - low + 1).amax(0)  # one box shape for the chunk
    axes = [torch.arange(int(e), device=starts.device) for e in extent]
    cells = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).view(-1, 3)  # (C, 3)
    step = max(1, _MAX_ENTRIES // max(1, P * n))
    field = torch.cat([
        module_moves_needed(low[:, None, None, :] + cells[None, c:c + step, None, :] - goals[:, None, :, :]).amin(-1)
        for c in range(0, cells.shape[0], step)], 1)  # (P, C): moves to the nearest goal cell
    local = points - low[:, None, None, :]
    flat = (local[..., 0] * extent[1] + local[..., 1]) * extent[2] + local[..., 2]  # (P, n-1, T)
    reads = field.gather(1, flat.flatten(1)).view(flat.shape)
    return (module0 + reads.sum(1)).to(torch.float32)


def _assignment_costs(
    starts: torch.Tensor, goals: torch.Tensor, shifts: torch.Tensor
) -> torch.Tensor:
    """Minimum over assignments of the summed per-module moves, ``(P, T)``, from ``starts``
    ``(P, n, 3)`` to ``goals + shifts`` (``shifts (P, T, 3)``)."""
    P, n, _ = starts.shape
    T = shifts.shape[1]
    cost = _cost_matrices(starts, goals, shifts)
    if n > DP_MAX_MODULES:
        return scipy_assignment_distance(cost.view(P * T, n, n)).view(P, T)
    batch_last = cost.view(P * T, n * n).T.contiguous()
    return subset_dp_distance(subset_dp(n, starts.device), batch_last).view(P, T)


def _best_shift(starts: torch.Tensor, goals: torch.Tensor, shifts: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """``min over t`` of :func:`_assignment_costs` ``(P,)`` over ``shifts (P, T, 3)``, exactly,
    solving assignments only where they can matter: shifts are visited cheapest relaxation
    first, a few at a time, and a pair is done once its next relaxation is no lower than its
    best assignment so far (``upper``, a known assignment cost, starts it)."""
    P, n, _ = starts.shape
    relaxed = _relaxed_costs(starts, goals, shifts)  # (P, T), <= the assignment cost of each shift
    order = relaxed.argsort(dim=1, stable=True)
    relaxed = relaxed.gather(1, order)
    best = upper.clone()
    width = max(1, min(64, _MAX_ENTRIES // max(1, P * n * n)))
    for first in range(0, shifts.shape[1], width):
        open_pairs = (relaxed[:, first] < best).nonzero().squeeze(-1)
        if open_pairs.numel() == 0:
            break
        picked = order[open_pairs, first:first + width]  # (open, k)
        chosen = shifts[open_pairs[:, None], picked]  # (open, k, 3)
        costs = _assignment_costs(starts[open_pairs], goals[open_pairs], chosen)
        # A shift whose relaxation is already no lower than the best cannot improve it.
        costs = costs.masked_fill(relaxed[open_pairs, first:first + width] >= best[open_pairs, None], torch.inf)
        best[open_pairs] = torch.minimum(best[open_pairs], costs.amin(1))
    return best


def moves_lower_bound(starts: torch.Tensor, goals: torch.Tensor, chunk: int = 64) -> torch.Tensor:
    """A lower bound on the shortest plan's length from each start to its goal, ``(P,)`` int64.

    ``starts``, ``goals``: ``(P, n, 3)`` or ``(n, 3)``, module 0 at the origin (a goal is a
    cell set; labels are ignored). A plan ends with the modules on the goal's cells shifted by
    wherever module 0 ends up, some shift ``t``; every move carries one module, and
    :func:`module_moves_needed` bounds what each module needs. So the plan has at least
    ``min over t of min over assignments of the summed per-module moves`` moves, module 0
    assigned to the goal's origin cell (it defines the frame; swept volumes,
    pivots and connectivity ignored, hence a bound, not the optimum). Shifts are searched
    exactly: beyond ``R = ceil(bound at the centroid shift / n + 1/2)`` from the centroid shift
    the centroid alone forces ``n (R - 1/2)`` moves or more.
    """
    single = starts.dim() == 2
    starts = starts[None] if single else starts
    goals = goals[None] if goals.dim() == 2 else goals
    if starts.shape[-1] != 3 or starts.dim() != 3:
        raise ValueError(f"starts must be (P, n, 3) or (n, 3), got {tuple(starts.shape)}")
    if goals.shape[-2:] != starts.shape[-2:] or goals.shape[0] not in (1, starts.shape[0]):
        raise ValueError(f"goals of shape {tuple(goals.shape)} do not fit starts of shape {tuple(starts.shape)}")
    goals = goals.expand_as(starts)
    if starts[:, 0].ne(0).any():
        raise ValueError("every start must have module 0 at the origin (lattice.origin_first)")
    if not goals.eq(0).all(-1).any(-1).all():
        raise ValueError("every goal must contain the origin cell (module 0's cell)")
    out = []
    for first in range(0, starts.shape[0], chunk):
        s = starts[first : first + chunk].long()
        g = goals[first : first + chunk].long()
        n = s.shape[1]
        centre = torch.round(s.double().mean(1) - g.double().mean(1)).long()  # (P, 3)
        at_centre = _assignment_costs(s, g, centre[:, None, :])[:, 0]
        radius = int(torch.ceil(at_centre.max() / n + 0.5))
        box = torch.tensor(
            list(itertools.product(range(-radius, radius + 1), repeat=3)), device=s.device
        )
        shifts = centre[:, None, :] + box[None]  # (P, T, 3)
        # Whatever the assignment, the modules' moves sum to at least what their mean's
        # displacement forces: n |mean(s) - mean(g) - t| in L1 / 2 and in L-infinity. Shifts
        # where that already reaches the cost at the centroid shift cannot give the minimum.
        drift = (s.double().mean(1) - g.double().mean(1))[:, None, :] - shifts.double()
        forced = torch.maximum(n * drift.abs().sum(-1) / _STEP_L1, n * drift.abs().amax(-1) / _STEP_LINF)
        keep = int((forced < at_centre[:, None]).sum(1).max().clamp(min=1))
        nearest = forced.argsort(dim=1, stable=True)[:, :keep]  # every shift that can matter, per pair
        shifts = shifts.gather(1, nearest[..., None].expand(-1, -1, 3))
        out.append(_best_shift(s, g, shifts, at_centre).round().long())
    result = torch.cat(out)
    return result[0] if single else result
