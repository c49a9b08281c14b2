"""Factories of a training run, from its config: environment, networks, loss, replay buffers,
optimisers, collector. :func:`msrs_torchrl.training.train` calls them in TorchRL's
sota-implementations order (logger, seed, env, model, loss, buffer, optimisers, collector, loop).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import os
import time

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import ActionMask, Compose, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import SoftUpdate

from msrs_torchrl.config import demo_batch_size
from msrs_torchrl.envs import GoalReward, MSRSEnv, invalid_action_mode
from msrs_torchrl.networks import build_network, make_actor, make_qvalue
from msrs_torchrl.training.buffers import ROW_KEY, make_her_replay_buffer, tag_rows
from msrs_torchrl.training.demonstrations import collect_demonstrations, search_planner
from msrs_torchrl.training.sac_loss import LeanDiscreteSACLoss

log = logging.getLogger("train")

__all__ = [
    "make_env",
    "make_worker_env",
    "make_models",
    "make_loss",
    "make_buffer",
    "make_demo_buffer",
    "make_optimizers",
    "make_collector",
    "worker_seed",
    "as_rows",
    "shutdown_collector",
]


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
        reward=GoalReward.from_config(e),
        # Without the mask the agent may pick forbidden moves: they do nothing and cost
        # the no-op reward (the paper's ablation).
        invalid_action=invalid_action_mode(cfg.mask.enabled),
        device=device,
        seed=seed,
    )
    transforms = [ActionMask()] if cfg.mask.enabled else []
    transforms.append(RewardSum())
    return TransformedEnv(base, Compose(*transforms))


def make_worker_env(cfg: DictConfig, num_envs: int, seed: int, device: str = "cpu") -> TransformedEnv:
    """:func:`make_env` for a collector worker process, which also seeds that process's torch
    RNG: the policy samples its actions there, and a fresh process starts from a random seed,
    so without this two runs of one seed would collect different data."""
    torch.manual_seed(seed)
    return make_env(cfg, num_envs, seed, device)


def make_models(cfg: DictConfig, action_spec, device: str = "cpu"):
    """The collection policy, the actor the loss trains (same network), and one Q network."""
    n = cfg.env.num_modules
    num_actions = action_spec.space.n
    network = build_network(n, num_actions, cfg.network)
    # Collection draws by inverse CDF (same distribution, far fewer random numbers than torch's
    # multinomial); evaluation's load_policy keeps multinomial, so published numbers reproduce.
    policy = make_actor(n, num_actions, action_spec, masked=cfg.mask.enabled, module=network, sampler="inverse_cdf")
    # The published code masks only while collecting (mask.in_loss=false): the loss then
    # sees an unmasked actor that shares the policy's network.
    masked_loss = cfg.mask.enabled and cfg.mask.in_loss
    loss_actor = policy if masked_loss or not cfg.mask.enabled else make_actor(
        n, num_actions, action_spec, masked=False, module=network
    )
    qvalue = make_qvalue(n, num_actions, module=build_network(n, num_actions, cfg.network))
    if cfg.compile:  # in place: the state dicts (and so the checkpoints) keep their keys
        network.compile()  # the collection policy's; the loss compiles its own function (make_loss)
    return policy.to(device), loss_actor.to(device), qvalue.to(device)


def make_loss(cfg: DictConfig, loss_actor, qvalue, num_actions: int, device: str = "cpu"):
    loss = LeanDiscreteSACLoss(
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
    if cfg.compile:
        loss.compile_losses()
    loss = loss.to(device)  # log alpha and the target copies too, before SoftUpdate links them
    updater = SoftUpdate(loss, tau=cfg.loss.tau)
    return loss, updater


def make_buffer(
    cfg: DictConfig, reward_fn, total_frames: int, seed: int, batch_size: int | None = None
) -> TensorDictReplayBuffer:
    """Training's replay buffer: :func:`make_her_replay_buffer` over rows tagged by
    :func:`tag_rows` (HER ratio 0 without HER).

    The collector resets every environment at the start of each epoch, so each stored row
    (one environment's ``max_steps`` steps of one epoch) begins an episode. The sampler cuts
    fixed-length slices out of rows, so every batch holds exactly ``batch_size`` transitions;
    the transform keeps each relabelled goal inside its own episode (trajectory ids and done
    flags) and at or after the sampled step.
    """
    batch_size = cfg.buffer.batch_size if batch_size is None else batch_size
    return make_her_replay_buffer(
        int(min(cfg.buffer.size, max(total_frames, batch_size))),
        batch_size,
        cfg.buffer.slice_len,
        reward_fn,
        her_ratio=cfg.her.ratio if cfg.her.enabled else 0.0,
        strategy=cfg.her.strategy,
        traj_key=("collector", "traj_ids"),
        slice_key=ROW_KEY,
        generator=torch.Generator().manual_seed(seed + 2),
        relabel_generator=torch.Generator().manual_seed(seed + 3),
    )


def _demo_signature(cfg: DictConfig, seed: int) -> dict:
    """What the demonstrations depend on: a cached set is reused only if all of it matches."""
    keys = {"seed": seed, "rows": cfg.demos.rows, "planner": cfg.demos.planner, "beam_width": cfg.demos.beam_width,
            "init_from": str(cfg.network.init_from), "num_modules": cfg.env.num_modules,
            "max_steps": cfg.env.max_steps, "start": cfg.env.start, "goal_sampler": cfg.env.goal_sampler}
    return {key: value if isinstance(value, (int, float, str)) else str(value) for key, value in keys.items()}


def _load_demos(cache, signature: dict):
    """The cached ``(data, stats)`` if ``cache`` holds demonstrations of ``signature``, else None."""
    if cache is None or not os.path.isfile(cache):
        return None
    try:
        saved = torch.load(cache, weights_only=False)
        if saved.get("signature") == signature:
            return saved["data"], saved["stats"]
    except Exception:  # noqa: BLE001 - a damaged cache is collected again, not trusted
        return None
    return None


def _save_demos(cache, signature: dict, data: TensorDictBase, stats: dict) -> None:
    """Write the demonstrations next to the checkpoints, atomically (a stop mid-write leaves none)."""
    os.makedirs(os.path.dirname(os.path.abspath(cache)), exist_ok=True)
    partial = f"{cache}.partial"
    try:
        torch.save({"signature": signature, "data": data, "stats": stats}, partial)
        os.replace(partial, cache)
    except OSError as err:  # a full disk: the run goes on, a resume plans them again
        log.warning("could not keep the demonstrations in %s (%s): a resume will collect them again", cache, err)
        with contextlib.suppress(OSError):
            os.remove(partial)


def make_demo_buffer(cfg: DictConfig, reward_fn, seed: int, cache=None) -> tuple[TensorDictReplayBuffer | None, dict]:
    """A replay buffer filled with ``demos.rows`` rows of planner play (None when off): the
    exact planner's, or (``demos.planner=search``) beam search with ``network.init_from``'s policy.

    The demonstrations are collected like the agent's own batches (a new goal for every
    episode, from the configured start), stored whole (they are never overwritten) and
    relabelled by the same HER transform. Returns the buffer and collection statistics.
    """
    rows = cfg.demos.rows
    if not rows:
        return None, {}
    signature = _demo_signature(cfg, seed)
    cached = _load_demos(cache, signature)
    if cached is not None:
        data, stats = cached
        stats = {**stats, "demo_cached": True}
    else:
        data, stats = _collect_demos(cfg, seed)
        if cache is not None:
            _save_demos(cache, signature, data, stats)
    buffer = make_buffer(
        cfg, reward_fn, data.numel(), seed + 5,
        batch_size=demo_batch_size(cfg.buffer.batch_size, cfg.buffer.slice_len, cfg.demos.batch_fraction),
    )
    buffer.extend(tag_rows(data, 0).reshape(-1))
    return buffer, stats


def _collect_demos(cfg: DictConfig, seed: int) -> tuple[TensorDictBase, dict]:
    demo_cfg = cfg.copy()
    demo_cfg.env.episodes_per_goal = 1  # as many distinct goals as possible
    env = make_env(demo_cfg, cfg.demos.rows, seed=seed)
    planner = None  # shortest plans
    if cfg.demos.planner == "search":  # beam search with the policy the run starts from
        from msrs_torchrl.checkpoint import load_policy

        guide = load_policy(cfg.network.init_from, device="cpu", num_modules=cfg.env.num_modules)
        planner = search_planner(guide, cfg.demos.beam_width, max_depth=cfg.env.max_steps)
    how = f"policy search (beam {cfg.demos.beam_width})" if planner is not None else "exact search"
    log.info("planning demonstrations: %d environments x %d steps by %s (kept in checkpoints/demos.pt)",
             cfg.demos.rows, cfg.env.max_steps, how)
    start = time.perf_counter()
    data = collect_demonstrations(env, cfg.env.max_steps, planner=planner, progress=bool(cfg.logger.progress))
    seconds = time.perf_counter() - start
    env.close()
    frames = data.numel()
    done = data["next", "done"].squeeze(-1)
    stats = {
        "demo_frames": frames,
        "demo_episodes": int(done.sum()),
        "demo_success_rate": float(data["next", "terminated"].squeeze(-1)[done].float().mean()) if done.any() else 0.0,
        "demo_collection_s": seconds,
    }
    return data, stats


def make_optimizers(cfg: DictConfig, loss: LeanDiscreteSACLoss) -> dict[str, torch.optim.Optimizer]:
    """Adam for the actor, the twin critics and log alpha; ``optim.fused``: torch's fused
    kernels (one kernel per step instead of one per tensor; same math, float rounding aside)."""
    fused = bool(cfg.optim.fused)
    return {
        "actor": torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()), lr=cfg.optim.actor_lr, fused=fused),
        "critic": torch.optim.Adam(list(loss.qvalue_network_params.flatten_keys().values()), lr=cfg.optim.critic_lr, fused=fused),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.optim.alpha_lr, fused=fused),
    }


def worker_seed(seed: int, worker: int, epoch: int) -> int:
    """Seed of collector worker ``worker``'s environments in a run of ``seed`` started (or
    resumed) at ``epoch``: distinct streams for every (seed, worker, epoch), unlike sums."""
    return int(np.random.SeedSequence([seed, worker, epoch]).generate_state(1)[0])


def make_collector(
    cfg: DictConfig, env, policy, epochs: int, device: str = "cpu", random_frames: int = 0, done_epochs: int = 0
) -> Collector | MultiSyncCollector | MultiAsyncCollector:
    """TorchRL's collector of ``epochs`` batches of ``episodes_per_epoch x max_steps`` frames.

    ``collector.workers > 1``: a :class:`~torchrl.collectors.MultiSyncCollector` whose worker
    processes each build their own environment of ``episodes_per_epoch / workers`` parallel
    episodes (seeded by :func:`worker_seed`; ``env`` is then only the main process's spec
    holder) and run one torch thread each; its batches ``[workers, B / workers, T]`` are
    returned as ``[B, T]`` rows by :func:`as_rows`. ``collector.sync=false``: a
    :class:`~torchrl.collectors.MultiAsyncCollector` of ``workers`` processes that each step
    ``episodes_per_epoch`` environments and send whole epochs, so collection overlaps the
    updates (with weights one epoch old).
    """
    frames_per_batch = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    common = dict(
        frames_per_batch=frames_per_batch,
        total_frames=frames_per_batch * epochs,
        init_random_frames=random_frames or None,
        exploration_type=ExplorationType.RANDOM,
        # Every epoch starts fresh episodes (as the published code does), so a stored row
        # never continues an episode from an earlier batch.
        reset_at_each_iter=True,
        policy_device=device,
        env_device=device,
        storing_device="cpu",  # the replay buffer (and its HER transform) live in host memory
        auto_register_policy_transforms=False,
    )
    workers = cfg.collector.workers
    if not cfg.collector.sync:
        # Each worker steps a whole epoch's environments; every batch it sends is one epoch,
        # collected while the main process runs the previous epoch's updates.
        factories = [
            functools.partial(make_worker_env, cfg, cfg.collector.episodes_per_epoch, worker_seed(cfg.seed, i, done_epochs), device)
            for i in range(workers)
        ]
        return MultiAsyncCollector(factories, policy, num_threads=max(1, torch.get_num_threads()), num_sub_threads=1, **common)
    if workers == 1:
        return Collector(env, policy, **common)
    per_worker = cfg.collector.episodes_per_epoch // workers
    factories = [
        functools.partial(make_worker_env, cfg, per_worker, worker_seed(cfg.seed, i, done_epochs), device)
        for i in range(workers)
    ]
    return MultiSyncCollector(
        factories, policy, cat_results="stack", num_threads=max(1, torch.get_num_threads()), num_sub_threads=1, **common
    )


def shutdown_collector(collector) -> None:
    """``collector.shutdown()``, keeping this process's torch thread count: TorchRL's
    multi-process collectors reset it to torch's default when they shut down (measured:
    1 -> 2 here), which would let the rest of a 1-thread run thrash a busy second core."""
    threads = torch.get_num_threads()
    collector.shutdown()
    torch.set_num_threads(threads)


def as_rows(data: TensorDictBase) -> TensorDictBase:
    """A collector batch as ``[B, T]`` rows (a multi-worker batch is ``[workers, B / workers, T]``)."""
    return data.reshape(-1, data.shape[-1]) if data.ndim > 2 else data
