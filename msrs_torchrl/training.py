"""Factories and the training loop for goal-conditioned discrete SAC with HER and masking.

``train.py`` calls these in a fixed order (logger, seed, env, model, loss, buffer,
optimisers, collector, loop), as TorchRL's sota-implementations do.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import ActionMask, Compose, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import DiscreteSACLoss, SoftUpdate

from msrs_torchrl.config import demo_batch_size
from msrs_torchrl.demonstrations import collect_demonstrations
from msrs_torchrl.env import MSRSEnv
from msrs_torchrl.her import HindsightRelabel
from msrs_torchrl.models import make_actor, make_qvalue

__all__ = [
    "make_env",
    "make_models",
    "make_loss",
    "make_buffer",
    "make_demo_buffer",
    "make_optimizers",
    "make_collector",
    "Counters",
    "save_checkpoint",
    "load_checkpoint",
    "atomic_save",
    "policy_state",
    "tag_rows",
    "CHECKPOINT_FORMAT",
]

CHECKPOINT_FORMAT = "msrs-torchrl/checkpoint-v1"


def make_env(cfg: DictConfig, num_envs: int, seed: int, device: str = "cpu") -> TransformedEnv:
    """``MSRSEnv`` with TorchRL's ``ActionMask`` (when masking) and an episode-reward sum."""
    e = cfg.env
    base = MSRSEnv(
        num_modules=e.num_modules,
        batch_size=(num_envs,),
        max_steps=e.max_steps,
        goal_sampler=e.goal_sampler,
        start=e.start,
        episodes_per_goal=e.episodes_per_goal,
        distance_scale=e.distance_scale,
        success_reward=e.success_reward,
        noop_reward=e.noop_reward,
        # Without the mask the agent may pick forbidden moves: they do nothing and cost
        # the no-op reward (the paper's ablation).
        invalid_action="raise" if cfg.mask.enabled else "noop",
        device=device,
        seed=seed,
    )
    transforms = [ActionMask()] if cfg.mask.enabled else []
    transforms.append(RewardSum())
    return TransformedEnv(base, Compose(*transforms))


def make_models(cfg: DictConfig, action_spec, device: str = "cpu"):
    """The collection policy, the actor the loss trains (same network), and one Q network."""
    n = cfg.env.num_modules
    num_actions = action_spec.space.n
    kwargs = dict(hidden_sizes=tuple(cfg.network.hidden_sizes), layer_norm=cfg.network.layer_norm, inputs=cfg.network.inputs)
    policy = make_actor(n, num_actions, action_spec, masked=cfg.mask.enabled, **kwargs)
    network = policy.module[0].module  # the GoalConditionedMLP behind the logits
    # The published code masks only while collecting (mask.in_loss=false): the loss then
    # sees an unmasked actor that shares the policy's network.
    masked_loss = cfg.mask.enabled and cfg.mask.in_loss
    loss_actor = policy if masked_loss or not cfg.mask.enabled else make_actor(
        n, num_actions, action_spec, masked=False, module=network, **kwargs
    )
    qvalue = make_qvalue(n, num_actions, **kwargs)
    return policy.to(device), loss_actor.to(device), qvalue.to(device)


def make_loss(cfg: DictConfig, loss_actor, qvalue, num_actions: int, device: str = "cpu"):
    loss = DiscreteSACLoss(
        actor_network=loss_actor,
        qvalue_network=qvalue,
        action_space="categorical",
        num_actions=num_actions,
        num_qvalue_nets=2,
        loss_function="l2",
        alpha_init=math.exp(cfg.loss.init_log_alpha),
        target_entropy_weight=cfg.loss.target_entropy_weight,
        delay_qvalue=True,
    )
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    loss = loss.to(device)  # log alpha and the target copies too, before SoftUpdate links them
    updater = SoftUpdate(loss, tau=cfg.loss.tau)
    return loss, updater


ROW_KEY = "row_id"


def make_buffer(
    cfg: DictConfig, reward_fn, total_frames: int, seed: int, batch_size: int | None = None
) -> TensorDictReplayBuffer:
    """Slices of collector rows, relabelled by :class:`HindsightRelabel` (ratio 0 without HER).

    The collector resets every environment at the start of each epoch, so each stored row
    (one environment's ``max_steps`` steps of one epoch, tagged with ``row_id``) begins an
    episode. The sampler cuts fixed-length slices out of rows, so every batch holds exactly
    ``batch_size`` transitions; the transform keeps each relabelled goal inside its own
    episode (trajectory ids and done flags) and at or after the sampled step.
    """
    batch_size = cfg.buffer.batch_size if batch_size is None else batch_size
    capacity = int(min(cfg.buffer.size, max(total_frames, batch_size)))
    relabel = HindsightRelabel(
        reward_fn,
        her_ratio=cfg.her.ratio if cfg.her.enabled else 0.0,
        strategy=cfg.her.strategy,
        traj_key=("collector", "traj_ids"),
        generator=torch.Generator().manual_seed(seed + 3),
    )
    sampler = SliceSampler(
        slice_len=cfg.buffer.slice_len,
        traj_key=ROW_KEY,
        strict_length=True,
        truncated_key=None,  # keep the environment's own done / truncated flags (see her.py)
        cache_values=True,
    )
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity),
        sampler=sampler,
        batch_size=batch_size,
        transform=relabel,
        generator=torch.Generator().manual_seed(seed + 2),
    )


def make_demo_buffer(cfg: DictConfig, reward_fn, seed: int) -> tuple[TensorDictReplayBuffer | None, dict]:
    """A replay buffer filled with ``demos.rows`` rows of exact-planner play (None when off).

    The demonstrations are collected like the agent's own batches (a new goal for every
    episode, from the configured start), stored whole (they are never overwritten) and
    relabelled by the same HER transform. Returns the buffer and collection statistics.
    """
    rows = cfg.demos.rows
    if not rows:
        return None, {}
    demo_cfg = cfg.copy()
    demo_cfg.env.episodes_per_goal = 1  # as many distinct goals as possible
    env = make_env(demo_cfg, rows, seed=seed)
    start = time.perf_counter()
    data = collect_demonstrations(env, cfg.env.max_steps)
    seconds = time.perf_counter() - start
    env.close()
    frames = data.numel()
    buffer = make_buffer(
        cfg, reward_fn, frames, seed + 5,
        batch_size=demo_batch_size(cfg.buffer.batch_size, cfg.buffer.slice_len, cfg.demos.batch_fraction),
    )
    buffer.extend(tag_rows(data, 0).reshape(-1))
    done = data["next", "done"].squeeze(-1)
    stats = {
        "demo_frames": frames,
        "demo_episodes": int(done.sum()),
        "demo_success_rate": float(data["next", "terminated"].squeeze(-1)[done].float().mean()) if done.any() else 0.0,
        "demo_collection_s": seconds,
    }
    return buffer, stats


def tag_rows(data, epoch: int):
    """Give every row of a ``[B, T]`` collector batch an id unique over the run."""
    rows = torch.arange(data.shape[0], dtype=torch.int64) + epoch * data.shape[0]
    data.set(ROW_KEY, rows[:, None].expand(data.shape).clone())
    return data


def make_optimizers(cfg: DictConfig, loss: DiscreteSACLoss) -> dict[str, torch.optim.Optimizer]:
    return {
        "actor": torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()), lr=cfg.optim.actor_lr),
        "critic": torch.optim.Adam(list(loss.qvalue_network_params.flatten_keys().values()), lr=cfg.optim.critic_lr),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.optim.alpha_lr),
    }


def make_collector(cfg: DictConfig, env, policy, epochs: int, device: str = "cpu", random_frames: int = 0) -> Collector:
    frames_per_batch = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    return Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=frames_per_batch * epochs,
        init_random_frames=random_frames or None,
        exploration_type=ExplorationType.RANDOM,
        # Every epoch starts fresh episodes (as the published code does), so a stored row
        # never continues an episode from an earlier batch.
        reset_at_each_iter=True,
        policy_device=device,
        env_device="cpu",
        storing_device="cpu",
        auto_register_policy_transforms=False,
    )


@dataclass
class Counters:
    epoch: int = 0
    frames: int = 0
    gradient_steps: int = 0
    actor_updates: int = 0
    wall_time: float = 0.0


def atomic_save(obj, path: Path) -> None:
    """Write ``obj`` next to ``path`` and rename it into place: no torn file on a crash."""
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
    """What :func:`msrs_torchrl.load_policy` needs: the actor's weights and the config."""
    return {
        "format": CHECKPOINT_FORMAT,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "actor": {k: v.detach().cpu() for k, v in network.state_dict().items()},
    }


def save_checkpoint(
    path: Path,
    cfg: DictConfig,
    network: torch.nn.Module,
    loss: DiscreteSACLoss,
    optimizers: dict,
    counters: Counters,
    env_generator: torch.Generator,
) -> None:
    state = policy_state(cfg, network)
    state.update(
        loss={k: v.detach().cpu() for k, v in loss.state_dict().items()},
        optimizers={name: opt.state_dict() for name, opt in optimizers.items()},
        counters=counters.__dict__.copy(),
        rng={
            "torch": torch.get_rng_state(),
            "env": env_generator.get_state(),
        },
    )
    atomic_save(state, Path(path))


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, or not one of ours."""


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint or a policy file written by this project, with clear errors."""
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
    for key in ("config", "actor"):
        if key not in state:
            raise CheckpointError(f"checkpoint {path} has no {key!r} entry")
    return state


def training_stats(data) -> dict[str, float]:
    """Success rate and episode reward over the episodes that ended in a collected batch."""
    done = data["next", "done"].squeeze(-1)
    episodes = int(done.sum())
    stats = {"episodes": float(episodes)}
    if episodes:
        stats["success_rate"] = float(data["next", "terminated"].squeeze(-1)[done].float().mean())
        stats["episode_reward"] = float(data["next", "episode_reward"].squeeze(-1)[done].mean())
    return stats


class Timer:
    def __init__(self):
        self.start = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.start
