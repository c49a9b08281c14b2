"""The paper's goal-conditioned MLP: flat features of the configuration and goal to one value per action."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["GoalConditionedMLP", "goal_features", "feature_size"]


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

    #: Its input and output sizes depend on n: a checkpoint serves the module count it was trained at.
    serves_any_module_count = False

    @classmethod
    def from_config(cls, num_modules: int, num_actions: int, network) -> GoalConditionedMLP:
        """The network a ``network`` config mapping describes (``hidden_sizes``, ``layer_norm``, ``inputs``)."""
        return cls(num_modules, num_actions, tuple(int(h) for h in network["hidden_sizes"]),
                   bool(network["layer_norm"]), str(network["inputs"]))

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

    @torch.no_grad()
    def scale_output_(self, factor: float) -> GoalConditionedMLP:
        """Multiply every output by ``factor`` (the last layer's weights and bias), in place."""
        self.net[-1].weight.mul_(factor)
        self.net[-1].bias.mul_(factor)
        return self
