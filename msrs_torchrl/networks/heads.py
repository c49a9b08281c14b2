"""TorchRL heads on a goal-conditioned network: the (masked) categorical actor that collects and
is trained, and the Q network ``DiscreteSACLoss`` duplicates into twin critics."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor

from msrs_torchrl.networks.distributions import MaskedCategorical
from msrs_torchrl.networks.factorised import ModuleFactorisedNet
from msrs_torchrl.networks.mlp import GoalConditionedMLP

__all__ = ["make_actor", "make_qvalue", "build_network", "network_class", "actor_network", "serves_any_module_count",
           "NETWORKS", "NETWORK_KINDS", "NEG_INF"]

#: ``network.kind`` -> network class: the paper's MLP over flat features, or the
#: module-factorised encoder. A class builds itself from a config (``from_config``) and says
#: whether its weights serve every module count (``serves_any_module_count``); a new kind is
#: one entry here, its class, and its settings in the ``network`` config.
NETWORKS: dict[str, type[nn.Module]] = {"mlp": GoalConditionedMLP, "factorised": ModuleFactorisedNet}
NETWORK_KINDS = tuple(NETWORKS)

#: Logit given to masked actions before normalisation. With ``-inf``, ``DiscreteSACLoss`` in
#: torchrl 0.14 returns NaN actor and alpha losses (0 * -inf); -1e9 keeps every loss finite and
#: still gives masked actions probability 0 (see :mod:`msrs_torchrl.networks.distributions`).
NEG_INF = -1e9


def build_network(num_modules: int, num_actions: int, network) -> nn.Module:
    """The network a ``network`` config (a mapping: ``kind`` and its settings) describes; keys
    missing from checkpoints written before they existed take their first defaults."""
    return network_class(network.get("kind", "mlp")).from_config(num_modules, num_actions, network)


def network_class(kind: str) -> type[nn.Module]:
    """The class registered as ``network.kind=kind`` in :data:`NETWORKS`."""
    if kind not in NETWORKS:
        raise ValueError(f"network.kind must be one of {NETWORK_KINDS}, got {kind!r}")
    return NETWORKS[kind]


def serves_any_module_count(kind: str) -> bool:
    """Whether a network of this kind runs at module counts other than its training one."""
    return bool(network_class(kind).serves_any_module_count)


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
    sampler: str = "multinomial",
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` reading ``positions``, ``desired_goal`` (and ``action_mask``
    when ``masked``) and writing ``action``; pass ``module`` to share another actor's network.
    ``sampler``: how a masked actor draws actions (:data:`~msrs_torchrl.networks.SAMPLERS`)."""
    if module is None:
        module = GoalConditionedMLP(num_modules, num_actions, hidden_sizes, layer_norm, inputs)
    logits = TensorDictModule(module, in_keys=["positions", "desired_goal"], out_keys=["logits"])
    if masked:
        return ProbabilisticActor(
            logits,
            in_keys={"logits": "logits", "mask": "action_mask"},
            distribution_class=MaskedCategorical,
            distribution_kwargs={"neg_inf": NEG_INF, "sampler": sampler},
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
    module: nn.Module | None = None,
) -> TensorDictModule:
    """A Q network writing ``action_value`` (one value per action) for ``DiscreteSACLoss``;
    ``module``: any network of the same signature (default: the MLP)."""
    if module is None:
        module = GoalConditionedMLP(num_modules, num_actions, hidden_sizes, layer_norm, inputs)
    return TensorDictModule(module, in_keys=["positions", "desired_goal"], out_keys=["action_value"])
