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
    MAX_CONNECTED_TABLE_MODULES,
    MAX_CUT_TABLE_MODULES,
    MAX_TABLE_SPAN,
    byte_bools,
    connected_table,
    coordinate_span,
    cut_table,
    minus_one_pair_weights,
    move_chunk_tables,
    pair_columns,
    pair_tables,
    span_keys,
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
    "coordinate_span",
    "valid_move_mask",
    "cut_modules",
    "valid_action_mask",
    "table_action_mask",
    "is_connected",
    "apply_actions",
]


@functools.lru_cache(maxsize=64)
def _shifts(count: int, step: int, device: torch.device) -> torch.Tensor:
    return torch.arange(0, count * step, step, dtype=torch.int64, device=device)


def _differences(flat: torch.Tensor, span: int) -> torch.Tensor:
    """``(B, n, n)``: ``key_j - key_i + centre``, the index of ``cell_j - cell_i`` in :func:`pair_tables`."""
    centre = pair_tables(span, flat.device)[2]
    keys = span_keys(flat, span)
    return (keys + centre)[:, None, :] - keys[:, :, None]


def _occupancy_words(differences: torch.Tensor, span: int) -> torch.Tensor:
    """``(B, n)`` int64: bit b set iff the cell at ``PAIR_OFFSETS[b]`` from module i is occupied."""
    swept_bits = pair_tables(span, differences.device)[0]
    # Distinct cells set distinct bits, so the sum over the other modules is their OR.
    return swept_bits[differences].sum(-1)


def _move_words(occupancy: torch.Tensor) -> torch.Tensor:
    """``(B, n)`` int64: bit k set iff move k passes the pivot and swept-volume rules."""
    device = occupancy.device
    table = move_chunk_tables(device)
    chunks = table.numel() >> CHUNK_BITS
    values = (occupancy[..., None] >> _shifts(chunks, CHUNK_BITS, device)) & ((1 << CHUNK_BITS) - 1)
    per_chunk = table[values + _shifts(chunks, 1 << CHUNK_BITS, device)]  # (B, n, chunks)
    valid = per_chunk[..., 0]
    for c in range(1, chunks):
        valid = valid & per_chunk[..., c]
    return valid


def _cut_from_differences(differences: torch.Tensor, span: int) -> torch.Tensor:
    """Cut modules ``(B, n)`` bool: a table over the contact graph's edge bits for ``n <= 6``,
    the connectivity table of every ``G - i`` for ``n <= 8``, the reference's hops beyond."""
    B, n, _ = differences.shape
    device = differences.device
    if n <= 2:
        return torch.zeros(B, n, dtype=torch.bool, device=device)
    face = pair_tables(span, device)[1]
    if n > MAX_CONNECTED_TABLE_MODULES:
        return cut_from_adjacency(face[differences])
    columns, weights = pair_columns(n, device)
    contacts = face[differences.flatten(1)[:, columns]]  # (B, pairs) float 0 / 1
    if n <= MAX_CUT_TABLE_MODULES:
        edge_words = (contacts @ weights).long()  # exact: distinct powers of two below 2^15
        cut_bits = cut_table(n, device)[edge_words]
        return ((cut_bits[:, None] >> _shifts(n, 1, device)) & 1).bool()
    rest_words = (contacts @ minus_one_pair_weights(n, device)).long()  # (B, n), below 2^21
    return ~connected_table(n - 1, device)[rest_words]


def _expand(move_words: torch.Tensor) -> torch.Tensor:
    """Move words ``(B, n)`` to the bool mask ``(B, n, 48)``: one gather of eight bools per byte."""
    per_byte = (move_words[..., None] >> _shifts(MOVES_PER_MODULE // 8, 8, move_words.device)) & 255
    return byte_bools(move_words.device)[per_byte].view(torch.bool)


def table_action_mask(flat: torch.Tensor, span: int) -> torch.Tensor:
    """The action mask ``(B, 48 n + 1)`` of configurations ``(B, n, 3)`` within ``span``
    (``span <= MAX_TABLE_SPAN``), table-driven; the environment's per-step call."""
    B, n, _ = flat.shape
    differences = _differences(flat, span)
    words = _move_words(_occupancy_words(differences, span))
    words = words.masked_fill(_cut_from_differences(differences, span), 0)
    mask = torch.empty(B, MOVES_PER_MODULE * n + 1, dtype=torch.bool, device=flat.device)
    mask[:, :-1] = _expand(words).reshape(B, -1)
    mask[:, -1] = True
    return mask


def valid_move_mask(positions: torch.Tensor) -> torch.Tensor:
    """Moves allowed by the pivot and swept-volume rules (types A and B), ``(*batch, n, 48)``.

    Type C (cut modules) is not applied here; see :func:`valid_action_mask`.
    """
    span = coordinate_span(positions.shape[-2], positions)
    if span > MAX_TABLE_SPAN:
        return reference_valid_move_mask(positions)
    flat, batch_shape = flatten_batch(positions)
    moves = _expand(_move_words(_occupancy_words(_differences(flat, span), span)))
    return moves.reshape(*batch_shape, *moves.shape[1:])


def cut_modules(positions: torch.Tensor) -> torch.Tensor:
    """Modules whose removal disconnects the others (type C), ``(*batch, n)`` bool."""
    span = coordinate_span(positions.shape[-2], positions)
    if span > MAX_TABLE_SPAN:
        return reference_cut_modules(positions)
    flat, batch_shape = flatten_batch(positions)
    cut = _cut_from_differences(_differences(flat, span), span)
    return cut.reshape(*batch_shape, cut.shape[-1])


def valid_action_mask(positions: torch.Tensor) -> torch.Tensor:
    """The full action mask ``(*batch, 48 n + 1)``: types A, B and C, no-op last (always valid)."""
    span = coordinate_span(positions.shape[-2], positions)
    if span > MAX_TABLE_SPAN:
        return reference_valid_action_mask(positions)
    flat, batch_shape = flatten_batch(positions)
    return table_action_mask(flat, span).reshape(*batch_shape, -1)


def is_connected(positions: torch.Tensor) -> torch.Tensor:
    """Whether each configuration ``(*batch, n, 3)`` is face-connected, ``(*batch,)``."""
    flat, batch_shape = flatten_batch(positions)
    n = flat.shape[1]
    reach = face_adjacency(relative_offsets(flat)) + torch.eye(n, device=flat.device)
    for _ in range(max(1, math.ceil(math.log2(max(n - 1, 1))))):
        reach = (reach @ reach).clamp_(max=1.0)
    return (reach[:, 0, :] > 0).all(-1).reshape(batch_shape)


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
