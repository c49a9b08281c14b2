"""TorchRL's ``DiscreteSACLoss``, computing only what a gradient step updates, on plain tensors.

``DiscreteSACLoss.forward`` computes the critic, actor and alpha losses on every call, and the
actor loss evaluates both critics on the observations a second time (with detached weights)
although the critic loss has just done so. With the delayed policy update of the published
code (actor and alpha every second step) half of that work is thrown away. This subclass keeps
TorchRL's module (parameters, target networks, value estimator, ``SoftUpdate``, state dict) and
its math, and changes what is computed and how:

* ``forward(td, actor_step=False)``: the critic loss only;
* ``forward(td, actor_step=True)``: critic, actor and alpha losses, the actor loss reusing the
  critic loss's Q-values (detached: the same numbers ``DiscreteSACLoss`` gets from its detached
  weights, so the losses and gradients are equal);
* the networks are called on the batch's tensors directly (each twin critic on its slice of
  TorchRL's stacked critic parameters), without building tensordicts and distribution objects
  around every call (``benchmarks/update_speed.py`` times both paths). This needs the actor to
  be a logits module followed by its distribution (a :func:`~msrs_torchrl.networks.make_actor`
  actor, masked or not) and the value estimator TorchRL's default TD(0); anything else takes
  TorchRL's own path, same losses.

``tests/test_sac_loss.py`` checks losses and gradients against ``DiscreteSACLoss``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import DiscreteSACLoss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator

__all__ = ["LeanDiscreteSACLoss"]


class LeanDiscreteSACLoss(DiscreteSACLoss):
    """``DiscreteSACLoss`` (categorical actions, mean reduction, no priority weights) whose
    ``forward`` takes ``actor_step``: see the module docstring."""

    def forward(self, tensordict: TensorDictBase, actor_step: bool = True) -> TensorDictBase:
        if self.reduction != "mean" or self.action_space != "categorical":
            raise ValueError("LeanDiscreteSACLoss supports reduction='mean' with categorical actions only")
        direct = self._direct_networks()
        if direct is None:
            return self._torchrl_forward(tensordict, actor_step)
        actor, head = direct
        next_td = tensordict.get("next")
        with torch.no_grad():
            next_prob, _ = self._policy(actor, head, next_td)
            next_log_prob = torch.log(torch.where(next_prob == 0, 1e-8, next_prob))  # as DiscreteSACLoss
            next_q = self._critics(self.target_qvalue_network_params, next_td)
            next_value = (next_prob * (next_q.amin(0) - self._alpha * next_log_prob)).sum(-1, keepdim=True)
            keys = self.value_estimator.tensor_keys
            not_terminated = (~next_td.get(keys.terminated)).to(next_value.dtype)
            target_value = (next_td.get(keys.reward) + self.value_estimator.gamma * not_terminated * next_value).squeeze(-1)
        action_value = self._critics(self.qvalue_network_params, tensordict)
        return self._losses(tensordict, action_value, target_value, actor_step, lambda: self._policy(actor, head, tensordict))

    def _torchrl_forward(self, tensordict: TensorDictBase, actor_step: bool) -> TensorDictBase:
        """The same losses through TorchRL's own helpers (any actor ``DiscreteSACLoss`` takes)."""
        target_value = self._compute_target(tensordict)
        action_value = self._vmap_qnetworkN0(
            tensordict.select(*self.qvalue_network.in_keys, strict=False), self.qvalue_network_params
        ).get(self.tensor_keys.action_value)  # (num_qvalue_nets, *batch, num_actions)

        def policy():
            with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
                dist = self.actor_network.get_dist(tensordict.clone(False))
            return dist.probs, dist.logits

        return self._losses(tensordict, action_value, target_value, actor_step, policy)

    def _losses(self, tensordict, action_value, target_value, actor_step, policy) -> TensorDictBase:
        action = tensordict.get(self.tensor_keys.action)
        action = action.expand((action_value.shape[0], *action.shape)).unsqueeze(-1)
        chosen = action_value.gather(-1, action).squeeze(-1)
        loss_qvalue = distance_loss(
            chosen, target_value.expand_as(chosen), loss_function=self.loss_function
        ).sum(0).mean()
        out = {"loss_qvalue": loss_qvalue}
        if actor_step:
            prob, log_prob = policy()
            alpha = self._alpha
            min_q = action_value.detach().amin(0)  # amin: no indices, several times faster than min
            out["loss_actor"] = (prob * (alpha * log_prob - min_q)).sum(-1).mean()
            expected_log_prob = (log_prob * prob).sum(-1).detach()
            out["loss_alpha"] = self._alpha_loss(expected_log_prob).mean()
            out["alpha"] = alpha
            out["entropy"] = -expected_log_prob.mean()
        return TensorDict(out, batch_size=[])

    def _direct_networks(self):
        """``(logits module, distribution module)`` when the actor is a logits
        ``TensorDictModule`` followed by its distribution (as :func:`make_actor` builds it) and
        the value estimator is TD(0), the one target written out here; else None."""
        try:
            logits, head = self.actor_network.module
            head.distribution_class, head.dist_keys, logits.out_keys  # noqa: B018  (their presence)
        except (AttributeError, TypeError, ValueError):
            return None
        if type(self.value_estimator) is not TD0Estimator or not hasattr(self.qvalue_network, "in_keys"):
            return None
        return logits, head

    @staticmethod
    def _policy(logits_module, head, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(probs, log-probs)`` of the actor's distribution on ``td``: the distribution
        ``get_dist`` builds, from the logits and the tensors it reads. The actor's parameters are
        the loss's own: TorchRL keeps, not copies, an actor without target network."""
        logits = logits_module.module(*[td.get(k) for k in logits_module.in_keys])
        produced = dict(zip(logits_module.out_keys, [logits]))
        kwargs = {name: produced[key] if key in produced else td.get(key) for name, key in zip(head.dist_keys, head.in_keys)}
        dist = head.distribution_class(**kwargs, **head.distribution_kwargs)
        return dist.probs, dist.logits

    def _critics(self, params: TensorDictBase, td: TensorDictBase) -> torch.Tensor:
        """``(num_qvalue_nets, *batch, num_actions)``: each critic on its slice of the stacked
        parameters, one after the other (under vmap, as TorchRL runs them, LayerNorm and Linear
        with per-critic weights split into extra elementwise passes: slower here, in float32
        and more so under bf16 autocast)."""
        stacked = params.get("module").flatten_keys(".").to_dict()  # named as the inner module names them
        inputs = tuple(td.get(k) for k in self.qvalue_network.in_keys)
        return torch.stack([
            torch.func.functional_call(self.qvalue_network.module, {name: p[i] for name, p in stacked.items()}, inputs)
            for i in range(self.num_qvalue_nets)
        ])
