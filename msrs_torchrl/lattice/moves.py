"""The pivoting cube model's moves, batched with torch: the action mask, cut modules,
connectivity and applying actions.

Configurations are int64 tensors ``(*batch, n, 3)`` holding the cell of each module, module 0
first and always at the origin; numbering as in :mod:`~msrs_torchrl.lattice.geometry`.

The mask is table-driven (:mod:`~msrs_torchrl.lattice.tables`): every pair of modules adds
one bit to a 48-bit word of the swept-volume cells occupied around a module (one key
subtraction and one gather per pair); four chunk tables turn that word into the 48-bit word
of its valid moves; cut modules come from a table over the contact graph's edge bits; a
byte table expands move bits into the bool mask. It equals the reference implementation
(:mod:`~msrs_torchrl.lattice.reference`) exactly; the reference runs instead where a table
would be too large: cut modules for ``n > 8`` (hops over the contact graph), and
coordinates beyond ``+-MAX_TABLE_SPAN`` (never in a connected configuration of ``n <= 17``).
Cells must be distinct (every valid configuration's are).

No function loops over environments or modules in Python.
"""

from __future__ import annotations

import functools
import math
import sys

import torch

from msrs_torchrl.lattice.geometry import (
    FACES,
    KEY_BASE,
    KEY_OFFSET,
    MAX_MODULES,
    MOVE_DISPLACEMENTS,
    MOVES_PER_MODULE,
    cell_keys,
    flatten_batch,
    noop_action,
    num_actions,
)
from msrs_torchrl.lattice.reference import (
    cut_from_adjacency,
    face_adjacency,
    reference_cut_modules,
    reference_valid_action_mask,
    reference_valid_move_mask,
    relative_offsets,
)
from msrs_torchrl.lattice.tables import (
    CHUNK_BITS,
    MAX_TABLE_SPAN,
    LatticeTables,
    action_displacements,
    batch_last_keys,
    coordinate_span,
    lattice_tables,
)

__all__ = [
    "FACES",
    "KEY_BASE",
    "KEY_OFFSET",
    "MAX_MODULES",
    "MOVE_DISPLACEMENTS",
    "MOVES_PER_MODULE",
    "num_actions",
    "noop_action",
    "cell_keys",
    "valid_move_mask",
    "cut_modules",
    "valid_action_mask",
    "mask_from_keys",
    "is_connected",
    "apply_actions",
]

_LITTLE_ENDIAN = sys.byteorder == "little"


def _differences(tables: LatticeTables, keys: torch.Tensor) -> torch.Tensor:
    """``(n * n, B)``: row ``i * n + j`` holds ``key_j - key_i + centre``, the index of
    ``cell_j - cell_i`` in the pair tables."""
    n, B = keys.shape
    return ((keys + tables.centre)[None, :, :] - keys[:, None, :]).view(n * n, B)


def _move_words(tables: LatticeTables, differences: torch.Tensor) -> torch.Tensor:
    """``(n, B)`` int64: bit k set iff move k passes the pivot and swept-volume rules."""
    n = tables.n
    B = differences.shape[1]
    # Distinct cells set distinct bits, so the sum over the other modules is their OR.
    occupancy = tables.swept_bits.index_select(0, differences.view(-1)).view(n, n, B).sum(1)
    chunks = (occupancy[None] >> tables.chunk_shifts) & ((1 << CHUNK_BITS) - 1)  # (chunks, n, B)
    per_chunk = tables.move_chunks.gather(1, chunks.view(len(chunks), n * B))
    valid = per_chunk[0] & per_chunk[1]
    for c in range(2, len(per_chunk)):
        valid &= per_chunk[c]
    return valid.view(n, B)


def _cut(tables: LatticeTables, differences: torch.Tensor) -> torch.Tensor:
    """Cut modules as an ``(n, B)`` bool view: a table over the contact graph's edge bits for
    ``n <= 6``, the connectivity table of every ``G - i`` for ``n <= 8``, the reference's
    hops beyond."""
    n = tables.n
    B = differences.shape[1]
    if n <= 2:
        return torch.zeros(n, B, dtype=torch.bool, device=differences.device)
    if tables.cut is None and tables.connected is None:
        contact = tables.faces.index_select(0, differences.view(-1)).view(n, n, B)
        return cut_from_adjacency(contact.permute(2, 0, 1)).T
    rows = differences.index_select(0, tables.pair_rows)
    contacts = tables.faces.index_select(0, rows.view(-1)).view(rows.shape)  # (pairs, B) 0 / 1
    # Exact in float32: sums of distinct powers of two below 2^21.
    words = (tables.edge_weights @ contacts).long()
    if tables.cut is not None:
        return tables.cut.index_select(0, words.view(-1)).T  # (1, B) edge words -> (B, n) rows
    return ~tables.connected.index_select(0, words.view(-1)).view(n, B)


def _move_mask(tables: LatticeTables, move_words: torch.Tensor, noop: bool) -> torch.Tensor:
    """Move words ``(n, B)`` as bools, ``(B, 48 n + 1)`` with the no-op (True) last if
    ``noop``, else ``(B, n, 48)``: one gather of eight bools per byte of move bits."""
    n, B = move_words.shape
    words = move_words.T.contiguous()
    if _LITTLE_ENDIAN:  # byte c of an int64 holds its bits 8c .. 8c + 7
        bools = tables.byte_bools.index_select(0, words.view(torch.uint8).view(-1).int())
        moves = bools.view(torch.bool).view(B, n, 64)[..., :MOVES_PER_MODULE]
    else:
        per_byte = (words[..., None] >> torch.arange(0, MOVES_PER_MODULE, 8, device=words.device)) & 255
        moves = tables.byte_bools.index_select(0, per_byte.view(-1)).view(B, n, MOVES_PER_MODULE // 8).view(torch.bool)
    if not noop:
        return moves.contiguous()
    mask = torch.empty(B, MOVES_PER_MODULE * n + 1, dtype=torch.bool, device=words.device)
    mask[:, :-1].view(B, n, MOVES_PER_MODULE).copy_(moves)
    mask[:, -1] = True
    return mask


def mask_from_keys(tables: LatticeTables, keys: torch.Tensor) -> torch.Tensor:
    """The action mask ``(B, 48 n + 1)`` of configurations given by their batch-last span
    keys ``(n, B)`` (:func:`~msrs_torchrl.lattice.tables.batch_last_keys`)."""
    differences = _differences(tables, keys)
    words = _move_words(tables, differences).masked_fill_(_cut(tables, differences), 0)
    return _move_mask(tables, words, noop=True)


def _tables_for(positions: torch.Tensor) -> LatticeTables | None:
    span = coordinate_span(positions.shape[-2], positions)
    return lattice_tables(positions.shape[-2], span, positions.device) if span <= MAX_TABLE_SPAN else None


def valid_move_mask(positions: torch.Tensor) -> torch.Tensor:
    """Moves allowed by the pivot and swept-volume rules (types A and B), ``(*batch, n, 48)``.

    Type C (cut modules) is not applied here; see :func:`valid_action_mask`.
    """
    tables = _tables_for(positions)
    if tables is None:
        return reference_valid_move_mask(positions)
    flat, batch_shape = flatten_batch(positions)
    words = _move_words(tables, _differences(tables, batch_last_keys(flat, tables.span)))
    return _move_mask(tables, words, noop=False).reshape(*batch_shape, tables.n, MOVES_PER_MODULE)


def cut_modules(positions: torch.Tensor) -> torch.Tensor:
    """Modules whose removal disconnects the others (type C), ``(*batch, n)`` bool."""
    tables = _tables_for(positions)
    if tables is None:
        return reference_cut_modules(positions)
    flat, batch_shape = flatten_batch(positions)
    cut = _cut(tables, _differences(tables, batch_last_keys(flat, tables.span)))
    return cut.T.reshape(*batch_shape, tables.n)


def valid_action_mask(positions: torch.Tensor) -> torch.Tensor:
    """The full action mask ``(*batch, 48 n + 1)``: types A, B and C, no-op last (always valid)."""
    tables = _tables_for(positions)
    if tables is None:
        return reference_valid_action_mask(positions)
    flat, batch_shape = flatten_batch(positions)
    return mask_from_keys(tables, batch_last_keys(flat, tables.span)).reshape(*batch_shape, num_actions(tables.n))


def is_connected(positions: torch.Tensor) -> torch.Tensor:
    """Whether each configuration ``(*batch, n, 3)`` is face-connected, ``(*batch,)``."""
    flat, batch_shape = flatten_batch(positions)
    n = flat.shape[1]
    reach = face_adjacency(relative_offsets(flat)) + torch.eye(n, device=flat.device)
    for _ in range(max(1, math.ceil(math.log2(max(n - 1, 1))))):
        reach = (reach @ reach).clamp_(max=1.0)
    return (reach[:, 0, :] > 0).all(-1).reshape(batch_shape)


@functools.lru_cache(maxsize=32)
def _displacements(n: int, device: torch.device) -> torch.Tensor:
    return action_displacements(n).reshape(MOVES_PER_MODULE * n + 1, n * 3).to(device)


def apply_actions(positions: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Apply one global action per configuration and re-centre on module 0.

    ``positions (*batch, n, 3)``, ``actions (*batch,)`` int; validity is not checked here
    (actions from ``48 n`` up are the no-op). One gather of every module's displacement
    (:func:`~msrs_torchrl.lattice.tables.action_displacements`, re-centred for a module 0
    at the origin), then the shift by module 0's own position.
    """
    n = positions.shape[-2]
    index = actions.long().clamp(max=MOVES_PER_MODULE * n).reshape(-1)
    step = _displacements(n, positions.device).index_select(0, index).view(*actions.shape, n, 3)
    return positions + step - positions[..., :1, :]
