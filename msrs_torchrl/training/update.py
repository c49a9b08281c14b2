"""One gradient step of discrete SAC (twin Q, delayed actor and alpha, soft targets), with an
optional behaviour-cloning term on demonstrated actions."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SoftUpdate

from msrs_torchrl.checkpoint import Counters
from msrs_torchrl.training.demonstrations import behaviour_cloning_loss
from msrs_torchrl.training.sac_loss import LeanDiscreteSACLoss

__all__ = ["SACUpdate", "LOGGED_LOSSES"]

#: Entries of the loss output logged once per epoch.
LOGGED_LOSSES = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


class SACUpdate:
    """``update(batch, step)``: one gradient step on ``batch`` (the ``step``-th of its epoch).

    The critics step every time; the actor and alpha every ``actor_update_every``-th step of
    an epoch (the published code's delayed policy update), and the target critics are
    soft-updated every ``target_update_every``-th actor update. ``actor_warmup_steps``: the
    actor and alpha stay fixed for the first this many gradient steps of a run (critics
    only, the targets following them as if the actor had stepped), so that critics that start
    from nothing under a transferred actor (``network.init_from`` a policy file) learn its
    values before they steer it. ``bc_weight > 0`` adds the
    actor's negative log-likelihood of the actions in the last ``demo_rows`` rows of the
    batch (the demonstrations) on actor steps. ``bf16``: forward passes under bfloat16
    autocast (``optim.bf16``). Returns the loss tensordict (the actor's
    entries and ``loss_bc`` on actor steps only); advances ``counters``.
    """

    def __init__(
        self,
        loss: LeanDiscreteSACLoss,
        optimizers: dict[str, torch.optim.Optimizer],
        target_updater: SoftUpdate,
        counters: Counters,
        actor_update_every: int = 2,
        target_update_every: int = 3,
        actor_warmup_steps: int = 0,
        max_grad_norm: float = 0.0,
        bc_actor=None,
        bc_weight: float = 0.0,
        demo_rows: int = 0,
        bf16: bool = False,
        device_type: str = "cpu",
    ):
        self.loss = loss
        self.optimizers = optimizers
        self.target_updater = target_updater
        self.counters = counters
        self.actor_update_every = actor_update_every
        self.target_update_every = target_update_every
        self.actor_warmup_steps = actor_warmup_steps
        self.max_grad_norm = max_grad_norm
        self.bc_actor = bc_actor
        self.bc_weight = bc_weight
        self.demo_rows = demo_rows
        self.bf16 = bf16
        self.device_type = device_type

    def __call__(self, batch: TensorDictBase, step: int) -> TensorDictBase:
        actor_slot = step % self.actor_update_every == 0
        warming_up = self.counters.gradient_steps < self.actor_warmup_steps
        update_actor = actor_slot and not warming_up
        # bf16: the forward passes under autocast (matmuls in bfloat16, reductions and
        # softmaxes in float32, as autocast decides); weights, gradients and Adam stay float32.
        with torch.autocast(self.device_type, dtype=torch.bfloat16, enabled=self.bf16):
            losses = self.loss(batch, actor_step=update_actor)  # the actor's losses only when it steps
            total = losses["loss_qvalue"].float()
            if update_actor:
                total = total + losses["loss_actor"].float() + losses["loss_alpha"].float()
                if self.bc_weight:
                    loss_bc = behaviour_cloning_loss(self.bc_actor, batch[-self.demo_rows:])
                    total = total + self.bc_weight * loss_bc.float()
                    losses.set("loss_bc", loss_bc)
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        if self.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(self.loss.parameters(), self.max_grad_norm)
        self.optimizers["critic"].step()
        self.counters.gradient_steps += 1
        if update_actor:
            self.optimizers["actor"].step()
            self.optimizers["alpha"].step()
            self.counters.actor_updates += 1
            if self.counters.actor_updates % self.target_update_every == 0:
                self.target_updater.step()
        elif actor_slot:  # warm-up: the targets keep the pace they would have with the actor
            slots = self.counters.gradient_steps // self.actor_update_every
            if slots % self.target_update_every == 0:
                self.target_updater.step()
        return losses
