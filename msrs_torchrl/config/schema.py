"""Typed (structured) Hydra schemas of ``train.py``, ``evaluate.py`` and ``plan.py``.

The dataclasses declare every key, its type and its allowed range; they hold no values.
The values live in one place each: ``conf/config.yaml`` (training; the paper's 4-module
setting), ``conf/modules/*.yaml`` (only what a preset changes), ``conf/evaluate.yaml`` and
``conf/plan.yaml``.
A mistyped key or a value of the wrong type fails when Hydra composes the configuration;
:mod:`msrs_torchrl.config.validation` then checks the ranges declared here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from msrs_torchrl.evaluation.modes import MODES as EVAL_MODE_NAMES
from msrs_torchrl.lattice import GOAL_SAMPLERS, MAX_MODULES, START_SAMPLERS
from msrs_torchrl.networks import NETWORK_KINDS

__all__ = ["TrainConfig", "EvaluateConfig", "PlanConfig", "register_configs", "MODES", "PROTOCOLS", "PLAN_METHODS", "LOGGER_BACKENDS"]

#: How a policy is run at test time: ``sampled`` from it (the published code), ``greedy`` (the
#: most probable valid action), ``loop_free`` (greedy, never back to a visited configuration),
#: its rule variants (``guarded``, ``opening``, ``loop_free_sampled``, ``guarded_sampled``,
#: ``opening_sampled``) or ``search`` (policy-guided beam search, its plan played move by move).
MODES = EVAL_MODE_NAMES  # evaluation modes by name: msrs_torchrl.evaluation.modes.EVAL_MODES
#: Test protocols of ``evaluate.py``: (start sampler, goal sampler).
PROTOCOLS = {"paper": ("line", "growth"), "general": ("random", "uniform")}
#: ``logger.backend`` choices: TorchRL's loggers (wandb offline and mlflow to local files
#: are optional extras), or none.
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "mlflow", "none")


def _key(check: Callable[[Any], bool] | None = None, rule: str = "", **kwargs) -> Any:
    """A schema field without a value (the YAML gives it), with its range check and rule."""
    metadata = {"check": check, "rule": rule} if check is not None else {}
    return field(default=MISSING, metadata=metadata, **kwargs)


def at_least(low) -> Any:
    return _key(lambda v: v >= low, f"must be >= {low}")


def above(low) -> Any:
    return _key(lambda v: v > low, f"must be > {low}")


def unit_interval(open_low: bool = False) -> Any:
    if open_low:
        return _key(lambda v: 0 < v <= 1, "must be in (0, 1]")
    return _key(lambda v: 0 <= v <= 1, "must be in [0, 1]")


def one_of(choices: tuple) -> Any:
    return _key(lambda v: v in choices, f"must be one of {choices}")


def _device_ok(value) -> bool:
    return value == "cpu" or str(value).startswith(("cuda", "mps"))


def device_key() -> Any:
    return _key(_device_ok, "must be cpu, cuda[:i] or mps")


def threads_key() -> Any:
    return _key(lambda v: v >= 0, "must be >= 0 (0: torch's default)")


def no_check() -> Any:
    return _key()


# --------------------------------------------------------------------------- train.py


@dataclass
class EnvConfig:
    num_modules: int = _key(lambda v: 2 <= v <= MAX_MODULES, f"must be in [2, {MAX_MODULES}]")
    max_steps: int = at_least(1)
    goal_sampler: str = one_of(GOAL_SAMPLERS)
    start: str = one_of(START_SAMPLERS)
    episodes_per_goal: int = at_least(1)
    distance_scale: float = above(0)
    success_reward: float = no_check()
    noop_reward: float = no_check()


@dataclass
class CollectorConfig:
    episodes_per_epoch: int = at_least(1)
    init_random_frames: int = at_least(0)
    workers: int = at_least(1)
    sync: bool = no_check()


@dataclass
class NetworkConfig:
    kind: str = one_of(NETWORK_KINDS)
    hidden_sizes: list[int] = _key(
        lambda v: len(v) >= 1 and all(h >= 1 for h in v), "must be a non-empty list of positive sizes"
    )
    layer_norm: bool = no_check()
    inputs: str = one_of(("absolute", "relative"))
    width: int = at_least(1)
    layers: int = at_least(1)
    heads: int = at_least(1)
    goal_neighbourhood: bool = no_check()
    init_from: Any = no_check()  # None or a policy file / training checkpoint


@dataclass
class LossConfig:
    gamma: float = unit_interval(open_low=True)
    tau: float = unit_interval(open_low=True)
    target_entropy_weight: float = at_least(0)
    init_log_alpha: float = no_check()
    actor_update_every: int = at_least(1)
    target_update_every: int = at_least(1)
    actor_warmup_steps: int = at_least(0)


@dataclass
class OptimConfig:
    actor_lr: float = _key(lambda v: v > 0, "learning rates must be > 0")
    critic_lr: float = _key(lambda v: v > 0, "learning rates must be > 0")
    alpha_lr: float = _key(lambda v: v > 0, "learning rates must be > 0")
    max_grad_norm: float = _key(lambda v: v >= 0, "must be >= 0 (0: no clipping)")
    fused: bool = no_check()
    bf16: bool = no_check()


@dataclass
class BufferConfig:
    size: int = at_least(1)
    batch_size: int = at_least(1)
    slice_len: int = at_least(1)


@dataclass
class HerConfig:
    enabled: bool = no_check()
    ratio: float = unit_interval()
    strategy: str = one_of(("future", "final", "episode"))


@dataclass
class MaskConfig:
    enabled: bool = no_check()
    in_loss: bool = no_check()


@dataclass
class LoggerConfig:
    backend: str = one_of(LOGGER_BACKENDS)
    exp_name: str = no_check()
    progress: bool = no_check()


@dataclass
class CheckpointConfig:
    every: int = at_least(1)
    every_min: float = at_least(0)
    save_buffer: bool = no_check()


#: ``demos.planner`` choices: the exact planner (up to 9-10 modules) or policy-guided beam
#: search with the policy of ``network.init_from`` (any module count the network serves).
DEMO_PLANNERS = ("exact", "search")


@dataclass
class DemosConfig:
    rows: int = _key(lambda v: v >= 0, "must be >= 0 (0: no demonstrations)")
    batch_fraction: float = no_check()  # checked with the batch size, when demos are on
    bc_weight: float = at_least(0)
    planner: str = one_of(DEMO_PLANNERS)
    beam_width: int = at_least(1)


@dataclass
class EvalConfig:
    goals: int = at_least(0)


@dataclass
class TrainConfig:
    seed: int = no_check()
    device: str = device_key()
    threads: int = threads_key()
    epochs: int = at_least(1)
    time_limit_min: float = at_least(0)
    gradient_steps_per_epoch: int = at_least(0)
    compile: bool = no_check()
    resume: Any = no_check()  # None or a run directory
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    her: HerConfig = field(default_factory=HerConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    demos: DemosConfig = field(default_factory=DemosConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


# --------------------------------------------------------------------------- evaluate.py


def _optional_int_at_least(low: int) -> Any:
    # Any, so that a quoted "3" from the command line is accepted and converted when checked.
    return _key(lambda v: v is None or _as_int(v) is not None and _as_int(v) >= low,
                f"must be null or an integer >= {low}")


def _as_int(value) -> int | None:
    try:
        return int(str(value))
    except ValueError:
        return None


@dataclass
class EvaluateConfig:
    """Schema of ``conf/evaluate.yaml``; see the comments there."""

    checkpoint: str = no_check()  # required; checked with its own message
    num_modules: Any = _optional_int_at_least(2)
    rounds: int = at_least(1)
    goals: int = at_least(1)
    max_steps: Any = _optional_int_at_least(1)
    seed: int = no_check()
    protocol: str = one_of(tuple(PROTOCOLS))
    goal_sampler: Any = _key(lambda v: v is None or v in GOAL_SAMPLERS, f"must be null (the protocol's) or one of {GOAL_SAMPLERS}")
    start: Any = _key(lambda v: v is None or v in START_SAMPLERS, f"must be null (the protocol's) or one of {START_SAMPLERS}")
    pairs_file: Any = no_check()
    modes: list[str] = _key(
        lambda v: len(v) >= 1 and all(m in MODES for m in v) and len(set(v)) == len(v),
        f"must be a non-empty list of distinct values from {MODES}",
    )
    beam_width: int = at_least(1)
    mask: Any = _key(lambda v: v in (None, True, False), "must be null (as trained), true or false")
    planner: bool = no_check()
    latency_goals: int = at_least(0)
    figures: bool = no_check()
    planner_figure: bool = no_check()
    example: Any = _optional_int_at_least(0)
    out_dir: Any = no_check()
    device: str = device_key()
    threads: int = threads_key()
    progress: bool = no_check()


# --------------------------------------------------------------------------- plan.py

#: ``plan.py method=...`` (as :data:`msrs_torchrl.planning.METHODS`).
PLAN_METHODS = ("auto", "exact", "bounded", "search", "rollout")
#: ``plan.py method=rollout``: how the policy picks each move (the modes of ``run_episodes``).
ROLLOUT_MODES = ("greedy", "loop_free", "guarded", "opening", "guarded_sampled", "opening_sampled")


@dataclass
class PlanConfig:
    """Schema of ``conf/plan.yaml``; see the comments there."""

    start: Any = no_check()  # required: a file or a named shape, checked with its own message
    goal: Any = no_check()  # required, likewise
    method: str = one_of(PLAN_METHODS)
    num_modules: Any = _optional_int_at_least(2)
    protocol: Any = _key(lambda v: v is None or v in PROTOCOLS, f"must be null (from the start) or one of {tuple(PROTOCOLS)}")
    checkpoint: Any = no_check()
    seed: int = no_check()
    beam_widths: Any = _key(lambda v: v is None or (len(v) >= 1 and all(isinstance(w, int) and w >= 1 for w in v)),
                            "must be null or a non-empty list of widths >= 1")
    beam_width: int = at_least(1)
    max_moves: Any = _optional_int_at_least(1)
    exact_fallback: bool = no_check()
    rollout_mode: str = one_of(ROLLOUT_MODES)
    rollout_tries: Any = _optional_int_at_least(1)
    shortcut: bool = no_check()
    weight: float = _key(lambda v: v >= 1, "must be >= 1 (the plan's bound: length <= weight x optimum)")
    out: Any = no_check()
    figure: Any = no_check()
    html: Any = no_check()
    threads: int = threads_key()


def register_configs() -> None:
    """Register the schemas as ``train_schema``, ``evaluate_schema`` and ``plan_schema`` for the
    YAML defaults lists."""
    store = ConfigStore.instance()
    store.store(name="train_schema", node=TrainConfig)
    store.store(name="evaluate_schema", node=EvaluateConfig)
    store.store(name="plan_schema", node=PlanConfig)
