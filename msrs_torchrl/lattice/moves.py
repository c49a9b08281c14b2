"""The pivoting cube model's moves on the integer lattice, batched with torch.

Configurations are int64 tensors ``(*batch, n, 3)`` holding the cell of each module, module 0
first and always at the origin. Numbering of faces, moves and global actions follows the
spec (``docs/spec/pivoting-cube-model.md``, from the paper's published implementation):

* faces ``0..5`` are ``+x, +y, +z, -z, -y, -x`` (face ``i`` is opposite ``5 - i``);
* move ``k`` in ``0..47``: pivot face ``k % 6``, direction the ``(k // 6) % 4``-th
  face perpendicular to it, angle 90 degrees if ``k < 24`` else 180 degrees;
* global action ``a = i * 48 + k`` moves module ``i`` by move ``k``; ``a = 48 n`` is
  the no-op.

No function loops over environments or modules in Python.
"""

from __future__ import annotations

import math

import torch

#: The six face directions in the spec's order: +x, +y, +z, -z, -y, -x.
FACES = torch.tensor(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [-1, 0, 0]], dtype=torch.int64
)
MOVES_PER_MODULE = 48

# Cell keys pack a coordinate triple into one int64; coordinates must lie in
# [-_KEY_OFFSET, _KEY_OFFSET). Positions in module 0's frame are within n - 1 of the
# origin and the swept volumes reach 2 further, so this holds for n <= 60.
_KEY_BASE = 128
_KEY_OFFSET = 64
MAX_MODULES = 60


def _build_move_tables():
    """Per move: displacement and the relative cells that must be occupied / free."""
    faces = FACES.tolist()
    displacements, occupied, free = [], [], []
    for k in range(MOVES_PER_MODULE):
        p, j, half_turn = k % 6, (k // 6) % 4, k // 24
        perpendicular = [f for f in range(6) if f not in (p, 5 - p)]
        P = torch.tensor(faces[p])
        D = torch.tensor(faces[perpendicular[j]])
        if half_turn == 0:
            displacements.append(D)
            occupied.append([P, P + D])
            free.append([-P, -P + D, D])
        else:
            displacements.append(P + D)
            occupied.append([P])
            free.append([-P, -P + D, D, 2 * D, P + 2 * D, P + D])
    offsets = sorted({tuple(c.tolist()) for cells in occupied + free for c in cells})
    index = {o: u for u, o in enumerate(offsets)}
    # weights[u, k] = +1 if offset u must be free for move k, -1 if it must be occupied.
    weights = torch.zeros(len(offsets), MOVES_PER_MODULE)
    for k in range(MOVES_PER_MODULE):
        for c in free[k]:
            weights[index[tuple(c.tolist())], k] = 1.0
        for c in occupied[k]:
            weights[index[tuple(c.tolist())], k] = -1.0
    required_occupied = torch.tensor([float(len(o)) for o in occupied])
    return (
        torch.stack(displacements),
        torch.tensor(offsets, dtype=torch.int64),
        weights,
        required_occupied,
    )


(
    MOVE_DISPLACEMENTS,
    _SWEPT_OFFSETS,
    _SWEPT_WEIGHTS,
    _REQUIRED_OCCUPIED,
) = _build_move_tables()


def num_actions(num_modules: int) -> int:
    """Size of the global action space: 48 moves per module plus the no-op."""
    return MOVES_PER_MODULE * num_modules + 1


def noop_action(num_modules: int) -> int:
    """Index of the no-op action."""
    return MOVES_PER_MODULE * num_modules


def cell_keys(cells: torch.Tensor) -> torch.Tensor:
    """Pack integer cells ``(..., 3)`` into int64 keys ``(...)``, order-preserving in x, y, z."""
    shifted = cells + _KEY_OFFSET
    return (shifted[..., 0] * _KEY_BASE + shifted[..., 1]) * _KEY_BASE + shifted[..., 2]


def _flatten_batch(positions: torch.Tensor):
    batch_shape = positions.shape[:-2]
    return positions.reshape(-1, *positions.shape[-2:]), batch_shape


# Relative offsets between two modules are looked up in a 7 x 7 x 7 table (coordinates
# clamped to [-3, 3]; every swept-volume offset lies within [-2, 2]), giving the index of
# the offset in _SWEPT_OFFSETS, or a spare slot for offsets no move looks at.
_LUT_RADIUS = 3
_LUT_SIDE = 2 * _LUT_RADIUS + 1


def _build_offset_lookup() -> torch.Tensor:
    lookup = torch.full((_LUT_SIDE**3,), len(_SWEPT_OFFSETS), dtype=torch.int64)
    shifted = _SWEPT_OFFSETS + _LUT_RADIUS
    flat = (shifted[:, 0] * _LUT_SIDE + shifted[:, 1]) * _LUT_SIDE + shifted[:, 2]
    lookup[flat] = torch.arange(len(_SWEPT_OFFSETS))
    return lookup


_OFFSET_LOOKUP = _build_offset_lookup()


def _relative(flat: torch.Tensor) -> torch.Tensor:
    """``rel[b, i, j] = positions[b, j] - positions[b, i]``, ``(B, n, n, 3)``."""
    return flat[:, None, :, :] - flat[:, :, None, :]


def _swept_occupancy(rel: torch.Tensor) -> torch.Tensor:
    """``occ[b, i, u]``: is the cell at swept offset ``u`` from module ``i`` occupied? ``(B, n, U)``."""
    B, n = rel.shape[:2]
    shifted = rel.clamp(-_LUT_RADIUS, _LUT_RADIUS) + _LUT_RADIUS
    cell = (shifted[..., 0] * _LUT_SIDE + shifted[..., 1]) * _LUT_SIDE + shifted[..., 2]
    slot = _OFFSET_LOOKUP.to(rel.device)[cell]  # (B, n, n); i == j and far modules hit the spare slot
    occupancy = torch.zeros(B, n, len(_SWEPT_OFFSETS) + 1, device=rel.device)
    occupancy.scatter_(2, slot, 1.0)
    return occupancy[..., :-1]


def _moves_from_relative(rel: torch.Tensor) -> torch.Tensor:
    B, n = rel.shape[:2]
    occupancy = _swept_occupancy(rel).reshape(B * n, -1)
    # One matmul decides every rule: a move is valid iff none of its free cells is
    # occupied and all of its pivot/support cells are (see _build_move_tables).
    score = occupancy @ _SWEPT_WEIGHTS.to(rel.device)
    return (score == -_REQUIRED_OCCUPIED.to(rel.device)).reshape(B, n, MOVES_PER_MODULE)


def valid_move_mask(positions: torch.Tensor) -> torch.Tensor:
    """Moves allowed by the pivot and swept-volume rules (types A and B), ``(*batch, n, 48)``.

    Type C (cut modules) is not applied here; see :func:`valid_action_mask`.
    """
    flat, batch_shape = _flatten_batch(positions)
    moves = _moves_from_relative(_relative(flat))
    return moves.reshape(*batch_shape, *moves.shape[1:])


def _adjacency(rel: torch.Tensor) -> torch.Tensor:
    """Face adjacency ``(B, n, n)`` as float (1 where two modules share a face)."""
    return (rel.abs().sum(-1) == 1).to(torch.float32)


def is_connected(positions: torch.Tensor) -> torch.Tensor:
    """Whether each configuration ``(*batch, n, 3)`` is face-connected, ``(*batch,)``."""
    flat, batch_shape = _flatten_batch(positions)
    n = flat.shape[1]
    reach = _adjacency(_relative(flat)) + torch.eye(n, device=flat.device)
    for _ in range(max(1, math.ceil(math.log2(max(n - 1, 1))))):
        reach = (reach @ reach).clamp_(max=1.0)
    return (reach[:, 0, :] > 0).all(-1).reshape(batch_shape)


def _cut_from_adjacency(adjacency: torch.Tensor) -> torch.Tensor:
    B, n, _ = adjacency.shape
    if n <= 2:
        return torch.zeros(B, n, dtype=torch.bool, device=adjacency.device)
    keep = 1.0 - torch.eye(n, device=adjacency.device)  # keep[i, j]: module j stays when i is removed
    # Row i of reach: modules reached from the root (module 0, or 1 when 0 is removed)
    # without passing through module i; n - 2 hops reach every module of a connected rest.
    reach = torch.zeros(B, n, n, device=adjacency.device)
    reach[:, 1:, 0] = 1.0
    reach[:, 0, 1] = 1.0
    for _ in range(n - 2):
        reach = (reach + reach @ adjacency).clamp_(max=1.0) * keep
    return (reach + (1.0 - keep)).amin(-1) == 0


def cut_modules(positions: torch.Tensor) -> torch.Tensor:
    """Modules whose removal disconnects the others (type C), ``(*batch, n)`` bool."""
    flat, batch_shape = _flatten_batch(positions)
    cut = _cut_from_adjacency(_adjacency(_relative(flat)))
    return cut.reshape(*batch_shape, cut.shape[-1])


def valid_action_mask(positions: torch.Tensor) -> torch.Tensor:
    """The full action mask ``(*batch, 48 n + 1)``: types A, B and C, no-op last (always valid)."""
    flat_positions, batch_shape = _flatten_batch(positions)
    rel = _relative(flat_positions)
    moves = _moves_from_relative(rel) & ~_cut_from_adjacency(_adjacency(rel))[..., None]
    flat = moves.flatten(-2).reshape(*batch_shape, -1)
    noop = torch.ones(*flat.shape[:-1], 1, dtype=torch.bool, device=flat.device)
    return torch.cat([flat, noop], dim=-1)


def apply_actions(positions: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Apply one global action per configuration and re-centre on module 0.

    ``positions (*batch, n, 3)``, ``actions (*batch,)`` int; validity is not checked here.
    """
    n = positions.shape[-2]
    actions = actions.long()
    noop = actions >= MOVES_PER_MODULE * n
    module = torch.where(noop, 0, actions // MOVES_PER_MODULE)
    move = torch.where(noop, 0, actions % MOVES_PER_MODULE)
    displacement = MOVE_DISPLACEMENTS.to(positions.device)[move] * (~noop)[..., None]
    one_hot = torch.nn.functional.one_hot(module, n)
    moved = positions + one_hot[..., None] * displacement[..., None, :]
    return moved - moved[..., :1, :]

