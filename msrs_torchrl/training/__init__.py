"""Learning: goal-conditioned discrete SAC with hindsight relabelling and action masking.

* :mod:`.her` -- :class:`HindsightRelabel`, a HER transform for TorchRL replay buffers;
* :mod:`.her_sampler` -- :class:`HindsightSampler`, transitions paired with their goal steps;
* :mod:`.buffers` -- :func:`make_her_replay_buffer`, the one factory of relabelled slice buffers;
* :mod:`.demonstrations` -- exact-planner play as a TensorDict policy, and behaviour cloning;
* :mod:`.factories` -- environment, networks, loss, buffers, optimisers, collector from a config;
* :mod:`.update` -- :class:`SACUpdate`, one gradient step;
* :mod:`.assembly` -- :func:`build_training`, the parts of a run from its config, assembled once;
* :mod:`.loggers` -- TorchRL loggers that resume without duplicate epochs;
* :mod:`.loop` -- :func:`train`, a whole run in-process.
"""

import importlib

# Names are imported on first use (PEP 562): ``msrs_torchrl.training.her`` alone loads no
# lattice, environment or planner.
_EXPORTS = {
    "Training": "assembly", "build_training": "assembly",
    "ROW_KEY": "buffers", "UNSTORED_KEYS": "buffers", "make_her_replay_buffer": "buffers", "tag_rows": "buffers",
    "PlannerPolicy": "demonstrations", "behaviour_cloning_loss": "demonstrations",
    "collect_demonstrations": "demonstrations",
    "as_rows": "factories", "make_buffer": "factories", "make_collector": "factories", "make_demo_buffer": "factories",
    "make_env": "factories", "make_loss": "factories", "make_models": "factories", "make_optimizers": "factories",
    "make_worker_env": "factories", "shutdown_collector": "factories", "worker_seed": "factories",
    "STRATEGIES": "her", "HindsightRelabel": "her", "GoalEnvReward": "her", "HindsightSampler": "her_sampler",
    "final_check": "loop", "train": "loop", "training_stats": "loop",
    "SACUpdate": "update",
}


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'msrs_torchrl.training' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"msrs_torchrl.training.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = [
    "build_training",
    "Training",
    "HindsightRelabel",
    "HindsightSampler",
    "GoalEnvReward",
    "STRATEGIES",
    "make_her_replay_buffer",
    "tag_rows",
    "UNSTORED_KEYS",
    "ROW_KEY",
    "PlannerPolicy",
    "collect_demonstrations",
    "behaviour_cloning_loss",
    "make_env",
    "make_worker_env",
    "make_models",
    "make_loss",
    "make_buffer",
    "make_demo_buffer",
    "make_optimizers",
    "make_collector",
    "as_rows",
    "worker_seed",
    "shutdown_collector",
    "SACUpdate",
    "train",
    "final_check",
    "training_stats",
]
