"""The pivoting cube model on the integer lattice, batched with torch.

Everything here works on whole batches of labelled configurations: int64 tensors of
shape ``(*batch, n, 3)`` holding the cell of each module, module 0 first and always
at the origin. Numbering of faces, moves and global actions follows
``shared/spec/pivoting-cube-model.md`` (the paper's published implementation):

* faces ``0..5`` are ``+x, +y, +z, -z, -y, -x`` (face ``i`` is opposite ``5 - i``);
* move ``k`` in ``0..47``: pivot face ``k % 6``, direction the ``(k // 6) % 4``-th
  face perpendicular to it, angle 90 degrees if ``k < 24`` else 180 degrees;
* global action ``a = i * 48 + k`` moves module ``i`` by move ``k``; ``a = 48 n`` is
  the no-op.

No function loops over environments or modules in Python.
"""

from __future__ import annotations

import functools
import math

import torch

__all__ = [
    "FACES",
    "MOVES_PER_MODULE",
    "MOVE_DISPLACEMENTS",
    "num_actions",
    "noop_action",
    "cell_keys",
    "valid_move_mask",
    "valid_action_mask",
    "cut_modules",
    "is_connected",
    "apply_actions",
    "matches_goal",
    "assignment_distance",
    "line_configuration",
    "random_growth_goals",
    "random_configurations",
    "all_shapes",
    "uniform_shape_goals",
    "validate_configurations",
]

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


def line_configuration(num_modules: int) -> torch.Tensor:
    """The paper's start: a straight line along y, ``0, 1, ..., k, -1, ..., -(n - 1 - k)``, k = n // 2."""
    k = num_modules // 2
    ys = [0] + list(range(1, k + 1)) + [-i for i in range(1, num_modules - k)]
    cells = torch.zeros(num_modules, 3, dtype=torch.int64)
    cells[:, 1] = torch.tensor(ys)
    return cells


def random_growth_goals(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    avoid: torch.Tensor | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """The paper's goal generator, batched: grow from the origin by picking an existing cell
    uniformly and a face uniformly, adding the neighbour if it is new, until n cells.

    Goals that match ``avoid`` (``(n, 3)`` or ``(batch, n, 3)``, e.g. the start) are redrawn.
    Returns ``(batch, n, 3)`` with the origin first.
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
            again = matches_goal(cells, avoid.to(gen_device).expand_as(cells)) & todo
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


def random_configurations(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Random labelled configurations: a random-growth shape with modules labelled in a random
    order, re-centred on module 0."""
    shapes = random_growth_goals(num_modules, batch, generator=generator)
    order = torch.rand(batch, num_modules, generator=generator, device=shapes.device).argsort(-1)
    labelled = shapes.gather(1, order[..., None].expand(-1, -1, 3))
    return (labelled - labelled[:, :1]).to(device)


@functools.lru_cache(maxsize=8)
def all_shapes(num_modules: int) -> torch.Tensor:
    """Every set of ``n`` face-connected cells that contains the origin, ``(count, n, 3)``.

    Built level by level: every set of ``l + 1`` cells containing the origin is a set of
    ``l`` such cells plus one face neighbour (remove a non-cut cell other than the origin),
    so extending every set by every free neighbour and de-duplicating (rows of sorted
    cell keys) enumerates them all. Counts: 344 for n = 4, 20,886 for n = 6 (fixed
    polycubes times their n cells).
    """
    keys = cell_keys(torch.zeros(1, 1, 3, dtype=torch.int64)).reshape(1, 1)
    face_keys = cell_keys(FACES) - cell_keys(torch.zeros(3, dtype=torch.int64))
    for _ in range(1, num_modules):
        neighbours = (keys[:, :, None] + face_keys).reshape(keys.shape[0], -1)  # (M, 6l)
        fresh = ~(neighbours[:, :, None] == keys[:, None, :]).any(-1)
        row, col = fresh.nonzero(as_tuple=True)
        grown = torch.cat([keys[row], neighbours[row, col][:, None]], dim=1).sort(dim=1).values
        keys = torch.unique(grown, dim=0)
    cells = torch.stack(
        [
            keys // (_KEY_BASE * _KEY_BASE) - _KEY_OFFSET,
            keys // _KEY_BASE % _KEY_BASE - _KEY_OFFSET,
            keys % _KEY_BASE - _KEY_OFFSET,
        ],
        dim=-1,
    )
    # Put the origin first so a shape doubles as a labelled configuration.
    origin_first = (cells.abs().sum(-1) != 0).long().argsort(dim=1, stable=True)
    return cells.gather(1, origin_first[..., None].expand(-1, -1, 3))


def uniform_shape_goals(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    avoid: torch.Tensor | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Goals drawn uniformly over :func:`all_shapes` (every cell set containing the origin);
    goals matching ``avoid`` are redrawn."""
    shapes = all_shapes(num_modules)
    gen_device = generator.device if generator is not None else torch.device("cpu")
    goals = shapes[torch.randint(len(shapes), (batch,), generator=generator, device=gen_device).cpu()]
    if avoid is not None:
        avoid = avoid.cpu().expand_as(goals)
        bad = matches_goal(goals, avoid)
        while bad.any():
            redraw = torch.randint(len(shapes), (int(bad.sum()),), generator=generator, device=gen_device)
            goals[bad] = shapes[redraw.cpu()]
            bad = matches_goal(goals, avoid)
    return goals.to(device)


# --------------------------------------------------------------------------- validation


def validate_configurations(
    value,
    num_modules: int,
    name: str = "positions",
    require_module0_at_origin: bool = True,
    batch_shape: tuple[int, ...] | None = None,
) -> torch.Tensor:
    """Check user-supplied configurations and return them as int64 ``(*batch, n, 3)``.

    Raises ``TypeError`` for non-numeric input and ``ValueError`` naming the problem for:
    NaN or non-integer coordinates, wrong shape or size, a mismatched batch, coordinates
    out of range, two modules in one cell, a disconnected configuration, and module 0
    not at the origin (or, for goals, no cell at the origin).
    """
    try:
        tensor = torch.as_tensor(value)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor or nested list of integers, got {type(value).__name__}") from err
    if tensor.dtype == torch.bool or tensor.is_complex() or not (
        tensor.is_floating_point() or tensor.dtype in (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)
    ):
        raise TypeError(f"{name} must hold integer coordinates, got dtype {tensor.dtype}")
    if tensor.dim() < 2 or tensor.shape[-1] != 3 or tensor.shape[-2] != num_modules:
        raise ValueError(
            f"{name} must have shape (*batch, {num_modules}, 3) for {num_modules} modules, "
            f"got {tuple(tensor.shape)}"
        )
    if batch_shape is not None and tuple(tensor.shape[:-2]) not in ((), tuple(batch_shape)):
        raise ValueError(
            f"{name} has batch shape {tuple(tensor.shape[:-2])}, expected {tuple(batch_shape)}"
        )
    if tensor.is_floating_point():
        if torch.isnan(tensor).any() or torch.isinf(tensor).any():
            raise ValueError(f"{name} contains NaN or infinite coordinates")
        if (tensor != tensor.round()).any():
            raise ValueError(f"{name} contains non-integer coordinates")
    cells = tensor.to(torch.int64)
    if cells.abs().max() > MAX_MODULES:
        raise ValueError(f"{name} has coordinates beyond +-{MAX_MODULES}")
    flat = cells.reshape(-1, num_modules, 3)
    keys = cell_keys(flat).sort(dim=-1).values
    overlap = (keys[:, 1:] == keys[:, :-1]).any(-1)
    if overlap.any():
        raise ValueError(
            f"{name} puts two modules in one cell (batch indices {_first(overlap)})"
        )
    if require_module0_at_origin:
        off = (flat[:, 0] != 0).any(-1)
        if off.any():
            raise ValueError(
                f"{name}: module 0 must be at the origin (0, 0, 0) (batch indices {_first(off)})"
            )
    else:
        no_origin = ~(flat == 0).all(-1).any(-1)
        if no_origin.any():
            raise ValueError(
                f"{name} must contain the origin (0, 0, 0), module 0's cell (batch indices {_first(no_origin)})"
            )
    disconnected = ~is_connected(flat)
    if disconnected.any():
        raise ValueError(
            f"{name} is not face-connected (batch indices {_first(disconnected)})"
        )
    return cells


def _first(flags: torch.Tensor, limit: int = 8) -> list[int]:
    return flags.nonzero().flatten()[:limit].tolist()


