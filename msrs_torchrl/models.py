"""Goal-conditioned networks: a masked categorical actor and twin Q networks for discrete SAC."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor

__all__ = ["GoalConditionedMLP", "goal_features", "make_actor", "make_qvalue", "NEG_INF"]

#: Logit given to masked actions. With the default ``-inf``, ``DiscreteSACLoss`` in
#: torchrl 0.14 returns NaN actor and alpha losses (0 * -inf); -1e9 keeps every loss finite
#: and still gives masked actions probability 0.
NEG_INF = -1e9


def goal_features(positions: torch.Tensor, desired_goal: torch.Tensor, inputs: str = "absolute") -> torch.Tensor:
    """Flat float features of the configuration and the goal, scaled to about [-1, 1].

    ``absolute``: the module cells and the goal cells (the paper's observation).
    ``relative``: also, for every module, the offset to its nearest goal cell and whether it
    sits on a goal cell, and for every goal cell whether it is occupied; these make "which
    module is out of place" directly visible to the network.
    """
    n = positions.shape[-2]
    scale = 1.0 / max(n - 1, 1)
    p = positions.to(torch.float32)
    g = desired_goal.to(torch.float32)
    parts = [p.flatten(-2) * scale, g.flatten(-2) * scale]
    if inputs == "relative":
        offsets = g[..., None, :, :] - p[..., :, None, :]  # (..., module, goal cell, 3)
        distance = offsets.abs().sum(-1)
        nearest = distance.argmin(-1, keepdim=True)
        nearest_offset = offsets.gather(-2, nearest[..., None].expand(*nearest.shape, 3)).squeeze(-2)
        parts += [
            nearest_offset.flatten(-2) * scale,
            (distance.amin(-1) == 0).to(torch.float32),
            (distance.amin(-2) == 0).to(torch.float32),
        ]
    return torch.cat(parts, dim=-1)


def feature_size(num_modules: int, inputs: str = "absolute") -> int:
    return 6 * num_modules + (5 * num_modules if inputs == "relative" else 0)


class GoalConditionedMLP(nn.Module):
    """MLP from ``(positions, desired_goal)`` to one value per action (logits or Q-values)."""

    def __init__(
        self,
        num_modules: int,
        num_actions: int,
        hidden_sizes=(256, 256, 256),
        layer_norm: bool = True,
        inputs: str = "absolute",
    ):
        super().__init__()
        self.inputs = inputs
        layers: list[nn.Module] = []
        width = feature_size(num_modules, inputs)
        for hidden in hidden_sizes:
            layers.append(nn.Linear(width, hidden))
            if layer_norm:
                layers.append(nn.LayerNorm(hidden))
            layers.append(nn.ReLU())
            width = hidden
        layers.append(nn.Linear(width, num_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, positions: torch.Tensor, desired_goal: torch.Tensor) -> torch.Tensor:
        return self.net(goal_features(positions, desired_goal, self.inputs))


def make_actor(
    num_modules: int,
    num_actions: int,
    action_spec=None,
    hidden_sizes=(256, 256, 256),
    layer_norm: bool = True,
    inputs: str = "absolute",
    masked: bool = True,
    module: nn.Module | None = None,
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` reading ``positions``, ``desired_goal`` (and ``action_mask``
    when ``masked``) and writing ``action``; pass ``module`` to share another actor's network."""
    if module is None:
        module = GoalConditionedMLP(num_modules, num_actions, hidden_sizes, layer_norm, inputs)
    logits = TensorDictModule(module, in_keys=["positions", "desired_goal"], out_keys=["logits"])
    if masked:
        return ProbabilisticActor(
            logits,
            in_keys={"logits": "logits", "mask": "action_mask"},
            distribution_class=MaskedCategorical,
            distribution_kwargs={"neg_inf": NEG_INF},
            spec=action_spec,
            return_log_prob=False,
        )
    return ProbabilisticActor(
        logits,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        spec=action_spec,
        return_log_prob=False,
    )


def make_qvalue(
    num_modules: int,
    num_actions: int,
    hidden_sizes=(256, 256, 256),
    layer_norm: bool = True,
    inputs: str = "absolute",
) -> TensorDictModule:
    """A Q network writing ``action_value`` (one value per action) for ``DiscreteSACLoss``."""
    return TensorDictModule(
        GoalConditionedMLP(num_modules, num_actions, hidden_sizes, layer_norm, inputs),
        in_keys=["positions", "desired_goal"],
        out_keys=["action_value"],
    )
