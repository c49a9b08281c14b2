"""Network inputs and the actor/critic factories."""

import torch

from msrs_torchrl import lattice
from msrs_torchrl.networks import GoalConditionedMLP, feature_size, goal_features


def test_feature_sizes_and_relative_flags():
    n = 4
    positions = lattice.line_configuration(n)[None]  # y = 0, 1, 2, -1
    goal = torch.tensor([[[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1]]])
    absolute = goal_features(positions, goal, "absolute")
    relative = goal_features(positions, goal, "relative")
    assert absolute.shape == (1, feature_size(n, "absolute")) == (1, 6 * n)
    assert relative.shape == (1, feature_size(n, "relative"))
    assert torch.equal(relative[:, : 6 * n], absolute)
    offsets = relative[0, 6 * n : 9 * n].reshape(n, 3) * (n - 1)
    on_goal = relative[0, 9 * n : 10 * n]
    goal_taken = relative[0, 10 * n :]
    assert on_goal.tolist() == [1.0, 1.0, 0.0, 0.0]          # modules 0 and 1 sit on goal cells
    assert goal_taken.tolist() == [1.0, 1.0, 0.0, 0.0]       # goal cells 0 and 1 are occupied
    assert offsets[0].tolist() == [0.0, 0.0, 0.0]
    # module 2 at (0, 2, 0): its nearest goal cell (L1) is (0, 1, 0)
    assert offsets[2].tolist() == [0.0, -1.0, 0.0]


def test_mlp_outputs_one_value_per_action():
    n = 5
    net = GoalConditionedMLP(n, lattice.num_actions(n), hidden_sizes=(32, 32), inputs="relative")
    positions = lattice.random_configurations(n, 7, generator=torch.Generator().manual_seed(0))
    goals = lattice.random_growth_goals(n, 7, generator=torch.Generator().manual_seed(1))
    assert net(positions, goals).shape == (7, lattice.num_actions(n))
