"""Goal-conditioned discrete SAC + HER + action masking on the pivoting-cube lattice.

    python train.py                      # 4 modules, the paper's settings
    python train.py modules=6            # 6 modules
    python train.py -m seed=0,1,2 modules=4,6
    python train.py resume=outputs/2026-12-12/10-00-00   # continue a killed run

Order as in TorchRL's sota-implementations: logger, seed, env, model, loss, buffer,
optimisers, collector, loop. The factories live in ``msrs_torchrl.training``.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
import torch
import tqdm
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import get_logger

from msrs_torchrl.config import (
    TrainConfig,
    demo_batch_size,
    quote_numeric_group_choices,
    register_configs,
    validate_config,
)
from msrs_torchrl.demonstrations import behaviour_cloning_loss
from msrs_torchrl.evaluation import run_episodes
from msrs_torchrl.lattice import line_configuration, random_growth_goals
from msrs_torchrl.training import (
    Counters,
    Timer,
    atomic_save,
    load_checkpoint,
    make_buffer,
    make_collector,
    make_demo_buffer,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    policy_state,
    save_checkpoint,
    tag_rows,
    training_stats,
)

log = logging.getLogger("train")
register_configs()


# Settings a resumed run may change; everything else comes from the checkpoint's config.
RESUME_OVERRIDABLE = ("epochs", "threads", "device", "logger.progress", "resume")


def resolve_resume(cfg: DictConfig) -> tuple[DictConfig, Path, dict | None]:
    """The run directory and config: a fresh Hydra run, or the resumed run's own."""
    if cfg.resume is None:
        return cfg, Path(HydraConfig.get().runtime.output_dir), None
    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith("hydra.")]
    refused = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") not in RESUME_OVERRIDABLE]
    if refused:
        raise ValueError(
            f"resume continues a run with the config stored in its checkpoint; only "
            f"{', '.join(RESUME_OVERRIDABLE)} may be given with it, got: {' '.join(refused)}"
        )
    run_dir = Path(str(cfg.resume)).expanduser()
    state = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    if "counters" not in state:
        raise ValueError(f"{run_dir}/checkpoints/last.pt is a policy file, not a training checkpoint")
    resumed = OmegaConf.merge(OmegaConf.structured(TrainConfig), state["config"])
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        OmegaConf.update(resumed, key, OmegaConf.select(cfg, key))
    validate_config(resumed)
    return resumed, run_dir, state


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    validate_config(cfg)
    cfg, run_dir, resume_state = resolve_resume(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = cfg.device
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device} was asked for but CUDA is not available")

    # Logger
    logger = None
    if cfg.logger.backend != "none":
        try:
            logger = get_logger(cfg.logger.backend, logger_name=str(run_dir), experiment_name=cfg.logger.exp_name)
        except ImportError as err:
            raise ValueError(
                f"logger.backend={cfg.logger.backend} needs its package ({err}); "
                "install it with: pip install -e '.[tensorboard]'"
            ) from err

    # Seed
    torch.manual_seed(cfg.seed)

    # Env
    env = make_env(cfg, cfg.collector.episodes_per_epoch, seed=cfg.seed)
    base_env = env.base_env

    # Model
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec, device)
    network = policy.module[0].module

    # Loss
    loss, target_updater = make_loss(cfg, loss_actor, qvalue, base_env.num_actions, device)

    # Buffer (and, with demos.rows > 0, a second one of exact-planner demonstrations)
    frames_per_epoch = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    demo_batch = demo_batch_size(cfg.buffer.batch_size, cfg.buffer.slice_len, cfg.demos.batch_fraction) if cfg.demos.rows else 0
    buffer = make_buffer(cfg, base_env.reward_function(), frames_per_epoch * cfg.epochs, cfg.seed,
                         batch_size=cfg.buffer.batch_size - demo_batch)
    demo_buffer, demo_stats = make_demo_buffer(cfg, base_env.reward_function(), cfg.seed + 20_000)
    if demo_buffer is not None:
        log.info("demonstrations: %s", json.dumps(demo_stats))

    # Optimisers
    optimizers = make_optimizers(cfg, loss)

    counters = Counters()
    if resume_state is not None:
        loss.load_state_dict(resume_state["loss"])
        for name, opt in optimizers.items():
            opt.load_state_dict(resume_state["optimizers"][name])
        counters = Counters(**resume_state["counters"])
        torch.set_rng_state(resume_state["rng"]["torch"])
        base_env._generator.set_state(resume_state["rng"]["env"])
        buffer_file = run_dir / "checkpoints" / "buffer"
        if cfg.checkpoint.save_buffer and buffer_file.exists():
            buffer.loads(str(buffer_file))
        log.info("resumed %s at epoch %d (%d frames)", run_dir, counters.epoch, counters.frames)
    remaining = cfg.epochs - counters.epoch
    if remaining <= 0:
        log.info("nothing to do: %d of %d epochs already done", counters.epoch, cfg.epochs)
        return {"success_rate": None}

    # Collector
    random_frames = cfg.collector.init_random_frames if counters.frames == 0 else 0
    collector = make_collector(cfg, env, policy, remaining, device, random_frames)

    # Loop
    checkpoint_path = run_dir / "checkpoints" / "last.pt"
    timer, run_timer = Timer(), Timer()
    start_wall = counters.wall_time + demo_stats.get("demo_collection_s", 0.0)  # planner time counts too
    bar = tqdm.tqdm(total=cfg.epochs, initial=counters.epoch, disable=not cfg.logger.progress, desc="epochs")
    for data in collector:
        collect_time = timer()
        buffer.extend(tag_rows(data, counters.epoch).reshape(-1))
        counters.frames += data.numel()
        metrics = training_stats(data)

        train_start = timer()
        for step in range(cfg.gradient_steps_per_epoch):
            batch = buffer.sample()
            if demo_buffer is not None:
                demos = demo_buffer.sample()
                # The agent's batches also hold its logits; keep the keys both share.
                batch = torch.cat([batch.select(*demos.keys(True, True)), demos]).to(device)
            else:
                batch = batch.to(device)
            losses = loss(batch)
            update_actor = step % cfg.loss.actor_update_every == 0
            total = losses["loss_qvalue"]
            if update_actor:
                total = total + losses["loss_actor"] + losses["loss_alpha"]
                if cfg.demos.bc_weight:
                    loss_bc = behaviour_cloning_loss(loss_actor, batch[-demo_batch:])
                    total = total + cfg.demos.bc_weight * loss_bc
            for opt in optimizers.values():
                opt.zero_grad(set_to_none=True)
            total.backward()
            if cfg.optim.max_grad_norm:
                torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.max_grad_norm)
            optimizers["critic"].step()
            counters.gradient_steps += 1
            if update_actor:
                optimizers["actor"].step()
                optimizers["alpha"].step()
                counters.actor_updates += 1
                if counters.actor_updates % cfg.loss.target_update_every == 0:
                    target_updater.step()
        train_time = timer() - train_start
        counters.epoch += 1
        counters.wall_time = start_wall + run_timer()

        if cfg.gradient_steps_per_epoch:
            metrics.update(
                **{key: float(losses[key].detach()) for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")},
                gradient_steps_per_s=cfg.gradient_steps_per_epoch / max(train_time, 1e-9),
            )
            if cfg.demos.bc_weight:
                metrics["loss_bc"] = float(loss_bc.detach())
        metrics["env_steps_per_s"] = data.numel() / max(collect_time, 1e-9)
        metrics["frames"] = float(counters.frames)
        if logger is not None:
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=counters.epoch)
        bar.update(1)
        bar.set_postfix(success=f"{metrics.get('success_rate', float('nan')):.3f}", alpha=f"{metrics.get('alpha', float('nan')):.3f}")
        if counters.epoch % cfg.checkpoint.every == 0 or counters.epoch == cfg.epochs:
            save_checkpoint(checkpoint_path, cfg, network, loss, optimizers, counters, base_env._generator)
            if cfg.checkpoint.save_buffer:
                buffer.dumps(str(run_dir / "checkpoints" / "buffer"))
        collector.update_policy_weights_()
        timer = Timer()
    bar.close()
    collector.shutdown()

    # Final check on fresh goals from the line start, sampled and greedy.
    results = {"epochs": counters.epoch, "frames": counters.frames, "gradient_steps": counters.gradient_steps,
               "train_wall_time_s": counters.wall_time, **demo_stats}
    if cfg.eval.goals:
        n = cfg.env.num_modules
        generator = torch.Generator().manual_seed(cfg.seed + 10_000)
        start = line_configuration(n)
        goals = random_growth_goals(n, cfg.eval.goals, generator=generator, avoid=start)
        starts = start.expand(cfg.eval.goals, -1, -1)
        for mode in ("sampled", "greedy"):
            outcome = run_episodes(
                policy, starts, goals, cfg.env.max_steps, greedy=mode == "greedy", device=device,
                invalid_action="raise" if cfg.mask.enabled else "noop",
            )
            results[f"eval_success_{mode}"] = outcome.success_rate
            if logger is not None:
                logger.log_scalar(f"eval_success_{mode}", outcome.success_rate, step=counters.epoch)
    atomic_save(policy_state(cfg, network), run_dir / "policy.pt")
    (run_dir / "results.json").write_text(json.dumps(results, indent=2))
    log.info("results: %s", json.dumps(results))
    return results


if __name__ == "__main__":
    sys.argv = quote_numeric_group_choices(sys.argv)
    main()
