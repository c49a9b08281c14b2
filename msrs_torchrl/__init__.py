"""msrs-torchrl: goal-oriented RL path planning for modular self-reconfigurable satellites.

The package, by folder (each part usable on its own from other TorchRL projects):

* :mod:`msrs_torchrl.lattice` -- the pivoting cube model, batched: moves, masks, distance, shapes;
* :mod:`msrs_torchrl.envs` -- :class:`MSRSEnv` (a batched TorchRL ``EnvBase``), the Gymnasium
  views ``gymnasium.make("msrs_torchrl/MSRS-v0")`` and ``"msrs_torchrl/MSRSGoal-v0"`` (GoalEnv),
  their vector envs, the bit-flipping example;
* :mod:`msrs_torchrl.networks` -- the goal-conditioned MLP and its actor and Q heads;
* :mod:`msrs_torchrl.training` -- :class:`HindsightRelabel`, buffers, demonstrations, the SAC
  update and :func:`train`;
* :mod:`msrs_torchrl.planning` -- :func:`plan`: the exact planner, policy-guided search and
  loop-free policy rollouts;
* :mod:`msrs_torchrl.evaluation` -- rollouts, the paper's test protocol, the report;
* :mod:`msrs_torchrl.figures` -- training curves, reconfigurations in 3D, evaluation summaries;
* :mod:`msrs_torchrl.checkpoint` -- the checkpoint format and :func:`load_policy`;
* :mod:`msrs_torchrl.pretrained` -- the shipped models' registry and :func:`load_pretrained`;
* :mod:`msrs_torchrl.config` -- the typed Hydra schemas, their checks and the CLI plumbing.
"""

import importlib

# Names are imported on first use (PEP 562), so that one part loads without the others: the
# hindsight relabeller (``msrs_torchrl.training.her``) needs torch, tensordict and torchrl,
# not the lattice, the planners or Hydra.
_EXPORTS = {
    "CheckpointError": "msrs_torchrl.checkpoint",
    "load_policy": "msrs_torchrl.checkpoint",
    "BitFlippingEnv": "msrs_torchrl.envs",
    "GoalReward": "msrs_torchrl.envs",
    "MSRSEnv": "msrs_torchrl.envs",
    "goal_reward": "msrs_torchrl.envs",
    "EpisodeResults": "msrs_torchrl.evaluation",
    "evaluate_policy": "msrs_torchrl.evaluation",
    "load_pairs_file": "msrs_torchrl.evaluation",
    "replay_states": "msrs_torchrl.evaluation",
    "run_episodes": "msrs_torchrl.evaluation",
    "PathNotFoundError": "msrs_torchrl.planning",
    "plan": "msrs_torchrl.planning",
    "policy_search": "msrs_torchrl.planning",
    "shortest_path": "msrs_torchrl.planning",
    "shortest_path_lengths": "msrs_torchrl.planning",
    "load_pretrained": "msrs_torchrl.pretrained",
    "HindsightRelabel": "msrs_torchrl.training.her",
    "PlannerPolicy": "msrs_torchrl.training.demonstrations",
    "behaviour_cloning_loss": "msrs_torchrl.training.demonstrations",
    "collect_demonstrations": "msrs_torchrl.training.demonstrations",
    "make_her_replay_buffer": "msrs_torchrl.training.buffers",
    "train": "msrs_torchrl.training.loop",
}
_SUBMODULES = ("lattice", "envs", "networks", "training", "planning", "evaluation", "figures", "checkpoint",
               "pretrained", "config", "allocator")


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"msrs_torchrl.{name}")
    if name not in _EXPORTS:
        raise AttributeError(f"module 'msrs_torchrl' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS, *_SUBMODULES})


__all__ = [
    "MSRSEnv",
    "GoalReward",
    "goal_reward",
    "HindsightRelabel",
    "make_her_replay_buffer",
    "BitFlippingEnv",
    "train",
    "load_policy",
    "load_pretrained",
    "CheckpointError",
    "run_episodes",
    "EpisodeResults",
    "evaluate_policy",
    "load_pairs_file",
    "replay_states",
    "shortest_path",
    "plan",
    "policy_search",
    "PlannerPolicy",
    "collect_demonstrations",
    "behaviour_cloning_loss",
    "shortest_path_lengths",
    "PathNotFoundError",
    "lattice",
    "planning",
]
__version__ = "0.1.0"


def _register_gymnasium() -> None:
    """``msrs_torchrl/MSRS-v0`` (the plain view) and ``msrs_torchrl/MSRSGoal-v0`` (the GoalEnv
    view, for SB3's HerReplayBuffer), each with a vector entry point backed by one batched
    ``MSRSEnv``; keyword arguments in :mod:`msrs_torchrl.envs.gymnasium_env`."""
    import gymnasium

    views = {
        "msrs_torchrl/MSRS-v0": ("MSRSGymEnv", "MSRSVectorEnv"),
        "msrs_torchrl/MSRSGoal-v0": ("MSRSGoalEnv", "MSRSGoalVectorEnv"),
    }
    for env_id, (single, vector) in views.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=f"msrs_torchrl.envs.gymnasium_env:{single}",
                vector_entry_point=f"msrs_torchrl.envs.gymnasium_vector:{vector}",
            )


_register_gymnasium()
