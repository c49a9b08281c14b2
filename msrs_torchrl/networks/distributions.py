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

__all__ = ["MaskedCategorical", "LOG_PROB_FLOOR", "SAMPLERS"]

#: How :meth:`MaskedCategorical.sample` draws: torch's multinomial (evaluation, so published
#: numbers reproduce exactly) or by inverse CDF (training's collection: much cheaper).
SAMPLERS = ("multinomial", "inverse_cdf")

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

    def __init__(self, logits: torch.Tensor, mask: torch.Tensor, neg_inf: float = -1e9, sampler: str = "multinomial"):
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        self._mask = mask
        self.neg_inf = neg_inf
        self.sampler = sampler
        log_probs = torch.log_softmax(logits.masked_fill(~mask, neg_inf), dim=-1)
        super().__init__(logits=log_probs.clamp(min=LOG_PROB_FLOOR), validate_args=False)

    @property
    def mask(self) -> torch.Tensor:
        return self._mask

    @lazy_property
    def probs(self) -> torch.Tensor:
        return torch.softmax(self.logits, dim=-1).masked_fill(~self._mask, 0.0)

    def sample(self, sample_shape=()) -> torch.Tensor:
        """``multinomial``: torch's sampler (an exponential variate per action, then an argmax);
        ``inverse_cdf``: one uniform variate per draw against the cumulative probabilities, the
        same distribution for far fewer random numbers (collection at 6 modules spent about a
        fifth of its time drawing 289 exponentials per environment and step)."""
        if self.sampler == "multinomial":
            return super().sample(sample_shape)
        with torch.no_grad():
            probs = self.probs
            cdf = probs.double().cumsum(-1)  # float64: the last entry is the total, within 1e-16
            shape = torch.Size(sample_shape) + cdf.shape[:-1]
            u = torch.rand((*shape, 1), dtype=cdf.dtype, device=cdf.device) * cdf[..., -1:]
            index = torch.searchsorted(cdf.expand(*shape, cdf.shape[-1]).contiguous(), u, right=True)
            index = index.clamp_(max=cdf.shape[-1] - 1)
            # u rounding up to the total would land past the last valid action: take the mode there
            invalid = probs.expand(*shape, probs.shape[-1]).gather(-1, index) == 0
            return torch.where(invalid, self.mode.expand(shape)[..., None], index).squeeze(-1)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        return self.logits.gather(-1, value.long().unsqueeze(-1)).squeeze(-1)
