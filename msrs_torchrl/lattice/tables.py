"""Lookup tables behind the table-driven mask, cut modules and distance, built lazily and cached.

* :func:`pair_tables`: for every difference of two cell keys, the swept-volume bit it sets
  (one of 48 offsets, the six faces first) and whether it is a face contact;
* :func:`move_chunk_tables`: per chunk of a module's 48-bit occupancy word, the 48-bit word
  of moves whose pivot / swept-volume rules that chunk satisfies (AND the chunks together);
* :data:`BYTE_BOOLS`: a byte of move bits as eight bools packed in one int64;
* :func:`cut_table` (``n <= 6``): the cut modules of every contact graph, by its edge bits;
* :func:`connected_table` and :func:`minus_one_pair_weights` (``n <= 8``): whether a graph on
  ``n - 1`` modules is connected, and how to read ``G - i``'s edge bits off ``G``'s;
* :func:`subset_dp_tables`: the index tables of the subset dynamic programme (distance);
* :func:`distance_table`: the Euclidean length of every key difference.

Cell keys for a span ``R`` (every coordinate in ``[-R, R]``) are ``(x S + y) S + z`` with
``S = 4 R + 1``: the difference of two keys then decodes uniquely to the difference of the
cells (each coordinate within ``2 R``), so one subtraction and one gather give what a
pair of modules contributes.
"""

from __future__ import annotations

import functools
import itertools

import torch

from msrs_torchrl.lattice.geometry import FACES, MOVES_PER_MODULE, SWEPT_OFFSETS, SWEPT_WEIGHTS

#: Largest coordinate span with pair tables (65^3 entries); beyond it the reference path runs.
MAX_TABLE_SPAN = 16
#: Largest n with a cut table over all edge bits (15 edges, 32,768 graphs).
MAX_CUT_TABLE_MODULES = 6
#: Largest n whose cut modules come from the connectivity of ``G - i`` (21 edges, 2^21 graphs).
MAX_CONNECTED_TABLE_MODULES = 8
#: Bits of the occupancy word per chunk of :func:`move_chunk_tables`.
CHUNK_BITS = 12

# Swept offsets in bit order: the six faces first (bits 0..5 are the face contacts), then
# the other 42 in the sorted order of SWEPT_OFFSETS.
_FACE_OFFSETS = [tuple(f) for f in FACES.tolist()]
PAIR_OFFSETS = _FACE_OFFSETS + [tuple(o) for o in SWEPT_OFFSETS.tolist() if tuple(o) not in _FACE_OFFSETS]
_BIT_OF_SORTED = torch.tensor([PAIR_OFFSETS.index(tuple(o)) for o in SWEPT_OFFSETS.tolist()])


def key_side(span: int) -> int:
    """``S``: keys ``(x S + y) S + z`` of cells within ``span`` have uniquely decodable differences."""
    return 4 * max(span, 1) + 1


def span_keys(cells: torch.Tensor, span: int) -> torch.Tensor:
    """Keys ``(...)`` of integer cells ``(..., 3)`` whose coordinates lie within ``span``."""
    side = key_side(span)
    return (cells[..., 0] * side + cells[..., 1]) * side + cells[..., 2]


def coordinate_span(num_modules: int, *cells: torch.Tensor) -> int:
    """The coordinate bound the tables need: ``n - 1`` (every connected configuration in
    module 0's frame lies within it), or the largest ``|coordinate|`` of ``cells`` if larger."""
    span = max(num_modules - 1, 1)
    for tensor in cells:
        if tensor.numel():
            span = max(span, int(tensor.abs().max()))
    return span


def _difference_grid(span: int):
    """Every decodable difference ``(S^3, 3)`` in key order, and the centre (key of 0)."""
    side = key_side(span)
    half = side // 2
    axis = torch.arange(-half, half + 1)
    grid = torch.cartesian_prod(axis, axis, axis)
    return grid, (side**3 - 1) // 2


@functools.lru_cache(maxsize=32)
def pair_tables(span: int, device: torch.device = torch.device("cpu")):
    """``(swept_bits, face, centre)`` for a span: indexed by ``key_j - key_i + centre``,
    ``swept_bits`` (int64) is ``1 << bit`` of the offset ``cell_j - cell_i`` in
    :data:`PAIR_OFFSETS` (0 if no move looks at it) and ``face`` (float32) is 1 for the six faces."""
    grid, centre = _difference_grid(span)
    swept_bits = torch.zeros(len(grid), dtype=torch.int64)
    for bit, offset in enumerate(PAIR_OFFSETS):
        swept_bits[centre + span_keys(torch.tensor(offset), span)] = 1 << bit
    face = (grid.abs().sum(-1) == 1).to(torch.float32)
    return swept_bits.to(device), face.to(device), centre


@functools.lru_cache(maxsize=8)
def move_chunk_tables(device: torch.device = torch.device("cpu")) -> torch.Tensor:
    """``(chunks * 2^CHUNK_BITS,)`` int64: entry ``c * 2^CHUNK_BITS + v`` holds the moves (bit k
    for move k) whose occupied / free cells among bits ``c * CHUNK_BITS + (0 ..)`` of the
    occupancy word are as ``v`` says. A move is valid iff every chunk's entry has its bit."""
    weights = torch.zeros_like(SWEPT_WEIGHTS)
    weights[_BIT_OF_SORTED] = SWEPT_WEIGHTS  # rows in bit order
    occupied = ((weights < 0).long() << torch.arange(len(PAIR_OFFSETS))[:, None]).sum(0)  # (48,)
    free = ((weights > 0).long() << torch.arange(len(PAIR_OFFSETS))[:, None]).sum(0)
    chunks = -(-len(PAIR_OFFSETS) // CHUNK_BITS)
    values = torch.arange(1 << CHUNK_BITS)
    move_bits = torch.ones(MOVES_PER_MODULE, dtype=torch.int64) << torch.arange(MOVES_PER_MODULE)
    table = []
    for c in range(chunks):
        span_mask = ((1 << CHUNK_BITS) - 1) << (c * CHUNK_BITS)
        word = values[:, None] << (c * CHUNK_BITS)
        need, forbid = occupied & span_mask, free & span_mask
        ok = ((word & need) == need) & ((word & forbid) == 0)  # (2^w, 48)
        table.append((ok.long() * move_bits).sum(-1))
    return torch.cat(table).to(device)


def _byte_bools() -> torch.Tensor:
    bits = (torch.arange(256)[:, None] >> torch.arange(8)) & 1
    return bits.to(torch.uint8).contiguous().view(torch.int64).reshape(256)


#: ``BYTE_BOOLS[v]``: an int64 whose eight bytes are the bits of ``v`` as bools (0 or 1), so a
#: gather of move bytes viewed as ``torch.bool`` is the mask itself.
BYTE_BOOLS = _byte_bools()


@functools.lru_cache(maxsize=8)
def byte_bools(device: torch.device = torch.device("cpu")) -> torch.Tensor:
    """:data:`BYTE_BOOLS` on ``device``."""
    return BYTE_BOOLS.to(device)


def module_pairs(n: int) -> list[tuple[int, int]]:
    """The ``n (n - 1) / 2`` pairs ``(j, k)``, ``j < k``, in the order of the edge bits."""
    return list(itertools.combinations(range(n), 2))


def _reach_without(edge_words: torch.Tensor, n: int, removed: int | None) -> torch.Tensor:
    """Bit set of the modules reached from the first kept one in every graph of ``edge_words``
    (bit p: pair p of :func:`module_pairs` touches), never entering ``removed``."""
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


@functools.lru_cache(maxsize=16)
def cut_table(n: int, device: torch.device = torch.device("cpu")) -> torch.Tensor:
    """``(2^(n (n - 1) / 2),)`` int64 for ``n <= 6``: bit i is set iff module i is a cut
    module of the contact graph with those edge bits (its removal disconnects the rest)."""
    if not 3 <= n <= MAX_CUT_TABLE_MODULES:
        raise ValueError(f"cut tables cover 3 <= n <= {MAX_CUT_TABLE_MODULES}, got {n}")
    graphs = torch.arange(1 << len(module_pairs(n)), dtype=torch.int64)
    table = torch.zeros_like(graphs)
    for i in range(n):
        reach, keep = _reach_without(graphs, n, removed=i)
        table |= (reach != keep).long() << i
    return table.to(device)


@functools.lru_cache(maxsize=8)
def connected_table(k: int, device: torch.device = torch.device("cpu")) -> torch.Tensor:
    """``(2^(k (k - 1) / 2),)`` bool: is the graph on ``k`` vertices with those edge bits connected?"""
    graphs = torch.arange(1 << len(module_pairs(k)), dtype=torch.int64)
    reach, everyone = _reach_without(graphs, k, removed=None)
    return (reach == everyone).to(device)


@functools.lru_cache(maxsize=16)
def minus_one_pair_weights(n: int, device: torch.device = torch.device("cpu")) -> torch.Tensor:
    """``(P, n)`` float32: ``contacts (B, P) @ W`` is, per removed module i, the edge bits of
    ``G - i`` (modules renumbered in order) for :func:`connected_table` ``(n - 1)``; exact in
    float32 since the words stay below 2^24."""
    pairs = module_pairs(n)
    weights = torch.zeros(len(pairs), n)
    for i in range(n):
        rest = {v: r for r, v in enumerate(v for v in range(n) if v != i)}
        order = {pair: q for q, pair in enumerate(module_pairs(n - 1))}
        for p, (j, k) in enumerate(pairs):
            if i not in (j, k):
                weights[p, i] = float(1 << order[(rest[j], rest[k])])
    return weights.to(device)


@functools.lru_cache(maxsize=16)
def pair_columns(n: int, device: torch.device = torch.device("cpu")):
    """``(flat, weights)``: columns ``j * n + k`` of the pairs of :func:`module_pairs` in a
    flattened ``(n, n)`` matrix, and their edge-bit values ``2^p`` (float32, exact)."""
    pairs = module_pairs(n)
    flat = torch.tensor([j * n + k for j, k in pairs], dtype=torch.int64)
    weights = torch.tensor([float(1 << p) for p in range(len(pairs))])
    return flat.to(device), weights.to(device)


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


@functools.lru_cache(maxsize=32)
def subset_dp_tables_on(n: int, device: torch.device = torch.device("cpu")):
    """:func:`subset_dp_tables` on ``device``."""
    return [(previous.to(device), cell.to(device)) for previous, cell in subset_dp_tables(n)]


@functools.lru_cache(maxsize=32)
def distance_table(span: int, dtype: torch.dtype, device: torch.device = torch.device("cpu")):
    """``(lengths, centre)``: ``lengths[key_a - key_b + centre]`` is ``|a - b|`` in ``dtype``,
    computed as the reference does (integer squares summed, then one correctly rounded sqrt)."""
    grid, centre = _difference_grid(span)
    lengths = grid.to(dtype).pow(2).sum(-1).sqrt()
    return lengths.to(device), centre
