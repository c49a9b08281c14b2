"""Start/goal pairs to evaluate on: drawn from the start and goal samplers, or read from a
JSON file and validated pair by pair."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from msrs_torchrl import lattice

__all__ = ["displaced_module_pairs", "draw_pairs", "load_pairs_file", "walked_back_pairs"]


def draw_pairs(num_modules: int, count: int, generator: torch.Generator, goal_sampler: str = "growth",
               start: str = "line") -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` starts from ``start`` and goals from ``goal_sampler`` (a goal never matches
    its start), as int64 ``(count, n, 3)`` each."""
    starts = lattice.sample_starts(start, num_modules, count, generator)
    goals = lattice.sample_goals(goal_sampler, num_modules, count, generator, avoid=starts)
    return starts, goals


def walked_back_pairs(num_modules: int, count: int, generator: torch.Generator, moves: tuple[int, int] = (4, 40),
                      stay: float = 0.8, goal_sampler: str = "growth") -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` goals from ``goal_sampler``, each with a start a few valid moves away: the goal
    walked back a uniform ``moves[0]`` to ``moves[1]`` random moves (pivots are reversible, so
    the walk backwards is a plan of that many moves at most). Each move keeps the module of the
    move before with probability ``stay`` (when it can still move), so a walk tends to carry
    one or two modules around the cluster (few of these endgames need a detour, though: 2 of
    100 at 50 modules, docs/large-n.md). A walk that comes back to its goal is left as it is. Returns int64 ``(count, n, 3)``
    starts and goals, module 0 at the origin, every move drawn in one batched step."""
    low, high = moves
    if not 0 <= low <= high or not 0 <= stay <= 1:
        raise ValueError(f"walked_back_pairs: need 0 <= moves[0] <= moves[1] and stay in [0, 1], got {moves}, {stay}")
    goals = lattice.sample_goals(goal_sampler, num_modules, count, generator)  # the origin (module 0) first
    positions = goals.clone()
    length = torch.randint(low, high + 1, (count,), generator=generator)
    rows = torch.arange(count)
    module = torch.zeros(count, dtype=torch.int64)
    for t in range(int(length.max()) if count else 0):
        mask = lattice.valid_action_mask(positions)[:, :-1].reshape(count, num_modules, lattice.MOVES_PER_MODULE)
        can = mask.any(-1)  # (count, n): modules with a valid move
        keep = (torch.rand(count, generator=generator) < stay) & can[rows, module] & (t > 0)
        module = torch.where(keep, module, torch.multinomial(can.float() + ~can.any(-1, keepdim=True), 1,
                                                             generator=generator).squeeze(-1))
        moves_of = mask[rows, module]
        move = torch.multinomial(moves_of.float() + ~moves_of.any(-1, keepdim=True), 1, generator=generator).squeeze(-1)
        action = module * lattice.MOVES_PER_MODULE + move
        moving = (t < length) & moves_of.any(-1)
        positions = lattice.apply_actions(positions, torch.where(moving, action, lattice.noop_action(num_modules)))
    return positions, goals


#: The six face steps as +x, -x, +y, -y, +z, -z (the order the samples were drawn in).
_FACES = lattice.FACES[[0, 5, 1, 4, 2, 3]]


def displaced_module_pairs(num_modules: int, count: int, generator: torch.Generator, reach: int = 3,
                           goal_sampler: str = "growth") -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` goals from ``goal_sampler``, each with a start that differs in one module: the
    goal's most enclosed module (the most face neighbours; ties at random) among those whose
    removal leaves the rest connected, moved to an empty cell beside the rest at most ``reach``
    (Manhattan) from its own. The bound says a move or two, but the empty cell is walled in
    by its neighbours, so the finish is a detour: the endgame the policy leaves itself at 50
    modules (``docs/large-n.md``). Module 0 stays at the origin; where no such cell exists the
    start is the goal itself. Returns int64 ``(count, n, 3)`` starts and goals, one batched
    draw."""
    if num_modules < 3 or reach < 2:
        raise ValueError(f"displaced_module_pairs: need num_modules >= 3 and reach >= 2, got {num_modules}, {reach}")
    n = num_modules
    goals = lattice.sample_goals(goal_sampler, n, count, generator)  # the origin (module 0) first
    rows = torch.arange(count)
    degree = lattice.face_neighbour_counts(goals).float()
    movable = ~lattice.cut_modules(goals)
    movable[:, 0] = False  # module 0 is the frame's origin
    noise = torch.rand(count, n, generator=generator)  # ties at random, below one neighbour
    pick = torch.where(movable, degree + noise, -1.0).argmax(-1)  # (count,)
    removed = goals[rows, pick]  # (count, 3)
    # Candidate cells: a face step from a module that stays, empty, within reach of the removed cell.
    candidates = (goals[:, :, None] + _FACES).reshape(count, 6 * n, 3)
    beside = torch.arange(n).repeat_interleave(6)[None] != pick[:, None]  # not a step from the removed module
    occupied = (candidates[:, :, None] == goals[:, None]).all(-1)  # (count, 6n, n)
    distance = (candidates - removed[:, None]).abs().sum(-1)  # 0: the removed cell itself
    ok = beside & ~occupied.any(-1) & (distance >= 1) & (distance <= reach)
    choice = torch.multinomial(ok.float() + ~ok.any(-1, keepdim=True), 1, generator=generator).squeeze(-1)
    starts = goals.clone()
    found = ok.any(-1) & movable.any(-1)
    starts[rows[found], pick[found]] = candidates[rows, choice][found]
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
