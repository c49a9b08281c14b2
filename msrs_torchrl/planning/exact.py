"""Exact shortest reconfiguration plans on the pivoting cube lattice.

The planner searches a reduced state space. Moves and the goal test depend only on
*which cells are occupied* and *which of them is module 0's* (module 0 defines the
frame): the labels of modules 1..n-1 never matter. So the canonical state of a
labelled configuration is its cell set with module 0 at the origin, i.e. the set of
the other n - 1 cells. That is (n - 1)! times smaller than the labelled space, and
canonical states are in one-to-one correspondence with the cell sets that contain the
origin (``lattice.all_shapes``): 344 for n = 4, 20,886 for n = 6, 1,303,304 for n = 8.

A goal (an unlabelled set containing the origin, compared exactly in module 0's
frame) is therefore exactly one canonical state. Every valid move has a valid reverse
move (a 90-degree pivot about ``P`` along ``D`` is undone by the pivot about ``P``
along ``-D``; a 180-degree pivot about ``P`` towards ``D`` by the pivot about ``-D``
towards ``-P``; the occupied and swept cells coincide and the module's removal leaves
the same ``n - 1`` cells), so the transition graph is undirected and a
**bidirectional breadth-first search** from the start's and the goal's canonical
states is exact. Each BFS level is expanded at once with the torch lattice functions
(``valid_action_mask`` + ``apply_actions`` over frontier x valid actions); states are
de-duplicated on one int64 key per canonical state (the combinatorial-number-system
rank of the sorted indices of the n - 1 cells within the L1 ball of radius n - 1,
exact for n <= 9; larger n fall back to rows of packed cell indices). Because the
graph is undirected, a new level only needs checking against the current and the
previous level.

The plan is turned back into global action indices for the *labelled* start by
replaying the canonical state sequence: at each step, the lowest-numbered valid action
of the current labelled configuration whose successor has the next canonical state.

Public API: :func:`shortest_path`, :func:`shortest_path_length`,
:func:`shortest_path_lengths`, :func:`bfs_distances_from`, :class:`BFSResult`,
:class:`PathNotFoundError`.
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import dataclass, field

import torch

from msrs_torchrl import lattice
from msrs_torchrl.planning.inputs import as_coordinates

__all__ = [
    "PathNotFoundError",
    "BFSResult",
    "shortest_path",
    "shortest_path_length",
    "shortest_path_lengths",
    "bfs_distances_from",
]

# Frontier states expanded per call of the lattice functions (bounds memory; chunks of
# about this size are also the fastest on CPU).
_CHUNK = 1024


class PathNotFoundError(RuntimeError):
    """No sequence of moves reaches the goal (within ``max_depth``, when one is given)."""


@contextlib.contextmanager
def _torch_threads(num_threads: int | None):
    """Run with ``torch.set_num_threads(num_threads)`` (None: leave torch's setting), restored after.

    The search works on chunks of about a thousand states, where intra-op threading gains
    little and, on a loaded machine, costs a lot (10x slower with 2 threads on 2 busy cores),
    so the planner defaults to one thread.
    """
    if num_threads is None:
        yield
        return
    if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
        raise ValueError(f"num_threads must be None or an int >= 1, got {num_threads!r}")
    previous = torch.get_num_threads()
    if previous == num_threads:
        yield
        return
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


# --------------------------------------------------------------------------- state keys


class _Encoder:
    """Exact int64 keys of canonical states (cell set of modules 1..n-1, module 0 at origin).

    Every cell of a connected n-cell configuration containing the origin lies within L1
    distance n - 1 of it. Those M cells get indices 0..M-1; a canonical state is the
    sorted (n - 1)-subset of indices, keyed by its combinatorial rank
    ``sum_i C(c_i, i + 1)`` when ``C(M, n - 1) < 2^63`` (n <= 9), else by several
    int64 words of packed indices.
    """

    def __init__(self, n: int):
        self.n = n
        self.radius = r = max(n - 1, 0)
        self.side = s = 2 * r + 1
        rng = torch.arange(-r, r + 1)
        box = torch.stack(torch.meshgrid(rng, rng, rng, indexing="ij"), dim=-1).reshape(-1, 3)
        inside = box.abs().sum(-1) <= r
        self.num_cells = m = int(inside.sum())
        self.lut = torch.full((s**3,), -1, dtype=torch.int64)
        self.lut[inside] = torch.arange(m)
        k = n - 1
        self.k = k
        if k == 0 or math.comb(m, k) < 2**63:
            self.words = 1
            self.rank = True
            table = [[math.comb(c, i + 1) for i in range(max(k, 1))] for c in range(m)]
            self.binom = torch.tensor(table, dtype=torch.int64)  # (M, k)
        else:
            self.rank = False
            self.bits = max(1, (m - 1).bit_length())
            self.per_word = 63 // self.bits
            self.words = -(-k // self.per_word)

    def cell_index(self, cells: torch.Tensor) -> torch.Tensor:
        r, s = self.radius, self.side
        flat = ((cells[..., 0] + r) * s + (cells[..., 1] + r)) * s + (cells[..., 2] + r)
        return self.lut[flat]

    def keys(self, positions: torch.Tensor) -> torch.Tensor:
        """``positions (E, n, 3)`` in module 0's frame -> keys ``(E, words)`` int64."""
        E = positions.shape[0]
        if self.k == 0:
            return torch.zeros(E, 1, dtype=torch.int64)
        idx = self.cell_index(positions[:, 1:]).sort(dim=-1).values  # (E, k)
        if self.rank:
            cols = torch.arange(self.k).expand(E, -1)
            return self.binom[idx, cols].sum(-1, keepdim=True)
        pad = self.words * self.per_word - self.k
        if pad:
            idx = torch.cat([idx, torch.zeros(E, pad, dtype=torch.int64)], dim=1)
        idx = idx.reshape(E, self.words, self.per_word)
        shifts = torch.arange(self.per_word, dtype=torch.int64) * self.bits
        return (idx << shifts).sum(-1)


@functools.lru_cache(maxsize=16)
def _encoder(n: int) -> _Encoder:
    return _Encoder(n)


def _unique_first(keys: torch.Tensor) -> torch.Tensor:
    """Indices of the first occurrence of each distinct row of ``keys (E, W)``, in key order."""
    if keys.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64)
    if keys.shape[1] == 1:
        unique, inverse = torch.unique(keys[:, 0], return_inverse=True)
    else:
        unique, inverse = torch.unique(keys, dim=0, return_inverse=True)
    first = torch.full((unique.shape[0],), keys.shape[0], dtype=torch.int64)
    return first.scatter_reduce_(0, inverse, torch.arange(keys.shape[0]), reduce="amin")


def _lookup(query: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """For each row of ``query (Q, W)``: its row index in ``table (T, W)`` (distinct rows), else -1."""
    Q, T = query.shape[0], table.shape[0]
    if Q == 0 or T == 0:
        return torch.full((Q,), -1, dtype=torch.int64)
    if query.shape[1] == 1:
        sorted_table, order = table[:, 0].sort()
        pos = torch.searchsorted(sorted_table, query[:, 0]).clamp_(max=T - 1)
        found = sorted_table[pos] == query[:, 0]
        return torch.where(found, order[pos], -1)
    _, inverse = torch.unique(torch.cat([table, query]), dim=0, return_inverse=True)
    where = torch.full((int(inverse.max()) + 1,), -1, dtype=torch.int64)
    where[inverse[:T]] = torch.arange(T)
    return where[inverse[T:]]


# --------------------------------------------------------------------------- BFS machinery


@dataclass
class _Level:
    positions: torch.Tensor  # (N, n, 3) one labelled representative per canonical state
    keys: torch.Tensor  # (N, W) distinct
    parent: torch.Tensor  # (N,) index into the previous level (-1 at depth 0)


def _successors(positions: torch.Tensor, encoder: _Encoder):
    """All canonical successors of ``positions (N, n, 3)``: (positions, keys, parent row),
    de-duplicated within each chunk."""
    out_pos, out_keys, out_parent = [], [], []
    for start in range(0, positions.shape[0], _CHUNK):
        chunk = positions[start : start + _CHUNK]
        mask = lattice.valid_action_mask(chunk)[:, :-1]  # drop the no-op
        row, action = mask.nonzero(as_tuple=True)
        if row.numel() == 0:
            continue
        succ = lattice.apply_actions(chunk[row], action)
        keys = encoder.keys(succ)
        first = _unique_first(keys)
        out_pos.append(succ[first])
        out_keys.append(keys[first])
        out_parent.append(row[first] + start)
    if not out_pos:
        n = positions.shape[1]
        W = encoder.words
        return (
            torch.zeros(0, n, 3, dtype=torch.int64),
            torch.zeros(0, W, dtype=torch.int64),
            torch.zeros(0, dtype=torch.int64),
        )
    return torch.cat(out_pos), torch.cat(out_keys), torch.cat(out_parent)


def _expand(levels: list[_Level], encoder: _Encoder) -> _Level:
    """The next BFS level: successors of the last level not seen at the last two levels.

    The transition graph is undirected, so a neighbour of a depth-d state has depth d - 1,
    d or d + 1: checking against levels d and d - 1 is a complete visited test.
    """
    positions, keys, parent = _successors(levels[-1].positions, encoder)
    if len(out := _unique_first(keys)) != keys.shape[0]:
        positions, keys, parent = positions[out], keys[out], parent[out]
    fresh = torch.ones(keys.shape[0], dtype=torch.bool)
    for old in levels[-2:]:
        fresh &= _lookup(keys, old.keys) < 0
    return _Level(positions[fresh], keys[fresh], parent[fresh])


def _trace(levels: list[_Level], depth: int, index: int) -> list[int]:
    """Row indices from depth 0 to ``(depth, index)`` along parent pointers."""
    rows = [index]
    for d in range(depth, 0, -1):
        index = int(levels[d].parent[index])
        rows.append(index)
    return rows[::-1]


def _root(positions: torch.Tensor, encoder: _Encoder) -> _Level:
    positions = positions[None]
    return _Level(positions, encoder.keys(positions), torch.full((1,), -1, dtype=torch.int64))


# --------------------------------------------------------------------------- input checks


def _check_start(start) -> torch.Tensor:
    tensor = as_coordinates(start, "start")
    if tensor.dim() != 2 or tensor.shape[-1] != 3 or tensor.shape[0] < 1:
        raise ValueError(
            f"start must be one configuration of shape (n, 3), got shape {tuple(tensor.shape)}"
        )
    return lattice.validate_configurations(tensor, tensor.shape[0], "start").cpu()


def _check_goal(goal, n: int, name: str = "goal") -> torch.Tensor:
    goal = lattice.validate_configurations(as_coordinates(goal, name), n, name, require_module0_at_origin=False).cpu()
    if goal.dim() != 2:
        raise ValueError(
            f"{name} must be one configuration of shape ({n}, 3), got shape {tuple(goal.shape)}"
        )
    return lattice.origin_first(goal)  # the goal set doubles as the goal's canonical state


def _check_max_depth(max_depth) -> int | None:
    if max_depth is None:
        return None
    if isinstance(max_depth, bool) or not isinstance(max_depth, int) or max_depth < 0:
        raise ValueError(f"max_depth must be None or an int >= 0, got {max_depth!r}")
    return max_depth


# --------------------------------------------------------------------------- planning


def _replay(start: torch.Tensor, keys: list[torch.Tensor], encoder: _Encoder) -> list[int]:
    """Global actions of the labelled ``start`` that visit the canonical states ``keys[1:]``."""
    actions, current = [], start
    for target in keys[1:]:
        mask = lattice.valid_action_mask(current)[:-1]
        candidates = mask.nonzero().squeeze(-1)
        succ = lattice.apply_actions(current.expand(candidates.numel(), -1, -1), candidates)
        hit = (encoder.keys(succ) == target).all(-1).nonzero().squeeze(-1)
        if hit.numel() == 0:  # pragma: no cover - would mean the search graph is wrong
            raise RuntimeError("internal error: planned transition has no matching action")
        actions.append(int(candidates[hit[0]]))
        current = succ[hit[0]]
    return actions


def shortest_path(
    start, goal, max_depth: int | None = None, num_threads: int | None = 1
) -> list[int]:
    """A shortest list of global actions (``i * 48 + k``, for ``start``'s module order) that
    takes the labelled ``start (n, 3)`` (module 0 at the origin) to a configuration whose
    cell set in module 0's frame equals ``goal``'s (n cells containing the origin).

    Exact (bidirectional BFS over canonical states). Returns ``[]`` when ``start`` already
    matches. Raises ``ValueError`` for an invalid start, goal or ``max_depth`` and
    :class:`PathNotFoundError` when no plan of at most ``max_depth`` moves exists.
    ``num_threads``: torch threads during the search (None: torch's current setting).
    """
    with _torch_threads(num_threads):
        return _shortest_path(start, goal, max_depth)


def _shortest_path(start, goal, max_depth) -> list[int]:
    start = _check_start(start)
    n = start.shape[0]
    goal = _check_goal(goal, n)
    max_depth = _check_max_depth(max_depth)
    encoder = _encoder(n)
    forward, backward = [_root(start, encoder)], [_root(goal, encoder)]
    if bool((forward[0].keys == backward[0].keys).all()):
        return []
    while True:
        depth = len(forward) + len(backward) - 2
        if max_depth is not None and depth >= max_depth:
            raise PathNotFoundError(
                f"the goal is more than max_depth={max_depth} moves from the start"
            )
        # Expand the side with the smaller frontier by one whole level.
        grow_forward = forward[-1].keys.shape[0] <= backward[-1].keys.shape[0]
        side, other = (forward, backward) if grow_forward else (backward, forward)
        level = _expand(side, encoder)
        if level.keys.shape[0] == 0:
            raise PathNotFoundError(
                f"the goal is unreachable from the start: every configuration reachable from the "
                f"{'start' if grow_forward else 'goal'} is at most {len(side) - 1} moves away and "
                f"none matches"
            )
        side.append(level)
        side[-2].positions = side[-2].positions[:0]  # only the frontier is expanded again
        # No common state existed before, so the shortest plan has at least depth + 1
        # moves; a meeting state now gives exactly depth + 1.
        meet = _lookup(level.keys, other[-1].keys)
        hits = (meet >= 0).nonzero().squeeze(-1)
        if hits.numel():
            i = int(hits[0])
            rows_side = _trace(side, len(side) - 1, i)
            rows_other = _trace(other, len(other) - 1, int(meet[i]))
            if grow_forward:
                f_rows, b_rows = rows_side, rows_other
            else:
                f_rows, b_rows = rows_other, rows_side
            keys = [forward[d].keys[r] for d, r in enumerate(f_rows)]
            keys += [backward[d].keys[r] for d, r in reversed(list(enumerate(b_rows)))][1:]
            actions = _replay(start, keys, encoder)
            if len(actions) != depth + 1:  # pragma: no cover - internal consistency check
                raise RuntimeError("internal error: plan length differs from the search depth")
            return actions


def shortest_path_length(
    start, goal, max_depth: int | None = None, num_threads: int | None = 1
) -> int:
    """Number of moves of a shortest plan (``len(shortest_path(start, goal, max_depth))``)."""
    return len(shortest_path(start, goal, max_depth, num_threads))


# --------------------------------------------------------------------------- full BFS


@dataclass
class BFSResult:
    """Breadth-first search from one start over canonical states.

    ``level_sizes[d]``: number of canonical states (equivalently, of distinct cell sets
    in module 0's frame) exactly ``d`` moves from the start. ``max_distance``: the
    farthest depth reached. ``num_states``: the total (the number of reachable distinct
    cell sets). ``complete``: whether the search exhausted the reachable set (False when
    stopped by ``max_depth``). ``level_keys``: the internal keys per depth (for
    :meth:`distance`); ``level_configurations``: one configuration per state per depth,
    when requested.
    """

    n: int
    level_sizes: list[int]
    complete: bool
    level_keys: list[torch.Tensor] = field(repr=False, default_factory=list)
    level_configurations: list[torch.Tensor] | None = field(repr=False, default=None)

    @property
    def max_distance(self) -> int:
        return len(self.level_sizes) - 1

    @property
    def num_states(self) -> int:
        return sum(self.level_sizes)

    def distances(self, goals) -> torch.Tensor:
        """Moves from the start to each goal ``(G, n, 3)`` or ``(n, 3)``; -1 if not reached."""
        goals = lattice.validate_configurations(
            as_coordinates(goals, "goals"), self.n, "goals", require_module0_at_origin=False
        ).cpu()
        single = goals.dim() == 2
        goals = goals.reshape(-1, self.n, 3)
        goals = lattice.origin_first(goals)
        keys = _encoder(self.n).keys(goals)
        out = torch.full((goals.shape[0],), -1, dtype=torch.int64)
        for d, table in enumerate(self.level_keys):
            out = torch.where((out < 0) & (_lookup(keys, table) >= 0), d, out)
        return out[0] if single else out

    def distance(self, goal) -> int:
        """Moves from the start to ``goal (n, 3)``; -1 if not reached."""
        return int(self.distances(goal))


def bfs_distances_from(
    start,
    max_depth: int | None = None,
    keep_configurations: bool = False,
    stop_when=None,
    num_threads: int | None = 1,
) -> BFSResult:
    """Breadth-first search from the labelled ``start (n, 3)`` over canonical states.

    Stops when the reachable set is exhausted, after depth ``max_depth``, or when
    ``stop_when(result_so_far)`` returns True (checked before each expansion). Returns a
    :class:`BFSResult` (states per depth, farthest depth, number of reachable cell sets).
    ``keep_configurations``: also return one configuration per state (module 0 at the
    origin) per depth.
    """
    with _torch_threads(num_threads):
        return _bfs(start, max_depth, keep_configurations, stop_when)


def _bfs(start, max_depth, keep_configurations, stop_when) -> BFSResult:
    start = _check_start(start)
    n = start.shape[0]
    max_depth = _check_max_depth(max_depth)
    encoder = _encoder(n)
    levels = [_root(start, encoder)]
    result = BFSResult(
        n, [1], False, [levels[0].keys], [levels[0].positions] if keep_configurations else None
    )
    while max_depth is None or result.max_distance < max_depth:
        if stop_when is not None and stop_when(result):
            break
        level = _expand(levels, encoder)
        if level.keys.shape[0] == 0:
            result.complete = True
            break
        level.parent = level.parent[:0]  # parents are not needed here
        levels = [levels[-1], level]
        result.level_sizes.append(level.keys.shape[0])
        result.level_keys.append(level.keys)
        if keep_configurations:
            result.level_configurations.append(level.positions)
    return result


def shortest_path_lengths(
    start, goals, max_depth: int | None = None, num_threads: int | None = 1
) -> torch.Tensor:
    """Shortest plan lengths from ``start (n, 3)`` to each of ``goals (G, n, 3)``, int64 ``(G,)``.

    One forward BFS from ``start``, stopped as soon as every goal is found (cheap when
    many goals share a start; for a single far goal :func:`shortest_path` is faster).
    Entries are -1 for goals not reachable within ``max_depth`` (or at all).
    """
    start = _check_start(start)
    n = start.shape[0]
    goals = lattice.validate_configurations(
        as_coordinates(goals, "goals"), n, "goals", require_module0_at_origin=False
    ).cpu()
    if goals.dim() != 3:
        raise ValueError(f"goals must have shape (G, {n}, 3), got {tuple(goals.shape)}")
    keys = _encoder(n).keys(lattice.origin_first(goals))
    found = torch.full((goals.shape[0],), -1, dtype=torch.int64)

    def done(result: BFSResult) -> bool:
        nonlocal found
        d = len(result.level_keys) - 1
        found = torch.where((found < 0) & (_lookup(keys, result.level_keys[-1]) >= 0), d, found)
        return bool((found >= 0).all())

    result = bfs_distances_from(start, max_depth=max_depth, stop_when=done, num_threads=num_threads)
    if not (found >= 0).all():
        done(result)  # the last level was not checked when the search ended on its own
    return found
