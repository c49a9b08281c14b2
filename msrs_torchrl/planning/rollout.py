"""Running a policy as a planner: greedy, or loop-free greedy (never back to a configuration
already visited in the episode: the best valid action that leads somewhere new)."""

from __future__ import annotations

import torch

from msrs_torchrl import lattice
from msrs_torchrl.planning.exact import PathNotFoundError
from msrs_torchrl.planning.inputs import check_policy_modules
from msrs_torchrl.planning.search import _check_single, policy_log_probs
from msrs_torchrl.planning.states import configuration_hash

__all__ = ["loop_free_actions", "policy_rollout"]


def loop_free_actions(
    log_probs: torch.Tensor, mask: torch.Tensor, positions: torch.Tensor, visited: torch.Tensor
) -> torch.Tensor:
    """Per row, the most probable valid action whose successor is not in ``visited``.

    ``log_probs``, ``mask``: ``(B, A)``; ``positions``: ``(B, n, 3)``; ``visited``: ``(B, T)``
    labelled hashes (:func:`configuration_hash`) of the configurations visited so far, the
    current one included (pad with any visited hash). Where every valid action leads back, the
    most probable valid action is taken (so a row is never stuck on an invalid one).
    """
    count, actions = mask.shape
    n = positions.shape[-2]
    every = torch.arange(actions, device=mask.device).expand(count, actions)
    successors = lattice.apply_actions(positions[:, None].expand(count, actions, n, 3), every)
    hashes = configuration_hash(successors)  # (B, A)
    revisits = (hashes[:, :, None] == visited[:, None, :]).any(-1)
    fresh = mask & ~revisits
    allowed = torch.where(fresh.any(-1, keepdim=True), fresh, mask)
    return log_probs.masked_fill(~allowed, -torch.inf).argmax(-1)


@torch.no_grad()
def policy_rollout(policy, start, goal, max_steps: int, loop_free: bool = True) -> list[int]:
    """The actions of one greedy (``loop_free``: loop-free greedy) episode of ``policy`` from
    ``start (n, 3)`` to ``goal``; raises :class:`~msrs_torchrl.planning.PathNotFoundError` if
    the goal is not reached within ``max_steps`` moves."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
    current = _check_single(start, None, "start", origin=True)[None]
    goal = _check_single(goal, current.shape[1], "goal", origin=False)
    check_policy_modules(policy, current.shape[1])
    visited = configuration_hash(current)[:, None]
    plan: list[int] = []
    for _ in range(max_steps):
        if bool(lattice.matches_goal(current, goal[None])):
            return plan
        mask = lattice.valid_action_mask(current)
        log_probs = policy_log_probs(policy, current, goal, mask)
        if loop_free:
            action = loop_free_actions(log_probs, mask, current, visited)
        else:
            action = log_probs.masked_fill(~mask, -torch.inf).argmax(-1)
        current = lattice.apply_actions(current, action)
        visited = torch.cat([visited, configuration_hash(current)[:, None]], dim=1)
        plan.append(int(action))
    if bool(lattice.matches_goal(current, goal[None])):
        return plan
    kind = "loop-free greedy" if loop_free else "greedy"
    raise PathNotFoundError(f"the {kind} policy did not reach the goal within {max_steps} moves; try method='search'")
