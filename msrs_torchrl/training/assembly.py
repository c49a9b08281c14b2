"""The parts of a training run, assembled once from its config: :func:`build_training`.

``train()`` runs on what it returns; the benchmarks and tests that time or check a gradient
step build the same parts the same way, so a change to the assembly reaches all of them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModule
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import TransformedEnv
from torchrl.objectives import SoftUpdate

from msrs_torchrl.checkpoint import Counters
from msrs_torchrl.config import demo_batch_size
from msrs_torchrl.training.factories import (
    make_buffer,
    make_demo_buffer,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
)
from msrs_torchrl.training.sac_loss import LeanDiscreteSACLoss
from msrs_torchrl.training.update import SACUpdate

__all__ = ["Training", "build_training"]

log = logging.getLogger("train")


@dataclass
class Training:
    """Everything a run trains with: the collector's environment, the policy it collects with
    (``policy``) and the loss's actor and critics, the loss and its target updater, the replay
    buffer (and the demonstrations' buffer with its statistics), the optimisers, the
    counters and the gradient step."""

    env: TransformedEnv
    policy: TensorDictModule
    loss_actor: TensorDictModule
    qvalue: TensorDictModule
    loss: LeanDiscreteSACLoss
    target_updater: SoftUpdate
    buffer: TensorDictReplayBuffer
    demo_buffer: TensorDictReplayBuffer | None
    demo_stats: dict
    demo_batch: int
    optimizers: dict[str, torch.optim.Optimizer]
    update: SACUpdate
    counters: Counters = field(default_factory=Counters)

    @property
    def frames_per_epoch(self) -> int:
        return self.env.batch_size.numel() * self.env.base_env.max_steps


def build_training(cfg: DictConfig, device: str = "cpu", capacity: int | None = None, demo_cache=None) -> Training:
    """The run's parts from a validated config, in TorchRL's sota-implementations order (seed,
    env, model, loss, buffer, optimisers; the collector is the caller's), with torch seeded by
    ``cfg.seed`` first, so the same config gives the same initial weights everywhere.
    ``capacity``: the replay buffer's (default: all the run's frames, capped as configured);
    ``demo_cache``: a file that keeps the demonstrations, so a resumed run does not plan them again."""
    torch.manual_seed(cfg.seed)
    env = make_env(cfg, cfg.collector.episodes_per_epoch, seed=cfg.seed, device=device)
    base_env = env.base_env
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec, device)
    loss, target_updater = make_loss(cfg, loss_actor, qvalue, base_env.num_actions, device)
    # The replay buffer, and with demos.rows > 0 a second one of exact-planner demonstrations
    frames_per_epoch = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    demo_batch = demo_batch_size(cfg.buffer.batch_size, cfg.buffer.slice_len, cfg.demos.batch_fraction) if cfg.demos.rows else 0
    buffer = make_buffer(cfg, base_env.reward_function(), capacity or frames_per_epoch * cfg.epochs, cfg.seed,
                         batch_size=cfg.buffer.batch_size - demo_batch)
    demo_buffer, demo_stats = make_demo_buffer(cfg, base_env.reward_function(), cfg.seed + 20_000, cache=demo_cache)
    optimizers = make_optimizers(cfg, loss)
    counters = Counters()
    update = SACUpdate(
        loss, optimizers, target_updater, counters, cfg.loss.actor_update_every, cfg.loss.target_update_every,
        cfg.loss.actor_warmup_steps, cfg.optim.max_grad_norm, bc_actor=loss_actor, bc_weight=cfg.demos.bc_weight,
        demo_rows=demo_batch, bf16=cfg.optim.bf16, device_type=torch.device(device).type,
    )
    return Training(env, policy, loss_actor, qvalue, loss, target_updater, buffer, demo_buffer, demo_stats,
                    demo_batch, optimizers, update, counters)
