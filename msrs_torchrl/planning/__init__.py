"""Planning on the lattice.

* :func:`plan` -- one entry point: ``method="exact"``, ``"search"``, ``"rollout"`` or
  ``"auto"`` (policy search, then the exact planner: never fails on a reachable goal);
* :mod:`.exact` -- :func:`shortest_path`, the exact planner (bidirectional BFS over cell sets),
  the baseline for trained policies and the source of demonstrations;
* :mod:`.search` -- :func:`policy_search`, beam search guided by a trained policy;
* :mod:`.rollout` -- :func:`policy_rollout` and :func:`loop_free_actions`, a policy run greedily
  without revisiting configurations;
* :mod:`.states` -- :func:`configuration_hash`, batched identities of configurations;
* :mod:`.bounds` -- :func:`moves_lower_bound`, a lower bound on plan lengths where exact search
  cannot finish.
"""

from msrs_torchrl.planning.bounds import moves_lower_bound
from msrs_torchrl.planning.exact import (
    BFSResult,
    PathNotFoundError,
    bfs_distances_from,
    shortest_path,
    shortest_path_length,
    shortest_path_lengths,
)
from msrs_torchrl.planning.planner import METHODS, plan
from msrs_torchrl.planning.rollout import loop_free_actions, policy_rollout
from msrs_torchrl.planning.search import policy_search
from msrs_torchrl.planning.states import configuration_hash

__all__ = [
    "plan",
    "METHODS",
    "PathNotFoundError",
    "BFSResult",
    "shortest_path",
    "shortest_path_length",
    "shortest_path_lengths",
    "bfs_distances_from",
    "policy_search",
    "policy_rollout",
    "loop_free_actions",
    "configuration_hash",
    "moves_lower_bound",
]
