"""One entry point for every planning method: exact search, policy-guided search, policy rollout."""

from __future__ import annotations

from msrs_torchrl.planning.exact import shortest_path
from msrs_torchrl.planning.rollout import policy_rollout
from msrs_torchrl.planning.search import policy_search

__all__ = ["plan", "METHODS"]

#: ``exact``: the optimal plan (breadth-first search); ``search``: policy-guided beam search;
#: ``rollout``: one loop-free greedy episode of the policy.
METHODS = ("exact", "search", "rollout")


def plan(start, goal, method: str = "exact", policy=None, **options) -> list[int]:
    """A valid list of global actions from ``start (n, 3)`` (module 0 at the origin) to
    ``goal`` (n cells containing the origin), by ``method``:

    * ``"exact"``: :func:`shortest_path` (options: ``max_depth``);
    * ``"search"``: :func:`policy_search` with ``policy`` (options: ``beam_width=64``,
      ``max_depth=64``);
    * ``"rollout"``: :func:`policy_rollout` with ``policy`` (options: ``max_steps=64``,
      ``loop_free=True``).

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
    return policy_rollout(policy, start, goal, **{"max_steps": 64, **options})
