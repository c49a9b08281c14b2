"""Learning: goal-conditioned discrete SAC with hindsight relabelling and action masking.

* :mod:`.her` -- :class:`HindsightRelabel`, a HER transform for TorchRL replay buffers;
* :mod:`.buffers` -- :func:`make_her_replay_buffer`, the one factory of relabelled slice buffers;
* :mod:`.demonstrations` -- exact-planner play as a TensorDict policy, and behaviour cloning;
* :mod:`.factories` -- environment, networks, loss, buffers, optimisers, collector from a config;
* :mod:`.update` -- :class:`SACUpdate`, one gradient step;
* :mod:`.assembly` -- :func:`build_training`, the parts of a run from its config, assembled once;
* :mod:`.loggers` -- TorchRL loggers that resume without duplicate epochs;
* :mod:`.loop` -- :func:`train`, a whole run in-process.
"""

from msrs_torchrl.training.assembly import Training, build_training
from msrs_torchrl.training.buffers import ROW_KEY, UNSTORED_KEYS, make_her_replay_buffer, tag_rows
from msrs_torchrl.training.demonstrations import (
    PlannerPolicy,
    behaviour_cloning_loss,
    collect_demonstrations,
)
from msrs_torchrl.training.factories import (
    as_rows,
    make_buffer,
    make_collector,
    make_demo_buffer,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    make_worker_env,
    shutdown_collector,
    worker_seed,
)
from msrs_torchrl.training.her import STRATEGIES, HindsightRelabel
from msrs_torchrl.training.loop import final_check, train, training_stats
from msrs_torchrl.training.update import SACUpdate

__all__ = [
    "build_training",
    "Training",
    "HindsightRelabel",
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
