"""Planning on the lattice.

* :func:`plan` -- one entry point: ``method="auto"`` (the default: policy search, then the
  exact planner: never fails on a reachable goal), ``"exact"``, ``"search"`` or ``"rollout"``;
  without a policy it uses the shipped model :mod:`msrs_torchrl.pretrained` names for n;
  :func:`plan_with_details` also says what produced the plan;
* :mod:`.exact` -- :func:`shortest_path`, the exact planner (bidirectional BFS over cell sets),
  the baseline for trained policies and the source of demonstrations;
* :mod:`.search` -- :func:`policy_search`, beam search guided by a trained policy (and
  :func:`policy_search_batch`, many pairs at once);
* :mod:`.rollout` -- :func:`policy_rollout` and :func:`loop_free_actions`, a policy run greedily
  without revisiting configurations;
* :mod:`.shortcut` -- :func:`shortcut_plan`, a plan shortened through its own configurations
  (the detours of a wandering rollout cut out);
* :mod:`.states` -- :func:`configuration_hash`, batched identities of configurations;
* :mod:`.bounds` -- :func:`moves_lower_bound`, a lower bound on plan lengths where exact search
  cannot finish;
* :mod:`.inputs` -- the checks every method shares (coordinates, the policy's module count);
* :mod:`.command` -- what ``plan.py`` does: read a start and a goal, plan, write the plan.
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
from msrs_torchrl.planning.planner import METHODS, PlanResult, plan, plan_with_details
from msrs_torchrl.planning.rollout import drawn_ranking, loop_free_actions, policy_rollout
from msrs_torchrl.planning.search import policy_search, policy_search_batch
from msrs_torchrl.planning.shortcut import shortcut_plan
from msrs_torchrl.planning.states import configuration_hash

__all__ = [
    "plan",
    "plan_with_details",
    "PlanResult",
    "METHODS",
    "PathNotFoundError",
    "BFSResult",
    "shortest_path",
    "shortest_path_length",
    "shortest_path_lengths",
    "bfs_distances_from",
    "policy_search",
    "policy_search_batch",
    "policy_rollout",
    "drawn_ranking",
    "loop_free_actions",
    "shortcut_plan",
    "configuration_hash",
    "moves_lower_bound",
]
