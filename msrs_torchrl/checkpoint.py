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
        n = int(cfg["env"]["num_modules"])
        network = build_network(n, lattice.num_actions(n), cfg["network"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path}: its config lacks or mangles {err}") from err
    if num_modules is not None and n != num_modules:
        raise ValueError(f"checkpoint {path} was trained for {n} modules, but {num_modules} modules were asked for")
    policy = make_actor(n, lattice.num_actions(n), masked=masked, module=network)
    try:
        actor_network(policy).load_state_dict(state["actor"])
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {path}: actor weights do not fit its config: {err}") from err
    policy.config = cfg
    policy.num_modules = n
    return policy.to(device).eval()
