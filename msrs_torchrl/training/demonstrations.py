"""Demonstrations from a planner (the paper's proposed future work).

:class:`PlannerPolicy` is a TensorDict policy that plays a planner's plans
(:func:`msrs_torchrl.planning.shortest_path`'s by default, or :func:`search_planner`'s:
policy-guided beam search, for module counts exact search cannot reach) in any batched :class:`msrs_torchrl.MSRSEnv`, so TorchRL's ``Collector`` records
planner episodes in exactly the layout of the agent's own data (observations, masks,
rewards, done flags, trajectory ids). :func:`collect_demonstrations` does that for one
batch; :func:`behaviour_cloning_loss` is the cross-entropy of an actor on those actions.

Shortest plans have optimal sub-structure: every segment of a demonstrated episode is a
shortest path between its end points, so the hindsight goals HER draws from inside a
demonstrated episode come with (near-)optimal actions too.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType

from msrs_torchrl import lattice
from msrs_torchrl.planning import policy_search_batch, shortest_path

__all__ = ["PlannerPolicy", "collect_demonstrations", "behaviour_cloning_loss", "search_planner"]


def search_planner(policy, beam_width: int = 64, max_depth: int = 64):
    """A planner ``(starts, goals) -> plans`` for :class:`PlannerPolicy`:
    :func:`policy_search_batch` with ``policy`` at ``beam_width``, once more at 4x the width
    for the pairs that found nothing, and an empty plan (the no-op until the episode ends)
    where neither did. Searched plans are not shortest, but at 10 modules they are within
    1.02-1.15x of the optimum (docs/scaling.md)."""

    def plan(starts: torch.Tensor, goals: torch.Tensor) -> list[list[int]]:
        plans = policy_search_batch(policy, starts, goals, beam_width=beam_width, max_depth=max_depth)
        missing = [i for i, found in enumerate(plans) if found is None]
        if missing:
            wider = policy_search_batch(policy, starts[missing], goals[missing], beam_width=4 * beam_width,
                                        max_depth=max_depth)
            for i, found in zip(missing, wider, strict=True):
                plans[i] = found
        return [found if found is not None else [] for found in plans]

    return plan


def _shortest_plans(max_depth: int | None):
    def plan(starts: torch.Tensor, goals: torch.Tensor) -> list[list[int]]:
        return [shortest_path(start, goal, max_depth=max_depth) for start, goal in zip(starts, goals, strict=True)]

    return plan


class PlannerPolicy(TensorDictModuleBase):
    """Writes ``action``: the next move of a plan from ``positions`` to ``desired_goal``.

    ``planner(starts (k, n, 3), goals (k, n, 3))`` returns ``k`` action lists (an empty one:
    no plan, the no-op until the episode ends); by default shortest plans
    (:func:`~msrs_torchrl.planning.shortest_path`, ``max_depth``), or
    :func:`search_planner`'s. A plan is computed once per episode and then followed; the policy replans for an
    environment whenever its observation leaves the plan (a reset, a new goal, or a move
    that was not the planned one), all environments that need one in one planner call.
    Everything but the replanning is vectorised over the batch. At the goal (nothing left to
    plan) it plays the no-op.
    """

    def __init__(self, num_modules: int, max_depth: int | None = None, planner=None):
        super().__init__()
        self.num_modules = num_modules
        self.max_depth = max_depth
        # planner(starts (k, n, 3), goals (k, n, 3)) -> k lists of actions; default: shortest plans
        self.planner = planner if planner is not None else _shortest_plans(max_depth)
        self.in_keys = ["positions", "desired_goal"]
        self.out_keys = ["action"]
        self.plans_made = 0
        self.progress = None  # a tqdm bar advanced once per step, or None
        self._expected = None  # per environment: the state the plan expects next

    def _init_state(self, count: int) -> None:
        n = self.num_modules
        self._expected = torch.full((count, n, 3), 10**6, dtype=torch.int64)  # matches nothing
        self._goal = torch.zeros(count, n, 3, dtype=torch.int64)
        self._table = torch.zeros(count, 1, dtype=torch.int64)
        self._length = torch.zeros(count, dtype=torch.int64)
        self._next = torch.zeros(count, dtype=torch.int64)
        self._gave_up = torch.zeros(count, dtype=torch.bool)  # no plan found: no-ops until the episode ends

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.num_modules
        positions = tensordict.get("positions")
        batch_shape = positions.shape[:-2]
        positions = positions.reshape(-1, n, 3).cpu().long()
        goals = tensordict.get("desired_goal").reshape(-1, n, 3).cpu().long()
        count = positions.shape[0]
        if self._expected is None or self._expected.shape[0] != count:
            self._init_state(count)
        on_plan = (
            (positions == self._expected).flatten(1).all(1)
            & (goals == self._goal).flatten(1).all(1)
            & ((self._next < self._length) | self._gave_up)
        )
        need = (~on_plan).nonzero().squeeze(-1).tolist()  # only environments that need a plan
        plans = self.planner(positions[need], goals[need]) if need else []
        for b, plan in zip(need, plans, strict=True):
            self.plans_made += 1
            if len(plan) > self._table.shape[1]:
                pad = torch.zeros(count, len(plan) - self._table.shape[1], dtype=torch.int64)
                self._table = torch.cat([self._table, pad], 1)
            self._table[b, : len(plan)] = torch.as_tensor(plan, dtype=torch.int64)
            self._length[b] = len(plan)
            self._next[b] = 0
            # A planner that found nothing is not asked again every step of the same episode.
            self._gave_up[b] = not plan and not bool(lattice.matches_goal(positions[b], goals[b]))
            self._goal[b] = goals[b]
        has_move = self._next < self._length
        step = self._table.gather(1, self._next.clamp(max=self._table.shape[1] - 1)[:, None]).squeeze(1)
        action = torch.where(has_move, step, torch.full_like(step, lattice.noop_action(n)))
        self._next = self._next + has_move.long()
        self._expected = lattice.apply_actions(positions, action)
        device = tensordict.get("positions").device
        tensordict.set("action", action.reshape(batch_shape).to(device))
        if self.progress is not None:
            self.progress.set_postfix(plans=self.plans_made, refresh=False)
            if self.progress.n < self.progress.total:  # the collector calls once more than it steps
                self.progress.update(1)
        return tensordict


def collect_demonstrations(env, frames_per_env: int, max_depth: int | None = None, planner=None,
                           progress: bool = False) -> TensorDictBase:
    """One ``[num_envs, frames_per_env]`` batch of planner play in ``env`` (TorchRL's
    ``Collector``, fresh episodes at the start, the same keys as the agent's batches);
    ``planner`` as for :class:`PlannerPolicy` (default: shortest plans); ``progress``: a bar
    over the steps, with the number of plans made."""
    if frames_per_env < 1:
        raise ValueError(f"frames_per_env must be >= 1, got {frames_per_env}")
    num_envs = env.batch_size.numel()
    policy = PlannerPolicy(env.num_modules, max_depth, planner)  # a TransformedEnv forwards num_modules
    if progress:
        from tqdm.auto import tqdm

        policy.progress = tqdm(total=frames_per_env, desc="planning demonstrations", unit="step")
    frames = num_envs * frames_per_env
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames,
        total_frames=frames,
        exploration_type=ExplorationType.DETERMINISTIC,
        reset_at_each_iter=True,
        env_device="cpu",
        storing_device="cpu",
        auto_register_policy_transforms=False,
    )
    try:
        data = next(iter(collector))
    finally:
        collector.shutdown()
        if policy.progress is not None:
            policy.progress.close()
    return data


def behaviour_cloning_loss(actor, tensordict: TensorDictBase) -> torch.Tensor:
    """Mean negative log-likelihood of ``tensordict["action"]`` under ``actor``'s distribution."""
    dist = actor.get_dist(tensordict)
    return -dist.log_prob(tensordict.get("action")).mean()
