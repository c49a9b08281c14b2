"""Checks every planning method shares, so that bad input gives the same exception everywhere:
coordinates that are not numbers, and a policy built for another module count, are each one
``ValueError`` naming the problem."""

from __future__ import annotations

import numbers

import torch

from msrs_torchrl.networks import serves_any_module_count

__all__ = ["as_coordinates", "policy_module_count", "check_policy_modules", "module_count_message"]

_INTEGER_DTYPES = (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)


def _first_non_number(value, depth: int = 0):
    """The first leaf of a nested list / tuple that is not a real number (None if all are)."""
    if isinstance(value, (list, tuple)) and depth < 8:
        for item in value:
            bad = _first_non_number(item, depth + 1)
            if bad is not None:
                return bad
        return None
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, torch.Tensor)):
        return value
    return None


def as_coordinates(value, name: str) -> torch.Tensor:
    """``value`` (a tensor, array or nested list of integer coordinates) as a tensor;
    ``ValueError`` naming ``name`` for strings, booleans and other non-numbers."""
    if isinstance(value, torch.Tensor):
        tensor = value
    else:
        bad = _first_non_number(value) if isinstance(value, (list, tuple)) else None
        if bad is not None:
            raise ValueError(
                f"{name} must hold integer coordinates [x, y, z], got {type(bad).__name__} {bad!r}"
            )
        try:
            tensor = torch.as_tensor(value)
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(
                f"{name} must be a tensor or nested list of integer coordinates [x, y, z], "
                f"got {type(value).__name__} ({err})"
            ) from err
    if tensor.dtype == torch.bool or tensor.is_complex() or not (
        tensor.is_floating_point() or tensor.dtype in _INTEGER_DTYPES
    ):
        raise ValueError(f"{name} must hold integer coordinates, got dtype {tensor.dtype}")
    return tensor


def policy_module_count(policy) -> int | None:
    """The module count ``policy`` was built for (:func:`msrs_torchrl.load_policy` records it),
    or None when it does not say (then only running it can tell)."""
    count = getattr(policy, "num_modules", None)
    if count is None:
        config = getattr(policy, "config", None)
        try:
            count = config["env"]["num_modules"]
        except (KeyError, TypeError, IndexError):
            return None
    try:
        return int(count)
    except (TypeError, ValueError):
        return None


def _serves_any_module_count(policy) -> bool:
    """Whether the policy's network runs at any module count (the module-factorised network's
    class says so; an actor made by ``make_actor`` holds it at ``module[0].module``)."""
    try:
        network = policy.module[0].module
    except (AttributeError, IndexError, TypeError, KeyError):
        network = None
    if network is not None and hasattr(network, "serves_any_module_count"):
        return bool(network.serves_any_module_count)
    config = getattr(policy, "config", None)
    try:
        return serves_any_module_count(config["network"].get("kind", "mlp"))
    except (KeyError, TypeError, AttributeError, ValueError):
        return False


def check_policy_modules(policy, n: int) -> None:
    """``ValueError`` naming both counts when ``policy`` was built for another module count than
    the start's ``n``. A module-factorised network's weights do not depend on n, so it runs at
    any module count and passes."""
    count = policy_module_count(policy)
    if count is None or count == n or _serves_any_module_count(policy):
        return
    raise ValueError(module_count_message(count, n))


def module_count_message(count, n: int) -> str:
    trained = "another module count" if count is None else f"{count} modules"
    return (
        f"the policy was trained for {trained} but the start has {n} modules (an MLP's sizes "
        "depend on the module count: use a policy for this size, a factorised one, or method='exact')"
    )
