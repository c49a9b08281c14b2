"""TorchRL's ``DiscreteSACLoss``, computing only what a gradient step updates.

``DiscreteSACLoss.forward`` computes the critic, actor and alpha losses on every call, and the
actor loss evaluates both critics on the observations a second time (with detached weights)
although the critic loss has just done so. With the delayed policy update of the published
code (actor and alpha every second step) half of that work is thrown away. This subclass keeps
TorchRL's module (parameters, target networks, value estimator, ``SoftUpdate``, state dict) and
its math, and changes what is computed:

* ``forward(td, actor_step=False)``: the critic loss only;
* ``forward(td, actor_step=True)``: critic, actor and alpha losses, the actor loss reusing the
  critic loss's Q-values (detached: the same numbers ``DiscreteSACLoss`` gets from its detached
  weights, so the losses and gradients are equal; ``tests/test_sac_loss.py`` checks both).
"""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import DiscreteSACLoss
from torchrl.objectives.utils import distance_loss

__all__ = ["LeanDiscreteSACLoss"]


class LeanDiscreteSACLoss(DiscreteSACLoss):
    """``DiscreteSACLoss`` (categorical actions, mean reduction, no priority weights) whose
    ``forward`` takes ``actor_step``: see the module docstring."""

    def forward(self, tensordict: TensorDictBase, actor_step: bool = True) -> TensorDictBase:
        if self.reduction != "mean" or self.action_space != "categorical":
            raise ValueError("LeanDiscreteSACLoss supports reduction='mean' with categorical actions only")
        target_value = self._compute_target(tensordict)
        action_value = self._vmap_qnetworkN0(
            tensordict.select(*self.qvalue_network.in_keys, strict=False), self.qvalue_network_params
        ).get(self.tensor_keys.action_value)  # (num_qvalue_nets, *batch, num_actions)
        action = tensordict.get(self.tensor_keys.action)
        action = action.expand((action_value.shape[0], *action.shape)).unsqueeze(-1)
        chosen = action_value.gather(-1, action).squeeze(-1)
        loss_qvalue = distance_loss(
            chosen, target_value.expand_as(chosen), loss_function=self.loss_function
        ).sum(0).mean()
        out = {"loss_qvalue": loss_qvalue}
        if actor_step:
            with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
                dist = self.actor_network.get_dist(tensordict.clone(False))
            prob, log_prob = dist.probs, dist.logits
            alpha = self._alpha
            min_q = action_value.detach().amin(0)  # amin: no indices, several times faster than min
            out["loss_actor"] = (prob * (alpha * log_prob - min_q)).sum(-1).mean()
            expected_log_prob = (log_prob * prob).sum(-1).detach()
            out["loss_alpha"] = self._alpha_loss(expected_log_prob).mean()
            out["alpha"] = alpha
            out["entropy"] = -expected_log_prob.mean()
        return TensorDict(out, batch_size=[])
