"""Checkpoints: the one file format of this project, written atomically, read with clear errors.

Two kinds share the format (``format == CHECKPOINT_FORMAT``, a ``config`` and the ``actor``'s
weights): a *policy file* (``policy.pt``: what :func:`load_policy` needs) and a *training
checkpoint* (``checkpoints/last.pt``: also the loss, the optimisers, the counters and the
random states, so :func:`restore_training_state` continues a run where it stopped).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase

from msrs_torchrl import lattice
from msrs_torchrl.networks import actor_network, build_network, make_actor

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "Counters",
    "atomic_save",
    "policy_state",
    "save_checkpoint",
    "load_checkpoint",
    "restore_training_state",
    "initialise_from",
    "load_policy",
    "policy_from_state",
]

CHECKPOINT_FORMAT = "msrs-torchrl/checkpoint-v1"


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, or not one of ours."""


@dataclass
class Counters:
    """Progress of a training run, stored in its checkpoints."""

    epoch: int = 0
    frames: int = 0
    gradient_steps: int = 0
    actor_updates: int = 0
    wall_time: float = 0.0


def atomic_save(obj, path: Path) -> None:
    """Write ``obj`` next to ``path`` and rename it into place: no torn file on a crash."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(obj, tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def policy_state(cfg: DictConfig, network: torch.nn.Module) -> dict:
    """A policy file's content: the actor's weights and the resolved config."""
    return {
        "format": CHECKPOINT_FORMAT,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "actor": {k: v.detach().cpu() for k, v in network.state_dict().items()},
    }


def save_checkpoint(path: Path, cfg: DictConfig, network: torch.nn.Module, loss, optimizers: dict,
                    counters: Counters, env) -> None:
    """A training checkpoint: the policy file plus the loss (critics, targets, alpha), the
    optimisers, the counters and the random states of torch and of ``env``."""
    state = policy_state(cfg, network)
    state.update(
        loss={k: v.detach().cpu() for k, v in loss.state_dict().items()},
        optimizers={name: opt.state_dict() for name, opt in optimizers.items()},
        counters=asdict(counters),
        rng={"torch": torch.get_rng_state(), "env": env.get_rng_state()},
    )
    atomic_save(state, Path(path))


def load_checkpoint(path: str | os.PathLike, training: bool = False) -> dict:
    """Load a policy file or training checkpoint written by this project, with clear errors
    (``FileNotFoundError``, or :class:`CheckpointError` naming the problem). ``training=True``
    refuses a policy file (it cannot be resumed)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.is_dir():
        raise CheckpointError(f"checkpoint path is a directory, not a file: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises several types for truncated or foreign files
        raise CheckpointError(f"checkpoint {path} is corrupt or not a torch file: {err}") from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not an msrs-torchrl checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    required = ("config", "actor") + (("loss", "optimizers", "counters", "rng") if training else ())
    for key in required:
        if key not in state:
            if training and key == "loss":
                raise CheckpointError(f"{path} is a policy file, not a training checkpoint")
            raise CheckpointError(f"checkpoint {path} has no {key!r} entry")
    return state


def initialise_from(path, loss, network: torch.nn.Module, num_modules: int, kind: str) -> str:
    """Start a new run from another run's networks (``network.init_from``): the actor of a
    policy file (into ``network``, the run's actor network), or the actor, critics and
    target critics of a training checkpoint (into ``loss``); alpha, the optimisers and the
    counters start afresh. A module-factorised network may come from a run at another module
    count (a curriculum over n); an MLP's shapes depend on n, so it must come from the same
    n. Returns what was loaded, for the log."""
    state = load_checkpoint(path)
    cfg = state["config"]
    their_kind = cfg.get("network", {}).get("kind", "mlp")
    their_n = int(cfg["env"]["num_modules"])
    if their_kind != kind:
        raise ValueError(f"network.init_from={path}: a {their_kind} network cannot start a network.kind={kind} run")
    if kind != "factorised" and their_n != num_modules:
        raise ValueError(
            f"network.init_from={path}: an {kind} network trained for {their_n} modules cannot start a "
            f"{num_modules}-module run (its sizes depend on n; network.kind=factorised does not)"
        )
    try:
        if "loss" in state:
            networks = {k: v for k, v in state["loss"].items() if "network_params" in k}
            loss.load_state_dict({**loss.state_dict(), **networks}, strict=True)
            return f"actor, critics and target critics of {path} ({their_n} modules)"
        network.load_state_dict(state["actor"])
        return f"actor of {path} ({their_n} modules)"
    except (RuntimeError, ValueError, KeyError) as err:
        raise CheckpointError(f"network.init_from={path}: its weights do not fit this run's networks: {err}") from err


def restore_training_state(state: dict, loss, optimizers: dict, env) -> Counters:
    """Load a training checkpoint's loss, optimisers and random states into a freshly built
    run (same config); returns its counters."""
    loss.load_state_dict(state["loss"])
    for name, opt in optimizers.items():
        opt.load_state_dict(state["optimizers"][name])
    torch.set_rng_state(state["rng"]["torch"])
    env.set_rng_state(state["rng"]["env"])
    return Counters(**state["counters"])


def load_policy(path, device: str = "cpu", num_modules: int | None = None, masked: bool = True) -> TensorDictModuleBase:
    """A trained policy from a checkpoint or policy file, as a TensorDict module.

    It reads ``positions``, ``desired_goal`` and ``action_mask`` (batched) and writes
    ``action``: sampled under ``ExplorationType.RANDOM`` and the most probable valid action
    under ``ExplorationType.DETERMINISTIC`` (``torchrl.envs.utils.set_exploration_type``).
    The resolved training config is attached as ``policy.config`` (a dict). Pass
    ``num_modules`` to check that the checkpoint was trained for that many modules.
    ``masked=False`` gives the unmasked actor (reads no ``action_mask``; it may pick
    forbidden moves), for policies trained without the mask.

    Raises ``FileNotFoundError`` for a missing file, :class:`CheckpointError` (a
    ``ValueError``) for a corrupt or foreign file, and ``ValueError`` naming both counts for
    a module-count mismatch.
    """
    return policy_from_state(load_checkpoint(path), path, device, num_modules, masked)


def policy_from_state(
    state: dict, path="<checkpoint>", device: str = "cpu", num_modules: int | None = None, masked: bool = True
) -> TensorDictModuleBase:
    """:func:`load_policy` for a checkpoint dict already read by :func:`load_checkpoint`."""
    cfg = state["config"]
    try:
        trained_n = int(cfg["env"]["num_modules"])
        kind = cfg["network"].get("kind", "mlp")
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {path}: its config lacks or mangles {err}") from err
    if num_modules is not None and trained_n != num_modules and kind != "factorised":
        raise ValueError(f"checkpoint {path} was trained for {trained_n} modules, but {num_modules} modules were asked for")
    # A module-factorised network's weights do not depend on n: it runs at any module count.
    n = trained_n if num_modules is None else int(num_modules)
    try:
        network = build_network(n, lattice.num_actions(n), cfg["network"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path}: its config lacks or mangles {err}") from err
    policy = make_actor(n, lattice.num_actions(n), masked=masked, module=network)
    try:
        actor_network(policy).load_state_dict(state["actor"])
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {path}: actor weights do not fit its config: {err}") from err
    policy.config = cfg
    policy.num_modules = n
    policy.trained_num_modules = trained_n
    return policy.to(device).eval()
