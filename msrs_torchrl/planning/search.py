"""Beam search over the lattice guided by a trained policy.

Every level expands all beam entries by all their valid moves with the lattice's batched mask
and move functions, scores each partial plan by its summed log-probability under the policy,
drops configurations already reached (by cell set, as the exact planner counts states), and
keeps the ``beam_width`` best. It stops at the first level where a successor matches the
goal, returning the best-scoring such plan. With a uniform policy every plan of the same
length scores the same, so a beam as wide as the state space is a breadth-first search: the
plan is then optimal.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from msrs_torchrl import lattice
from msrs_torchrl.planning.exact import PathNotFoundError
from msrs_torchrl.planning.inputs import (
    as_coordinates,
    check_policy_modules,
    module_count_message,
    policy_module_count,
)
from msrs_torchrl.planning.states import configuration_hash

__all__ = ["policy_search", "policy_log_probs"]


@torch.no_grad()
def policy_log_probs(policy, positions: torch.Tensor, goal: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(B, A)`` log-probabilities of every action under a TorchRL ``ProbabilisticActor``
    (e.g. :func:`msrs_torchrl.load_policy`) at ``positions (B, n, 3)`` for one ``goal``."""
    td = TensorDict(
        {"positions": positions, "desired_goal": goal.expand_as(positions), "action_mask": mask},
        batch_size=positions.shape[:1],
    )
    n = positions.shape[-2]
    try:
        logits = policy.get_dist(td).logits.float()
    except RuntimeError as err:  # e.g. "mat1 and mat2 shapes cannot be multiplied" (an MLP)
        if "shape" not in str(err) and "size" not in str(err):
            raise
        raise ValueError(module_count_message(policy_module_count(policy), n)) from err
    if logits.shape[-1] != mask.shape[-1]:
        raise ValueError(module_count_message(policy_module_count(policy), n))
    return logits


def _best_per_state(hashes: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    """Indices of the best-scoring entry of each distinct hash, best first."""
    by_score = torch.argsort(scores, descending=True, stable=True)
    by_hash = by_score[torch.argsort(hashes[by_score], stable=True)]
    grouped = hashes[by_hash]
    first = torch.ones_like(grouped, dtype=torch.bool)
    first[1:] = grouped[1:] != grouped[:-1]
    keep = by_hash[first]
    return keep[torch.argsort(scores[keep], descending=True, stable=True)]


def policy_search(policy, start, goal, beam_width: int = 64, max_depth: int = 64) -> list[int]:
    """A plan (global actions for ``start``'s module order) from ``start (n, 3)`` (module 0 at
    the origin) to ``goal`` (n cells containing the origin) by policy-guided beam search.

    Raises ``ValueError`` for bad inputs and :class:`~msrs_torchrl.planning.PathNotFoundError`
    when no plan is found within ``max_depth`` moves (or the beam runs out of new states).
    """
    if isinstance(beam_width, bool) or not isinstance(beam_width, int) or beam_width < 1:
        raise ValueError(f"beam_width must be an int >= 1, got {beam_width!r}")
    if isinstance(max_depth, bool) or not isinstance(max_depth, int) or max_depth < 1:
        raise ValueError(f"max_depth must be an int >= 1, got {max_depth!r}")
    start = _check_single(start, None, "start", origin=True)
    n = start.shape[0]
    goal = _check_single(goal, n, "goal", origin=False)
    check_policy_modules(policy, n)
    if bool(lattice.matches_goal(start, goal)):
        return []
    num_moves = lattice.num_actions(n) - 1  # the no-op never leads anywhere new
    beam = start[None]
    scores = torch.zeros(1)
    seen = configuration_hash(beam, labelled=False)
    parents: list[torch.Tensor] = []  # per level: the beam index each entry came from
    moves: list[torch.Tensor] = []  # per level: the action that led to it
    for _ in range(max_depth):
        mask = lattice.valid_action_mask(beam)
        log_probs = policy_log_probs(policy, beam, goal, mask)[:, :num_moves]
        parent, action = mask[:, :num_moves].nonzero(as_tuple=True)
        successors = lattice.apply_actions(beam[parent], action)
        candidate_scores = scores[parent] + log_probs[parent, action]
        reached = lattice.matches_goal(successors, goal.expand_as(successors))
        if reached.any():
            best = torch.where(reached, candidate_scores, -torch.inf).argmax()
            return _trace(parents, moves, int(parent[best])) + [int(action[best])]
        hashes = configuration_hash(successors, labelled=False)
        new = ~torch.isin(hashes, seen)
        index = new.nonzero().squeeze(-1)
        if index.numel() == 0:
            break
        keep = index[_best_per_state(hashes[index], candidate_scores[index])][:beam_width]
        seen = torch.cat([seen, hashes[keep]])
        parents.append(parent[keep])
        moves.append(action[keep])
        beam, scores = successors[keep], candidate_scores[keep]
    raise PathNotFoundError(
        f"policy search found no plan within {max_depth} moves (beam width {beam_width}); "
        "try a wider beam, a larger max_depth, or method='exact'"
    )


def _trace(parents: list[torch.Tensor], moves: list[torch.Tensor], index: int) -> list[int]:
    """The actions that lead from the start to entry ``index`` of the last level's beam."""
    plan = []
    for level in range(len(parents) - 1, -1, -1):
        plan.append(int(moves[level][index]))
        index = int(parents[level][index])
    return plan[::-1]


def _check_single(value, n: int | None, name: str, origin: bool) -> torch.Tensor:
    tensor = as_coordinates(value, name)
    if tensor.dim() != 2 or tensor.shape[-1] != 3:
        raise ValueError(f"{name} must be one configuration of shape (n, 3), got shape {tuple(tensor.shape)}")
    count = tensor.shape[0] if n is None else n
    cells = lattice.validate_configurations(tensor, count, name, require_module0_at_origin=origin).cpu()
    return cells if origin else lattice.origin_first(cells)
