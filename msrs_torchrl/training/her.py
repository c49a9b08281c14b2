"""Hindsight goal relabelling as a TorchRL replay-buffer transform.

:class:`HindsightRelabel` relabels sampled transitions with goals achieved later in their own
trajectory (Andrychowicz et al., 2017, "Hindsight Experience Replay"), and
:func:`~msrs_torchrl.training.buffers.make_her_replay_buffer` builds the replay buffer it is meant for: a
:class:`~torchrl.data.TensorDictReplayBuffer` whose :class:`~torchrl.data.SliceSampler` returns
contiguous pieces of trajectories, so that the transform sees the future of every step it
relabels.

How the pieces fit (torchrl 0.14, checked in ``tests/test_her.py``):

- ``ReplayBuffer.sample`` calls ``transform(batch)``, i.e. :meth:`HindsightRelabel.forward`, on
  every sampled batch; ``extend`` calls ``transform.inv``, which this transform leaves as the
  identity: nothing is changed on write, relabelling is redrawn on every sample.
- ``SliceSampler(traj_key=("collector", "traj_ids"))`` cuts the storage into *runs*: maximal
  blocks of consecutive storage slots with the same trajectory id. It does not join pieces of a
  trajectory that are not adjacent in storage. A collector batch ``[B, T]`` extended as
  ``data.reshape(-1)`` (row major) keeps each environment's ``T`` steps adjacent, so every run
  is one piece of one trajectory, but a trajectory that spans two collector batches is two runs
  and a slice never covers both. ``SliceSampler(fragmented=True, step_key="step_count")``
  rebuilds whole trajectories from ids and step numbers wherever they are stored; it needs a
  step counter in the data (torchrl's ``StepCounter`` transform, or an environment that writes
  ``step_count`` like :class:`~msrs_torchrl.envs.BitFlippingEnv`).
- A ``SliceSampler`` with its default ``truncated_key=("next", "truncated")`` writes
  ``("next", "truncated")``, ``("next", "done")`` and ``("next", "terminated")`` into the batch
  *after* the transform has run, from the stored values: that would undo the termination this
  transform recomputes. :func:`make_her_replay_buffer` therefore builds its sampler with
  ``truncated_key=None``; the stored ``truncated`` / ``done`` flags are then the environment's.
  (The slice-end truncation that sampler would add matters for multi-step value targets, not
  for the one-step targets of DQN or SAC.)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs.transforms import Transform

__all__ = ["HindsightRelabel", "STRATEGIES"]

#: Goal-selection strategies of :class:`HindsightRelabel`.
STRATEGIES = ("future", "final", "episode")

RewardFn = Callable[[TensorDictBase], "torch.Tensor | tuple[torch.Tensor, torch.Tensor]"]


def _next(key: NestedKey) -> tuple[str, ...]:
    key = unravel_key(key)
    return ("next", *key) if isinstance(key, tuple) else ("next", key)


def _rows(tensor: torch.Tensor, n: int) -> torch.Tensor:
    """``tensor`` as ``(n, -1)``: one row of values per transition."""
    return tensor.reshape(n, -1)


class HindsightRelabel(Transform):
    """Relabel a fraction of every sampled batch with goals achieved later in the trajectory.

    For each sampled transition, with probability ``her_ratio`` (independently), the transform
    picks a step ``t'`` of the same trajectory piece (see *Segments* below) and replaces both
    ``desired_goal`` and ``("next", desired_goal)`` (when present) with
    ``("next", achieved_goal)`` at ``t'``, the goal reached by the state *after* step ``t'``:

    - ``"future"``: ``t'`` uniform in ``[t, last step of the segment]`` (the paper's
      recommended strategy; ``t' = t`` gives the goal the transition itself achieved);
    - ``"final"``: ``t'`` is the last step of the segment;
    - ``"episode"``: ``t'`` uniform over the whole segment (past steps included).

    Goals never come from another trajectory. Then ``reward_fn(sub)`` is called once on the
    relabelled transitions only (a tensordict holding every key of the batch, goals already
    replaced) and must return either

    - a reward tensor of shape ``(*b, 1)`` or ``(*b,)`` (the contract of torchrl's
      :class:`~torchrl.data.HERReplayBuffer`), written to ``reward_key``; or
    - a tuple ``(reward, terminated)``; then ``terminated_key`` is set too, and
      ``done_key = terminated | truncated`` with ``truncated`` read from ``truncated_key`` (all
      False if the batch has no such entry).

    Transitions that are not relabelled are returned exactly as stored. ``her_ratio=0.8`` is the
    paper's ``k = 4`` relabelled goals per original one. Compared with
    :class:`~torchrl.data.HERReplayBuffer`, whose ``"future"`` goals are the *current*
    ``achieved_goal`` at ``t' in [t, end]`` (so they include the state the transition started
    from and never the final state), the goals here are the achieved goals of the next states,
    as in the paper and in Stable-Baselines3. Passing
    ``achieved_goal_key=("next", "achieved_goal")`` to ``HERReplayBuffer`` makes the two draw
    from the same distribution.

    **Segments.** The batch is cut into segments, each a run of consecutive, time-contiguous
    steps of one trajectory, and goals are drawn inside the segment. Row ``i`` of a flattened
    batch starts a new segment when

    - it starts a row of the batch (a batch ``[..., L]`` is read as independent rows of ``L``
      steps: a ``[num_slices, L]`` batch, or a collector batch ``[B, T]``; a 1-D batch is one
      row);
    - its ``traj_key`` differs from row ``i - 1``'s, or ``done_key`` of row ``i - 1`` is set;
    - it does not follow row ``i - 1`` in time: by ``step_key`` (``step[i] != step[i-1] + 1``)
      when the batch holds it, otherwise by ``index_key``, the storage slot that torchrl's
      ``TensorDictRoundRobinWriter`` stores with every transition (``index[i] != index[i-1] + 1``;
      a run that wraps around the end of the storage is cut in two there), otherwise by the
      goals (``("next", achieved_goal)[i-1] != achieved_goal[i]``).

    A ``SliceSampler`` returns its slices one after the other, so each slice is one segment,
    and two slices of the same trajectory that happen to be drawn next to each other are joined
    only when they are contiguous in time. The last resort (goals) can join two pieces of a
    trajectory that are not contiguous but meet at the same state; step numbers or storage
    indices make the cut exact. Hence "future" means future *within the slice*: with
    ``slice_len`` at least the episode length and a sampler that sees whole trajectories
    (``fragmented=True``), the whole remaining episode; with a plain ``SliceSampler`` over
    collector batches, the rest of the trajectory's piece in that collector batch; with shorter
    slices, at most ``slice_len`` steps ahead. ``"final"`` is likewise the last step of the
    segment, the episode's last step only when the segment reaches it. Padded slices
    (``SliceSampler(pad_output=True)``) are not supported: the padding repeats the last step,
    which would be drawn as a goal more often.

    **Samplers.** The goals come from the steps beside each transition in the batch, so the
    buffer must sample slices of trajectories (a ``SliceSampler``, or whole trajectories of a
    storage of ``[T]`` rows). Under a sampler of single transitions (``RandomSampler``) every
    relabelled goal would be the transition's own next achieved goal; the first relabelled
    batch in which most transitions stand alone (episode ends aside) raises a ``UserWarning``
    saying so, once per transform.

    **When to prefer torchrl's** :class:`~torchrl.data.HERReplayBuffer`. It draws goals over the
    whole stored episode, found from done flags in storage order; it ignores trajectory ids and
    needs a 1-D storage in which each episode is stored contiguously. Data from a batched
    collector must then be written trajectory by trajectory (``Collector(...,
    trajs_per_batch=..., traj_format="cat")``); extended with ``data.reshape(-1)`` of a
    ``[B, T]`` batch, episodes that straddle collector batches get goals from other
    trajectories. It relabels a fixed ``int(batch_size * her_ratio)`` transitions per batch and
    supports a ``"random"`` strategy. Use this transform when the buffer is filled with
    collector batches as they come, when trajectory ids are the reliable boundary, when the
    buffer uses a ``SliceSampler`` anyway, or when ``reward_fn`` also decides termination.

    Args:
        reward_fn: ``reward_fn(td)`` as above. For :class:`~msrs_torchrl.envs.MSRSEnv`, its
            ``compute_reward``; for :class:`~msrs_torchrl.envs.BitFlippingEnv`, its
            ``reward_fn``.

    Keyword Args:
        her_ratio: probability that a sampled transition is relabelled, in ``[0, 1]``.
            Default: ``0.8``.
        strategy: ``"future"`` (default), ``"final"`` or ``"episode"``.
        desired_goal_key: the goal the policy is conditioned on. Default ``"desired_goal"``;
            ``("next", desired_goal_key)`` is relabelled too when present.
        achieved_goal_key: the goal a state achieves. Default ``"achieved_goal"``; the goals are
            read from ``("next", achieved_goal_key)``.
        reward_key, terminated_key, done_key, truncated_key: default ``("next", "reward")``,
            ``("next", "terminated")``, ``("next", "done")``, ``("next", "truncated")``.
        traj_key: trajectory id of every transition, as written by torchrl collectors. Default
            ``("collector", "traj_ids")``; ``None`` relies on ``done_key`` and contiguity alone.
        step_key: step number within the episode, used for contiguity when the batch holds it.
            Default ``"step_count"`` (torchrl's ``StepCounter``); ``None`` ignores it.
        index_key: storage slot of every transition, used for contiguity when the batch holds it
            and ``step_key`` does not. Default ``"index"``; ``None`` ignores it.
        generator: ``torch.Generator`` for the relabelling draws (on the data's device); its
            state is part of the transform's ``state_dict`` and of ``ReplayBuffer.dumps``.
            Default: the global RNG.

    Raises:
        ValueError: ``her_ratio`` outside ``[0, 1]``, an unknown ``strategy``; at sample time a
            0-dim batch, goal shapes that differ, or a ``reward_fn`` output of the wrong size.
        KeyError: at sample time, when ``desired_goal_key``, ``("next", achieved_goal_key)``,
            ``reward_key`` or ``traj_key`` is missing from the batch.

    Examples:
        >>> from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
        >>> from msrs_torchrl.envs import BitFlippingEnv
        >>> rb = TensorDictReplayBuffer(
        ...     storage=LazyTensorStorage(100_000),
        ...     sampler=SliceSampler(
        ...         slice_len=10, traj_key=("collector", "traj_ids"), strict_length=False,
        ...         truncated_key=None,  # keep the recomputed termination (see the module doc)
        ...     ),
        ...     batch_size=320,
        ... )
        >>> _ = rb.append_transform(HindsightRelabel(BitFlippingEnv.reward_fn, her_ratio=0.8))
        >>> # the same buffer in one call:
        >>> rb = make_her_replay_buffer(100_000, 320, 10, BitFlippingEnv.reward_fn)
    """

    def __init__(
        self,
        reward_fn: RewardFn,
        *,
        her_ratio: float = 0.8,
        strategy: str = "future",
        desired_goal_key: NestedKey = "desired_goal",
        achieved_goal_key: NestedKey = "achieved_goal",
        reward_key: NestedKey = ("next", "reward"),
        terminated_key: NestedKey = ("next", "terminated"),
        done_key: NestedKey = ("next", "done"),
        truncated_key: NestedKey = ("next", "truncated"),
        traj_key: NestedKey | None = ("collector", "traj_ids"),
        step_key: NestedKey | None = "step_count",
        index_key: NestedKey | None = "index",
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[])
        if not callable(reward_fn):
            raise TypeError(f"reward_fn must be callable, got {type(reward_fn).__name__}")
        her_ratio = float(her_ratio)
        if not 0.0 <= her_ratio <= 1.0:
            raise ValueError(f"her_ratio must be in [0, 1], got {her_ratio}")
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}: expected one of {STRATEGIES}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
        self.reward_fn = reward_fn
        self.her_ratio = her_ratio
        self.strategy = strategy
        self.desired_goal_key = unravel_key(desired_goal_key)
        self.achieved_goal_key = unravel_key(achieved_goal_key)
        self.reward_key = unravel_key(reward_key)
        self.terminated_key = unravel_key(terminated_key)
        self.done_key = unravel_key(done_key)
        self.truncated_key = unravel_key(truncated_key)
        self.traj_key = None if traj_key is None else unravel_key(traj_key)
        self.step_key = None if step_key is None else unravel_key(step_key)
        self.index_key = None if index_key is None else unravel_key(index_key)
        self.generator = generator
        self._sampler_checked = False  # the first relabelled batch is checked for slices

    # -- replay-buffer interface ------------------------------------------------------------

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel ``tensordict`` (a sampled batch) in place and return it."""
        if tensordict.ndim == 0:
            raise ValueError("HindsightRelabel needs a batch with at least one dimension, got a 0-dim tensordict")
        if self.her_ratio == 0.0 or tensordict.numel() == 0:
            return tensordict
        flat = tensordict.reshape(-1)
        n = flat.shape[0]
        next_ag = self._require(flat, _next(self.achieved_goal_key), "('next', achieved_goal_key)")
        goal = self._require(flat, self.desired_goal_key, "desired_goal_key")
        if next_ag.shape[1:] != goal.shape[1:]:
            raise ValueError(
                f"achieved goals {_next(self.achieved_goal_key)} have per-transition shape "
                f"{tuple(next_ag.shape[1:])} but {self.desired_goal_key!r} has {tuple(goal.shape[1:])}"
            )
        old_reward = self._require(flat, self.reward_key, "reward_key")
        if self.traj_key is not None:
            self._require(flat, self.traj_key, "traj_key")

        device = next_ag.device
        relabel = torch.rand(n, generator=self.generator, device=device) < self.her_ratio
        idx = relabel.nonzero().squeeze(-1)
        if idx.numel() == 0:
            return tensordict
        seg_start, seg_end = self._segments(flat, tensordict.shape[-1], next_ag)
        if not self._sampler_checked:
            self._sampler_checked = True
            self._warn_without_slices(flat, seg_start, seg_end)
        src = self._goal_steps(idx, seg_start[idx], seg_end[idx])

        new_goal = next_ag[src].to(goal.dtype)
        sub = flat[idx]
        sub.set(self.desired_goal_key, new_goal)
        next_goal_key = _next(self.desired_goal_key)
        has_next_goal = flat.get(next_goal_key, None) is not None
        if has_next_goal:
            sub.set(next_goal_key, new_goal)
        out = self.reward_fn(sub)
        if isinstance(out, (tuple, list)):
            if len(out) != 2:
                raise ValueError(f"reward_fn must return a reward or (reward, terminated), got {len(out)} values")
            reward, terminated = out
        else:
            reward, terminated = out, None

        self._write(tensordict, self.desired_goal_key, goal, idx, new_goal)
        if has_next_goal:
            self._write(tensordict, next_goal_key, flat.get(next_goal_key), idx, new_goal)
        self._write(tensordict, self.reward_key, old_reward, idx, reward, "reward")
        if terminated is not None:
            old_term = flat.get(self.terminated_key, None)
            if old_term is None:
                old_term = torch.zeros(n, 1, dtype=torch.bool, device=device)
            done = self._write(tensordict, self.terminated_key, old_term, idx, terminated, "terminated")
            truncated = flat.get(self.truncated_key, None)
            if truncated is not None:
                done = done | truncated[idx].reshape(done.shape).to(done.dtype)
            old_done = flat.get(self.done_key, None)
            self._write(tensordict, self.done_key, old_term if old_done is None else old_done, idx, done)
        return tensordict

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Nothing is changed on write (``extend`` / ``add``): relabelling happens on sample.
        return tensordict

    # -- state (ReplayBuffer.dumps / loads go through state_dict) ----------------------------

    def get_extra_state(self) -> dict[str, Any]:
        if self.generator is None:
            return {}
        return {"generator_state": self.generator.get_state()}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        gen_state = (state or {}).get("generator_state")
        if gen_state is not None:
            if self.generator is None:
                self.generator = torch.Generator()
            self.generator.set_state(gen_state)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(strategy={self.strategy!r}, her_ratio={self.her_ratio}, "
            f"desired_goal_key={self.desired_goal_key!r}, achieved_goal_key={self.achieved_goal_key!r}, "
            f"traj_key={self.traj_key!r})"
        )

    # -- internals ------------------------------------------------------------------------

    @staticmethod
    def _require(td: TensorDictBase, key: NestedKey, role: str) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            keys = sorted(str(k) for k in td.keys(include_nested=True, leaves_only=True))
            raise KeyError(
                f"HindsightRelabel: {role}={key!r} is not in the sampled batch (keys: {keys}). "
                "Store it with every transition or pass the right key to HindsightRelabel."
            )
        return value

    def _segments(
        self, flat: TensorDictBase, row_len: int, next_ag: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """First and last flat index of the segment of every row."""
        n = flat.shape[0]
        device = next_ag.device
        arange = torch.arange(n, device=device)
        start = arange % row_len == 0
        brk = torch.zeros(n - 1, dtype=torch.bool, device=device)  # brk[i]: row i+1 starts anew
        if self.traj_key is not None:
            traj = _rows(flat.get(self.traj_key), n)
            brk |= (traj[1:] != traj[:-1]).any(-1)
        done = flat.get(self.done_key, None)
        if done is not None:
            brk |= _rows(done, n)[:-1].any(-1)
        step = None if self.step_key is None else flat.get(self.step_key, None)
        index = None if self.index_key is None else flat.get(self.index_key, None)
        if step is not None:
            step = _rows(step, n)[:, 0]
            brk |= step[1:] != step[:-1] + 1
        elif index is not None:
            index = _rows(index, n)[:, 0]
            brk |= index[1:] != index[:-1] + 1
        else:
            ag = flat.get(self.achieved_goal_key, None)
            if ag is not None:
                brk |= (_rows(next_ag, n)[:-1] != _rows(ag, n)[1:]).any(-1)
        start[1:] |= brk
        end = torch.ones(n, dtype=torch.bool, device=device)
        end[:-1] = start[1:]
        seg_start = torch.where(start, arange, 0).cummax(0).values
        seg_end = torch.where(end, arange, n).flip(0).cummin(0).values.flip(0)
        return seg_start, seg_end

    #: Above this share of transitions alone in their segment, the batch is not made of slices.
    ALONE_SHARE = 0.5

    def _warn_without_slices(self, flat: TensorDictBase, seg_start: torch.Tensor, seg_end: torch.Tensor) -> None:
        """Warn (once, from the first relabelled batch) when most sampled transitions have no
        other step of their trajectory beside them: a sampler of single transitions (torchrl's
        ``RandomSampler``) rather than of slices, under which every relabelled goal is the
        transition's own next achieved goal whatever the strategy. Transitions that end an
        episode are alone by right and not counted."""
        n = flat.shape[0]
        if n < 2:
            return
        alone = seg_start == seg_end
        done = flat.get(self.done_key, None)
        if done is not None:
            alone &= ~_rows(done, n).any(-1)
        share = float(alone.float().mean())
        if share > self.ALONE_SHARE:
            warnings.warn(
                f"HindsightRelabel: {share:.0%} of the sampled transitions have no other step of their "
                f"trajectory in the batch, so strategy={self.strategy!r} can only relabel them with their own "
                "next achieved goal: sample slices of trajectories, with a SliceSampler "
                "(make_her_replay_buffer builds one), not single transitions (RandomSampler)",
                UserWarning,
                stacklevel=3,
            )

    def _goal_steps(self, idx: torch.Tensor, first: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
        """Flat index ``t'`` whose next achieved goal relabels each row of ``idx``."""
        if self.strategy == "final":
            return last
        low = idx if self.strategy == "future" else first
        u = torch.rand(idx.shape[0], generator=self.generator, device=idx.device)
        span = last - low + 1
        return low + (u * span).long().clamp(max=span - 1)

    @staticmethod
    def _write(
        td: TensorDictBase,
        key: NestedKey,
        old: torch.Tensor,
        idx: torch.Tensor,
        values: torch.Tensor,
        what: str | None = None,
    ) -> torch.Tensor:
        """Set ``key`` to ``old`` with rows ``idx`` replaced by ``values``; returns those rows."""
        row_shape = old.shape[1:]
        values = torch.as_tensor(values, device=old.device)
        if what is not None and values.numel() != idx.numel() * math.prod(row_shape):
            raise ValueError(
                f"reward_fn returned a {what} of shape {tuple(values.shape)} for {idx.numel()} "
                f"relabelled transitions; expected {(idx.numel(), *row_shape)} to match {key!r}"
            )
        values = values.reshape(idx.shape[0], *row_shape).to(old.dtype)
        new = old.clone()
        new[idx] = values
        td.set(key, new.reshape(*td.shape, *row_shape))
        return values
