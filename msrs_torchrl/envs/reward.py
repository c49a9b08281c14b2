"""The spec's shaped, goal-conditioned reward, for the environment step and for HER."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase

from msrs_torchrl import lattice

__all__ = ["goal_reward", "shaped_reward", "GoalReward"]


def goal_reward(
    achieved_goal: torch.Tensor,
    next_achieved_goal: torch.Tensor,
    desired_goal: torch.Tensor,
    distance_scale: float = 40.0,
    success_reward: float = 10.0,
    noop_reward: float = -1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The spec's reward for transitions ``s -> s'`` under goal ``g``, vectorised.

    Inputs are int64 configurations ``(*batch, n, 3)`` in module 0's frame: ``s``
    (``achieved_goal``), ``s'`` (``("next", "achieved_goal")``) and ``g``
    (``desired_goal``). Returns ``reward (*batch, 1)`` float32 and ``terminated
    (*batch, 1)`` bool (``s'`` matches ``g``):

    * ``success_reward`` when ``s'`` matches ``g``;
    * ``noop_reward`` when the configuration did not change (the no-op, or an invalid
      action that was ignored) before success;
    * otherwise ``(D(s, g) - D(s', g)) / distance_scale``, ``D`` the Hungarian distance.
    """
    success = lattice.matches_goal(next_achieved_goal, desired_goal)
    unchanged = (achieved_goal == next_achieved_goal).flatten(-2).all(-1)
    progress = lattice.assignment_distance(achieved_goal, desired_goal) - lattice.assignment_distance(
        next_achieved_goal, desired_goal
    )
    reward = shaped_reward(success, unchanged, progress, distance_scale, success_reward, noop_reward)
    return reward.unsqueeze(-1), success.unsqueeze(-1)


def shaped_reward(
    success: torch.Tensor,
    unchanged: torch.Tensor,
    progress: torch.Tensor,
    distance_scale: float,
    success_reward: float,
    noop_reward: float,
) -> torch.Tensor:
    """The spec's reward from its three ingredients, float32 ``(*batch,)``: ``success_reward``
    on success, else ``noop_reward`` if nothing moved, else ``progress / distance_scale``
    with ``progress = D(s, g) - D(s', g)``. Shared by the env step and :func:`goal_reward`."""
    reward = torch.where(
        success,
        torch.as_tensor(success_reward, dtype=progress.dtype, device=progress.device),
        torch.where(
            unchanged,
            torch.as_tensor(noop_reward, dtype=progress.dtype, device=progress.device),
            progress / distance_scale,
        ),
    )
    return reward.to(torch.float32)


@dataclass(frozen=True)
class GoalReward:
    """The reward, as one object: its constants, the shaped reward of the environment step
    (:meth:`shaped`) and the picklable ``reward_fn(td) -> (reward, terminated)`` of
    replay-buffer transforms such as HER (``__call__``).

    ``MSRSEnv(reward=...)``, its Gymnasium views and ``train.py``'s ``reward=`` config group
    (``conf/reward/``) all take it, so a new term of the reward is a field here, its use in
    :meth:`shaped`, and its value in the config group.
    """

    distance_scale: float = 40.0
    success_reward: float = 10.0
    noop_reward: float = -1.0

    def __post_init__(self):
        if not self.distance_scale > 0:
            raise ValueError(f"distance_scale must be > 0, got {self.distance_scale!r}")

    @classmethod
    def from_config(cls, reward) -> GoalReward:
        """From a mapping with the fields' names (the ``reward`` config node)."""
        return cls(**{f.name: float(reward[f.name]) for f in fields(cls)})

    def shaped(self, success: torch.Tensor, unchanged: torch.Tensor, progress: torch.Tensor) -> torch.Tensor:
        """:func:`shaped_reward` with these constants."""
        return shaped_reward(success, unchanged, progress, self.distance_scale, self.success_reward, self.noop_reward)

    def compute(self, achieved_goal, next_achieved_goal, desired_goal) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`goal_reward` with these constants: ``(reward, terminated)``."""
        return goal_reward(achieved_goal, next_achieved_goal, desired_goal, self.distance_scale,
                           self.success_reward, self.noop_reward)

    def __call__(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        return self.compute(tensordict.get("achieved_goal"), tensordict.get(("next", "achieved_goal")),
                            tensordict.get("desired_goal"))
