"""The lattice side of :class:`~msrs_torchrl.envs.MSRSEnv`: moves, distances and masks of a
batch of environments, table-driven (:class:`TableLattice`) or by the reference
implementation (:class:`ReferenceLattice`, the slower path kept for comparisons).

Both give identical results; the table-driven one also keeps every configuration's and goal's
span keys (batch last, ``(n, B)``) from step to step, so that a step moves keys by a table
gather instead of recomputing them, and it computes the mask of a fixed start only once.
"""

from __future__ import annotations

import torch

from msrs_torchrl import lattice
from msrs_torchrl.lattice import reference
from msrs_torchrl.lattice.distance import costs_from_keys, subset_dp_distance
from msrs_torchrl.lattice.moves import mask_from_keys
from msrs_torchrl.lattice.tables import MAX_TABLE_SPAN, batch_last_keys, lattice_tables

__all__ = ["TableLattice", "ReferenceLattice", "make_lattice"]


class ReferenceLattice:
    """The reference lattice: every mask, distance and success test recomputed from cells."""

    def __init__(self, num_modules: int, num_envs: int, device: torch.device, fixed_start: torch.Tensor | None):
        self.num_modules = num_modules

    def reset(self, idx: torch.Tensor, starts: torch.Tensor, goals: torch.Tensor, fixed: bool):
        """Distances ``(count,)`` and masks ``(count, A)`` of new starts ``(count, n, 3)``."""
        return reference.reference_assignment_distance(starts, goals), reference.reference_valid_action_mask(starts)

    def step(self, positions: torch.Tensor, goals: torch.Tensor, action: torch.Tensor):
        """``(positions, distance, success, mask)`` after ``action (B,)``."""
        positions = reference.reference_apply_actions(positions, action)
        distance = reference.reference_assignment_distance(positions, goals)
        return positions, distance, lattice.matches_goal(positions, goals), reference.reference_valid_action_mask(positions)


class TableLattice:
    """The table-driven lattice on span keys ``(n, B)`` kept alongside the cells.

    Connected configurations in module 0's frame stay within ``n - 1`` of the origin, so the
    span of the tables is known and no step needs to look at the coordinates to pick it.
    """

    def __init__(self, num_modules: int, num_envs: int, device: torch.device, fixed_start: torch.Tensor | None):
        n = num_modules
        self.tables = lattice_tables(n, max(n - 1, 1), device)
        self.keys = torch.zeros(n, num_envs, dtype=torch.int64, device=device)
        self.goal_keys = torch.zeros(n, num_envs, dtype=torch.int64, device=device)  # less the centre
        # Every line / given start has the same keys and mask: compute them once.
        self.start_keys = self.start_mask = None
        if fixed_start is not None:
            self.start_keys = batch_last_keys(fixed_start.to(device)[None], self.tables.span)
            self.start_mask = mask_from_keys(self.tables, self.start_keys)[0]

    def _distance(self, keys: torch.Tensor, goal_keys: torch.Tensor, positions, goals) -> torch.Tensor:
        if self.tables.dp is None:  # n > 12: scipy
            return lattice.assignment_distance(positions, goals)
        return subset_dp_distance(self.tables.dp, costs_from_keys(self.tables.lengths, keys, goal_keys))

    def reset(self, idx: torch.Tensor, starts: torch.Tensor, goals: torch.Tensor, fixed: bool):
        """Distances ``(count,)`` and masks (``(count, A)``, or one ``(A,)`` for the fixed start)
        of new starts ``(count, n, 3)``; ``fixed``: they are the fixed start."""
        t = self.tables
        keys = self.start_keys.expand(-1, len(idx)) if fixed else batch_last_keys(starts, t.span)
        goal_keys = batch_last_keys(goals, t.span) - t.centre
        self.keys[:, idx] = keys
        self.goal_keys[:, idx] = goal_keys
        mask = self.start_mask if fixed else mask_from_keys(t, keys)
        return self._distance(keys, goal_keys, starts, goals), mask

    def step(self, positions: torch.Tensor, goals: torch.Tensor, action: torch.Tensor):
        """``(positions, distance, success, mask)`` after ``action (B,)``, keys moved along."""
        t = self.tables
        positions = positions + t.displacements.index_select(0, action).view(positions.shape)
        self.keys = self.keys + t.key_steps.index_select(1, action)
        distance = self._distance(self.keys, self.goal_keys, positions, goals)
        # The distance is 0 exactly when the configuration matches the goal.
        return positions, distance, distance == 0, mask_from_keys(t, self.keys)


def make_lattice(reference_lattice: bool, num_modules: int, num_envs: int, device, fixed_start):
    """The environment's lattice: the reference if asked for (or beyond the tables' span)."""
    if reference_lattice or max(num_modules - 1, 1) > MAX_TABLE_SPAN:
        return ReferenceLattice(num_modules, num_envs, device, fixed_start)
    return TableLattice(num_modules, num_envs, device, fixed_start)
