"""The lattice's fixed geometry: faces, the 48 moves' cells, action numbering, cell keys.

Numbering follows the spec (``docs/spec/pivoting-cube-model.md``, from the paper's
published implementation):

* faces ``0..5`` are ``+x, +y, +z, -z, -y, -x`` (face ``i`` is opposite ``5 - i``);
* move ``k`` in ``0..47``: pivot face ``k % 6``, direction the ``(k // 6) % 4``-th
  face perpendicular to it, angle 90 degrees if ``k < 24`` else 180 degrees;
* global action ``a = i * 48 + k`` moves module ``i`` by move ``k``; ``a = 48 n`` is
  the no-op.
"""

from __future__ import annotations

import torch

#: The six face directions in the spec's order: +x, +y, +z, -z, -y, -x.
FACES = torch.tensor(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [-1, 0, 0]], dtype=torch.int64
)
MOVES_PER_MODULE = 48

# Cell keys pack a coordinate triple into one int64; coordinates must lie in
# [-KEY_OFFSET, KEY_OFFSET). Positions in module 0's frame are within n - 1 of the
# origin and the swept volumes reach 2 further, so this holds for n <= 500 (the keys stay
# under 2^30; the configuration hash multiplies them, wrapping, as any int64).
KEY_BASE = 1024
KEY_OFFSET = 512
MAX_MODULES = 500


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


#: ``MOVE_DISPLACEMENTS[k]``: the displacement of move k; ``SWEPT_OFFSETS (48, 3)``: every
#: offset some move looks at, sorted; ``SWEPT_WEIGHTS[u, k]``: +1 if offset u must be free
#: for move k, -1 if it must be occupied, else 0; ``REQUIRED_OCCUPIED[k]``: how many must be.
(
    MOVE_DISPLACEMENTS,
    SWEPT_OFFSETS,
    SWEPT_WEIGHTS,
    REQUIRED_OCCUPIED,
) = _build_move_tables()


def num_actions(num_modules: int) -> int:
    """Size of the global action space: 48 moves per module plus the no-op."""
    return MOVES_PER_MODULE * num_modules + 1


def noop_action(num_modules: int) -> int:
    """Index of the no-op action."""
    return MOVES_PER_MODULE * num_modules


def cell_keys(cells: torch.Tensor) -> torch.Tensor:
    """Pack integer cells ``(..., 3)`` into int64 keys ``(...)``, order-preserving in x, y, z."""
    shifted = cells + KEY_OFFSET
    return (shifted[..., 0] * KEY_BASE + shifted[..., 1]) * KEY_BASE + shifted[..., 2]


def cells_of_keys(keys: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`cell_keys`, ``(...) -> (..., 3)``."""
    places = torch.tensor([KEY_BASE * KEY_BASE, KEY_BASE, 1], device=keys.device)
    return torch.div(keys[..., None], places, rounding_mode="floor") % KEY_BASE - KEY_OFFSET


def origin_first(cells: torch.Tensor) -> torch.Tensor:
    """The cells ``(*batch, n, 3)`` reordered so that the origin comes first (others keep
    their order): a goal set that contains the origin then doubles as a configuration."""
    order = (cells.abs().sum(-1) != 0).long().argsort(dim=-1, stable=True)
    return cells.gather(-2, order[..., None].expand(*order.shape, 3))


def face_neighbour_counts(cells: torch.Tensor) -> torch.Tensor:
    """How many of the other cells share a face with each of ``cells (*batch, n, 3)``,
    ``(*batch, n)`` int64 (6: a cell walled in on every side)."""
    return ((cells[..., :, None, :] - cells[..., None, :, :]).abs().sum(-1) == 1).sum(-1)


def walled_in_cells(positions: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """How many of ``cells (*batch, m, 3)`` (a goal's, say) are empty in ``positions (*batch,
    n, 3)`` with all six face neighbours occupied, ``(*batch,)`` int64: cells no module can
    pivot into until a wall moves away (every move sweeps a face neighbour of the cell it ends
    in: ``m-P+D`` at 90 degrees, ``m+D`` at 180, the spec's swept volumes)."""
    apart = (cells[..., :, None, :] - positions[..., None, :, :]).abs().sum(-1)  # (*batch, m, n)
    return (~(apart == 0).any(-1) & ((apart == 1).sum(-1) == 6)).sum(-1)


def flatten_batch(positions: torch.Tensor):
    """``(*batch, n, 3) -> ((B, n, 3), batch)``."""
    batch_shape = positions.shape[:-2]
    return positions.reshape(-1, *positions.shape[-2:]), batch_shape
