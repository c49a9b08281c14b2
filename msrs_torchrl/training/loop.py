"""The training loop: :func:`train` runs a whole training from a config, in-process.

Order as in TorchRL's sota-implementations: logger, seed, env, model, loss, buffer,
optimisers, collector, loop; the gradient step is :class:`~msrs_torchrl.training.update.SACUpdate`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import torch
import tqdm
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

from msrs_torchrl.checkpoint import (
    Counters,
    atomic_save,
    initialise_from,
    policy_state,
    restore_training_state,
    save_checkpoint,
)
from msrs_torchrl.config import demo_batch_size
from msrs_torchrl.envs import invalid_action_mode
from msrs_torchrl.evaluation import evaluate_policy
from msrs_torchrl.networks import actor_network
from msrs_torchrl.training.buffers import tag_rows
from msrs_torchrl.training.factories import (
    as_rows,
    make_buffer,
    make_collector,
    make_demo_buffer,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    shutdown_collector,
)
from msrs_torchrl.training.loggers import make_logger
from msrs_torchrl.training.update import LOGGED_LOSSES, SACUpdate

__all__ = ["train", "training_stats", "final_check"]

log = logging.getLogger("train")

# tqdm guards its bars with a multiprocessing lock by default: a POSIX semaphore that the
# resource tracker reports as leaked when the process is killed. A thread lock does the job.
tqdm.tqdm.set_lock(threading.RLock())


def train(
    cfg: DictConfig, run_dir: Path, resume_state: dict | None = None,
    on_epoch: Callable[[Counters, TensorDictModule], None] | None = None,
) -> dict:
    """Train from a validated config into ``run_dir``; ``resume_state`` (a training
    checkpoint of the same config) continues that run. Writes ``checkpoints/last.pt`` every
    ``checkpoint.every`` epochs and at the end, then ``policy.pt`` and ``results.json``;
    returns the results (counters, demonstration statistics, final success rates).

    Training ends after ``epochs`` epochs, or after the first epoch that ends past
    ``time_limit_min`` minutes of training wall time (``results["stopped_by_time_limit"]``).
    ``on_epoch(counters, policy)`` runs after every epoch (e.g. an evaluation on fixed goals);
    its own time is left out of the training wall time.
    """
    run_dir = Path(run_dir)
    device = cfg.device
    done_epochs = resume_state["counters"]["epoch"] if resume_state is not None else 0
    logger = make_logger(cfg, run_dir, done_epochs)  # Logger
    log.info("device %s, %d torch threads, %d collector worker(s)", device, torch.get_num_threads(), cfg.collector.workers)
    torch.manual_seed(cfg.seed)  # Seed
    env = make_env(cfg, cfg.collector.episodes_per_epoch, seed=cfg.seed, device=device)  # Env
    base_env = env.base_env
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec, device)  # Model
    loss, target_updater = make_loss(cfg, loss_actor, qvalue, base_env.num_actions, device)  # Loss
    # Buffer (and, with demos.rows > 0, a second one of exact-planner demonstrations)
    frames_per_epoch = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    demo_batch = demo_batch_size(cfg.buffer.batch_size, cfg.buffer.slice_len, cfg.demos.batch_fraction) if cfg.demos.rows else 0
    buffer = make_buffer(cfg, base_env.reward_function(), frames_per_epoch * cfg.epochs, cfg.seed,
                         batch_size=cfg.buffer.batch_size - demo_batch)
    demo_buffer, demo_stats = make_demo_buffer(cfg, base_env.reward_function(), cfg.seed + 20_000)
    if demo_buffer is not None:
        log.info("demonstrations: %s", json.dumps(demo_stats))
    optimizers = make_optimizers(cfg, loss)  # Optimisers
    counters = Counters()
    if cfg.network.init_from and resume_state is None:
        loaded = initialise_from(cfg.network.init_from, loss, actor_network(policy), cfg.env.num_modules, cfg.network.kind)
        log.info("initialised from the %s", loaded)
    if resume_state is not None:
        counters = restore_training_state(resume_state, loss, optimizers, base_env)
        buffer_file = run_dir / "checkpoints" / "buffer"
        if cfg.checkpoint.save_buffer and buffer_file.exists():
            buffer.loads(str(buffer_file))
        log.info("resumed %s at epoch %d (%d frames)", run_dir, counters.epoch, counters.frames)
    update = SACUpdate(
        loss, optimizers, target_updater, counters, cfg.loss.actor_update_every, cfg.loss.target_update_every,
        cfg.optim.max_grad_norm, bc_actor=loss_actor, bc_weight=cfg.demos.bc_weight, demo_rows=demo_batch,
        bf16=cfg.optim.bf16, device_type=torch.device(device).type,
    )
    remaining = cfg.epochs - counters.epoch
    if remaining <= 0:
        log.info("nothing to do: %d of %d epochs already done", counters.epoch, cfg.epochs)
        return {"epochs": counters.epoch, "success_rate": None}
    random_frames = cfg.collector.init_random_frames if counters.frames == 0 else 0
    collector = make_collector(cfg, env, policy, remaining, device, random_frames, counters.epoch)  # Collector

    # Loop
    network = actor_network(policy)
    start_wall = counters.wall_time + demo_stats.get("demo_collection_s", 0.0)  # planner time counts too
    began = time.perf_counter()
    bar = tqdm.tqdm(total=cfg.epochs, initial=counters.epoch, disable=not cfg.logger.progress, desc="epochs")
    collect_began = time.perf_counter()
    for data in collector:
        data = as_rows(data)
        collect_time = time.perf_counter() - collect_began
        buffer.extend(tag_rows(data, counters.epoch).reshape(-1))
        counters.frames += data.numel()
        metrics = training_stats(data)
        train_began = time.perf_counter()
        last = {}  # the latest value of each logged loss (the actor's come from actor steps)
        for step in range(cfg.gradient_steps_per_epoch):
            batch = buffer.sample()
            if demo_buffer is not None:
                demos = demo_buffer.sample()
                # The agent's batches also hold its logits; keep the keys both share.
                batch = torch.cat([batch.select(*demos.keys(True, True)), demos])
            losses = update(batch.to(device), step)
            last.update({key: losses[key] for key in (*LOGGED_LOSSES, "loss_bc") if key in losses.keys()})
        train_time = time.perf_counter() - train_began
        counters.epoch += 1
        counters.wall_time = start_wall + time.perf_counter() - began
        if on_epoch is not None:
            hook_began = time.perf_counter()
            on_epoch(counters, policy)
            began += time.perf_counter() - hook_began  # the hook's time is not training time
        out_of_time = bool(cfg.time_limit_min) and counters.wall_time >= 60 * cfg.time_limit_min
        if cfg.gradient_steps_per_epoch:
            metrics.update({key: float(value.detach()) for key, value in last.items()})
            metrics["gradient_steps_per_s"] = cfg.gradient_steps_per_epoch / max(train_time, 1e-9)
        metrics["env_steps_per_s"] = data.numel() / max(collect_time, 1e-9)
        metrics["frames"] = float(counters.frames)
        if logger is not None:
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=counters.epoch)
        bar.update(1)
        bar.set_postfix(success=f"{metrics.get('success_rate', float('nan')):.3f}", alpha=f"{metrics.get('alpha', float('nan')):.3f}")
        if counters.epoch % cfg.checkpoint.every == 0 or counters.epoch == cfg.epochs or out_of_time:
            save_checkpoint(run_dir / "checkpoints" / "last.pt", cfg, network, loss, optimizers, counters, base_env)
            if cfg.checkpoint.save_buffer:
                buffer.dumps(str(run_dir / "checkpoints" / "buffer"))
            log.info("epoch %d/%d: %s; checkpoint saved", counters.epoch, cfg.epochs,
                     ", ".join(f"{k}={metrics[k]:.4g}" for k in ("success_rate", "alpha") if k in metrics))
        if out_of_time:
            log.info("time limit of %g min reached after epoch %d", cfg.time_limit_min, counters.epoch)
            break
        collector.update_policy_weights_()
        collect_began = time.perf_counter()
    bar.close()
    shutdown_collector(collector)

    results = {"epochs": counters.epoch, "frames": counters.frames, "gradient_steps": counters.gradient_steps,
               "train_wall_time_s": counters.wall_time, "stopped_by_time_limit": counters.epoch < cfg.epochs, **demo_stats}
    for mode, rate in final_check(cfg, policy, device).items():
        results[f"eval_success_{mode}"] = rate
        if logger is not None:
            logger.log_scalar(f"eval_success_{mode}", rate, step=counters.epoch)
    atomic_save(policy_state(cfg, network), run_dir / "policy.pt")
    (run_dir / "results.json").write_text(json.dumps(results, indent=2))
    log.info("results: %s", json.dumps(results))
    return results


def final_check(cfg: DictConfig, policy, device: str = "cpu") -> dict[str, float]:
    """Success rates, sampled and greedy, on ``eval.goals`` fresh goals from the configured
    start and goal distributions (one round of the evaluation protocol; none when 0)."""
    if not cfg.eval.goals:
        return {}
    result = evaluate_policy(
        policy, num_modules=cfg.env.num_modules, max_steps=cfg.env.max_steps, rounds=1, goals=cfg.eval.goals,
        seed=cfg.seed + 10_000, goal_sampler=cfg.env.goal_sampler, start=cfg.env.start, modes=("sampled", "greedy"), planner=False,
        latency_goals=0, invalid_action=invalid_action_mode(cfg.mask.enabled), device=device,
    )
    return {mode: summary["success_rate"]["mean"] for mode, summary in result["summary"].items()}


def training_stats(data: TensorDictBase) -> dict[str, float]:
    """Success rate and episode reward over the episodes that ended in a collected batch."""
    done = data["next", "done"].squeeze(-1)
    episodes = int(done.sum())
    stats = {"episodes": float(episodes)}
    if episodes:
        stats["success_rate"] = float(data["next", "terminated"].squeeze(-1)[done].float().mean())
        stats["episode_reward"] = float(data["next", "episode_reward"].squeeze(-1)[done].mean())
    return stats
