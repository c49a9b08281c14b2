"""TorchRL heads on a goal-conditioned network: the (masked) categorical actor that collects and
is trained, and the Q network ``DiscreteSACLoss`` duplicates into twin critics."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor

from msrs_torchrl.networks.distributions import MaskedCategorical
from msrs_torchrl.networks.mlp import GoalConditionedMLP

__all__ = ["make_actor", "make_qvalue", "actor_network", "NEG_INF"]

#: Logit given to masked actions before normalisation. With ``-inf``, ``DiscreteSACLoss`` in
#: torchrl 0.14 returns NaN actor and alpha losses (0 * -inf); -1e9 keeps every loss finite and
#: still gives masked actions probability 0 (see :mod:`msrs_torchrl.networks.distributions`).
NEG_INF = -1e9


def actor_network(actor: ProbabilisticActor) -> nn.Module:
    """The network behind an actor made by :func:`make_actor` (what checkpoints store)."""
    return actor.module[0].module


def make_actor(
    num_modules: int,
    num_actions: int,
    action_spec=None,
    hidden_sizes=(256, 256, 256),
    layer_norm: bool = True,
    inputs: str = "absolute",
    masked: bool = True,
    module: nn.Module | None = None,
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` reading ``positions``, ``desired_goal`` (and ``action_mask``
    when ``masked``) and writing ``action``; pass ``module`` to share another actor's network."""
    if module is None:
        module = GoalConditionedMLP(num_modules, num_actions, hidden_sizes, layer_norm, inputs)
    logits = TensorDictModule(module, in_keys=["positions", "desired_goal"], out_keys=["logits"])
    if masked:
        return ProbabilisticActor(
            logits,
            in_keys={"logits": "logits", "mask": "action_mask"},
            distribution_class=MaskedCategorical,
            distribution_kwargs={"neg_inf": NEG_INF},
            spec=action_spec,
            return_log_prob=False,
        )
    return ProbabilisticActor(
        logits,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        spec=action_spec,
        return_log_prob=False,
    )


def make_qvalue(
    num_modules: int,
    num_actions: int,
    hidden_sizes=(256, 256, 256),
    layer_norm: bool = True,
    inputs: str = "absolute",
) -> TensorDictModule:
    """A Q network writing ``action_value`` (one value per action) for ``DiscreteSACLoss``."""
    return TensorDictModule(
        GoalConditionedMLP(num_modules, num_actions, hidden_sizes, layer_norm, inputs),
        in_keys=["positions", "desired_goal"],
        out_keys=["action_value"],
    )
