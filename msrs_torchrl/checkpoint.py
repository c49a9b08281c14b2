"""Checkpoints: the one file format of this project, written atomically, read with clear errors.

Two kinds share the format (``format == CHECKPOINT_FORMAT``, a ``config`` and the ``actor``'s
weights): a *policy file* (``policy.pt``: what :func:`load_policy` needs) and a *training
checkpoint* (``checkpoints/last.pt``: also the loss, the optimisers, the counters and the
random states, so :func:`restore_training_state` continues a run where it stopped).

A run's directory keeps two training checkpoints, ``checkpoints/last.pt`` and the one before it,
``checkpoints/previous.pt`` (rotated when a new one is written), so that a resume still has a
good checkpoint when the newest is unreadable (:func:`find_resume_checkpoint`).
"""

from __future__ import annotations

import copy
import errno
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase

from msrs_torchrl import lattice
from msrs_torchrl.networks import actor_network, build_network, make_actor, serves_any_module_count

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "Counters",
    "atomic_save",
    "atomic_write_text",
    "policy_state",
    "save_checkpoint",
    "load_checkpoint",
    "find_resume_checkpoint",
    "restore_training_state",
    "restore_random_state",
    "save_buffer",
    "prune_buffers",
    "buffer_dir_of",
    "initialise_from",
    "load_policy",
    "policy_from_state",
]

CHECKPOINT_FORMAT = "msrs-torchrl/checkpoint-v1"

#: The checkpoint before ``last.pt`` in a run's ``checkpoints/`` (kept by :func:`save_checkpoint`).
PREVIOUS_NAME = "previous.pt"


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


def _write_file(obj, path: Path) -> None:
    """``torch.save`` to ``path`` and flush it to the disk (the one place bytes are written)."""
    torch.save(obj, path)
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`atomic_save` for text (a JSON of results, a history): whole or not at all, so a
    stop while writing leaves the previous file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_save(obj, path: Path, previous: Path | None = None) -> None:
    """Write ``obj`` next to ``path`` and rename it into place: no torn file on a crash, and
    ``path`` untouched when the write fails (a full disk). ``previous``: the file ``path``
    held is kept there (hard-linked, so some good file always has each name)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        _write_file(obj, tmp)
        if previous is not None and path.exists():
            _keep_as(path, Path(previous))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _keep_as(path: Path, previous: Path) -> None:
    """``previous`` becomes the file at ``path`` (which stays), atomically."""
    link = previous.with_name(f".{previous.name}.{os.getpid()}.link")
    try:
        if link.exists():
            link.unlink()
        os.link(path, link)
        os.replace(link, previous)
    except OSError:  # no hard links here (some network or FAT file systems): move it instead
        if link.exists():
            link.unlink()
        os.replace(path, previous)


def policy_state(cfg: DictConfig, network: torch.nn.Module) -> dict:
    """A policy file's content: the actor's weights and the resolved config."""
    return {
        "format": CHECKPOINT_FORMAT,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "actor": {k: v.detach().cpu() for k, v in network.state_dict().items()},
    }


def env_state(env) -> dict:
    """What an ``MSRSEnv`` carries from one collector batch to the next besides its generator:
    each environment's goal and how many episodes it has played on it (episodes restart at
    every batch; goals last ``episodes_per_goal`` episodes)."""
    return {key: getattr(env, f"_{key}").clone() for key in ("goals", "episodes_on_goal") if hasattr(env, f"_{key}")}


def buffer_rng_state(buffer) -> dict:
    """A replay buffer's sampling generator and its transforms' state (the HER relabelling
    generator): small, saved in every checkpoint (the buffer's content only with
    ``checkpoint.save_buffer``)."""
    rng = getattr(buffer, "_rng", None)
    return {"sampler": None if rng is None else rng.get_state(), "transform": buffer._transform.state_dict(),
            "capacity": buffer.storage.max_size}


def save_checkpoint(path: Path, cfg: DictConfig, network: torch.nn.Module, loss, optimizers: dict,
                    counters: Counters, env, collector=None, buffers: dict | None = None,
                    buffer_dir: str | None = None) -> None:
    """A training checkpoint: the policy file plus the loss (critics, targets, alpha), the
    optimisers, the counters, the random states of torch, of ``env`` (and its goals), of the
    replay ``buffers`` (their sampling and relabelling generators) and the ``collector``'s
    next trajectory id. ``buffer_dir``: the folder of ``checkpoints/`` that holds the replay
    buffer saved with it. The file it replaces becomes ``previous.pt`` beside it.

    A failed write (a full disk) raises ``OSError`` naming the file; the checkpoints already
    there are left as they were."""
    path = Path(path)
    state = policy_state(cfg, network)
    pool = getattr(collector, "_traj_pool_val", None)
    state.update(
        loss={k: v.detach().cpu() for k, v in loss.state_dict().items()},
        optimizers={name: opt.state_dict() for name, opt in optimizers.items()},
        counters=asdict(counters),
        rng={
            "torch": torch.get_rng_state(),
            "env": env.get_rng_state(),
            "buffers": {name: buffer_rng_state(b) for name, b in (buffers or {}).items() if b is not None},
        },
        env=env_state(env),
        collector={"traj_pool": pool.state_dict()} if pool is not None else {},
        buffer_dir=buffer_dir,
        saved_at=time.time(),
    )
    try:
        atomic_save(state, path, previous=path.with_name(PREVIOUS_NAME))
    except OSError as err:
        reason = os.strerror(err.errno) if err.errno else str(err)
        raise OSError(
            f"could not write the checkpoint of epoch {counters.epoch} to {path}: {reason}"
            + (f" (errno {errno.errorcode.get(err.errno, err.errno)})" if err.errno else "")
        ) from err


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
    if not serves_any_module_count(kind) and their_n != num_modules:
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
        critics_from_actor(loss, network)
        return f"actor of {path} ({their_n} modules); critics and target critics from its logits x alpha"
    except (RuntimeError, ValueError, KeyError) as err:
        raise CheckpointError(f"network.init_from={path}: its weights do not fit this run's networks: {err}") from err


def critics_from_actor(loss, network: torch.nn.Module) -> None:
    """Start the twin critics and their targets as ``alpha x`` the actor's logits.

    For a policy file, which holds no critics: under soft Q-learning the policy is
    ``softmax(Q / alpha)``, so ``Q(s, a) = alpha * logit(s, a) + c(s)``, and critics started
    this way rank the actions as the transferred policy does; the critics then learn ``c(s)``
    and corrections from data. Critics started from nothing instead rate the actions the
    policy never took at random, and the first actor updates follow them: a 10-module policy
    continued at 14 modules with fresh critics fell from 88% to 0% training success within
    two epochs of actor updates (``loss.actor_warmup_steps=800`` of critic-only steps before
    did not prevent it). Critics started this way did not prevent it either (with 400
    warm-up steps; at ``optim.actor_lr=1e-4`` it only came slower): that stage still wants a
    training checkpoint with trained critics.
    """
    scaled = copy.deepcopy(network).scale_output_(float(loss.log_alpha.detach().exp()))
    values = scaled.state_dict()
    current = loss.state_dict()
    update = {}
    for key, value in current.items():
        for prefix in ("qvalue_network_params.module.", "target_qvalue_network_params.module."):
            if key.startswith(prefix):
                update[key] = values[key.removeprefix(prefix)].expand_as(value).clone()
    loss.load_state_dict({**current, **update}, strict=True)


def save_buffer(buffer, checkpoints: Path, epoch: int) -> str:
    """Dump a replay buffer into ``checkpoints/buffer-<epoch>/`` (before the checkpoint that
    names it is written: a crash while dumping leaves the older pair intact); returns the
    folder's name."""
    name = f"buffer-{epoch:06d}"
    target = Path(checkpoints) / name
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        shutil.rmtree(target)
    buffer.dumps(str(target))
    return name


def prune_buffers(checkpoints: Path, keep: set) -> None:
    """Delete the saved buffers of ``checkpoints/`` but those in ``keep`` (the ones
    ``last.pt`` and ``previous.pt`` name)."""
    for folder in Path(checkpoints).glob("buffer*"):
        if folder.is_dir() and folder.name not in keep:
            shutil.rmtree(folder, ignore_errors=True)


def buffer_dir_of(state: dict) -> str | None:
    """The buffer folder saved with a checkpoint (``buffer`` for checkpoints written before
    buffers were named by epoch)."""
    return state["buffer_dir"] if "buffer_dir" in state else "buffer"


def restore_training_state(state: dict, loss, optimizers: dict, env=None) -> Counters:
    """Load a training checkpoint's loss and optimisers into a freshly built run (same
    config); returns its counters. With ``env``, also the random states
    (:func:`restore_random_state`, which a run calls once its collector exists)."""
    loss.load_state_dict(state["loss"])
    for name, opt in optimizers.items():
        opt.load_state_dict(state["optimizers"][name])
    if env is not None:
        restore_random_state(state, env)
    return Counters(**state["counters"])


def restore_random_state(state: dict, env, collector=None, buffers: dict | None = None) -> None:
    """Put back what :func:`save_checkpoint` stored of the random streams: torch's, ``env``'s
    generator, goals and goal counters, the ``buffers``' generators and the ``collector``'s
    next trajectory id (what a checkpoint lacks, an older one, stays as built). Call it
    after the collector is built: building one resets the environment."""
    torch.set_rng_state(state["rng"]["torch"])
    env.set_rng_state(state["rng"]["env"])
    for key, value in state.get("env", {}).items():
        getattr(env, f"_{key}").copy_(value)
    for name, saved in state["rng"].get("buffers", {}).items():
        buffer = (buffers or {}).get(name)
        if buffer is None:
            continue
        if saved["sampler"] is not None:
            generator = torch.Generator()
            generator.set_state(saved["sampler"])
            buffer.set_rng(generator)
        buffer._transform.load_state_dict(saved["transform"])
    pool = state.get("collector", {}).get("traj_pool")
    if pool is not None and getattr(collector, "_traj_pool_val", None) is not None:
        collector._traj_pool_val.load_state_dict(pool)


def find_resume_checkpoint(run_dir) -> tuple[dict, Path, str | None]:
    """The training checkpoint a resume of ``run_dir`` continues from: ``checkpoints/last.pt``,
    or ``previous.pt`` when the last one is unreadable or missing (a note then says so).
    Raises ``FileNotFoundError`` saying why a run has no checkpoint (it stopped before its
    first one, or the directory holds no run), or :class:`CheckpointError` for an unusable
    file with no good one beside it."""
    run_dir = Path(run_dir)
    last = run_dir / "checkpoints" / "last.pt"
    previous = last.with_name(PREVIOUS_NAME)
    try:
        return load_checkpoint(last, training=True), last, None
    except FileNotFoundError:
        if not previous.exists():
            raise FileNotFoundError(_no_checkpoint_reason(run_dir, last)) from None
        problem, first_error = "is missing", None
    except CheckpointError as err:
        if not previous.exists():
            raise
        problem, first_error = f"is unusable ({err})", err
    try:
        state = load_checkpoint(previous, training=True)
    except (FileNotFoundError, CheckpointError):
        if first_error is None:  # last.pt missing, previous.pt bad: that is the error to see
            raise
        raise first_error from None
    note = f"{last} {problem}; resuming from {previous} (epoch {state['counters']['epoch']})"
    return state, previous, note


def _no_checkpoint_reason(run_dir: Path, last: Path) -> str:
    """Why ``run_dir`` has no checkpoint, from what the run left: its config and its CSV logs."""
    config = run_dir / ".hydra" / "config.yaml"
    if not config.exists():
        return f"checkpoint not found: {last} ({run_dir} holds no training run: no .hydra/config.yaml)"
    try:
        cfg = OmegaConf.load(config)
        every = OmegaConf.select(cfg, "checkpoint.every")
        every_min = OmegaConf.select(cfg, "checkpoint.every_min")
        exp_name = OmegaConf.select(cfg, "logger.exp_name") or "msrs_sac"
    except Exception:  # a damaged record still gets the short answer
        every = every_min = None
        exp_name = "msrs_sac"
    frames = run_dir / str(exp_name) / "scalars" / "frames.csv"
    progress = "before its first epoch"
    if frames.exists():
        lines = [line for line in frames.read_text().splitlines() if line.strip()]
        minutes = max(0.0, (frames.stat().st_mtime - config.stat().st_mtime) / 60)
        if lines:
            progress = f"at epoch {int(float(lines[-1].split(',')[0]))}, {minutes:.1f} min after it started"
    rules = []
    if every:
        rules.append(f"every {every} epochs")
    if every_min:
        rules.append(f"every {every_min:g} min")
    schedule = f"checkpoints come {' or '.join(rules)}, at the end and on Ctrl-C or SIGTERM" if rules else ""
    return (f"no checkpoint yet in {run_dir}: the run stopped {progress}, before its first checkpoint"
            + (f" ({schedule})" if schedule else "") + "; start it again without resume=")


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
    if num_modules is not None and trained_n != num_modules and not serves_any_module_count(kind):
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
