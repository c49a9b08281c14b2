"""Environments: the batched lattice as a TorchRL ``EnvBase`` (:class:`MSRSEnv`), its
Gymnasium view (``msrs_torchrl/MSRS-v0``), the reward they share, and the bit-flipping
example used to test HER."""

from msrs_torchrl.envs.bit_flipping import BitFlippingEnv
from msrs_torchrl.envs.msrs import (
    DEFAULT_MAX_STEPS,
    INVALID_ACTION_MODES,
    START_MODES,
    MSRSEnv,
    default_max_steps,
    invalid_action_mode,
)
from msrs_torchrl.envs.reward import GoalReward, goal_reward, shaped_reward

__all__ = [
    "MSRSEnv",
    "START_MODES",
    "INVALID_ACTION_MODES",
    "DEFAULT_MAX_STEPS",
    "default_max_steps",
    "invalid_action_mode",
    "GoalReward",
    "goal_reward",
    "shaped_reward",
    "BitFlippingEnv",
]
