"""Planning on the lattice: the exact shortest-path planner (bidirectional BFS over cell sets),
the baseline for trained policies and the source of demonstrations."""

from msrs_torchrl.planning.exact import (
    BFSResult,
    PathNotFoundError,
    bfs_distances_from,
    shortest_path,
    shortest_path_length,
    shortest_path_lengths,
)

__all__ = [
    "PathNotFoundError",
    "BFSResult",
    "shortest_path",
    "shortest_path_length",
    "shortest_path_lengths",
    "bfs_distances_from",
]
