"""Shortening a plan through its own configurations: where one move joins two configurations
a plan passes through (or reaches the goal early), skip what lies between.

A rollout that wanders before it finds its way (a drawn episode in a 50-module endgame, say)
passes close to where it goes later. :func:`shortcut_plan` builds every valid move's successor of
every configuration on the plan, joins configurations that one move links, and returns the
shortest path from the start to the goal in that graph: no policy, no search beyond the plan's
own configurations, never longer than the plan, and valid move by move (every edge is a valid
move, checked again on the way out).
"""

from __future__ import annotations

from collections import deque

import torch

from msrs_torchrl import lattice
from msrs_torchrl.planning.states import configuration_hash

__all__ = ["shortcut_plan"]

#: Configurations whose successors are built together (at 50 modules a few hundred valid moves
#: each, so a chunk stays under a few tens of MB).
SHORTCUT_CHUNK = 64


def shortcut_plan(start: torch.Tensor, plan, goal: torch.Tensor | None = None, chunk: int = SHORTCUT_CHUNK) -> list[int]:
    """The shortest plan from ``start (n, 3)`` to ``goal`` (its cell set; default: where
    ``plan`` ends) whose every configuration is one ``plan`` passes through: ``plan``'s
    actions (a sequence of valid action indices) with detours cut out. Never longer than
    ``plan``; ``plan`` itself where no move skips anything. Raises ``ValueError`` if ``plan``
    has an invalid move or does not end at ``goal``, or ``goal`` is not of ``start``'s shape."""
    start = torch.as_tensor(start, dtype=torch.int64)
    actions = [int(a) for a in plan]
    noop = lattice.noop_action(start.shape[-2])
    bad = next((step for step, a in enumerate(actions) if not 0 <= a < noop), None)
    if bad is not None:
        raise ValueError(f"move {bad} of the plan (action {actions[bad]}) is not a move index in [0, {noop})")
    goal = None if goal is None else torch.as_tensor(goal, dtype=torch.int64)
    if goal is not None and goal.shape != start.shape:
        raise ValueError(f"the goal must have the start's shape {tuple(start.shape)}, got {tuple(goal.shape)}")
    trajectory = _replay(start, actions)  # (T + 1, n, 3)
    masks = _checked_masks(trajectory, actions, chunk, ValueError)  # (T, A)
    goal = trajectory[-1] if goal is None else goal
    # The goal node: the first configuration on the plan that matches the goal (any labelling).
    arrived = lattice.matches_goal(trajectory, goal.expand_as(trajectory))
    if not bool(arrived[-1]):
        raise ValueError("the plan does not end at the goal")
    end = int(arrived.long().argmax())
    if end == 0:
        return []
    trajectory = trajectory[: end + 1]
    # Each labelled configuration's node: its last visit (a revisit is itself a detour).
    hashes = configuration_hash(trajectory[:end])
    order = torch.sort(hashes, stable=True)
    node_of = {h: i for i, h in enumerate(hashes.tolist())}
    goal_hash = configuration_hash(goal, labelled=False)
    edges: list[dict[int, int]] = [{} for _ in range(end)]  # node -> {next node: action}
    for begin in range(0, end, chunk):
        block = trajectory[begin:min(begin + chunk, end)]
        mask = masks[begin:begin + block.shape[0]]
        pairs = mask.nonzero()  # (m, 2): (row, action)
        pairs = pairs[pairs[:, 1] != noop]
        successors = lattice.apply_actions(block[pairs[:, 0]], pairs[:, 1])
        labelled = configuration_hash(successors)
        to_goal = configuration_hash(successors, labelled=False) == goal_hash
        at = torch.searchsorted(order.values, labelled).clamp_(max=end - 1)
        on_plan = order.values[at] == labelled
        keep = (on_plan | to_goal).nonzero().flatten()
        for k in keep.tolist():
            source = node_of[int(hashes[begin + int(pairs[k, 0])])]
            target = end if bool(to_goal[k]) else node_of[int(labelled[k])]
            if target != source:
                edges[source].setdefault(target, int(pairs[k, 1]))
    # Breadth-first from the start's node: the fewest moves to the goal node.
    first = node_of[int(hashes[0])]
    parent = {first: (None, None)}
    queue = deque([first])
    while queue and end not in parent:
        node = queue.popleft()
        for target, action in sorted(edges[node].items(), reverse=True):  # farthest jumps first
            if target not in parent:
                parent[target] = (node, action)
                queue.append(target)
    path = []
    node = end
    while parent[node][0] is not None:
        node, action = parent[node]
        path.append(action)
    path.reverse()
    if len(path) >= len(actions):  # nothing cut (longer cannot happen: the plan is a path in the graph)
        return actions[:end]
    _check_plan(start, path, goal, chunk)
    return path


def _replay(start: torch.Tensor, actions: list[int]) -> torch.Tensor:
    """``(T + 1, n, 3)``: the configurations ``actions`` pass through from ``start`` (unchecked)."""
    states = [start]
    for action in actions:
        states.append(lattice.apply_actions(states[-1][None], torch.tensor([action]))[0])
    return torch.stack(states)


def _checked_masks(trajectory: torch.Tensor, actions: list[int], chunk: int, error: type[Exception]) -> torch.Tensor:
    """``(T, A)``: the valid-action masks of the configurations ``actions`` move from, built
    ``chunk`` at a time; raises ``error`` at the first move that is not valid."""
    masks = []
    for begin in range(0, len(actions), chunk):
        mask = lattice.valid_action_mask(trajectory[begin:min(begin + chunk, len(actions))])
        planned = torch.tensor(actions[begin:begin + mask.shape[0]])
        invalid = (~mask.gather(1, planned[:, None]).squeeze(1)).nonzero().flatten()
        if invalid.numel():
            step = begin + int(invalid[0])
            raise error(f"move {step} of the plan (action {actions[step]}) is not a valid move there")
        masks.append(mask)
    return torch.cat(masks) if masks else torch.zeros(0, lattice.num_actions(trajectory.shape[-2]), dtype=torch.bool)


def _check_plan(start: torch.Tensor, path: list[int], goal: torch.Tensor, chunk: int) -> None:
    """Every move valid and the goal reached (a hash collision would show here)."""
    trajectory = _replay(start, path)
    _checked_masks(trajectory, path, chunk, RuntimeError)
    if not bool(lattice.matches_goal(trajectory[-1], goal)):
        raise RuntimeError("shortcut_plan's plan does not reach the goal (a hash collision?)")
