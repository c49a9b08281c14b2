"""Independent reference implementations shared by the tests."""

import numpy as np
from scipy.optimize import linear_sum_assignment


def scipy_distance(positions, goal) -> float:
    """The Hungarian distance with scipy, in float64: the reference for the lattice's own."""
    p = np.asarray(positions, dtype=np.float64)
    g = np.asarray(goal, dtype=np.float64)
    cost = np.sqrt(((p[:, None, :] - g[None, :, :]) ** 2).sum(-1))
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].sum())
