"""msrs-torchrl: goal-oriented RL path planning for modular self-reconfigurable satellites.

Public parts, each usable on its own from other TorchRL projects:

* :class:`MSRSEnv`: the batched pivoting-cube lattice as a TorchRL ``EnvBase``;
  ``gymnasium.make("msrs_torchrl/MSRS-v0")`` for a single Gymnasium environment.
* :class:`HindsightRelabel`: a HER goal-relabelling transform for TorchRL replay buffers.
* :func:`shortest_path`: an exact planner, the baseline for trained policies;
  :class:`PlannerPolicy` plays its plans as a TensorDict policy (demonstrations).
* :func:`load_policy`: a trained policy as a TensorDict module.
"""

from msrs_torchrl import lattice, planner
from msrs_torchrl.bit_flipping import BitFlippingEnv
from msrs_torchrl.demonstrations import (
    PlannerPolicy,
    behaviour_cloning_loss,
    collect_demonstrations,
)
from msrs_torchrl.env import GoalReward, MSRSEnv, goal_reward
from msrs_torchrl.evaluation import (
    EpisodeResults,
    evaluate_policy,
    load_pairs_file,
    load_policy,
    replay_states,
    run_episodes,
)
from msrs_torchrl.her import HindsightRelabel, make_her_replay_buffer
from msrs_torchrl.planner import PathNotFoundError, shortest_path, shortest_path_lengths

__all__ = [
    "MSRSEnv",
    "GoalReward",
    "goal_reward",
    "HindsightRelabel",
    "make_her_replay_buffer",
    "BitFlippingEnv",
    "load_policy",
    "run_episodes",
    "EpisodeResults",
    "evaluate_policy",
    "load_pairs_file",
    "replay_states",
    "shortest_path",
    "PlannerPolicy",
    "collect_demonstrations",
    "behaviour_cloning_loss",
    "shortest_path_lengths",
    "PathNotFoundError",
    "lattice",
    "planner",
]
__version__ = "0.1.0"


def _register_gymnasium() -> None:
    import gymnasium

    if "msrs_torchrl/MSRS-v0" not in gymnasium.registry:
        gymnasium.register(id="msrs_torchrl/MSRS-v0", entry_point="msrs_torchrl.gym_env:MSRSGymEnv")


_register_gymnasium()
