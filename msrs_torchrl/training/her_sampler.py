"""A TorchRL sampler of transitions paired with the steps that give their hindsight goals.

:class:`HindsightSampler` draws single transitions uniformly from a 1-D storage, like
torchrl's ``RandomSampler``, and for each one a second step of the same trajectory (later in
it, for the ``"future"`` strategy), whose next achieved goal :class:`HindsightRelabel` with
``paired=True`` puts in its place. The storage gathers two rows a transition, where a
``SliceSampler`` of whole episodes gathers every step of every sampled episode; this is the
fast path for Gymnasium ``GoalEnv`` tasks (``docs/her-library.md``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data.replay_buffers.samplers import Sampler

from msrs_torchrl.training.her import STRATEGIES, run_bounds

__all__ = ["HindsightSampler"]


class HindsightSampler(Sampler):
    """Sample ``batch_size`` transitions and, after them, the ``batch_size`` steps whose
    ``("next", achieved_goal)`` are their hindsight goals.

    ``sample(storage, b)`` returns ``2 b`` storage indices: ``t`` (uniform over the stored
    transitions) then ``t'``, a step of the same trajectory piece chosen by ``strategy``:

    - ``"future"``: ``t'`` uniform in ``[t, last step of the piece]`` (``t' = t`` gives the goal
      the transition itself achieved, as in the paper and Stable-Baselines3);
    - ``"final"``: the last step of the piece;
    - ``"episode"``: uniform over the whole piece.

    A *piece* is a run of consecutive storage slots with the same ``traj_key``, cut after every
    slot whose ``done_key`` is set and at the end of the storage. Write whole transitions in
    time order (a collector batch ``[B, T]`` as ``data.reshape(-1)`` keeps each environment's
    steps adjacent): a trajectory's steps form one piece where they lie side by side in the
    storage, and goals never come from another trajectory. The pieces are kept per slot and
    recomputed, vectorised, around the written slots on the first sample after a write.

    Use it in a plain ``ReplayBuffer`` with ``HindsightRelabel(reward_fn, paired=True)`` as
    its transform, which relabels a fraction of the first half with goals from the second half
    and returns the first half (``batch_size`` transitions):

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from msrs_torchrl.training.her import HindsightRelabel
        >>> def reward_fn(td):  # 0 within 5 cm of the goal, -1 elsewhere (Fetch's rule)
        ...     d = (td["next", "achieved_goal"] - td["desired_goal"]).norm(dim=-1, keepdim=True)
        ...     return -(d > 0.05).float()
        >>> steps = 50
        >>> ag = torch.randn(steps + 1, 3).mul(0.02).cumsum(0)
        >>> last = torch.arange(steps).eq(steps - 1).unsqueeze(-1)
        >>> episode = TensorDict({
        ...     "observation": torch.randn(steps, 10), "action": torch.rand(steps, 4),
        ...     "achieved_goal": ag[:-1], "desired_goal": torch.ones(steps, 3),
        ...     "collector": {"traj_ids": torch.zeros(steps, dtype=torch.long)},
        ...     "next": {"achieved_goal": ag[1:], "desired_goal": torch.ones(steps, 3),
        ...              "reward": -torch.ones(steps, 1),
        ...              "terminated": torch.zeros(steps, 1, dtype=torch.bool),
        ...              "truncated": last, "done": last}}, [steps])
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(100_000), sampler=HindsightSampler(),
        ...                   batch_size=256, transform=HindsightRelabel(reward_fn, paired=True))
        >>> _ = rb.extend(episode)
        >>> batch = rb.sample()
        >>> batch.shape
        torch.Size([256])
        >>> bool((batch["next", "reward"] == reward_fn(batch)).all())
        True

    Args:
        strategy: ``"future"`` (default), ``"final"`` or ``"episode"``.

    Keyword Args:
        traj_key: the trajectory id stored with every transition. Default
            ``("collector", "traj_ids")`` (TorchRL's collectors); ``None``: pieces are cut by
            ``done_key`` alone.
        done_key: default ``("next", "done")``; ``None`` (or absent from the storage): pieces
            are cut by ``traj_key`` alone.

    Raises:
        ValueError: an unknown ``strategy``; at sample time, a storage that is not 1-D.
        KeyError: at sample time, ``traj_key`` missing from the storage.
        RuntimeError: sampling from an empty storage.
    """

    def __init__(
        self,
        strategy: str = "future",
        *,
        traj_key: NestedKey | None = ("collector", "traj_ids"),
        done_key: NestedKey | None = ("next", "done"),
    ) -> None:
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}: expected one of {STRATEGIES}")
        self.strategy = strategy
        self.traj_key = None if traj_key is None else unravel_key(traj_key)
        self.done_key = None if done_key is None else unravel_key(done_key)
        self._start: torch.Tensor | None = None  # first slot of every slot's piece
        self._end: torch.Tensor | None = None  # last slot of every slot's piece
        self._stale = True  # recompute every piece
        self._written: list[torch.Tensor] = []  # slots written since: recompute around them

    # -- writes invalidate the pieces around them ---------------------------------------------

    def add(self, index: int) -> None:
        self._written.append(torch.as_tensor(index).reshape(-1))

    def extend(self, index: torch.Tensor) -> None:
        self._written.append(torch.as_tensor(index).reshape(-1))

    def mark_update(self, index: int | torch.Tensor, *, storage: Any = None) -> None:
        self._written.append(torch.as_tensor(index).reshape(-1))

    def _empty(self) -> None:
        self._start = self._end = None
        self._stale = True
        self._written = []

    # -- sampling -------------------------------------------------------------------------------

    def sample(self, storage: Any, batch_size: int) -> tuple[torch.Tensor, dict]:
        n = len(storage)
        if n == 0:
            raise RuntimeError("HindsightSampler: cannot sample from an empty storage")
        if self._stale or self._end is None or self._end.shape[0] > n:
            self._pieces(storage, n)
        elif self._written or self._end.shape[0] != n:
            self._update(storage, n)
        end = self._end
        t = torch.randint(n, (batch_size,), generator=self._rng, device=end.device)
        last = end[t]
        if self.strategy == "final":
            goal = last
        else:
            low = t if self.strategy == "future" else self._start[t]
            span = last - low + 1
            u = torch.rand(batch_size, generator=self._rng, device=end.device)
            goal = low + (u * span).long().clamp(max=span - 1)
        return torch.cat([t, goal]), {}

    def _update(self, storage: Any, n: int) -> None:
        """Recompute the pieces around the slots written since the last sample only: from the
        start of the piece before the first written slot to the end of the piece after the
        last (those two slots were not written, so they still start and end pieces). A write
        scattered over the storage (a wrap-around) recomputes everything."""
        old_n = self._end.shape[0]
        written = torch.cat(self._written) if self._written else torch.empty(0, dtype=torch.long)
        if written.numel() == 0:  # the storage grew without a write we saw
            return self._pieces(storage, n)
        lo, hi = int(written.min()), int(written.max()) + 1
        if hi - lo > 4 * written.numel() or lo > old_n:
            return self._pieces(storage, n)
        if n > old_n:  # new slots: placeholders, all inside [lo, hi) and recomputed below
            grow = torch.arange(old_n, n, device=self._end.device)
            self._start, self._end = torch.cat([self._start, grow]), torch.cat([self._end, grow])
        lo = int(self._start[lo - 1]) if lo > 0 else 0
        hi = int(self._end[hi]) + 1 if hi < n else n
        start, end = self._window(self._data(storage), lo, hi)
        self._start[lo:hi] = start + lo
        self._end[lo:hi] = end + lo
        self._written = []

    def _pieces(self, storage: Any, n: int) -> None:
        """First and last slot of the piece of every stored slot, from the stored ids and flags."""
        self._start, self._end = self._window(self._data(storage), 0, n)
        self._stale = False
        self._written = []

    @staticmethod
    def _data(storage: Any) -> TensorDictBase:
        data = getattr(storage, "_storage", None)
        if not isinstance(data, TensorDictBase):
            raise ValueError(
                f"HindsightSampler needs a TensorDict storage (LazyTensorStorage, LazyMemmapStorage), "
                f"got {type(storage).__name__}"
            )
        if data.ndim != 1:
            raise ValueError(f"HindsightSampler needs a 1-D storage, got one of shape {tuple(data.shape)}")
        return data

    def _window(self, data: TensorDictBase, lo: int, hi: int) -> tuple[torch.Tensor, torch.Tensor]:
        """First and last slot (from ``lo``) of every slot's piece in ``[lo, hi)``, the window's
        ends counted as piece ends."""
        n = hi - lo
        device = data.device if data.device is not None else torch.device("cpu")
        brk = torch.zeros(max(n - 1, 0), dtype=torch.bool, device=device)  # brk[i]: slot i+1 starts a piece
        if self.traj_key is not None:
            traj = data.get(self.traj_key, None)
            if traj is None:
                raise KeyError(
                    f"HindsightSampler: traj_key={self.traj_key!r} is not in the storage; store it "
                    "with every transition (TorchRL's collectors do) or pass traj_key=None"
                )
            traj = traj[lo:hi].reshape(n, -1)
            brk |= (traj[1:] != traj[:-1]).any(-1)
        done = None if self.done_key is None else data.get(self.done_key, None)
        if done is not None:
            brk |= done[lo : hi - 1].reshape(n - 1, -1).any(-1)
        first = torch.ones(n, dtype=torch.bool, device=device)
        first[1:] = brk
        return run_bounds(first)

    # -- state: the pieces are recomputed from the storage, so there is nothing to keep ---------

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._stale = True

    def dumps(self, path: Any) -> None:
        return None

    def loads(self, path: Any) -> None:
        self._stale = True

    def __repr__(self) -> str:
        return f"{type(self).__name__}(strategy={self.strategy!r}, traj_key={self.traj_key!r}, done_key={self.done_key!r})"
