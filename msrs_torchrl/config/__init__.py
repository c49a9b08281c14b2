"""Configuration: typed schemas (:mod:`.schema`), their checks (:mod:`.validation`) and the
command-line plumbing both scripts share (:mod:`.cli`), the sweep launchers (:mod:`.launchers`)."""

from msrs_torchrl.config.cli import (
    CONF_DIR,
    apply_runtime,
    compose_config,
    exit_on_error,
    module_overrides,
    register_resolvers,
    remove_if_only_hydra,
)
from msrs_torchrl.config.launchers import check_launcher, launcher_threads
from msrs_torchrl.config.schema import (
    MODES,
    PROTOCOLS,
    EvaluateConfig,
    PlanConfig,
    TrainConfig,
    register_configs,
)
from msrs_torchrl.config.validation import (
    ConfigError,
    demo_batch_size,
    validate_config,
    validate_evaluate_config,
)

__all__ = [
    "TrainConfig",
    "EvaluateConfig",
    "PlanConfig",
    "MODES",
    "PROTOCOLS",
    "register_configs",
    "register_resolvers",
    "ConfigError",
    "validate_config",
    "validate_evaluate_config",
    "demo_batch_size",
    "CONF_DIR",
    "compose_config",
    "module_overrides",
    "apply_runtime",
    "exit_on_error",
    "remove_if_only_hydra",
    "check_launcher",
    "launcher_threads",
]
