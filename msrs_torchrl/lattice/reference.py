"""The reference lattice: the first, direct implementation of the mask, cut modules, distance,
moves and goal growth.

Kept for three reasons: it is the ground truth the table-driven functions of
:mod:`~msrs_torchrl.lattice.moves` and :mod:`~msrs_torchrl.lattice.distance` are tested
against; it is the fallback where a table would be too large (cut modules for ``n > 8``,
coordinates beyond the pair table's span); and ``benchmarks/env_throughput.py`` times it
next to the new path (``MSRSEnv(..., reference_lattice=True)``).

* mask: every pairwise offset is scattered into a 48-slot occupancy vector per module, and
  one matmul with +1 / -1 weights decides the pivot and swept-volume rules of all 48 moves;
* cut modules: ``n - 2`` batched reachability hops (float matmuls) per removed module;
* distance: the subset dynamic programme with the batch first, ``(B, subsets)``;
* applying actions (one-hot) and the random-growth goal generator (on cells, not keys).
"""

from __future__ import annotations

import torch

from msrs_torchrl.lattice.geometry import (
    FACES,
    MOVE_DISPLACEMENTS,
    MOVES_PER_MODULE,
    REQUIRED_OCCUPIED,
    SWEPT_OFFSETS,
    SWEPT_WEIGHTS,
    cell_keys,
    flatten_batch,
)
from msrs_torchrl.lattice.tables import DP_MAX_MODULES, subset_dp_tables

__all__ = [
    "reference_valid_move_mask",
    "reference_cut_modules",
    "reference_valid_action_mask",
    "reference_assignment_distance",
    "reference_apply_actions",
    "reference_random_growth_goals",
    "relative_offsets",
    "face_adjacency",
    "cut_from_adjacency",
]

# Relative offsets between two modules are looked up in a 7 x 7 x 7 table (coordinates
# clamped to [-3, 3]; every swept-volume offset lies within [-2, 2]), giving the index of
# the offset in SWEPT_OFFSETS, or a spare slot for offsets no move looks at.
_LUT_RADIUS = 3
_LUT_SIDE = 2 * _LUT_RADIUS + 1


def _build_offset_lookup() -> torch.Tensor:
    lookup = torch.full((_LUT_SIDE**3,), len(SWEPT_OFFSETS), dtype=torch.int64)
    shifted = SWEPT_OFFSETS + _LUT_RADIUS
    flat = (shifted[:, 0] * _LUT_SIDE + shifted[:, 1]) * _LUT_SIDE + shifted[:, 2]
    lookup[flat] = torch.arange(len(SWEPT_OFFSETS))
    return lookup


_OFFSET_LOOKUP = _build_offset_lookup()


def relative_offsets(flat: torch.Tensor) -> torch.Tensor:
    """``rel[b, i, j] = positions[b, j] - positions[b, i]``, ``(B, n, n, 3)``."""
    return flat[:, None, :, :] - flat[:, :, None, :]


def _swept_occupancy(rel: torch.Tensor) -> torch.Tensor:
    """``occ[b, i, u]``: is the cell at swept offset ``u`` from module ``i`` occupied? ``(B, n, U)``."""
    B, n = rel.shape[:2]
    shifted = rel.clamp(-_LUT_RADIUS, _LUT_RADIUS) + _LUT_RADIUS
    cell = (shifted[..., 0] * _LUT_SIDE + shifted[..., 1]) * _LUT_SIDE + shifted[..., 2]
    slot = _OFFSET_LOOKUP.to(rel.device)[cell]  # (B, n, n); i == j and far modules hit the spare slot
    occupancy = torch.zeros(B, n, len(SWEPT_OFFSETS) + 1, device=rel.device)
    occupancy.scatter_(2, slot, 1.0)
    return occupancy[..., :-1]


def _moves_from_relative(rel: torch.Tensor) -> torch.Tensor:
    B, n = rel.shape[:2]
    occupancy = _swept_occupancy(rel).reshape(B * n, -1)
    # One matmul decides every rule: a move is valid iff none of its free cells is
    # occupied and all of its pivot/support cells are (see geometry._build_move_tables).
    score = occupancy @ SWEPT_WEIGHTS.to(rel.device)
    return (score == -REQUIRED_OCCUPIED.to(rel.device)).reshape(B, n, MOVES_PER_MODULE)


def reference_valid_move_mask(positions: torch.Tensor) -> torch.Tensor:
    """Moves allowed by the pivot and swept-volume rules (types A and B), ``(*batch, n, 48)``."""
    flat, batch_shape = flatten_batch(positions)
    moves = _moves_from_relative(relative_offsets(flat))
    return moves.reshape(*batch_shape, *moves.shape[1:])


def face_adjacency(rel: torch.Tensor) -> torch.Tensor:
    """Face adjacency ``(B, n, n)`` as float (1 where two modules share a face)."""
    return (rel.abs().sum(-1) == 1).to(torch.float32)


def cut_from_adjacency(adjacency: torch.Tensor) -> torch.Tensor:
    """Cut modules ``(B, n)`` bool from a float face adjacency ``(B, n, n)``."""
    B, n, _ = adjacency.shape
    if n <= 2:
        return torch.zeros(B, n, dtype=torch.bool, device=adjacency.device)
    keep = 1.0 - torch.eye(n, device=adjacency.device)  # keep[i, j]: module j stays when i is removed
    # Row i of reach: modules reached from the root (module 0, or 1 when 0 is removed)
    # without passing through module i; n - 2 hops reach every module of a connected rest.
    # Reach only grows, so a hop that adds nothing is a fixpoint: stop there (compact shapes
    # need about their diameter in hops, 19 instead of 48 for grown shapes of 50 modules).
    reach = torch.zeros(B, n, n, device=adjacency.device)
    reach[:, 1:, 0] = 1.0
    reach[:, 0, 1] = 1.0
    reached = reach.sum(dtype=torch.float64)
    for _ in range(n - 2):
        reach = (reach + reach @ adjacency).clamp_(max=1.0) * keep
        now = reach.sum(dtype=torch.float64)  # a count of ones: exact
        if bool(now == reached):
            break
        reached = now
    return (reach + (1.0 - keep)).amin(-1) == 0


def reference_cut_modules(positions: torch.Tensor) -> torch.Tensor:
    """Modules whose removal disconnects the others (type C), ``(*batch, n)`` bool."""
    flat, batch_shape = flatten_batch(positions)
    cut = cut_from_adjacency(face_adjacency(relative_offsets(flat)))
    return cut.reshape(*batch_shape, cut.shape[-1])


def reference_valid_action_mask(positions: torch.Tensor) -> torch.Tensor:
    """The full action mask ``(*batch, 48 n + 1)``: types A, B and C, no-op last (always valid)."""
    flat_positions, batch_shape = flatten_batch(positions)
    rel = relative_offsets(flat_positions)
    moves = _moves_from_relative(rel) & ~cut_from_adjacency(face_adjacency(rel))[..., None]
    flat = moves.flatten(-2).reshape(*batch_shape, -1)
    noop = torch.ones(*flat.shape[:-1], 1, dtype=torch.bool, device=flat.device)
    return torch.cat([flat, noop], dim=-1)


def reference_assignment_distance(
    positions: torch.Tensor, goals: torch.Tensor, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Hungarian distance, batch first: for ``n <= 12`` the subset dynamic programme over
    ``(B, subsets)``, above that scipy's ``linear_sum_assignment`` per configuration."""
    n = positions.shape[-2]
    flat_p, batch_shape = flatten_batch(positions)
    flat_g = goals.expand(*batch_shape, n, 3).reshape(-1, n, 3)
    cost = (flat_p[:, :, None, :] - flat_g[:, None, :, :]).to(dtype).pow(2).sum(-1).sqrt()
    if n > DP_MAX_MODULES:
        return scipy_assignment_distance(cost).to(positions.device).reshape(batch_shape)
    B = cost.shape[0]
    best = torch.zeros(B, 1, dtype=dtype, device=cost.device)
    # Level l assigns module l - 1 to one cell j of each l-subset S: best_l[S] = min over
    # j in S of best_{l-1}[S - j] + cost[l - 1, j].
    for level, (previous, cell) in enumerate(subset_dp_tables(n)):
        previous, cell = previous.to(cost.device), cell.to(cost.device)
        candidates = best[:, previous] + cost[:, level, cell]
        best = candidates.view(B, -1, level + 1).amin(-1)
    return best[:, 0].reshape(batch_shape)


def reference_apply_actions(positions: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Apply one global action per configuration and re-centre on module 0 (one-hot form)."""
    n = positions.shape[-2]
    actions = actions.long()
    noop = actions >= MOVES_PER_MODULE * n
    module = torch.where(noop, 0, actions // MOVES_PER_MODULE)
    move = torch.where(noop, 0, actions % MOVES_PER_MODULE)
    displacement = MOVE_DISPLACEMENTS.to(positions.device)[move] * (~noop)[..., None]
    one_hot = torch.nn.functional.one_hot(module, n)
    moved = positions + one_hot[..., None] * displacement[..., None, :]
    return moved - moved[..., :1, :]


def reference_random_growth_goals(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    avoid: torch.Tensor | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """The paper's goal generator, batched: grow from the origin by picking an existing cell
    uniformly and a face uniformly, adding the neighbour if it is new, until n cells.

    Goals that match ``avoid`` (``(n, 3)`` or ``(batch, n, 3)``, e.g. the start) are redrawn.
    Returns ``(batch, n, 3)`` with the origin first. The first implementation, on cells.
    """
    gen_device = generator.device if generator is not None else torch.device("cpu")
    cells = torch.zeros(batch, num_modules, 3, dtype=torch.int64, device=gen_device)
    count = torch.ones(batch, dtype=torch.int64, device=gen_device)
    faces = FACES.to(gen_device)
    slots = torch.arange(num_modules, device=gen_device)
    rows = torch.arange(batch, device=gen_device)
    todo = torch.ones(batch, dtype=torch.bool, device=gen_device)
    while True:
        growing = todo & (count < num_modules)
        if not growing.any():
            if avoid is None:
                break
            again = _same_sets(cells, avoid.to(gen_device).expand_as(cells)) & todo
            todo = again
            if not again.any():
                break
            cells[again] = 0
            count[again] = 1
            continue
        pick = (torch.rand(batch, generator=generator, device=gen_device) * count).long()
        face = torch.randint(6, (batch,), generator=generator, device=gen_device)
        candidate = cells[rows, pick] + faces[face]
        present = ((cells == candidate[:, None, :]).all(-1) & (slots < count[:, None])).any(-1)
        add = growing & ~present
        target = count.clamp(max=num_modules - 1)
        cells[rows[add], target[add]] = candidate[add]
        count = count + add.long()
    return cells.to(device)


def _same_sets(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (cell_keys(a).sort(dim=-1).values == cell_keys(b).sort(dim=-1).values).all(-1)


def scipy_assignment_distance(cost: torch.Tensor) -> torch.Tensor:
    """Exact assignment cost of each ``(n, n)`` matrix of ``cost (B, n, n)`` with scipy, on the CPU."""
    from scipy.optimize import linear_sum_assignment

    c = cost.cpu().numpy()
    out = [c[b][linear_sum_assignment(c[b])].sum() for b in range(c.shape[0])]
    return torch.tensor(out, dtype=cost.dtype)
