"""The pivoting cube model on the integer lattice, batched with torch.

* :mod:`~msrs_torchrl.lattice.geometry`: faces, the 48 moves' cells, action numbering, cell keys;
* :mod:`~msrs_torchrl.lattice.moves`: the action mask (pivot, swept volume and cut-module
  rules, table-driven), connectivity, applying actions;
* :mod:`~msrs_torchrl.lattice.distance`: goal matching and the Hungarian-matched distance
  (a batch-last subset dynamic programme);
* :mod:`~msrs_torchrl.lattice.tables`: the lookup tables behind the mask and the distance;
* :mod:`~msrs_torchrl.lattice.reference`: the direct implementation the tables are tested
  against and fall back to (matmul mask, hop-based cut modules, batch-first programme);
* :mod:`~msrs_torchrl.lattice.shapes`: starts and goals (line, random growth, random
  configurations; the goal samplers by name);
* :mod:`~msrs_torchrl.lattice.uniform`: goals uniform over all shapes: the enumeration, and
  exact rejection sampling where enumerating is out of reach (above 8 modules);
* :mod:`~msrs_torchrl.lattice.validation`: checks of user-supplied configurations.

Everything is importable from here: ``from msrs_torchrl import lattice; lattice.valid_action_mask(x)``.
"""

from msrs_torchrl.lattice.distance import assignment_distance, matches_goal
from msrs_torchrl.lattice.geometry import face_neighbour_counts, origin_first, walled_in_cells
from msrs_torchrl.lattice.moves import (
    FACES,
    MAX_MODULES,
    MOVE_DISPLACEMENTS,
    MOVES_PER_MODULE,
    apply_actions,
    cell_keys,
    cut_modules,
    is_connected,
    noop_action,
    num_actions,
    valid_action_mask,
    valid_move_mask,
)
from msrs_torchrl.lattice.shapes import (
    GOAL_SAMPLER_REGISTRY,
    GOAL_SAMPLERS,
    START_SAMPLER_REGISTRY,
    START_SAMPLERS,
    line_configuration,
    random_configurations,
    random_growth_goals,
    sample_goals,
    sample_starts,
)
from msrs_torchrl.lattice.uniform import all_shapes, rejection_uniform_shapes, uniform_shape_goals
from msrs_torchrl.lattice.validation import validate_configurations

__all__ = [
    "FACES",
    "MAX_MODULES",
    "MOVES_PER_MODULE",
    "MOVE_DISPLACEMENTS",
    "num_actions",
    "noop_action",
    "cell_keys",
    "valid_move_mask",
    "valid_action_mask",
    "cut_modules",
    "is_connected",
    "apply_actions",
    "matches_goal",
    "assignment_distance",
    "GOAL_SAMPLERS",
    "START_SAMPLERS",
    "GOAL_SAMPLER_REGISTRY",
    "START_SAMPLER_REGISTRY",
    "origin_first",
    "face_neighbour_counts",
    "walled_in_cells",
    "sample_goals",
    "sample_starts",
    "line_configuration",
    "random_growth_goals",
    "random_configurations",
    "all_shapes",
    "uniform_shape_goals",
    "rejection_uniform_shapes",
    "validate_configurations",
]
