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

__all__ = ["policy_search", "policy_search_batch", "policy_log_probs"]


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
    plan = _search_chunk(policy, start[None], goal[None], beam_width, max_depth)[0]
    if plan is not None:
        return plan
    raise PathNotFoundError(
        f"policy search found no plan within {max_depth} moves (beam width {beam_width}); "
        "try a wider beam, a larger max_depth, or method='exact'"
    )


def _best_per_owned_state(owner: torch.Tensor, hashes: torch.Tensor, scores: torch.Tensor, width: int) -> torch.Tensor:
    """Per owner (a pair of the search), the best-scoring entry of each distinct hash, and of
    those the ``width`` best: indices ordered by owner, then best first (ties: by hash, then
    by position), so that one owner's entries come out the same whatever the other owners."""
    by_score = torch.argsort(scores, descending=True, stable=True)
    by_hash = by_score[torch.argsort(hashes[by_score], stable=True)]
    by_owner = by_hash[torch.argsort(owner[by_hash], stable=True)]
    g_owner, g_hash = owner[by_owner], hashes[by_owner]
    first = torch.ones_like(g_owner, dtype=torch.bool)
    first[1:] = (g_owner[1:] != g_owner[:-1]) | (g_hash[1:] != g_hash[:-1])
    keep = by_owner[first]  # by owner, then by hash
    keep = keep[torch.argsort(scores[keep], descending=True, stable=True)]
    keep = keep[torch.argsort(owner[keep], stable=True)]  # by owner, then best first
    o = owner[keep]
    starts = torch.ones_like(o, dtype=torch.bool)
    starts[1:] = o[1:] != o[:-1]
    position = torch.arange(len(o))
    group_start = torch.cummax(torch.where(starts, position, 0), 0).values
    return keep[(position - group_start) < width]


def _search_chunk(policy, starts: torch.Tensor, goals: torch.Tensor, beam_width: int, max_depth: int) -> list:
    """The beam search of :func:`policy_search` on a chunk of pairs (already checked) at once:
    a plan per pair, or None."""
    count, n = starts.shape[0], starts.shape[1]
    results: list = [None] * count
    at_goal = lattice.matches_goal(starts, goals)
    for i in at_goal.nonzero().squeeze(-1).tolist():
        results[i] = []
    num_moves = lattice.num_actions(n) - 1  # the no-op never leads anywhere new
    active = (~at_goal).nonzero().squeeze(-1)
    beam, owner = starts[active], active
    scores = torch.zeros(len(active))
    mix = 0x9E3779B97F4A7C15 - (1 << 64)  # odd: pair index and state hash into one key
    seen = configuration_hash(beam, labelled=False) + owner * mix
    parents: list[torch.Tensor] = []  # per level: the beam index each entry came from
    moves: list[torch.Tensor] = []  # per level: the action that led to it
    for _ in range(max_depth):
        if beam.shape[0] == 0:
            break
        mask = lattice.valid_action_mask(beam)
        log_probs = policy_log_probs(policy, beam, goals[owner], mask)[:, :num_moves]
        parent, action = mask[:, :num_moves].nonzero(as_tuple=True)
        successors = lattice.apply_actions(beam[parent], action)
        candidate_scores = scores[parent] + log_probs[parent, action]
        candidate_owner = owner[parent]
        reached = lattice.matches_goal(successors, goals[candidate_owner])
        if reached.any():
            # Per pair, the best-scoring successor at its goal (the first of equals, as argmax).
            best_score = torch.full((count,), -torch.inf).scatter_reduce(
                0, candidate_owner[reached], candidate_scores[reached], "amax")
            is_best = reached & (candidate_scores == best_score[candidate_owner])
            index = torch.arange(len(parent))
            first = torch.full((count,), len(parent)).scatter_reduce(0, candidate_owner[is_best], index[is_best], "amin")
            solved = (first < len(parent)).nonzero().squeeze(-1)
            for pair in solved.tolist():
                c = int(first[pair])
                results[pair] = _trace(parents, moves, int(parent[c])) + [int(action[c])]
            alive = ~torch.isin(candidate_owner, solved)
        else:
            alive = torch.ones_like(candidate_owner, dtype=torch.bool)
        hashes = configuration_hash(successors, labelled=False)
        keys = hashes + candidate_owner * mix
        new = (alive & ~torch.isin(keys, seen)).nonzero().squeeze(-1)
        if new.numel() == 0:
            break
        # Ties broken by the state's own hash, not by its key: the owner's term, wrapping around,
        # would order one pair's ties differently with other pairs beside it than alone.
        keep = new[_best_per_owned_state(candidate_owner[new], hashes[new], candidate_scores[new], beam_width)]
        seen = torch.cat([seen, keys[keep]])
        parents.append(parent[keep])
        moves.append(action[keep])
        beam, scores, owner = successors[keep], candidate_scores[keep], candidate_owner[keep]
    return results


def policy_search_batch(policy, starts, goals, beam_width: int = 64, max_depth: int = 64,
                        chunk: int = 32) -> list[list[int] | None]:
    """:func:`policy_search` for many pairs at once: ``starts (P, n, 3)`` (module 0 at the
    origin) and ``goals (P, n, 3)``; ``chunk`` pairs share each network call. Returns one plan
    per pair, or None where :func:`policy_search` would raise ``PathNotFoundError``. With the
    same log-probabilities it returns the same plans, ties included; a network's batched
    outputs can differ from its one-pair outputs in the last bits, and so, rarely, a plan."""
    for value, name in ((beam_width, "beam_width"), (max_depth, "max_depth"), (chunk, "chunk")):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    starts, goals = as_coordinates(starts, "starts"), as_coordinates(goals, "goals")
    if starts.dim() != 3 or goals.shape != starts.shape:
        raise ValueError(f"starts and goals must both be (P, n, 3), got {tuple(starts.shape)} and {tuple(goals.shape)}")
    n = starts.shape[1]
    starts = lattice.validate_configurations(starts, n, "starts", require_module0_at_origin=True).cpu()
    goals = lattice.validate_configurations(goals, n, "goals", require_module0_at_origin=False).cpu()
    goals = lattice.origin_first(goals)
    check_policy_modules(policy, n)
    plans: list = []
    for begin in range(0, starts.shape[0], chunk):
        plans += _search_chunk(policy, starts[begin:begin + chunk], goals[begin:begin + chunk], beam_width, max_depth)
    return plans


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
