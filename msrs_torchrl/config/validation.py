"""Checks of composed configurations: the ranges the schema declares, keys it does not know,
and the rules that tie several keys together. Each problem is one :class:`ConfigError` line."""

from __future__ import annotations

import dataclasses

from omegaconf import DictConfig, OmegaConf

from msrs_torchrl.config.schema import PROTOCOLS, EvaluateConfig, TrainConfig

__all__ = ["ConfigError", "validate_config", "validate_evaluate_config", "demo_batch_size"]


class ConfigError(ValueError):
    """A configuration value is out of range, not one of the allowed choices, or unknown."""


def _as_dictconfig(cfg, schema) -> DictConfig:
    return cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg if cfg is not None else schema)


def _check_schema(cfg: DictConfig, schema, prefix: str = "") -> None:
    """Every key known to ``schema`` (a dataclass) and every value inside its declared range."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key in cfg.keys():
        if key not in fields:
            raise ConfigError(f"unknown config key {prefix}{key}: the schema has no such key (added with +{prefix}{key}=...?)")
    for name, spec in fields.items():
        if name not in cfg:
            raise ConfigError(f"config key {prefix}{name} has no value (removed with ~{prefix}{name}?)")
        value = OmegaConf.select(cfg, name, throw_on_missing=False)
        if OmegaConf.is_missing(cfg, name):
            raise ConfigError(f"config key {prefix}{name} has no value")
        if isinstance(value, DictConfig):  # a nested group: its dataclass is the field's factory
            _check_schema(value, spec.default_factory, f"{prefix}{name}.")
            continue
        check = spec.metadata.get("check")
        if check is not None:
            plain = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
            if not check(plain):
                raise ConfigError(f"invalid config value {prefix}{name}={plain!r}: {spec.metadata['rule']}")


def validate_config(cfg: DictConfig | TrainConfig) -> None:
    """Raise :class:`ConfigError` naming the first unknown key, missing or out-of-range value."""
    c = _as_dictconfig(cfg, TrainConfig)
    _check_schema(c, TrainConfig)

    def check(ok: bool, key: str, rule: str) -> None:
        if not ok:
            raise ConfigError(f"invalid config value {key}={OmegaConf.select(c, key)!r}: {rule}")

    check(c.buffer.slice_len <= c.env.max_steps, "buffer.slice_len",
          f"must be <= env.max_steps={c.env.max_steps} (slices are cut from one episode's row)")
    check(c.buffer.batch_size % c.buffer.slice_len == 0, "buffer.batch_size",
          f"must be a multiple of buffer.slice_len={c.buffer.slice_len}")
    check(not c.collector.sync or c.collector.episodes_per_epoch % c.collector.workers == 0, "collector.workers",
          f"must divide collector.episodes_per_epoch={c.collector.episodes_per_epoch} (each worker steps an equal share)")
    check(c.network.width % c.network.heads == 0, "network.heads",
          f"must divide network.width={c.network.width} (attention heads split the token width)")
    check(c.demos.bc_weight == 0 or c.demos.rows > 0, "demos.bc_weight",
          "behaviour cloning needs demonstrations: set demos.rows > 0")
    if c.demos.rows > 0:
        check(c.demos.planner != "search" or bool(c.network.init_from), "demos.planner",
              "search needs a policy to search with: set network.init_from")
        check(0 < c.demos.batch_fraction < 1, "demos.batch_fraction", "must be in (0, 1)")
        demo_batch = demo_batch_size(c.buffer.batch_size, c.buffer.slice_len, c.demos.batch_fraction)
        check(0 < demo_batch < c.buffer.batch_size, "demos.batch_fraction",
              f"must leave at least one slice of buffer.slice_len={c.buffer.slice_len} transitions for "
              f"the demonstrations and one for the agent's own data in buffer.batch_size={c.buffer.batch_size}")


def demo_batch_size(batch_size: int, slice_len: int, fraction: float) -> int:
    """Transitions of each batch drawn from the demonstrations: whole slices, rounded."""
    return int(round(fraction * batch_size / slice_len)) * slice_len


def validate_evaluate_config(cfg) -> dict:
    """Check an :class:`EvaluateConfig` (or its DictConfig); return it as a plain dict with
    ``num_modules``, ``max_steps`` and ``example`` as ints or None, and ``start`` and
    ``goal_sampler`` filled in from ``protocol`` where null. Raises ``ConfigError``."""
    c = _as_dictconfig(cfg, EvaluateConfig)
    if OmegaConf.is_missing(c, "checkpoint") or c.checkpoint in (None, ""):
        raise ConfigError("no checkpoint given: run `python evaluate.py checkpoint=<policy.pt or checkpoints/last.pt>`")
    _check_schema(c, EvaluateConfig)
    plain = OmegaConf.to_container(c, resolve=True)
    for key in ("num_modules", "max_steps", "example"):
        plain[key] = None if plain[key] is None else int(str(plain[key]))
    start, goal_sampler = PROTOCOLS[plain["protocol"]]
    plain["start"] = plain["start"] or start
    plain["goal_sampler"] = plain["goal_sampler"] or goal_sampler
    return plain
