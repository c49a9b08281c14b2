"""Heuristic exact search (A*) and bounded-suboptimal search with a certificate (focal A*).

Both search the exact planner's reduced state space (:mod:`.exact`): canonical states are
cell sets with module 0 at the origin, keyed by :class:`~.exact._Encoder`, expanded with the
lattice's batched move rules and move function, and the plan is replayed on the labelled
start by :func:`~.exact._replay`. Those helpers are imported, not copied.

**Heuristic.** ``h(s) = moves_lower_bound(s, goal)`` (:mod:`.bounds`): the minimum over
world shifts ``t`` of the goal and over assignments ``sigma`` of modules to goal cells
(module 0 to the goal's origin cell) of ``sum_i c(x_i - g_sigma(i) - t)``, where
``c(d) = max(ceil(|d|_1 / 2), |d|_inf)`` (:func:`~.bounds.module_moves_needed`). It is
computed by :class:`GoalBound`, which returns exactly the same integers as
``moves_lower_bound`` (tested) some 100 to 500 times faster per state, because it

* drops module 0 from the assignment (its goal cell is fixed: its term is ``c(t)``), so the
  subset programme runs over ``n - 1`` cells;
* looks at a shift only while cheap lower bounds on its cost (per-axis 1-D assignments, then
  the first two steps of the Hungarian method) can still beat a known upper bound;
* is told the parent's value: ``h(child)`` is within 1 of ``h(parent)`` (below), so
  ``h(parent) + 1`` is an upper bound that prunes shifts (often settling the value with no
  programme at all) and ``h(parent) - 1`` a lower bound that ends the search over shifts;
* reads costs from an int8 table by linear cell keys, with ``index_select``.

**Consistency** (``h(s) <= 1 + h(s')`` on every edge ``s -> s'``), proved: ``h`` is
invariant under translating the configuration (``t`` ranges over all of ``Z^3``; the shift
search is exact, see ``moves_lower_bound``), so ``h`` of a canonical state equals ``h`` of the
same configuration anywhere in world coordinates. A move displaces exactly one module ``i``
by ``delta`` with ``c(delta) = 1`` (a face, or a face plus a perpendicular face; re-centring
on module 0 is a translation). ``c`` is subadditive (``ceil(|a + b|_1 / 2) <= ceil(|a|_1 / 2)
+ ceil(|b|_1 / 2)``, ``|a + b|_inf <= |a|_inf + |b|_inf``, and a max of subadditive functions
is subadditive) and symmetric, so ``|c(a + delta) - c(a)| <= c(delta) = 1``. For every fixed
``(t, sigma)`` the objective therefore changes by at most 1 along a move, and so does its
minimum: ``|h(s) - h(s')| <= 1``. With ``h(goal) = 0`` this also gives admissibility
(``h(s) <= d(s, goal)`` by induction along a shortest path), so A* with batch pops is exact
and never re-expands a state. No pathmax correction is needed. (Pathfinder's MRSH-1, a sum
over modules of the move-graph distance to the *nearest* goal cell in a fixed frame, is the
same per-module cost without the one-to-one assignment and without the shift: never
stronger for this model, which has no static modules.)

**Search.** Open nodes sit in buckets keyed by ``(f, h)``, ``f = g + h`` (so a bucket shares
``g``). Each iteration pops one bucket, or part of it, and expands it as one batch: move mask
(the lattice's tables for n <= 8; above, its move rules and a bit-set cut-module test,
:func:`_cut_modules`), ``nonzero``, ``apply_actions``, keys, de-duplication by an int64 hash
(exact: verified on the full key), one lookup of every child in the visited index (sorted
runs of int64 keys merged geometrically, searched with ``searchsorted``) and one
:class:`GoalBound` call for the new children. Every child has ``g + 1`` and ``h`` within 1 of
the batch's. A* pops the least ``(f, h)`` (ties to the deeper node): popping many
minimum-``f`` nodes at once is safe, since a node of the batch cannot be improved through
another (that would need ``f < f_min``, contradicting consistency). Batches start at
:data:`MIN_BATCH_SIZE` nodes in every ``f`` layer (a narrow dive through the plateau of
equal ``f``, which the last layer needs little of) and grow to ``batch_size`` as the layer
costs more (a layer below the optimum is expanded whole anyway). With ``weight = w > 1`` the
search is focal (A*_epsilon): among buckets with ``f <= w * LB`` it pops the least ``(h, f)``,
:data:`FOCAL_BATCH_SIZE` nodes at a time, and every :data:`FOCAL_PERIOD`-th batch in A* order
instead (that raises ``LB`` and with it the bound a plan must meet: it cuts the pairs where the
greedy dive stalls from minutes to seconds at 10 modules). A node found again with a smaller
``g`` is updated, and reopened if closed (only focal search can do that).

**Stopping and the certificate.** ``LB = max(h(start), min over open nodes of g + h)`` is a
lower bound on the optimum between batches (every optimal path keeps an open node with
optimal ``g``, because improved closed nodes are reopened) and never decreases. The goal is
checked when generated; the search stops as soon as the best plan so far, ``U`` moves,
satisfies ``U <= w * LB``: for ``w = 1`` that is ``U = LB``, an optimal plan; for ``w > 1``
the plan is within ``w`` of the optimum and :class:`Certificate` reports the proven
``lower_bound = LB`` and ``ratio = U / LB <= w``.

**Memory.** A stored node costs ``3 n`` bytes (cells as int8) + ``8 W`` (its key; ``W = 1``
for ``n <= 9``, 2 for ``n = 10 .. 12``) + 16 (visited index) + 9 (g, h, parent, status),
plus 8 per open-list entry: about 75 bytes at ``n = 10``, 85 at ``n = 12``; the arrays grow
by doubling (and index runs merge by copying), so the peak is at most twice that. The
default ``max_nodes = 4_000_000`` keeps a search under about 0.7 GB. ``max_nodes``,
``max_expansions`` and ``time_limit`` end the search with :class:`SearchBudgetExceeded` (a
:class:`~.exact.PathNotFoundError`) that names the nodes expanded and stored and the lower
bound on the optimum proven so far.

Public API: :func:`astar_path`, :func:`weighted_astar_path`, :func:`astar_search`,
:class:`AStarResult`, :class:`Certificate`, :class:`SearchBudgetExceeded`, :class:`GoalBound`,
:func:`heuristic_lower_bounds`.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from dataclasses import dataclass

import torch

from msrs_torchrl import lattice
from msrs_torchrl.lattice.distance import subset_dp_distance
from msrs_torchrl.lattice.tables import DP_MAX_MODULES, subset_dp
from msrs_torchrl.planning.bounds import module_moves_needed

# Private helpers of the exact planner, imported on purpose (one state representation, one
# key encoding, one replay for both planners).
from msrs_torchrl.planning.exact import (
    PathNotFoundError,
    _check_goal,
    _check_start,
    _Encoder,
    _encoder,
    _replay,
    _torch_threads,
    _unique_first,
)

__all__ = [
    "ASTAR_MAX_MODULES",
    "AStarResult",
    "Certificate",
    "GoalBound",
    "SearchBudgetExceeded",
    "astar_path",
    "astar_search",
    "heuristic_lower_bounds",
    "weighted_astar_path",
]

#: The largest module count A* and focal search plan for (their heuristic's exact subset
#: programme covers the n - 1 modules other than module 0).
ASTAR_MAX_MODULES = DP_MAX_MODULES + 1

#: Default cap on stored nodes (about 70 bytes each at n = 10; see the module docstring).
DEFAULT_MAX_NODES = 4_000_000
#: Default largest number of nodes popped and expanded per batch.
DEFAULT_BATCH_SIZE = 1024
#: Batches start this small in every f layer (a quick dive) and grow as the layer costs more.
MIN_BATCH_SIZE = 64
#: Batch size of the bounded-suboptimal (focal) search.
FOCAL_BATCH_SIZE = 32
#: Focal search pops one batch in A* order every this many batches (raising the lower bound).
FOCAL_PERIOD = 4
# Children per call of the bound (bounds the temporary (pairs, n - 1, n - 1) cost tensors).
_BOUND_CHUNK = 4096


# --------------------------------------------------------------------------- the heuristic

# Costs c(d) are read from a table indexed by a linear key of d, |d_a| <= _SPAN on every axis.
_SPAN = 63
_SIDE = 2 * _SPAN + 1
_CENTRE = (_SPAN * _SIDE + _SPAN) * _SIDE + _SPAN


def _take(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``table[index]`` as one ``index_select`` (several times faster than advanced indexing)."""
    return table.index_select(0, index.reshape(-1)).view(index.shape)


def _key(v: torch.Tensor) -> torch.Tensor:
    """A linear int64 key of integer vectors ``(..., 3)``: ``key(a) - key(b) = key(a - b)``."""
    return (v[..., 0] * _SIDE + v[..., 1]) * _SIDE + v[..., 2]


@functools.lru_cache(maxsize=1)
def _cost_table() -> torch.Tensor:
    """``c(d)`` (:func:`~.bounds.module_moves_needed`) as int8 at ``_key(d) + _CENTRE``."""
    axis = torch.arange(-_SPAN, _SPAN + 1)
    grid = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return module_moves_needed(grid).to(torch.int8)


@functools.lru_cache(maxsize=8)
def _offset_box(radius: int) -> torch.Tensor:
    return torch.tensor(list(itertools.product(range(-radius, radius + 1), repeat=3)), dtype=torch.int64)


class GoalBound:
    """``moves_lower_bound(states, goal)`` for many states and one goal: the same integers, fast.

    ``goal (n, 3)``: a cell set containing the origin (any order). Call with canonical states
    ``(B, n, 3)`` (module 0 at the origin) and optionally ``upper (B,)``, an upper bound on
    each state's value (the parent's value + 1: it only prunes shifts; one that is too low
    raises), and ``lower (B,)``, a lower bound (the parent's value - 1: a shift reaching it
    ends the search over the others). Returns int64 ``(B,)``.

    Per state: ``h = min over shifts t of c(t) + A(t)``, ``A(t)`` the assignment of modules
    1..n-1 to goal cells other than the origin. A shift is looked at only while a cheap lower
    bound on ``c(t) + A(t)`` can still beat the best value known:

    0. shifts ``t = round(centroid difference) + o`` with ``|o|_inf <= upper / n + 1/2``
       (farther ones cost more than ``upper`` by the centroid argument of
       ``moves_lower_bound``);
    1. per axis ``a``, ``W_a(t_a)``: the 1-D assignment of the modules' ``a`` coordinates to
       the goal cells' (sorted against sorted, exact in 1-D); ``c(d) >= |d_a|`` and
       ``c(d) >= |d|_1 / 2`` give ``A(t) >= max(max_a W_a, ceil(sum_a W_a / 2))``;
    2. the first two steps of the Hungarian method (row minima, then column minima of what
       is left, and the other way round) on the shift's cost matrix;
    3. the exact subset programme, first at each state's most promising shift (none when no
       shift's bound is below ``upper``: the value is ``upper``), then at the shifts whose
       step-2 bound is strictly below the value found (none once it reaches ``lower``).
    """

    def __init__(self, goal: torch.Tensor):
        goal = torch.as_tensor(goal).long().cpu()
        if goal.dim() != 2 or goal.shape[-1] != 3 or not bool(goal.eq(0).all(-1).any()):
            raise ValueError("goal must be (n, 3) cells containing the origin")
        goal = lattice.origin_first(goal)
        self.n = n = goal.shape[0]
        self.k = k = n - 1
        if k > DP_MAX_MODULES:
            raise ValueError(f"GoalBound supports up to {ASTAR_MAX_MODULES} modules, got {n}")
        self.goal = goal
        self.goal_keys = _key(goal[1:])  # (k,)
        self.goal_sorted = goal[1:].T.sort(-1).values  # (3, k)
        self.goal_mean = goal.double().mean(0)
        self.reach = int(goal.abs().max()) if n > 1 else 0
        self.dp = subset_dp(k) if k >= 2 else None
        self.table = _cost_table()
        self.programmes = 0  # assignment programmes run (statistics)

    def _assign(self, costs: torch.Tensor) -> torch.Tensor:
        """Minimum assignment cost of ``costs (K, k, k)`` (small ints), int64 ``(K,)``."""
        K = costs.shape[0]
        self.programmes += K
        if K == 0:
            return torch.zeros(0, dtype=torch.int64)
        if self.k == 1:
            return costs[:, 0, 0].long()
        batch_last = costs.reshape(K, self.k * self.k).T.to(torch.int16).contiguous()
        return subset_dp_distance(self.dp, batch_last).long()

    def __call__(self, states: torch.Tensor, upper=None, lower=None) -> torch.Tensor:
        states = torch.as_tensor(states).long().cpu()
        if states.dim() != 3 or states.shape[1:] != (self.n, 3):
            raise ValueError(f"states must be (B, {self.n}, 3), got {tuple(states.shape)}")
        out = []
        for first in range(0, states.shape[0], _BOUND_CHUNK):
            last = first + _BOUND_CHUNK
            out.append(
                self._values(
                    states[first:last],
                    None if upper is None else upper[first:last].long(),
                    None if lower is None else lower[first:last].long(),
                )
            )
        return torch.cat(out) if out else torch.zeros(0, dtype=torch.int64)

    def _values(self, states, upper, lower) -> torch.Tensor:
        B, n = states.shape[0], self.n
        if B == 0 or self.k == 0:
            return torch.zeros(B, dtype=torch.int64)
        mean = states.double().mean(1) - self.goal_mean  # (B, 3)
        base = torch.round(mean).long()
        table = self.table
        # pair keys: key(x_i - g_j) + centre, (B, k, k); a shift t subtracts key(t)
        pair = (_key(states[:, 1:])[:, :, None] - self.goal_keys[None, None, :] + _CENTRE).int()
        if upper is None:  # the value at the centroid shift is an upper bound
            at_base = _take(table, pair - _key(base).int()[:, None, None])
            upper = _take(table, _key(base) + _CENTRE).long() + self._assign(at_base)
        if lower is None:
            lower = torch.zeros(B, dtype=torch.int64)
        # Shifts t = base + o with n * max(|m - t|_inf, |m - t|_1 / 2) <= upper (every
        # assignment costs at least that; m = mean): |o|_inf <= upper / n + 1/2.
        radius = int(math.floor(float(upper.max()) / n + 0.5))
        reach = int(states.abs().max()) + self.reach + int(base.abs().max()) + radius
        if reach > _SPAN:  # pragma: no cover - beyond any connected configuration of <= 13
            raise ValueError(f"configurations too spread out for the cost table ({reach} > {_SPAN})")
        box = _offset_box(radius)  # (T, 3)
        # 1. per-axis sorted assignments, (B, 3, 2 radius + 1), then per shift (B, T)
        xs = states[:, 1:].transpose(1, 2).sort(-1).values  # (B, 3, k)
        steps = torch.arange(-radius, radius + 1)
        axis = (
            xs[:, :, None, :]
            - self.goal_sorted[None, :, None, :]
            - (base[:, :, None] + steps)[..., None]
        ).abs().sum(-1)
        o = box + radius
        per_axis = torch.stack([axis[:, a, o[:, a]] for a in range(3)], -1)  # (B, T, 3)
        c0 = _take(table, _key(base)[:, None] + _key(box)[None] + _CENTRE).long()  # c(t), (B, T)
        cheap = c0 + torch.maximum(per_axis.amax(-1), (per_axis.sum(-1) + 1) // 2)
        row, col = (cheap <= upper[:, None]).nonzero(as_tuple=True)
        c0 = c0[row, col]
        # 2. the shifts' cost matrices and two Hungarian steps
        shift_keys = (_key(base).index_select(0, row) + _key(box).index_select(0, col)).int()
        costs = _take(table, pair.index_select(0, row) - shift_keys[:, None, None])  # (K, k, k)
        wide = costs.to(torch.int16)
        u = wide.amin(2, keepdim=True)
        v = wide.amin(1, keepdim=True)
        cheap = c0 + torch.maximum(
            u.sum((1, 2)) + (wide - u).amin(1).sum(1), v.sum((1, 2)) + (wide - v).amin(2).sum(1)
        )
        keep = (cheap <= upper.index_select(0, row)).nonzero().squeeze(1)
        row, c0, cheap = row.index_select(0, keep), c0.index_select(0, keep), cheap.index_select(0, keep)
        costs = costs.index_select(0, keep)
        # 3. the programme at each state's most promising shift ...
        order = torch.argsort(cheap * (B + 1) + row)
        first = torch.full((B,), row.numel(), dtype=torch.int64)
        first.scatter_reduce_(0, row[order], torch.arange(row.numel()), reduce="amin")
        if bool((first == row.numel()).any()):
            raise RuntimeError("internal error: an upper bound given to GoalBound is too low")
        pick = order[first]
        value = upper.clone()
        # no shift's cheap bound below the upper bound: the value is the upper bound
        pick = pick[cheap[pick] < upper[row[pick]]]
        value[row[pick]] = torch.minimum(upper[row[pick]], c0[pick] + self._assign(costs[pick]))
        # ... then wherever the cheap bound is strictly below it (and it is above `lower`)
        rest = torch.ones(row.numel(), dtype=torch.bool)
        rest[pick] = False
        rest &= (cheap < value[row]) & (value[row] > lower[row])
        if rest.any():
            idx = rest.nonzero().squeeze(-1)
            value.scatter_reduce_(0, row[idx], c0[idx] + self._assign(costs[idx]), reduce="amin")
        return value


def heuristic_lower_bounds(states, goal) -> torch.Tensor:
    """The search's heuristic for ``states (B, n, 3)`` or ``(n, 3)`` (module 0 at the origin)
    and one ``goal (n, 3)``: equal to ``moves_lower_bound(states, goal)``, computed faster."""
    states = torch.as_tensor(states).long().cpu()
    single = states.dim() == 2
    states = states[None] if single else states
    out = GoalBound(torch.as_tensor(goal))(states)
    return out[0] if single else out


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Certificate:
    """A plan of ``length`` moves and a proven ``lower_bound`` on the optimum:
    ``ratio = length / lower_bound`` bounds the plan's suboptimality (1.0: optimal)."""

    length: int
    lower_bound: int
    ratio: float

    @classmethod
    def of(cls, length: int, lower_bound: int) -> Certificate:
        if lower_bound > length:  # pragma: no cover - would mean an inadmissible bound
            raise RuntimeError(f"internal error: lower bound {lower_bound} above plan length {length}")
        return cls(length, lower_bound, 1.0 if length == 0 else length / lower_bound)


@dataclass
class AStarResult:
    """A plan (global actions for the labelled start), its certificate and the search's cost."""

    actions: list[int]
    certificate: Certificate
    weight: float
    nodes_expanded: int
    nodes_stored: int
    seconds: float


class SearchBudgetExceeded(PathNotFoundError):
    """The search hit ``max_nodes``, ``max_expansions`` or ``time_limit`` before a plan was
    proven: ``lower_bound`` is the proven lower bound on the optimum, ``best_length`` the best
    plan found so far (None if none), ``nodes_expanded`` / ``nodes_stored`` what it reached."""

    def __init__(self, message, *, lower_bound, best_length, nodes_expanded, nodes_stored, seconds):
        super().__init__(message)
        self.lower_bound = lower_bound
        self.best_length = best_length
        self.nodes_expanded = nodes_expanded
        self.nodes_stored = nodes_stored
        self.seconds = seconds


# --------------------------------------------------------------------------- visited index


def _mix(keys: torch.Tensor) -> torch.Tensor:
    """One int64 per row of keys ``(E, W)``: the key itself for one word, else a splitmix-style
    mix of the words (wrapping arithmetic)."""
    if keys.shape[1] == 1:
        return keys[:, 0]
    out = torch.zeros(keys.shape[0], dtype=torch.int64)
    for w in range(keys.shape[1]):
        x = keys[:, w] + out * 0x1F3D5B79 + 0x2545F491 * (w + 1)
        x = x ^ (x >> 31)
        x = x * 0x5851F42D4C957F2D
        x = x ^ (x >> 29)
        out = x
    return out


class _Index:
    """int64 key -> node id, as sorted runs merged geometrically (amortised O(log N) per key);
    lookups are one ``searchsorted`` per run (O(log N) runs)."""

    def __init__(self):
        self.runs: list[tuple[torch.Tensor, torch.Tensor]] = []

    def insert(self, keys: torch.Tensor, ids: torch.Tensor) -> None:
        if keys.numel() == 0:
            return
        k, order = keys.sort()
        self.runs.append((k, ids[order]))
        while len(self.runs) > 1 and self.runs[-2][0].numel() <= 2 * self.runs[-1][0].numel():
            (k1, v1), (k2, v2) = self.runs.pop(), self.runs.pop()
            k, order = torch.cat([k2, k1]).sort()
            self.runs.append((k, torch.cat([v2, v1])[order]))

    def lookup(self, keys: torch.Tensor) -> torch.Tensor:
        found = torch.full(keys.shape, -1, dtype=torch.int64)
        for k, v in self.runs:
            pos = torch.searchsorted(k, keys).clamp_(max=k.numel() - 1)
            hit = k[pos] == keys
            found = torch.where(hit, v[pos], found)
        return found


class _Nodes:
    """Growable node arrays: cells (int8), keys, g, h, parent, status (0 open, 1 closed)."""

    def __init__(self, n: int, words: int, capacity: int = 4096):
        self.size = 0
        self.cells = torch.zeros(capacity, n, 3, dtype=torch.int8)
        self.keys = torch.zeros(capacity, words, dtype=torch.int64)
        self.g = torch.zeros(capacity, dtype=torch.int16)
        self.h = torch.zeros(capacity, dtype=torch.int16)
        self.parent = torch.zeros(capacity, dtype=torch.int32)
        self.closed = torch.zeros(capacity, dtype=torch.bool)

    def add(self, cells, keys, g, h, parent) -> torch.Tensor:
        m = cells.shape[0]
        need = self.size + m
        if need > self.g.shape[0]:
            cap = max(need, 2 * self.g.shape[0])
            for name in ("cells", "keys", "g", "h", "parent", "closed"):
                old = getattr(self, name)
                new = torch.zeros((cap, *old.shape[1:]), dtype=old.dtype)
                new[: self.size] = old[: self.size]
                setattr(self, name, new)
        ids = torch.arange(self.size, need)
        self.cells[self.size : need] = cells.to(torch.int8)
        self.keys[self.size : need] = keys
        self.g[self.size : need] = g
        self.h[self.size : need] = h
        self.parent[self.size : need] = parent.to(torch.int32)
        self.size = need
        return ids


# --------------------------------------------------------------------------- expansion


def _cut_modules(positions: torch.Tensor) -> torch.Tensor:
    """Cut modules ``(B, n)`` bool (type C), as ``lattice.cut_modules`` decides them, for the
    sizes without a lattice table (n > 8): bit-set reachability from the first kept module
    in every ``G - i`` at once, one hop per round, stopped as soon as no set grows."""
    B, n, _ = positions.shape
    bits = 1 << torch.arange(n)
    touching = (positions[:, None, :, :] - positions[:, :, None, :]).abs().sum(-1) == 1
    neighbours = (touching.long() * bits).sum(-1)  # (B, n): bit j set if j touches v
    keep = (bits.sum() - bits).expand(B, n)  # row i: everyone but i
    reach = torch.where(torch.arange(n) == 0, 2, 1).expand(B, n).clone()  # root: 0, or 1 if i = 0
    for _ in range(n - 2):
        grown = reach.clone()
        for v in range(n):
            grown |= neighbours[:, v : v + 1] * ((reach >> v) & 1)
        grown &= keep
        if torch.equal(grown, reach):
            break
        reach = grown
    return reach != keep


def _move_mask(positions: torch.Tensor) -> torch.Tensor:
    """``lattice.valid_action_mask(positions)`` without the no-op, ``(B, 48 n)``: the lattice's
    own tables where it has them (n <= 8), else its move rules and :func:`_cut_modules`."""
    B, n, _ = positions.shape
    if n <= 8:
        return lattice.valid_action_mask(positions)[:, :-1]
    moves = lattice.valid_move_mask(positions) & ~_cut_modules(positions)[:, :, None]
    return moves.reshape(B, n * lattice.MOVES_PER_MODULE)


def _distinct(keys: torch.Tensor, hashes: torch.Tensor) -> torch.Tensor:
    """Indices of the first occurrence of each distinct row of ``keys (E, W)``, via their
    int64 ``hashes`` (exact: falls back to comparing whole rows if two rows share a hash)."""
    first = _unique_first(hashes[:, None])
    if keys.shape[1] == 1 or first.numel() == keys.shape[0]:
        return first
    _, inverse = torch.unique(hashes, return_inverse=True)
    rep = torch.empty_like(first)
    rep[torch.arange(first.numel())] = first  # first is in hash order, as unique's values
    if bool((keys[rep[inverse]] == keys).all()):
        return first
    return _unique_first(keys)  # pragma: no cover - a 64-bit collision


# --------------------------------------------------------------------------- search


def _check_weight(weight) -> float:
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight >= 1.0 or weight == math.inf:
        raise ValueError(f"weight must be a finite number >= 1, got {weight!r}")
    return float(weight)


def _check_budget(value, name, kind=int):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float) if kind is float else int) or value <= 0:
        raise ValueError(f"{name} must be None or a positive {kind.__name__}, got {value!r}")
    return value


def astar_search(
    start,
    goal,
    weight: float = 1.0,
    *,
    max_nodes: int | None = DEFAULT_MAX_NODES,
    max_expansions: int | None = None,
    time_limit: float | None = None,
    batch_size: int = DEFAULT_BATCH_SIZE,
    num_threads: int | None = 1,
) -> AStarResult:
    """(Weighted) A* from the labelled ``start (n, 3)`` (module 0 at the origin) to ``goal``
    (n cells containing the origin, matched in module 0's frame), over canonical states.

    ``weight = 1``: an optimal plan (the same length as :func:`~.exact.shortest_path`);
    ``weight = w > 1``: a plan of at most ``w`` times the optimum, usually found much faster.
    Either way the result carries a :class:`Certificate` (``lower_bound`` proven, ``ratio``).
    Budgets (``max_nodes`` stored, ``max_expansions``, ``time_limit`` seconds; None: no limit)
    end the search with :class:`SearchBudgetExceeded`. ``batch_size``: nodes expanded per
    batch. Raises ``ValueError`` for invalid inputs.
    """
    weight = _check_weight(weight)
    max_nodes = _check_budget(max_nodes, "max_nodes")
    max_expansions = _check_budget(max_expansions, "max_expansions")
    time_limit = _check_budget(time_limit, "time_limit", float)
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    with _torch_threads(num_threads):
        return _search(start, goal, weight, max_nodes, max_expansions, time_limit, batch_size)


def astar_path(start, goal, **budgets) -> list[int]:
    """An optimal list of global actions from ``start`` to ``goal`` (A*; see :func:`astar_search`)."""
    return astar_search(start, goal, 1.0, **budgets).actions


def weighted_astar_path(start, goal, weight: float = 1.1, **budgets) -> tuple[list[int], Certificate]:
    """A plan within ``weight`` times the optimum, and its :class:`Certificate` (weighted A*)."""
    result = astar_search(start, goal, weight, **budgets)
    return result.actions, result.certificate


class _Open:
    """Open-list buckets keyed by ``(f, h)`` (``f = g + h``, so the key fixes ``g``), and the
    count of open nodes per ``f`` (for the lower bound ``min over open nodes of f``)."""

    def __init__(self):
        self.buckets: dict[tuple[int, int], list[torch.Tensor]] = {}
        self.count = torch.zeros(64, dtype=torch.int64)

    def push(self, ids: torch.Tensor, g: int, h: torch.Tensor) -> None:
        if ids.numel() == 0:
            return
        for value in torch.unique(h).tolist():
            self.buckets.setdefault((g + value, value), []).append(ids[h == value])
        self._count(g + h, 1)

    def _count(self, f: torch.Tensor, sign: int) -> None:
        top = int(f.max()) + 1
        if top > self.count.numel():
            self.count = torch.cat([self.count, torch.zeros(2 * top, dtype=torch.int64)])
        self.count.index_add_(0, f.long(), torch.full_like(f, sign, dtype=torch.int64))

    def left(self, f: torch.Tensor) -> None:
        """Open nodes of ``f = g + h`` left the open list (popped or improved)."""
        if f.numel():
            self._count(f, -1)

    def min_f(self) -> int | None:
        nonzero = (self.count > 0).nonzero()
        return int(nonzero[0]) if nonzero.numel() else None

    def pop(self, size: int, focal: float | None = None):
        """Entries (at most ``size``) of one bucket and its ``g``, or None when empty: the
        bucket of least ``(f, h)``, or with ``focal``, of least ``(h, f)`` among ``f <= focal``."""
        if not self.buckets:
            return None
        if focal is None:
            key = min(self.buckets)
        else:
            near = [(h, f) for f, h in self.buckets if f <= focal + 1e-9]
            if near:
                h, f = min(near)
                key = (f, h)
            else:  # pragma: no cover - the least-f bucket is always within the bound
                key = min(self.buckets)
        entries = self.buckets.pop(key)
        ids = torch.cat(entries) if len(entries) > 1 else entries[0]
        if ids.numel() > size:
            self.buckets[key] = [ids[size:]]
            ids = ids[:size]
        return ids, key[0] - key[1]


def _search(start, goal, weight, max_nodes, max_expansions, time_limit, batch_size) -> AStarResult:
    began = time.perf_counter()
    start = _check_start(start)
    n = start.shape[0]
    goal = _check_goal(goal, n)
    encoder: _Encoder = _encoder(n)
    bound = GoalBound(goal)
    goal_key = encoder.keys(goal[None])
    goal_hash = _mix(goal_key)
    words = encoder.words

    nodes = _Nodes(n, words)
    index = _Index()
    open_ = _Open()
    start_key = encoder.keys(start[None])
    h0 = bound(start[None])
    root = nodes.add(start[None], start_key, 0, h0, torch.full((1,), -1))
    index.insert(_mix(start_key), root)
    open_.push(root, 0, h0)
    h_start = int(h0)
    best_length, best_node = None, None
    if bool((start_key == goal_key).all()):
        best_length, best_node = 0, int(root)
    expanded = 0
    layer_f, layer_expanded, iteration = -1, 0, 0
    min_batch = min(batch_size, MIN_BATCH_SIZE)

    def lower_bound() -> int:
        m = open_.min_f()
        return max(h_start, m) if m is not None else h_start

    def stop(reason: str, lb: int):
        # lb: the lower bound between batches (before the batch in hand was popped)
        if best_length is not None:
            lb = min(lb, best_length)
        found = "none" if best_length is None else f"{best_length} moves"
        raise SearchBudgetExceeded(
            f"A* (weight {weight:g}) stopped by {reason} after expanding {expanded} nodes "
            f"({nodes.size} stored, {time.perf_counter() - began:.1f} s): the optimum is at least "
            f"{lb} moves; best plan found: {found}",
            lower_bound=lb,
            best_length=best_length,
            nodes_expanded=expanded,
            nodes_stored=nodes.size,
            seconds=time.perf_counter() - began,
        )

    while True:
        lb = lower_bound()
        if best_length is not None and best_length <= weight * lb + 1e-9:
            break
        # Small batches dive through a plateau of equal f (the last layer needs little of it);
        # batches grow with what the current f layer has already cost (a layer below the
        # optimum is expanded whole anyway).
        if lb != layer_f:
            layer_f, layer_expanded = lb, 0
        iteration += 1
        if weight == 1.0 or iteration % FOCAL_PERIOD == 0:
            # A* order (every FOCAL_PERIOD-th batch of focal search too: it raises LB, and
            # with it the bound a plan must meet)
            size = max(min_batch, min(batch_size, layer_expanded // 4))
            popped = open_.pop(size)
        else:  # focal search dives: small batches of the least h within the bound
            popped = open_.pop(min(batch_size, FOCAL_BATCH_SIZE), weight * lb)
        if popped is None:
            if best_length is not None:
                break
            raise PathNotFoundError(
                f"the goal is unreachable from the start: all {nodes.size} configurations "
                f"reachable from the start were expanded and none matches"
            )
        ids, g = popped
        live = ~nodes.closed[ids] & (nodes.g[ids] == g)
        ids = ids[live]
        if ids.numel() == 0:
            continue
        if ids.numel() > 1:
            ids = torch.unique(ids)
        if max_expansions is not None and expanded + ids.numel() > max_expansions:
            stop(f"max_expansions={max_expansions}", lb)
        if time_limit is not None and time.perf_counter() - began > time_limit:
            stop(f"time_limit={time_limit:g} s", lb)
        nodes.closed[ids] = True
        h_parent = nodes.h[ids].long()
        open_.left(g + h_parent)
        expanded += ids.numel()
        layer_expanded += ids.numel()

        # -- expand the whole batch at once
        positions = nodes.cells[ids].long()
        row, action = _move_mask(positions).nonzero(as_tuple=True)
        if row.numel() == 0:
            continue
        succ = lattice.apply_actions(positions[row], action)
        keys = encoder.keys(succ)
        hashes = _mix(keys)
        first = _distinct(keys, hashes)
        succ, keys, row, hashes = succ[first], keys[first], row[first], hashes[first]
        found = index.lookup(hashes)
        old = found >= 0
        if words > 1 and old.any():
            same = (nodes.keys[found[old]] == keys[old]).all(-1)
            if not bool(same.all()):  # pragma: no cover - a 64-bit collision, ~1e-7 at 4M nodes
                raise RuntimeError("internal error: 64-bit key collision in the visited index")
        g_child = g + 1
        # known states reached with a smaller g: update (reopen when closed; only w > 1)
        better = old.clone()
        better[old] = nodes.g[found[old]].long() > g_child
        if better.any():
            which = found[better]
            was_open = ~nodes.closed[which]
            open_.left((nodes.g[which].long() + nodes.h[which].long())[was_open])
            nodes.g[which] = g_child
            nodes.parent[which] = ids[row[better]].to(torch.int32)
            nodes.closed[which] = False
            open_.push(which, g_child, nodes.h[which].long())
        new = ~old
        child = found
        if new.any():
            count = int(new.sum())
            if max_nodes is not None and nodes.size + count > max_nodes:
                stop(f"max_nodes={max_nodes}", lb)
            hp = h_parent[row[new]]
            h = bound(succ[new], upper=hp + 1, lower=hp - 1)
            new_ids = nodes.add(succ[new], keys[new], g_child, h, ids[row[new]])
            index.insert(hashes[new], new_ids)
            open_.push(new_ids, g_child, h)
            child[new] = new_ids
        hit = (hashes == goal_hash) & (new | better)
        if hit.any() and (best_length is None or g_child < best_length):
            j = int(hit.nonzero()[0, 0])
            if bool((keys[j] == goal_key[0]).all()):
                best_length = g_child
                best_node = int(child[j])

    # -- the plan
    chain = [best_node]
    while int(nodes.parent[chain[-1]]) >= 0:
        chain.append(int(nodes.parent[chain[-1]]))
    chain.reverse()
    actions = _replay(start, [nodes.keys[i] for i in chain], encoder)
    if len(actions) != best_length:  # pragma: no cover - internal consistency check
        raise RuntimeError("internal error: plan length differs from the search's g")
    certificate = Certificate.of(best_length, min(lower_bound(), best_length))
    return AStarResult(
        actions, certificate, weight, expanded, nodes.size, time.perf_counter() - began
    )
