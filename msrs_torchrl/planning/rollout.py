"""Running a policy as a planner: greedy, or loop-free greedy (never back to a configuration
already visited in the episode: the best valid action that leads somewhere new)."""

from __future__ import annotations

import torch

from msrs_torchrl import lattice
from msrs_torchrl.planning.exact import PathNotFoundError
from msrs_torchrl.planning.inputs import check_policy_modules
from msrs_torchrl.planning.search import _check_single, policy_log_probs
from msrs_torchrl.planning.states import configuration_hash

__all__ = ["drawn_ranking", "loop_free_actions", "policy_rollout"]


#: Successors built first per row: the most probable valid actions (at 50 modules, 8 of 2,401).
LOOP_FREE_CANDIDATES = 8


def drawn_ranking(log_probs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """``log_probs`` plus Gumbel noise (Gumbel-top-k): ranked by these scores, the actions come
    in the order of draws without replacement from the policy, so the first of any subset (say,
    :func:`loop_free_actions`' fresh candidates) is a draw from the policy over that subset."""
    device = log_probs.device if generator is None else generator.device  # a CPU generator for a GPU policy
    uniform = torch.rand(log_probs.shape, generator=generator, device=device).to(log_probs.device)
    return log_probs - torch.log(-torch.log(uniform.clamp_(1e-12, 1 - 1e-12)))


def loop_free_actions(
    log_probs: torch.Tensor, mask: torch.Tensor, positions: torch.Tensor, visited: torch.Tensor,
    candidates: int = LOOP_FREE_CANDIDATES, goals: torch.Tensor | None = None, opening: bool = False,
) -> torch.Tensor:
    """Per row, the most probable valid action whose successor is not in ``visited`` (of equally
    probable ones, the lowest action index, as ``argmax``).

    ``log_probs``, ``mask``: ``(B, A)``; ``positions``: ``(B, n, 3)``; ``visited``: ``(B, T)``
    labelled hashes (:func:`configuration_hash`) of the configurations visited so far, the
    current one included (pad with any visited hash). Where every valid action leads back, the
    most probable valid action is taken (so a row is never stuck on an invalid one).

    Only the ``candidates`` most probable valid actions' successors are built and looked up;
    rows where all of those lead back get every action's (the same answer, at a fraction of
    the cost: the full check builds ``A`` successors and ``A T`` comparisons a row).

    With ``goals (B, n, 3)`` (guarded): the first of those candidates that is fresh and walls
    in no more empty goal cells than there are now (:func:`~msrs_torchrl.lattice.walled_in_cells`:
    a cell no module can enter until a wall moves away again) is taken before the rule above;
    rows with no such candidate fall back to it. With ``opening`` as well: where a goal cell is
    walled in now, the first fresh candidate that walls in fewer is taken before that (a wall
    moved away, so that the cell can be filled).
    """
    if opening and goals is None:
        raise ValueError("opening=True needs goals (it opens walled-in goal cells)")
    actions = mask.shape[-1]
    scores = log_probs.masked_fill(~mask, -torch.inf)
    k = min(candidates, actions)
    # stable: among equal scores the lower index first, so the first fresh one is argmax's pick
    order = torch.sort(scores, dim=-1, descending=True, stable=True).indices[:, :k]  # (B, k)
    valid = mask.gather(1, order)
    successors = _successors(positions, order)
    fresh = valid & ~_revisits(successors, visited)
    found = fresh.any(-1)
    chosen = order.gather(1, fresh.long().argmax(-1, keepdim=True)).squeeze(-1)  # the first fresh
    # Rows with no fresh candidate: beyond them, if valid actions are left, or the best valid.
    rest = (~found & (mask.sum(-1) > k)).nonzero().squeeze(-1)
    chosen = torch.where(found, chosen, scores.argmax(-1))
    if rest.numel():
        every = torch.arange(actions, device=mask.device).expand(rest.numel(), actions)
        fresh_all = mask[rest] & ~_revisits(_successors(positions[rest], every), visited[rest])
        allowed = torch.where(fresh_all.any(-1, keepdim=True), fresh_all, mask[rest])
        chosen[rest] = scores[rest].masked_fill(~allowed, -torch.inf).argmax(-1)
    if goals is not None:
        now = lattice.walled_in_cells(positions, goals)
        after = lattice.walled_in_cells(successors, goals[:, None].expand_as(successors))
        safe = fresh & (after <= now[:, None])
        chosen = torch.where(safe.any(-1), _first(order, safe), chosen)
        if opening:
            opens = fresh & (after < now[:, None])
            chosen = torch.where(opens.any(-1), _first(order, opens), chosen)
    return chosen


def _first(order: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """``(B,)``: per row, the first action of ``order`` that ``allowed`` marks."""
    return order.gather(1, allowed.long().argmax(-1, keepdim=True)).squeeze(-1)


def _successors(positions: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``(B, k, n, 3)``: row b's configuration after action ``actions[b, j]``."""
    count, k = actions.shape
    return lattice.apply_actions(positions[:, None].expand(count, k, *positions.shape[-2:]), actions)


def _revisits(successors: torch.Tensor, visited: torch.Tensor) -> torch.Tensor:
    """``(B, k)``: whether successor ``successors[b, j]`` is a configuration in ``visited[b]``."""
    hashes = configuration_hash(successors)  # (B, k)
    return (hashes[:, :, None] == visited[:, None, :]).any(-1)


@torch.no_grad()
def policy_rollout(policy, start, goal, max_steps: int, loop_free: bool = True, guarded: bool = False,
                   opening: bool = False, sampled: bool = False, seed: int = 0, tries: int = 1) -> list[int]:
    """The actions of one greedy (``loop_free``: loop-free greedy; ``guarded``: loop-free greedy
    that walls in no empty goal cell where a candidate does not; ``opening``: guarded, and
    first moving a wall away from a walled-in goal cell where a candidate does;
    :func:`loop_free_actions`) episode of ``policy`` from ``start (n, 3)`` to ``goal``;
    ``sampled``: the loop-free candidates ranked by a draw from the policy
    (:func:`drawn_ranking`, seeded by ``seed``) instead of by probability, and ``tries`` such
    episodes played at once (one batch), of which the first to reach the goal is returned (the
    shortest: they move in step). Raises :class:`~msrs_torchrl.planning.PathNotFoundError` if
    none reaches the goal within ``max_steps`` moves."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
    guarded = guarded or opening
    if (guarded or sampled) and not loop_free:
        raise ValueError("guarded=True, opening=True and sampled=True need loop_free=True (they pick among loop-free candidates)")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int, got {seed!r}")
    if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
        raise ValueError(f"tries must be an int >= 1, got {tries!r}")
    if tries > 1 and not sampled:
        raise ValueError(f"tries={tries} needs sampled=True (episodes that rank by probability are all the same)")
    generator = torch.Generator().manual_seed(seed) if sampled else None
    current = _check_single(start, None, "start", origin=True)[None]
    goal = _check_single(goal, current.shape[1], "goal", origin=False)
    check_policy_modules(policy, current.shape[1])
    current = current.expand(tries, -1, -1).contiguous()  # (tries, n, 3): the episodes, in one batch
    goals = goal[None].expand_as(current)
    visited = configuration_hash(current)[:, None]
    steps: list[torch.Tensor] = []  # each step's (tries,) actions
    for _ in range(max_steps + 1):
        reached = lattice.matches_goal(current, goals)
        if bool(reached.any()):
            first = int(reached.long().argmax())
            return [int(actions[first]) for actions in steps]
        if len(steps) == max_steps:
            break
        mask = lattice.valid_action_mask(current)
        log_probs = policy_log_probs(policy, current, goal, mask)
        if sampled:
            log_probs = drawn_ranking(log_probs, generator)
        if loop_free:
            action = loop_free_actions(log_probs, mask, current, visited, goals=goals if guarded else None,
                                       opening=opening)
        else:
            action = log_probs.masked_fill(~mask, -torch.inf).argmax(-1)
        current = lattice.apply_actions(current, action)
        visited = torch.cat([visited, configuration_hash(current)[:, None]], dim=1)
        steps.append(action)
    kind = ("loop-free sampled" if sampled else "loop-free greedy") if loop_free else "greedy"
    if guarded:
        kind += " (opening)" if opening else " (guarded)"
    retry = "another seed, more tries or method='search'" if sampled else "method='search'"
    episodes = f"none of the {tries} {kind} episodes reached" if tries > 1 else f"the {kind} policy did not reach"
    raise PathNotFoundError(f"{episodes} the goal within {max_steps} moves; try {retry}")
