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
  TorchRL's own path, same losses;
* the critic loss reads one Q-value per transition, so the MLP critics' output layer is
  applied to the taken action's row of its weights only (all action values are computed,
  without gradients, on actor steps, where the actor loss reads them).

``compile_losses()`` (``compile=true``) compiles the direct path's tensor function with
``torch.compile``: the losses and their backward as fused kernels (same math; compiled kernels
round differently).

``tests/test_sac_loss.py`` checks losses and gradients against ``DiscreteSACLoss``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch.distributions import Categorical
from torchrl.objectives import DiscreteSACLoss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator

from msrs_torchrl.networks.distributions import LOG_PROB_FLOOR, MaskedCategorical
from msrs_torchrl.networks.mlp import GoalConditionedMLP, goal_features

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
        keys = self.value_estimator.tensor_keys

        def inputs(td, module):
            return tuple(td.get(k) for k in module.in_keys)

        def head_inputs(td):  # what the distribution reads besides the logits (the mask)
            return tuple(td.get(key) for key in head.in_keys if key not in actor.out_keys)

        losses = self.__dict__.get("_compiled_losses", _tensor_losses)
        out = losses(
            actor, self.qvalue_network.module, head,
            self._stacked(self.qvalue_network_params), self._stacked(self.target_qvalue_network_params),
            self._alpha, self.log_alpha, self.target_entropy, self.value_estimator.gamma,
            inputs(tensordict, actor), inputs(next_td, actor), head_inputs(tensordict), head_inputs(next_td),
            inputs(tensordict, self.qvalue_network), inputs(next_td, self.qvalue_network),
            tensordict.get(self.tensor_keys.action), next_td.get(keys.reward), next_td.get(keys.terminated),
            actor_step,
        )
        return TensorDict(out, batch_size=[])

    def compile_losses(self, **compile_kwargs) -> None:
        """Compile the direct path's tensor function with ``torch.compile`` (``compile=true``):
        a few tens of seconds of warm-up on the first actor and critic steps."""
        self.__dict__["_compiled_losses"] = torch.compile(_tensor_losses, **compile_kwargs)

    @staticmethod
    def _stacked(params: TensorDictBase) -> dict[str, torch.Tensor]:
        """Stacked critic parameters named as the inner module names them."""
        return params.get("module").flatten_keys(".").to_dict()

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

        out = _losses_from_values(
            _chosen(action_value, tensordict.get(self.tensor_keys.action)), target_value, actor_step, policy,
            _min_q(action_value) if actor_step else None, self._alpha, self.log_alpha, self.target_entropy, self.loss_function,
        )
        return TensorDict(out, batch_size=[])

    def _direct_networks(self):
        """``(logits module, distribution module)`` when the actor is a logits
        ``TensorDictModule`` followed by its distribution (as :func:`make_actor` builds it), the
        value estimator is TD(0) and the critic loss l2 (what is written out here); else None."""
        try:
            logits, head = self.actor_network.module
            head.distribution_class, head.dist_keys, logits.out_keys  # noqa: B018  (their presence)
        except (AttributeError, TypeError, ValueError):
            return None
        if self.loss_function != "l2" or type(self.value_estimator) is not TD0Estimator or not hasattr(self.qvalue_network, "in_keys"):
            return None
        return logits, head



def _policy(logits_module, head, logits_inputs, head_inputs) -> tuple[torch.Tensor, torch.Tensor]:
    """``(probs, log-probs)`` of the actor's distribution: the distribution ``get_dist`` builds
    from the logits and the tensors it reads (the mask). Our :class:`MaskedCategorical` and
    torch's ``Categorical`` are written out (so ``torch.compile`` traces them); any other
    distribution is built as TorchRL builds it. The actor's parameters are the loss's own:
    TorchRL keeps, not copies, an actor without target network."""
    logits = logits_module.module(*logits_inputs)
    if head.distribution_class is MaskedCategorical:
        (mask,) = head_inputs
        log_prob = torch.log_softmax(logits.masked_fill(~mask, head.distribution_kwargs.get("neg_inf", -1e9)), -1)
        log_prob = log_prob.clamp(min=LOG_PROB_FLOOR)
        return torch.softmax(log_prob, -1).masked_fill(~mask, 0.0), log_prob
    if head.distribution_class is Categorical and not head_inputs:
        log_prob = logits - logits.logsumexp(-1, keepdim=True)
        return torch.softmax(log_prob, -1), log_prob
    read = iter(head_inputs)
    kwargs = {name: logits if key in logits_module.out_keys else next(read) for name, key in zip(head.dist_keys, head.in_keys)}
    dist = head.distribution_class(**kwargs, **head.distribution_kwargs)
    return dist.probs, dist.logits


def _critics(qnet, stacked: dict[str, torch.Tensor], inputs: tuple) -> torch.Tensor:
    """``(num_qvalue_nets, *batch, num_actions)``: each critic on its slice of the stacked
    parameters, one after the other (under vmap, as TorchRL runs them, LayerNorm and Linear
    with per-critic weights split into extra elementwise passes; one batched matmul over both
    critics was slower here too)."""
    num = next(iter(stacked.values())).shape[0]
    return torch.stack([
        torch.func.functional_call(qnet, {name: p[i] for name, p in stacked.items()}, inputs) for i in range(num)
    ])


def _chosen(action_value: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``(num_qvalue_nets, *batch)``: each critic's value of the taken action."""
    index = action.expand((action_value.shape[0], *action.shape)).unsqueeze(-1)
    return action_value.gather(-1, index).squeeze(-1)


def _min_q(action_value: torch.Tensor) -> torch.Tensor:
    """The critics' detached minimum Q-values ``(*batch, num_actions)`` (``amin``: no indices,
    several times faster than ``min``)."""
    return action_value.detach().amin(0)


def _split_head(qnet) -> str | None:
    """The parameter prefix of the output layer when ``qnet`` is a :class:`GoalConditionedMLP`
    (a body, then one ``Linear`` to the action values), else None."""
    if isinstance(qnet, GoalConditionedMLP) and isinstance(qnet.net[-1], torch.nn.Linear):
        return f"net.{len(qnet.net) - 1}."
    return None


def _critic_values(qnet, stacked: dict[str, torch.Tensor], inputs: tuple, action: torch.Tensor, actor_step: bool):
    """``(chosen, min_q)``: every critic's value of the taken action ``(num_qvalue_nets, *batch)``
    (with gradients) and, on actor steps, the detached minimum over the critics of all action
    values ``(*batch, num_actions)`` (else None).

    For the MLP the output layer is applied to the taken action's row of its weights only (a
    gather instead of a ``hidden x num_actions`` product): the critic loss reads one value per
    transition, so the critic steps skip that product forward and backward, and the actor
    steps its backward (a quarter to a third of the critics' matrix work). Same math: the
    gradients of the output layer only differ in summation order."""
    prefix = _split_head(qnet)
    if prefix is None:
        action_value = _critics(qnet, stacked, inputs)
        return _chosen(action_value, action), _min_q(action_value) if actor_step else None
    features = goal_features(*inputs, qnet.inputs)
    body = qnet.net[:-1]
    num = next(iter(stacked.values())).shape[0]
    taken = action.reshape(-1)
    chosen, full = [], []
    for i in range(num):
        params = {name.removeprefix("net."): p[i] for name, p in stacked.items() if not name.startswith(prefix)}
        hidden = torch.func.functional_call(body, params, (features,))
        weight, bias = stacked[prefix + "weight"][i], stacked[prefix + "bias"][i]
        row = weight.index_select(0, taken).reshape(*action.shape, -1)  # the taken action's weights
        chosen.append((hidden * row).sum(-1) + bias.index_select(0, taken).reshape(action.shape))
        if actor_step:
            with torch.no_grad():
                full.append(torch.nn.functional.linear(hidden, weight, bias))
    return torch.stack(chosen), _min_q(torch.stack(full)) if actor_step else None


def _tensor_losses(
    actor, qnet, head, params, target_params, alpha, log_alpha, target_entropy, gamma,
    actor_in, next_actor_in, mask_in, next_mask_in, q_in, next_q_in, action, reward, terminated, actor_step: bool,
) -> dict[str, torch.Tensor]:
    """The discrete SAC losses on plain tensors: TD(0) target from the target critics and the
    actor's next-state distribution, then :func:`_losses_from_values` (``DiscreteSACLoss``'s math)."""
    with torch.no_grad():
        next_prob, _ = _policy(actor, head, next_actor_in, next_mask_in)
        next_log_prob = torch.log(torch.where(next_prob == 0, 1e-8, next_prob))  # as DiscreteSACLoss
        next_q = _critics(qnet, target_params, next_q_in)
        next_value = (next_prob * (next_q.amin(0) - alpha * next_log_prob)).sum(-1, keepdim=True)
        target_value = (reward + gamma * (~terminated).to(next_value.dtype) * next_value).squeeze(-1)
    chosen, min_q = _critic_values(qnet, params, q_in, action, actor_step)
    return _losses_from_values(
        chosen, target_value, actor_step, lambda: _policy(actor, head, actor_in, mask_in), min_q,
        alpha, log_alpha, target_entropy,
    )


def _losses_from_values(
    chosen, target_value, actor_step: bool, policy, min_q, alpha, log_alpha, target_entropy,
    loss_function: str = "l2",
) -> dict[str, torch.Tensor]:
    """The twin critics' loss from their values of the taken actions ``(num_qvalue_nets,
    *batch)`` and the target; on actor steps also the actor and alpha losses, ``policy()``
    giving the actor's ``(probs, log-probs)`` and ``min_q`` (:func:`_min_q`, None on critic
    steps) standing in for a second pass of the critics."""
    loss_qvalue = distance_loss(chosen, target_value.expand_as(chosen), loss_function=loss_function).sum(0).mean()
    out = {"loss_qvalue": loss_qvalue}
    if actor_step:
        prob, log_prob = policy()
        out["loss_actor"] = (prob * (alpha * log_prob - min_q)).sum(-1).mean()
        expected_log_prob = (log_prob * prob).sum(-1).detach()
        out["loss_alpha"] = (-log_alpha * (expected_log_prob + target_entropy)).mean()
        out["alpha"] = alpha
        out["entropy"] = -expected_log_prob.mean()
    return out
