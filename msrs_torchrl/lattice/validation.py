"""Validation of user-supplied configurations and goals, with one clear error per problem."""

from __future__ import annotations

import torch

from msrs_torchrl.lattice.geometry import MAX_MODULES, cell_keys
from msrs_torchrl.lattice.moves import is_connected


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


