"""Typed (structured) Hydra configuration for training and evaluation.

The dataclasses below are the schema: ``conf/config.yaml`` and the ``conf/modules/*.yaml``
presets are merged onto them, so a mistyped key or a value of the wrong type fails when
the configuration is composed. :func:`validate_config` then checks ranges and choices.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

__all__ = ["TrainConfig", "register_configs", "validate_config", "ConfigError", "quote_numeric_group_choices", "demo_batch_size"]


class ConfigError(ValueError):
    """A configuration value is out of range or not one of the allowed choices."""


@dataclass
class EnvConfig:
    num_modules: int = 4
    max_steps: int = 16
    goal_sampler: str = "growth"
    start: str = "line"
    episodes_per_goal: int = 10
    distance_scale: float = 40.0
    success_reward: float = 10.0
    noop_reward: float = -1.0


@dataclass
class CollectorConfig:
    episodes_per_epoch: int = 200
    init_random_frames: int = 0


@dataclass
class NetworkConfig:
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256, 256])
    layer_norm: bool = True
    inputs: str = "absolute"


@dataclass
class LossConfig:
    gamma: float = 0.98
    tau: float = 0.005
    target_entropy_weight: float = 0.1
    init_log_alpha: float = -2.0
    actor_update_every: int = 2
    target_update_every: int = 3


@dataclass
class OptimConfig:
    actor_lr: float = 9e-4
    critic_lr: float = 9e-4
    alpha_lr: float = 3e-4
    max_grad_norm: float = 0.0


@dataclass
class BufferConfig:
    size: int = 20_000_000
    batch_size: int = 512
    slice_len: int = 16


@dataclass
class HerConfig:
    enabled: bool = True
    ratio: float = 0.8
    strategy: str = "future"


@dataclass
class MaskConfig:
    enabled: bool = True
    in_loss: bool = True


@dataclass
class LoggerConfig:
    backend: str = "csv"
    exp_name: str = "msrs_sac"
    progress: bool = True


@dataclass
class CheckpointConfig:
    every: int = 50
    save_buffer: bool = False


@dataclass
class DemosConfig:
    rows: int = 0
    batch_fraction: float = 0.25
    bc_weight: float = 0.0


@dataclass
class EvalConfig:
    goals: int = 200


@dataclass
class TrainConfig:
    seed: int = 0
    device: str = "cpu"
    threads: int = 0
    epochs: int = 500
    gradient_steps_per_epoch: int = 40
    resume: Any = None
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


def register_configs() -> None:
    """Register the schema as ``train_schema`` for ``conf/config.yaml``'s defaults list."""
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)


_CHOICES = {
    "env.goal_sampler": ("growth", "uniform"),
    "env.start": ("line", "random"),
    "network.inputs": ("absolute", "relative"),
    "her.strategy": ("future", "final", "episode"),
    "logger.backend": ("csv", "tensorboard", "none"),
}


def validate_config(cfg: DictConfig | TrainConfig) -> None:
    """Raise :class:`ConfigError` naming the first out-of-range or unknown value."""
    c = OmegaConf.structured(cfg) if not isinstance(cfg, DictConfig) else cfg

    def check(ok: bool, key: str, rule: str) -> None:
        if not ok:
            raise ConfigError(f"invalid config value {key}={OmegaConf.select(c, key)!r}: {rule}")

    check(2 <= c.env.num_modules <= 16, "env.num_modules", "must be in [2, 16]")
    check(c.env.max_steps >= 1, "env.max_steps", "must be >= 1")
    check(c.env.episodes_per_goal >= 1, "env.episodes_per_goal", "must be >= 1")
    check(c.env.distance_scale > 0, "env.distance_scale", "must be > 0")
    check(c.collector.episodes_per_epoch >= 1, "collector.episodes_per_epoch", "must be >= 1")
    check(c.collector.init_random_frames >= 0, "collector.init_random_frames", "must be >= 0")
    check(c.epochs >= 1, "epochs", "must be >= 1")
    check(c.gradient_steps_per_epoch >= 0, "gradient_steps_per_epoch", "must be >= 0")
    check(c.threads >= 0, "threads", "must be >= 0 (0: torch's default)")
    check(len(c.network.hidden_sizes) >= 1 and all(h >= 1 for h in c.network.hidden_sizes),
          "network.hidden_sizes", "must be a non-empty list of positive sizes")
    check(0 < c.loss.gamma <= 1, "loss.gamma", "must be in (0, 1]")
    check(0 < c.loss.tau <= 1, "loss.tau", "must be in (0, 1]")
    check(c.loss.target_entropy_weight >= 0, "loss.target_entropy_weight", "must be >= 0")
    check(c.loss.actor_update_every >= 1, "loss.actor_update_every", "must be >= 1")
    check(c.loss.target_update_every >= 1, "loss.target_update_every", "must be >= 1")
    for key in ("actor_lr", "critic_lr", "alpha_lr"):
        check(c.optim[key] > 0, f"optim.{key}", "learning rates must be > 0")
    check(c.optim.max_grad_norm >= 0, "optim.max_grad_norm", "must be >= 0 (0: no clipping)")
    check(c.buffer.size >= 1, "buffer.size", "must be >= 1")
    check(c.buffer.batch_size >= 1, "buffer.batch_size", "must be >= 1")
    check(c.buffer.slice_len >= 1, "buffer.slice_len", "must be >= 1")
    check(c.buffer.slice_len <= c.env.max_steps, "buffer.slice_len",
          f"must be <= env.max_steps={c.env.max_steps} (slices are cut from one episode's row)")
    check(c.buffer.batch_size % c.buffer.slice_len == 0, "buffer.batch_size",
          f"must be a multiple of buffer.slice_len={c.buffer.slice_len}")
    check(0 <= c.her.ratio <= 1, "her.ratio", "must be in [0, 1]")
    check(c.demos.rows >= 0, "demos.rows", "must be >= 0 (0: no demonstrations)")
    check(c.demos.bc_weight >= 0, "demos.bc_weight", "must be >= 0")
    check(c.demos.bc_weight == 0 or c.demos.rows > 0, "demos.bc_weight",
          "behaviour cloning needs demonstrations: set demos.rows > 0")
    if c.demos.rows > 0:
        check(0 < c.demos.batch_fraction < 1, "demos.batch_fraction", "must be in (0, 1)")
        demo_batch = demo_batch_size(c.buffer.batch_size, c.buffer.slice_len, c.demos.batch_fraction)
        check(0 < demo_batch < c.buffer.batch_size, "demos.batch_fraction",
              f"must leave at least one slice of buffer.slice_len={c.buffer.slice_len} transitions for "
              f"the demonstrations and one for the agent's own data in buffer.batch_size={c.buffer.batch_size}")
    check(c.checkpoint.every >= 1, "checkpoint.every", "must be >= 1")
    check(c.eval.goals >= 0, "eval.goals", "must be >= 0")
    check(c.device == "cpu" or str(c.device).startswith(("cuda", "mps")), "device", "must be cpu, cuda[:i] or mps")
    for key, choices in _CHOICES.items():
        check(OmegaConf.select(c, key) in choices, key, f"must be one of {choices}")


def demo_batch_size(batch_size: int, slice_len: int, fraction: float) -> int:
    """Transitions of each batch drawn from the demonstrations: whole slices, rounded."""
    return int(round(fraction * batch_size / slice_len)) * slice_len


_NUMERIC_GROUP_CHOICE = re.compile(r"^(?P<prefix>\+{0,2}|~)(?P<group>modules)=(?P<choices>\d+(?:,\d+)*)$")


def quote_numeric_group_choices(argv: list[str]) -> list[str]:
    """Let users write ``modules=6`` (and ``-m modules=4,6``).

    Hydra's override parser reads ``6`` as an int and refuses ints as config group
    choices ("Config group override must be a string or a list"), so the presets'
    numeric names are quoted before Hydra sees them: ``modules=6`` -> ``modules='6'``.
    """
    out = []
    for arg in argv:
        match = _NUMERIC_GROUP_CHOICE.match(arg)
        if match:
            choices = ",".join(f"'{c}'" for c in match["choices"].split(","))
            arg = f"{match['prefix']}{match['group']}={choices}"
        out.append(arg)
    return out
