"""Lookup tables behind the table-driven mask, cut modules, moves and distance, built lazily
per ``(n, span, device)`` and cached (:func:`lattice_tables`).

Cell keys for a span ``R`` (every coordinate in ``[-R, R]``) are ``(x S + y) S + z`` with
``S = 4 R + 1``: the difference of two keys then decodes uniquely to the difference of the
cells (each coordinate within ``2 R``), so one subtraction and one gather give what a pair
of modules contributes. Keys are kept batch last, ``(n, B)``, so that every operation runs
along contiguous rows of ``B`` values.

* per key difference: the swept-volume bit it sets around a module (48 offsets, the six
  faces first) and whether it is a face contact (:func:`pair_swept_bits`, :func:`pair_faces`);
* :func:`move_chunk_tables`: per 12-bit chunk of a module's 48-bit occupancy word, the
  48-bit word of moves whose pivot / swept-volume rules that chunk satisfies (AND the chunks);
* :data:`BYTE_BOOLS`: a byte of move bits as eight bools packed in one int64;
* :func:`cut_table` (``n <= 6``): the cut modules of every contact graph, by its edge bits;
  :func:`connected_table` and :func:`minus_one_pair_weights` (``n <= 8``): whether a graph on
  ``n - 1`` modules is connected, and how to read ``G - i``'s edge bits off ``G``'s (beyond
  ``n = 8`` the tables would hold ``2^28`` graphs and more: the reference's hops run);
* :func:`action_displacements`, :func:`action_key_steps`: what every global action does to
  every module (in module 0's frame);
* :func:`subset_dp_tables`, :class:`SubsetDP`: the subset dynamic programme's indices;
* :func:`distance_lengths`: the Euclidean length of every key difference.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import torch

from msrs_torchrl.lattice.geometry import (
    FACES,
    MOVE_DISPLACEMENTS,
    MOVES_PER_MODULE,
    SWEPT_OFFSETS,
    SWEPT_WEIGHTS,
)

#: Largest coordinate span with tables (65^3 entries each); beyond it the reference path runs.
MAX_TABLE_SPAN = 16
#: Largest n with a cut table over all edge bits (15 edges, 32,768 graphs).
MAX_CUT_TABLE_MODULES = 6
#: Largest n whose cut modules come from the connectivity of ``G - i`` (21 edges, 2^21 graphs).
MAX_CONNECTED_TABLE_MODULES = 8
#: Largest n of the subset dynamic programme (2^n subsets); scipy solves larger ones.
DP_MAX_MODULES = 12
#: Bits of the occupancy word per chunk of :func:`move_chunk_tables`.
CHUNK_BITS = 12
_CHUNKS = -(-len(SWEPT_OFFSETS) // CHUNK_BITS)

# Swept offsets in bit order: the six faces first (bits 0..5 are the face contacts), then
# the other 42 in the sorted order of SWEPT_OFFSETS.
_FACE_OFFSETS = [tuple(f) for f in FACES.tolist()]
PAIR_OFFSETS = _FACE_OFFSETS + [tuple(o) for o in SWEPT_OFFSETS.tolist() if tuple(o) not in _FACE_OFFSETS]
_BIT_OF_SORTED = torch.tensor([PAIR_OFFSETS.index(tuple(o)) for o in SWEPT_OFFSETS.tolist()])

_CPU = torch.device("cpu")


# --------------------------------------------------------------------------- keys


def key_side(span: int) -> int:
    """``S``: keys ``(x S + y) S + z`` of cells within ``span`` have uniquely decodable differences."""
    return 4 * max(span, 1) + 1


def key_centre(span: int) -> int:
    """The index of the zero difference in tables over key differences (``(S^3 - 1) / 2``)."""
    return (key_side(span) ** 3 - 1) // 2


def span_keys(cells: torch.Tensor, span: int) -> torch.Tensor:
    """Keys ``(...)`` of integer cells ``(..., 3)`` whose coordinates lie within ``span``."""
    side = key_side(span)
    return (cells[..., 0] * side + cells[..., 1]) * side + cells[..., 2]


def batch_last_keys(flat: torch.Tensor, span: int) -> torch.Tensor:
    """Span keys ``(n, B)`` of configurations ``(B, n, 3)``."""
    return span_keys(flat.permute(1, 0, 2), span).contiguous()


def coordinate_span(num_modules: int, *cells: torch.Tensor) -> int:
    """The coordinate bound the tables need: ``n - 1`` (every connected configuration in
    module 0's frame lies within it), or the largest ``|coordinate|`` of ``cells`` if larger."""
    span = max(num_modules - 1, 1)
    for tensor in cells:
        if tensor.numel():
            span = max(span, int(tensor.abs().max()))
    return span


def _difference_grid(span: int) -> torch.Tensor:
    """Every decodable difference ``(S^3, 3)`` in key order (``key_centre`` is the zero)."""
    half = key_side(span) // 2
    axis = torch.arange(-half, half + 1)
    return torch.cartesian_prod(axis, axis, axis)


# --------------------------------------------------------------------------- the mask


def pair_swept_bits(span: int) -> torch.Tensor:
    """``(S^3,)`` int64 indexed by ``key_j - key_i + centre``: ``1 << bit`` of the offset
    ``cell_j - cell_i`` in :data:`PAIR_OFFSETS`, 0 if no move looks at it."""
    table = torch.zeros(key_side(span) ** 3, dtype=torch.int64)
    for bit, offset in enumerate(PAIR_OFFSETS):
        table[key_centre(span) + span_keys(torch.tensor(offset), span)] = 1 << bit
    return table


def pair_faces(span: int) -> torch.Tensor:
    """``(S^3,)`` float32 indexed like :func:`pair_swept_bits`: 1 for the six face contacts."""
    return (_difference_grid(span).abs().sum(-1) == 1).to(torch.float32)


def move_chunk_tables() -> torch.Tensor:
    """``(chunks, 2^CHUNK_BITS)`` int64: entry ``[c, v]`` holds the moves (bit k for move k)
    whose occupied / free cells among bits ``c * CHUNK_BITS + (0 ..)`` of the occupancy word
    are as ``v`` says. A move is valid iff every chunk's entry has its bit."""
    weights = torch.zeros_like(SWEPT_WEIGHTS)
    weights[_BIT_OF_SORTED] = SWEPT_WEIGHTS  # rows in bit order
    bits = torch.arange(len(PAIR_OFFSETS))[:, None]
    occupied = ((weights < 0).long() << bits).sum(0)  # (48,): per move, the cells that must be occupied
    free = ((weights > 0).long() << bits).sum(0)
    values = torch.arange(1 << CHUNK_BITS)
    move_bits = torch.ones(MOVES_PER_MODULE, dtype=torch.int64) << torch.arange(MOVES_PER_MODULE)
    tables = []
    for c in range(_CHUNKS):
        chunk_mask = ((1 << CHUNK_BITS) - 1) << (c * CHUNK_BITS)
        word = values[:, None] << (c * CHUNK_BITS)
        need, forbid = occupied & chunk_mask, free & chunk_mask
        ok = ((word & need) == need) & ((word & forbid) == 0)  # (2^w, 48)
        tables.append((ok.long() * move_bits).sum(-1))
    return torch.stack(tables)


def _byte_bools() -> torch.Tensor:
    bits = (torch.arange(256)[:, None] >> torch.arange(8)) & 1
    return bits.to(torch.uint8).contiguous().view(torch.int64).reshape(256)


#: ``BYTE_BOOLS[v]``: an int64 whose eight bytes are the bits of ``v`` as bools (0 or 1), so a
#: gather of move bytes viewed as ``torch.bool`` is the mask itself.
BYTE_BOOLS = _byte_bools()


# --------------------------------------------------------------------------- cut modules


def module_pairs(n: int) -> list[tuple[int, int]]:
    """The ``n (n - 1) / 2`` pairs ``(j, k)``, ``j < k``, in the order of the edge bits."""
    return list(itertools.combinations(range(n), 2))


def _reach_without(edge_words: torch.Tensor, n: int, removed: int | None):
    """Bit set of the modules reached from the first kept one in every graph of ``edge_words``
    (bit p: the modules of pair p of :func:`module_pairs` touch), never entering ``removed``;
    and the bit set of the kept modules."""
    neighbours = [torch.zeros_like(edge_words) for _ in range(n)]
    for p, (j, k) in enumerate(module_pairs(n)):
        edge = (edge_words >> p) & 1
        neighbours[j] |= edge << k
        neighbours[k] |= edge << j
    kept = [v for v in range(n) if v != removed]
    keep_mask = sum(1 << v for v in kept)
    reach = torch.full_like(edge_words, 1 << kept[0])
    for _ in range(len(kept) - 1):
        grown = reach.clone()
        for v in kept:
            grown |= neighbours[v] * ((reach >> v) & 1)
        reach = grown & keep_mask
    return reach, keep_mask


@functools.cache
def cut_table(n: int) -> torch.Tensor:
    """``(2^(n (n - 1) / 2), n)`` bool for ``3 <= n <= 6``: row ``edge bits``, column i: is
    module i a cut module of that contact graph (its removal disconnects the rest)?"""
    if not 3 <= n <= MAX_CUT_TABLE_MODULES:
        raise ValueError(f"cut tables cover 3 <= n <= {MAX_CUT_TABLE_MODULES}, got {n}")
    graphs = torch.arange(1 << len(module_pairs(n)), dtype=torch.int64)
    columns = []
    for i in range(n):
        reach, keep = _reach_without(graphs, n, removed=i)
        columns.append(reach != keep)
    return torch.stack(columns, dim=1)


@functools.cache
def connected_table(k: int) -> torch.Tensor:
    """``(2^(k (k - 1) / 2),)`` bool: is the graph on ``k`` vertices with those edge bits connected?"""
    graphs = torch.arange(1 << len(module_pairs(k)), dtype=torch.int64)
    reach, everyone = _reach_without(graphs, k, removed=None)
    return reach == everyone


def minus_one_pair_weights(n: int) -> torch.Tensor:
    """``(n, P)`` float32: ``W @ contacts (P, B)`` is, per removed module i, the edge bits of
    ``G - i`` (modules renumbered in order) for :func:`connected_table` ``(n - 1)``; exact in
    float32 since the words stay below 2^24."""
    pairs = module_pairs(n)
    order = {pair: q for q, pair in enumerate(module_pairs(n - 1))}
    weights = torch.zeros(n, len(pairs))
    for i in range(n):
        rest = {v: r for r, v in enumerate(v for v in range(n) if v != i)}
        for p, (j, k) in enumerate(pairs):
            if i not in (j, k):
                weights[i, p] = float(1 << order[(rest[j], rest[k])])
    return weights


# --------------------------------------------------------------------------- actions


def action_displacements(n: int) -> torch.Tensor:
    """``(48 n + 1, n, 3)`` int64: row ``a`` is what action ``a`` adds to every module in module
    0's frame: module ``a // 48`` moves by move ``a % 48``'s displacement, re-centred (when
    module 0 moves, all the others move back instead); the no-op row is zero."""
    table = torch.zeros(MOVES_PER_MODULE * n + 1, n, 3, dtype=torch.int64)
    actions = torch.arange(MOVES_PER_MODULE * n)
    table[actions, actions // MOVES_PER_MODULE] = MOVE_DISPLACEMENTS[actions % MOVES_PER_MODULE]
    return table - table[:, :1]


def action_key_steps(n: int, span: int) -> torch.Tensor:
    """``(n, 48 n + 1)`` int64: the change of every module's span key under every action
    (:func:`action_displacements`, keys being linear in the cell)."""
    return span_keys(action_displacements(n), span).T.contiguous()


# --------------------------------------------------------------------------- distance


@functools.cache
def subset_dp_tables(n: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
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


@dataclass(frozen=True)
class SubsetDP:
    """The subset programme for batch-last costs ``(n * n, B)`` (row ``i * n + j``: module i
    to cell j): ``cost_rows`` gathers every level's cost rows at once; level l = 1 .. n - 1
    then takes ``previous[l - 1]`` of the best values so far and the ``spans[l - 1]`` slice
    of the gathered rows."""

    n: int
    cost_rows: torch.Tensor
    previous: tuple[torch.Tensor, ...]
    spans: tuple[tuple[int, int], ...]


@functools.lru_cache(maxsize=32)
def subset_dp(n: int, device: torch.device = _CPU) -> SubsetDP:
    """:class:`SubsetDP` for ``n <= DP_MAX_MODULES`` modules on ``device``."""
    levels = subset_dp_tables(n)
    rows, previous, spans, start = [], [], [], 0
    for level, (prev, cell) in enumerate(levels[1:], start=1):
        rows.append(level * n + cell)
        previous.append(prev.to(device))
        spans.append((start, start + len(cell)))
        start += len(cell)
    cost_rows = torch.cat(rows) if rows else torch.zeros(0, dtype=torch.int64)
    return SubsetDP(n, cost_rows.to(device), tuple(previous), tuple(spans))


@functools.lru_cache(maxsize=32)
def distance_lengths(span: int, dtype: torch.dtype, device: torch.device = _CPU) -> torch.Tensor:
    """``(S^3,)``: ``lengths[key_a - key_b + centre]`` is ``|a - b|`` in ``dtype``, computed as
    the reference does (integer squares summed, then one correctly rounded sqrt)."""
    return _difference_grid(span).to(dtype).pow(2).sum(-1).sqrt().to(device)


# --------------------------------------------------------------------------- the bundle


@dataclass(frozen=True)
class LatticeTables:
    """Every table of one ``(n, span, device)``, ready for the per-step functions."""

    n: int
    span: int
    centre: int
    swept_bits: torch.Tensor  # (S^3,) int64, pair_swept_bits
    faces: torch.Tensor  # (S^3,) float32, pair_faces
    chunk_shifts: torch.Tensor  # (chunks, 1, 1) int64
    move_chunks: torch.Tensor  # (chunks, 2^CHUNK_BITS) int64
    byte_bools: torch.Tensor  # (256,) int64
    pair_rows: torch.Tensor  # (P,) rows j * n + k of the (n * n, B) differences, j < k
    edge_weights: torch.Tensor  # (1, P) edge-bit values, or (n, P) minus_one_pair_weights
    cut: torch.Tensor | None  # cut_table(n), n <= 6
    connected: torch.Tensor | None  # connected_table(n - 1), n in 7..8
    displacements: torch.Tensor  # (48 n + 1, n * 3) action_displacements
    key_steps: torch.Tensor  # (n, 48 n + 1) action_key_steps
    lengths: torch.Tensor  # (S^3,) float32 distance_lengths
    dp: SubsetDP | None  # n <= DP_MAX_MODULES


@functools.lru_cache(maxsize=16)
def lattice_tables(n: int, span: int, device: torch.device = _CPU) -> LatticeTables:
    """The tables of ``n`` modules within ``span`` (``<= MAX_TABLE_SPAN``) on ``device``, cached."""
    if span > MAX_TABLE_SPAN:
        raise ValueError(f"tables cover spans up to {MAX_TABLE_SPAN}, got {span}")
    pairs = module_pairs(n)
    cut = connected = None
    if 3 <= n <= MAX_CUT_TABLE_MODULES:
        cut = cut_table(n).to(device)
        edge_weights = torch.tensor([[float(1 << p) for p in range(len(pairs))]])
    elif MAX_CUT_TABLE_MODULES < n <= MAX_CONNECTED_TABLE_MODULES:
        connected = connected_table(n - 1).to(device)
        edge_weights = minus_one_pair_weights(n)
    else:
        edge_weights = torch.zeros(1, len(pairs))
    return LatticeTables(
        n=n,
        span=span,
        centre=key_centre(span),
        swept_bits=pair_swept_bits(span).to(device),
        faces=pair_faces(span).to(device),
        chunk_shifts=(torch.arange(_CHUNKS) * CHUNK_BITS).view(-1, 1, 1).to(device),
        move_chunks=move_chunk_tables().to(device),
        byte_bools=BYTE_BOOLS.to(device),
        pair_rows=torch.tensor([j * n + k for j, k in pairs], dtype=torch.int64).to(device),
        edge_weights=edge_weights.to(device),
        cut=cut,
        connected=connected,
        displacements=action_displacements(n).reshape(MOVES_PER_MODULE * n + 1, n * 3).to(device),
        key_steps=action_key_steps(n, span).to(device),
        lengths=distance_lengths(span, torch.float32, device),
        dp=subset_dp(n, device) if n <= DP_MAX_MODULES else None,
    )
