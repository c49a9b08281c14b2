"""Goals uniform over every shape: the enumeration, and exact rejection sampling without it.

:func:`all_shapes` lists every set of ``n`` face-connected cells that contains the origin:
20,886 for n = 6 and 1,303,304 for n = 8 (40 s and 2.5 GB here), 82.9 million for n = 10
(out of reach). :func:`uniform_shape_goals` indexes the enumeration up to
:data:`ENUMERATED_UNIFORM` modules; above, :func:`rejection_uniform_shapes` draws from the same
uniform distribution from the enumeration of a smaller size ``m`` only:

1. propose: a uniform set of ``m`` cells (from ``all_shapes(m)``), grown to ``n`` cells by
   adding, ``n - m`` times, one of the current set's empty face neighbours, uniformly;
2. the proposal probability of the final set ``S`` is ``f(S) / N_m`` with ``N_m`` the number
   of ``m``-sets and ``f(S)`` the sum, over every order of removing ``n - m`` cells other than
   the origin that keeps each set connected, of ``prod 1 / perimeter`` of the sets passed
   through (``perimeter``: the number of empty face neighbours). ``f`` is computed exactly
   by a dynamic programme over the removed subsets;
3. accept with probability ``f_min / f(S)``, ``f_min = prod_{k=m}^{n-1} 1 / (4k + 2)``, a
   lower bound of ``f`` (a connected set of ``k`` cells has at most ``4k + 2`` empty face
   neighbours, and at least one removal order exists: a connected set has two cells whose
   removal keeps it connected, one of them not the origin).

Accepted sets are then exactly uniform. The acceptance rate is ``N_n f_min / N_m``: 6.2% for
n = 9 and 1.3% for n = 10 with ``m = 7``.
"""

from __future__ import annotations

import functools
import itertools
import math

import torch

from msrs_torchrl.lattice.distance import matches_goal
from msrs_torchrl.lattice.geometry import FACES, cell_keys, cells_of_keys, origin_first

__all__ = ["all_shapes", "uniform_shape_goals", "rejection_uniform_shapes", "ENUMERATED_UNIFORM", "REJECTION_BASE"]

#: Largest module count whose uniform goals index :func:`all_shapes` (1,303,304 sets for n = 8,
#: built in about 40 s); above it they come from the rejection sampler.
ENUMERATED_UNIFORM = 8

#: Size of the enumerated sets the rejection sampler grows from (all_shapes(7): 164,514 sets, 4 s).
REJECTION_BASE = 7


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
    return origin_first(cells_of_keys(keys))  # so that a shape doubles as a labelled configuration


def uniform_shape_goals(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    avoid: torch.Tensor | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Goals drawn uniformly over :func:`all_shapes` (every cell set containing the origin);
    goals matching ``avoid`` are redrawn. Up to :data:`ENUMERATED_UNIFORM` modules the draw
    indexes the enumeration; above, where it is out of reach (82.9 million sets for n = 10),
    :func:`~msrs_torchrl.lattice.uniform.rejection_uniform_shapes` draws from the same
    distribution exactly (on the CPU generator)."""
    gen_device = generator.device if generator is not None else torch.device("cpu")
    if num_modules > ENUMERATED_UNIFORM:
        if gen_device.type != "cpu":
            raise ValueError(f"uniform goals above {ENUMERATED_UNIFORM} modules need a CPU generator")

        def draw(k):
            return rejection_uniform_shapes(num_modules, k, generator=generator)
    else:
        shapes = all_shapes(num_modules)

        def draw(k):
            return shapes[torch.randint(len(shapes), (k,), generator=generator, device=gen_device).cpu()]
    goals = draw(batch)
    if avoid is not None:
        avoid = avoid.cpu().expand_as(goals)
        bad = matches_goal(goals, avoid)
        while bad.any():
            goals[bad] = draw(int(bad.sum()))
            bad = matches_goal(goals, avoid)
    return goals.to(device)


def rejection_uniform_shapes(
    num_modules: int, count: int, generator: torch.Generator | None = None, base: int = REJECTION_BASE,
    chunk: int = 4096,
) -> torch.Tensor:
    """``count`` sets of ``num_modules`` cells, uniform over ``all_shapes(num_modules)``,
    ``(count, n, 3)`` with the origin first; grown from the enumerated sets of ``base`` cells."""
    n, m = num_modules, min(base, num_modules)
    if n == m:
        shapes = all_shapes(n)
        return shapes[torch.randint(len(shapes), (count,), generator=generator)]
    seeds = cell_keys(all_shapes(m))  # (N_m, m)
    face_steps = cell_keys(FACES) - cell_keys(torch.zeros(3, dtype=torch.int64))
    log_f_min = -sum(math.log(4 * k + 2) for k in range(m, n))
    accepted: list[torch.Tensor] = []
    total = 0
    while total < count:
        keys = seeds[torch.randint(len(seeds), (chunk,), generator=generator)]
        for _ in range(n - m):
            keys = _grow(keys, face_steps, generator)
        log_f = _log_proposal_weight(keys, m, face_steps)
        u = torch.rand(chunk, generator=generator, dtype=torch.float64)
        keep = u.log() < log_f_min - log_f
        accepted.append(keys[keep])
        total += int(keep.sum())
    keys = torch.cat(accepted)[:count]
    return origin_first(cells_of_keys(keys))


def _grow(keys: torch.Tensor, face_steps: torch.Tensor, generator) -> torch.Tensor:
    """Each set ``(B, k)`` plus one of its distinct empty face neighbours, uniformly."""
    B, k = keys.shape
    neighbours = (keys[:, :, None] + face_steps).reshape(B, -1).sort(dim=1).values  # (B, 6k)
    fresh = ~(neighbours[:, :, None] == keys[:, None, :]).any(-1)
    fresh[:, 1:] &= neighbours[:, 1:] != neighbours[:, :-1]  # each distinct cell once
    perimeter = fresh.sum(1)
    pick = (torch.rand(B, generator=generator, dtype=torch.float64) * perimeter).long()  # < perimeter
    # the (pick + 1)-th fresh neighbour of each row
    column = (fresh.cumsum(1) <= pick[:, None]).sum(1)
    return torch.cat([keys, neighbours.gather(1, column[:, None])], dim=1)


@functools.lru_cache(maxsize=16)
def _removal_states(n: int, removals: int) -> tuple[torch.Tensor, list[list[int]]]:
    """The subsets of cells ``1..n-1`` of at most ``removals`` cells, as a ``(states, n)``
    membership mask of what is left, and for each state the states with one more cell removed."""
    subsets = [frozenset(c) for r in range(removals + 1) for c in itertools.combinations(range(1, n), r)]
    index = {s: i for i, s in enumerate(subsets)}
    left = torch.ones(len(subsets), n, dtype=torch.bool)
    for i, s in enumerate(subsets):
        left[i, list(s)] = False
    children = [[index[s | {c}] for c in range(1, n) if c not in s] if len(s) < removals else [] for s in subsets]
    return left, children


def _log_proposal_weight(keys: torch.Tensor, m: int, face_steps: torch.Tensor) -> torch.Tensor:
    """``log f(S)`` for each set ``(B, n)`` (origin in column 0): see the module docstring."""
    B, n = keys.shape
    left, children = _removal_states(n, n - m)  # (states, n)
    # face adjacency among the set's cells, and the distinct cells next to it (its own included)
    diff = keys[:, :, None] - keys[:, None, :]
    adjacent = (diff[..., None] == face_steps).any(-1)  # (B, n, n)
    around = torch.cat([keys, (keys[:, :, None] + face_steps).reshape(B, -1)], dim=1)  # (B, 7n)
    touches = (around[:, :, None, None] == keys[:, None, :, None] + face_steps).any(-1)  # (B, 7n, n)
    is_cell = around[:, :, None] == keys[:, None, :]  # (B, 7n, n): which cell of the set it is
    first = torch.ones_like(around, dtype=torch.bool)  # count each distinct cell once
    sorted_around, order = around.sort(dim=1)
    dup = torch.zeros_like(first)
    dup[:, 1:] = sorted_around[:, 1:] == sorted_around[:, :-1]
    first.scatter_(1, order, ~dup)
    member = left.to(torch.float32).T  # (n, states)
    has_neighbour = (touches.to(torch.float32) @ member) > 0  # (B, 7n, states)
    inside = (is_cell.to(torch.float32) @ member) > 0
    perimeter = ((has_neighbour & ~inside) & first[:, :, None]).sum(1)  # (B, states)
    # connectivity of each state: cells reached from the origin within the state's cells
    reach = torch.zeros(B, n, left.shape[0], dtype=torch.float32)
    reach[:, 0] = 1.0
    a = adjacent.to(torch.float32)
    for _ in range(n - 1):
        reach = ((reach + a @ reach) > 0).to(torch.float32) * member
    connected = ((reach > 0) == left.T).all(1)  # (B, states)
    # f over states, deepest (n - m removed) first: f = connected there
    log_f = torch.full((B, left.shape[0]), -math.inf, dtype=torch.float64)
    for state in reversed(range(left.shape[0])):
        if not children[state]:
            log_f[:, state] = torch.where(connected[:, state], 0.0, -math.inf)
            continue
        terms = torch.stack([log_f[:, child] - perimeter[:, child].double().log() for child in children[state]], 1)
        log_f[:, state] = torch.where(connected[:, state], terms.logsumexp(1), -math.inf)
    return log_f[:, 0]
