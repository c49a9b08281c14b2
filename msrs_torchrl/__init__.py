"""msrs-torchrl: goal-oriented RL path planning for modular self-reconfigurable satellites."""

from msrs_torchrl import lattice
from msrs_torchrl.env import GoalReward, MSRSEnv, goal_reward

__all__ = ["MSRSEnv", "GoalReward", "goal_reward", "lattice"]
__version__ = "0.1.0"


def _register_gymnasium() -> None:
    import gymnasium

    if "msrs_torchrl/MSRS-v0" not in gymnasium.registry:
        gymnasium.register(id="msrs_torchrl/MSRS-v0", entry_point="msrs_torchrl.gym_env:MSRSGymEnv")


_register_gymnasium()
