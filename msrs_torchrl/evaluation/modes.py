"""Evaluation modes: how a policy picks each step's action in :func:`run_episodes`, by name.

A mode is a class built once per batch of episodes, ``Mode(policy, starts, goals, max_steps,
beam_width, device)``, with ``exploration`` (the TorchRL exploration type its policy calls
run under), ``actions(td, t)`` (the actions of step ``t`` for the observation ``td``) and
``observe(td)`` (called with each step's result). A new mode is a class and one entry of
:data:`EVAL_MODES`; ``evaluate.py``'s ``modes=[...]`` and the schema take their names from it.
"""

from __future__ import annotations

import torch
from torchrl.envs.utils import ExplorationType

from msrs_torchrl import lattice
from msrs_torchrl.planning.rollout import drawn_ranking, loop_free_actions
from msrs_torchrl.planning.search import policy_log_probs, policy_search_batch
from msrs_torchrl.planning.states import configuration_hash

__all__ = ["EVAL_MODES", "MODES", "PolicyMode", "SampledMode", "GreedyMode", "LoopFreeMode", "GuardedMode", "OpeningMode",
           "LoopFreeSampledMode", "GuardedSampledMode", "OpeningSampledMode", "SearchMode"]


class PolicyMode:
    """The policy's own action, under :attr:`exploration`."""

    exploration = ExplorationType.DETERMINISTIC

    def __init__(self, policy, starts: torch.Tensor, goals: torch.Tensor, max_steps: int, beam_width: int, device: str):
        self.policy = policy
        self.device = device

    def actions(self, td, t: int) -> torch.Tensor:
        return self.policy(td.to(self.device)).to("cpu")["action"]

    def observe(self, td) -> None:
        pass


class SampledMode(PolicyMode):
    """Actions drawn from the policy (the paper's test)."""

    exploration = ExplorationType.RANDOM


class GreedyMode(PolicyMode):
    """The most probable valid action."""


class LoopFreeMode(PolicyMode):
    """The most probable valid action that leads to a configuration not yet visited in the
    episode: a greedy policy that loops never escapes, this one does."""

    guard = False  # GuardedMode: never wall in an empty goal cell where a candidate does not
    opening = False  # OpeningMode: and open a walled-in one where a candidate does
    sampled = False  # LoopFreeSampledMode: candidates ranked by a draw from the policy

    def __init__(self, policy, starts, goals, max_steps, beam_width, device):
        super().__init__(policy, starts, goals, max_steps, beam_width, device)
        self.visited = configuration_hash(starts)[:, None]

    def actions(self, td, t: int) -> torch.Tensor:
        log_probs = policy_log_probs(self.policy, td["positions"].to(self.device), td["desired_goal"].to(self.device),
                                     td["action_mask"].to(self.device)).cpu()
        if self.sampled:  # torch's global generator, seeded by run_episodes
            log_probs = drawn_ranking(log_probs)
        return loop_free_actions(log_probs, td["action_mask"], td["positions"], self.visited,
                                 goals=td["desired_goal"] if self.guard else None, opening=self.opening)

    def observe(self, td) -> None:
        self.visited = torch.cat([self.visited, configuration_hash(td["positions"])[:, None]], dim=1)


class GuardedMode(LoopFreeMode):
    """Loop-free, except that of the most probable valid actions it takes the first that leads
    somewhere new and walls in no more empty goal cells (every face neighbour occupied, so that
    none can be filled until a wall moves away) than there are now
    (:func:`~msrs_torchrl.planning.loop_free_actions` with ``goals``): one rule of the goal's
    geometry, no search."""

    guard = True


class OpeningMode(GuardedMode):
    """Guarded, except that where an empty goal cell is walled in now, it first takes the most
    probable fresh candidate that walls in fewer (``opening=True``): the guarded mode never
    walls a cell in, but leaves one walled in until the policy happens to move a wall away."""

    opening = True


class LoopFreeSampledMode(LoopFreeMode):
    """Loop-free, with the candidates ranked by a draw from the policy instead of by
    probability: an action drawn from the policy over the valid actions that lead somewhere new
    (the sampled mode without its returns; the loop-free mode without its fixed choice, so an
    endgame that loop-free greedy wanders through gets other tries)."""

    sampled = True


class GuardedSampledMode(GuardedMode):
    """Guarded, with the candidates ranked by a draw from the policy (as
    :class:`LoopFreeSampledMode`): the first drawn candidate that is fresh and walls in no more
    empty goal cells than there are now."""

    sampled = True


class OpeningSampledMode(OpeningMode):
    """Opening, with the candidates ranked by a draw from the policy (as
    :class:`LoopFreeSampledMode`)."""

    sampled = True


class SearchMode(PolicyMode):
    """The plan of :func:`~msrs_torchrl.planning.policy_search` (``beam_width``, at most
    ``max_steps`` moves; :func:`~msrs_torchrl.planning.policy_search_batch`, so many pairs
    share each network call), found once per pair and played move by move (the no-op after it, or
    for a pair it found none for)."""

    def __init__(self, policy, starts, goals, max_steps, beam_width, device):
        super().__init__(policy, starts, goals, max_steps, beam_width, device)
        self.plans = torch.full((starts.shape[0], max_steps), -1, dtype=torch.int64)
        # Many pairs per network call, about 4,096 beam entries in all (memory stays bounded).
        found = policy_search_batch(policy, starts, goals, beam_width=beam_width, max_depth=max_steps,
                                    chunk=max(1, 4096 // beam_width))
        for i, plan in enumerate(found):
            if plan:
                self.plans[i, : len(plan)] = torch.as_tensor(plan, dtype=torch.int64)
        self.noop = lattice.noop_action(starts.shape[-2])

    def actions(self, td, t: int) -> torch.Tensor:
        return torch.where(self.plans[:, t] >= 0, self.plans[:, t], self.noop)


#: Evaluation mode name -> class.
EVAL_MODES: dict[str, type[PolicyMode]] = {
    "sampled": SampledMode, "greedy": GreedyMode, "loop_free": LoopFreeMode, "guarded": GuardedMode,
    "opening": OpeningMode, "loop_free_sampled": LoopFreeSampledMode, "guarded_sampled": GuardedSampledMode,
    "opening_sampled": OpeningSampledMode, "search": SearchMode,
}
#: The names of :data:`EVAL_MODES` (config choices).
MODES = tuple(EVAL_MODES)
