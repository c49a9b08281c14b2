"""Networks: the paper's goal-conditioned MLP, the module-factorised encoder, and the TorchRL
actor and Q heads on either.

Used by training (``msrs_torchrl.training``) and by loading a trained policy
(``msrs_torchrl.checkpoint.load_policy``), so neither depends on the other.
"""

from msrs_torchrl.networks.distributions import LOG_PROB_FLOOR, SAMPLERS, MaskedCategorical
from msrs_torchrl.networks.factorised import ModuleFactorisedNet
from msrs_torchrl.networks.heads import (
    NEG_INF,
    NETWORK_KINDS,
    NETWORKS,
    actor_network,
    build_network,
    make_actor,
    make_qvalue,
    network_class,
    serves_any_module_count,
)
from msrs_torchrl.networks.mlp import GoalConditionedMLP, feature_size, goal_features

__all__ = ["MaskedCategorical", "LOG_PROB_FLOOR", "SAMPLERS", "GoalConditionedMLP", "ModuleFactorisedNet", "NETWORK_KINDS", "NETWORKS", "network_class", "serves_any_module_count", "build_network", "goal_features", "feature_size", "make_actor", "make_qvalue", "actor_network", "NEG_INF"]
