"""One entry point for every planning method: exact search, policy-guided search, policy
rollout, and ``auto``, which chains them so that it never fails on a reachable goal."""

from __future__ import annotations

from msrs_torchrl.planning.exact import PathNotFoundError, shortest_path
from msrs_torchrl.planning.rollout import policy_rollout
from msrs_torchrl.planning.search import policy_search

__all__ = ["plan", "METHODS"]

#: ``exact``: the optimal plan (breadth-first search); ``search``: policy-guided beam search;
#: ``rollout``: one loop-free greedy episode of the policy; ``auto``: policy search with
#: widening beams, then the exact planner.
METHODS = ("exact", "search", "rollout", "auto")


def _auto(start, goal, policy, beam_widths=(512, 4096), max_depth: int = 64, exact: bool = True) -> list[int]:
    """Policy search at each of ``beam_widths`` in turn, then (``exact=True``) the exact
    planner: the learned planner's speed where it succeeds, the exact planner's guarantee
    where it does not (at 10 modules and more that last step may take minutes)."""
    if isinstance(beam_widths, int) or not beam_widths:
        raise ValueError(f"beam_widths must be a non-empty sequence of ints, got {beam_widths!r}")
    for width in beam_widths:
        try:
            return policy_search(policy, start, goal, beam_width=width, max_depth=max_depth)
        except PathNotFoundError:
            continue
    if exact:
        return shortest_path(start, goal)
    raise PathNotFoundError(
        f"policy search found no plan within {max_depth} moves at beam widths {list(beam_widths)}; "
        "allow exact=True (the exact planner as the last resort) or a wider beam"
    )


def plan(start, goal, method: str = "exact", policy=None, **options) -> list[int]:
    """A valid list of global actions from ``start (n, 3)`` (module 0 at the origin) to
    ``goal`` (n cells containing the origin), by ``method``:

    * ``"exact"``: :func:`shortest_path` (options: ``max_depth``);
    * ``"search"``: :func:`policy_search` with ``policy`` (options: ``beam_width=64``,
      ``max_depth=64``);
    * ``"rollout"``: :func:`policy_rollout` with ``policy`` (options: ``max_steps=64``,
      ``loop_free=True``);
    * ``"auto"``: policy search with ``policy`` at each of ``beam_widths=(512, 4096)`` (up to
      ``max_depth=64`` moves), then, unless ``exact=False``, :func:`shortest_path`.

    Raises ``ValueError`` for bad input and :class:`~msrs_torchrl.planning.PathNotFoundError`
    when the method finds no plan within its budget.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "exact":
        return shortest_path(start, goal, **options)
    if policy is None:
        raise ValueError(f"method={method!r} needs a policy (e.g. msrs_torchrl.load_policy('pretrained/modules6.pt'))")
    if method == "search":
        return policy_search(policy, start, goal, **options)
    if method == "auto":
        return _auto(start, goal, policy, **options)
    return policy_rollout(policy, start, goal, **{"max_steps": 64, **options})
