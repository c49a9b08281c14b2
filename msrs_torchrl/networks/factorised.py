"""A module-factorised network: one encoder shared by all modules, 48 values per module plus a
no-op value, with weights that do not depend on the number of modules.

Every module is a token (its cell, whether it is module 0, whether it sits on a goal cell, the
distance to the nearest goal cell, and which of its 26 neighbouring cells hold another module or
a goal cell: what the pivot rules and the goal look like around it); every goal cell is a token
too (its cell, whether a module occupies it, the distance to the nearest module; with
``goal_neighbourhood``, also which of its 26 neighbouring cells hold a module or a goal cell: a
goal cell walled in by modules on all six faces, which no pivot can enter, is then one token's
input rather than something the attention has to put together from the walls' tokens). Every feature
is a function of the token and of the *sets* of module and goal cells, so the order of goal
cells does not matter. A stack of
transformer blocks lets every token attend to all the others; a shared head turns each module
token into its 48 move values and a pooled token into the no-op's. The output is flattened in
the environment's numbering (module ``i``, move ``k`` -> ``i * 48 + k``; the no-op last), so it
drops into the same actor and critics as the MLP. Without positional encodings the tokens of
modules 1..n-1 are exchangeable: permuting them permutes their values.
"""

from __future__ import annotations

import functools
import itertools

import torch
from torch import nn

from msrs_torchrl.lattice import MOVES_PER_MODULE

__all__ = ["ModuleFactorisedNet", "GOAL_TOKEN_FEATURES", "GOAL_NEIGHBOURHOOD_FEATURES"]

#: Features of a goal token: its cell, occupied, distance to the nearest module.
GOAL_TOKEN_FEATURES = 5
#: What ``goal_neighbourhood`` adds to them: the 26 neighbouring cells, module or not, goal or not.
GOAL_NEIGHBOURHOOD_FEATURES = 52

#: Coordinates are divided by this (not by n - 1) so that the weights do not depend on n.
COORDINATE_SCALE = 4.0


#: Cells are packed into one integer key (coordinates offset by half the range, base KEY_BASE)
#: so that "is this cell occupied" is one comparison instead of three; cells of a connected
#: configuration of n < KEY_BASE / 2 modules, and their neighbours, stay within the range.
KEY_BASE = 1024


@functools.lru_cache(maxsize=4)
def _neighbour_key_offsets(device: torch.device) -> torch.Tensor:
    """The keys' offsets of the 26 cells of the 3 x 3 x 3 neighbourhood, ``(26,)`` int64."""
    cube = [o for o in itertools.product((-1, 0, 1), repeat=3) if o != (0, 0, 0)]
    return _keys(torch.tensor(cube, dtype=torch.int64, device=device)) - _keys(torch.zeros(3, dtype=torch.int64, device=device))


def _keys(cells: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` int cells -> ``(...)`` int64 keys (linear in the cell: offsets add)."""
    shifted = cells.long() + KEY_BASE // 2
    return (shifted[..., 0] * KEY_BASE + shifted[..., 1]) * KEY_BASE + shifted[..., 2]


def _occupied_around(cells: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
    """``(B, a, 26)``: is the neighbouring cell at each offset from ``cells (B, a, 3)`` one of
    ``others (B, b, 3)``?"""
    around = _keys(cells)[:, :, None] + _neighbour_key_offsets(cells.device)  # (B, a, 26)
    # A binary search in the sorted keys instead of comparing against all b of them: the same
    # answer, about 3x faster at 20 modules and 9x at 50 (the all-pairs test grows as a b).
    table = _keys(others).sort(-1).values  # (B, b)
    flat = around.reshape(around.shape[0], -1)
    found = torch.searchsorted(table, flat).clamp_max_(table.shape[-1] - 1)
    return (table.gather(-1, found) == flat).reshape(around.shape).float()


def token_features(positions: torch.Tensor, goal: torch.Tensor,
                   goal_neighbourhood: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Module tokens ``(B, n, 58)`` and goal tokens ``(B, n, 5)``, or ``(B, n, 57)`` with
    ``goal_neighbourhood`` (see the module docstring)."""
    distance = (goal[:, None, :, :] - positions[:, :, None, :]).abs().sum(-1).float()  # (B, module, goal cell)
    on_goal = distance == 0
    is_module0 = torch.zeros(positions.shape[:2], device=positions.device)
    is_module0[:, 0] = 1.0
    modules = torch.cat([
        positions.float() / COORDINATE_SCALE,
        is_module0[..., None],
        on_goal.any(-1, keepdim=True).float(),
        distance.amin(-1, keepdim=True) / COORDINATE_SCALE,
        _occupied_around(positions, positions),
        _occupied_around(positions, goal),
    ], dim=-1)
    goals = [
        goal.float() / COORDINATE_SCALE,
        on_goal.any(-2)[..., None].float(),
        distance.amin(-2)[..., None] / COORDINATE_SCALE,
    ]
    if goal_neighbourhood:
        goals += [_occupied_around(goal, positions), _occupied_around(goal, goal)]
    return modules, torch.cat(goals, dim=-1)


class _SelfAttention(nn.Module):
    """Multi-head self-attention written with plain matmuls. ``nn.MultiheadAttention`` calls a
    fused CPU kernel that ``torch.func.vmap`` (how ``DiscreteSACLoss`` runs its twin critics)
    has no batching rule for: it falls back to a slow per-critic loop with copies."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)

    #: ``nn.MultiheadAttention``'s names (checkpoints written before this class) -> ours: the
    #: same weights in the same layout.
    RENAMED = {"in_proj_weight": "qkv.weight", "in_proj_bias": "qkv.bias",
               "out_proj.weight": "out.weight", "out_proj.bias": "out.bias"}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        for old, new in self.RENAMED.items():
            if prefix + old in state_dict and prefix + new not in state_dict:
                state_dict[prefix + new] = state_dict.pop(prefix + old)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, tokens, width = x.shape
        q, k, v = self.qkv(x).reshape(batch, tokens, 3, self.heads, width // self.heads).permute(2, 0, 3, 1, 4)
        # Scores transposed, keys on dim -2, and the softmax by hand over them: torch's CPU
        # softmax is about 5x slower, and reductions about 2x, over a last dimension this short.
        scores = k @ q.transpose(-1, -2) * (width // self.heads) ** -0.5  # (B, heads, key, query)
        weights = (scores - scores.amax(-2, keepdim=True).detach()).exp()
        weights = weights / weights.sum(-2, keepdim=True)
        return self.out((weights.transpose(-1, -2) @ v).transpose(1, 2).reshape(batch, tokens, width))


class _Block(nn.Module):
    """A pre-norm transformer block over all tokens."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.attention_norm = nn.LayerNorm(width)
        self.attention = _SelfAttention(width, heads)
        self.mlp = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 2 * width), nn.ReLU(), nn.Linear(2 * width, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attention(self.attention_norm(x))
        return x + self.mlp(x)


class ModuleFactorisedNet(nn.Module):
    """``(positions (*B, n, 3), desired_goal (*B, n, 3)) -> (*B, 48 n + 1)`` for any n."""

    #: No weight depends on n: one checkpoint runs at every module count.
    serves_any_module_count = True

    @classmethod
    def from_config(cls, num_modules: int, num_actions: int, network) -> ModuleFactorisedNet:
        """The network a ``network`` config mapping describes (``width``, ``layers``, ``heads``,
        ``goal_neighbourhood``: absent in files written before it, which are without)."""
        return cls(int(network["width"]), int(network["layers"]), int(network["heads"]),
                   bool(network.get("goal_neighbourhood", False)))

    def __init__(self, width: int = 128, layers: int = 2, heads: int = 4, goal_neighbourhood: bool = False):
        super().__init__()
        self.goal_neighbourhood = goal_neighbourhood
        self.module_in = nn.Linear(58, width)
        self.goal_in = nn.Linear(GOAL_TOKEN_FEATURES + GOAL_NEIGHBOURHOOD_FEATURES * goal_neighbourhood, width)
        self.blocks = nn.ModuleList(_Block(width, heads) for _ in range(layers))
        self.move_head = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.ReLU(), nn.Linear(width, MOVES_PER_MODULE))
        self.noop_head = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 1))

    def forward(self, positions: torch.Tensor, desired_goal: torch.Tensor) -> torch.Tensor:
        batch_shape, n = positions.shape[:-2], positions.shape[-2]
        modules, goals = token_features(positions.reshape(-1, n, 3), desired_goal.reshape(-1, n, 3), self.goal_neighbourhood)
        x = torch.cat([self.module_in(modules), self.goal_in(goals)], dim=1)  # (B, 2n, width)
        for block in self.blocks:
            x = block(x)
        moves = self.move_head(x[:, :n]).flatten(1)  # (B, 48 n): module i's moves at i * 48 + k
        noop = self.noop_head(x.mean(1))
        return torch.cat([moves, noop], dim=-1).reshape(*batch_shape, -1)

    @torch.no_grad()
    def scale_output_(self, factor: float) -> ModuleFactorisedNet:
        """Multiply every output by ``factor`` (the two heads' last layers), in place."""
        for layer in (self.move_head[-1], self.noop_head[-1]):
            layer.weight.mul_(factor)
            layer.bias.mul_(factor)
        return self

    @torch.no_grad()
    def widened(self) -> ModuleFactorisedNet:
        """A copy with ``goal_neighbourhood`` inputs whose weights are zero: the same outputs as
        this network, so training from it starts where this one is."""
        if self.goal_neighbourhood:
            raise ValueError("the network has goal_neighbourhood inputs already")
        wide = ModuleFactorisedNet(self.goal_in.out_features, len(self.blocks), self.blocks[0].attention.heads, True)
        state = dict(self.state_dict())
        state["goal_in.weight"] = torch.cat(
            [state["goal_in.weight"], state["goal_in.weight"].new_zeros(self.goal_in.out_features, GOAL_NEIGHBOURHOOD_FEATURES)], dim=1)
        wide.load_state_dict(state)
        return wide.to(self.goal_in.weight.device).train(self.training)
