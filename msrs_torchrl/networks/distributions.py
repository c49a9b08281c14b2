"""A masked categorical distribution that never takes torch's slow ``exp`` path.

On x86 CPUs torch's vectorised ``exp`` (and ``logsumexp``, which calls it) is 50-200x slower
on inputs below about -87, where the result underflows: a masked logit of -1e9 and the
peaked log-probabilities of a trained policy hit that path in every policy call and every loss
step (``benchmarks/update_speed.py`` times it). :class:`MaskedCategorical` here normalises with
``log_softmax`` (which does not take that path) and floors the log-probabilities at
:data:`LOG_PROB_FLOOR`, so any later ``exp`` of them stays on the fast path, while the
probabilities of masked actions stay exactly 0 (they are never sampled, and the greedy action is
the most probable valid one).
"""

from __future__ import annotations

import torch
from torch.distributions import Categorical
from torch.distributions.utils import lazy_property

__all__ = ["MaskedCategorical", "LOG_PROB_FLOOR"]

#: Smallest log-probability kept: ``exp(-87)`` is still a normal float32 (1.6e-38).
LOG_PROB_FLOOR = -87.0


class MaskedCategorical(Categorical):
    """``Categorical(logits)`` restricted to ``mask``; a drop-in for TorchRL's
    ``MaskedCategorical(logits, mask=mask, neg_inf=...)`` in ``ProbabilisticActor``.

    ``logits`` (normalised log-probabilities) are floored at :data:`LOG_PROB_FLOOR`, masked
    actions included; ``probs`` are exactly 0 on masked actions and sum to 1 on the others
    (within float rounding). Every row of ``mask`` needs at least one True entry.
    """

    arg_constraints: dict = {}

    def __init__(self, logits: torch.Tensor, mask: torch.Tensor, neg_inf: float = -1e9):
        self._mask = mask
        self.neg_inf = neg_inf
        log_probs = torch.log_softmax(logits.masked_fill(~mask, neg_inf), dim=-1)
        super().__init__(logits=log_probs.clamp(min=LOG_PROB_FLOOR), validate_args=False)

    @property
    def mask(self) -> torch.Tensor:
        return self._mask

    @lazy_property
    def probs(self) -> torch.Tensor:
        return torch.softmax(self.logits, dim=-1).masked_fill(~self._mask, 0.0)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        return self.logits.gather(-1, value.long().unsqueeze(-1)).squeeze(-1)
