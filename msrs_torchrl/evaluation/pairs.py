"""Start/goal pairs to evaluate on: drawn from the start and goal samplers, or read from a
JSON file and validated pair by pair."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from msrs_torchrl import lattice

__all__ = ["draw_pairs", "load_pairs_file"]


def draw_pairs(num_modules: int, count: int, generator: torch.Generator, goal_sampler: str = "growth",
               start: str = "line") -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` starts from ``start`` and goals from ``goal_sampler`` (a goal never matches
    its start), as int64 ``(count, n, 3)`` each."""
    starts = lattice.sample_starts(start, num_modules, count, generator)
    goals = lattice.sample_goals(goal_sampler, num_modules, count, generator, avoid=starts)
    return starts, goals


def load_pairs_file(path, num_modules: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Start/goal pairs from a JSON file: a list of ``{"start": [[x, y, z], ...], "goal": [...]}``.

    Each start must be a valid configuration with module 0 (its first cell) at the origin,
    each goal ``n`` face-connected cells containing the origin, of ``num_modules`` modules
    when given (else the first pair's count). Returns ``starts, goals`` as int64
    ``(P, n, 3)``. Raises ``FileNotFoundError`` or ``ValueError`` naming the pair index and
    the problem (a goal that already matches its start is an error too).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pairs file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"pairs file {path} is not valid JSON: {err}") from err
    if not isinstance(data, list) or not data:
        raise ValueError(f'pairs file {path} must hold a non-empty JSON list of {{"start": ..., "goal": ...}} objects')
    starts, goals = [], []
    for index, pair in enumerate(data):
        where = f"pairs file {path}, pair {index}"
        if not isinstance(pair, dict) or set(pair) != {"start", "goal"}:
            got = sorted(pair) if isinstance(pair, dict) else type(pair).__name__
            raise ValueError(f'{where}: must be an object with exactly the keys "start" and "goal", got {got}')
        for key in ("start", "goal"):
            value = pair[key]
            if not isinstance(value, list) or not value:
                raise ValueError(f"{where}: {key} must be a non-empty list of [x, y, z] cells")
        if num_modules is None:
            num_modules = len(pair["start"])
        try:
            start = lattice.validate_configurations(pair["start"], num_modules, "start")
            goal = lattice.validate_configurations(pair["goal"], num_modules, "goal", require_module0_at_origin=False)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: {err}") from err
        if start.dim() != 2 or goal.dim() != 2:
            raise ValueError(f"{where}: start and goal must each be one list of {num_modules} cells")
        if bool(lattice.matches_goal(start, goal)):
            raise ValueError(f"{where}: the goal already matches the start")
        starts.append(start)
        goals.append(goal)
    return torch.stack(starts), torch.stack(goals)
