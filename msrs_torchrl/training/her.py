"""Hindsight goal relabelling as a TorchRL replay-buffer transform.

:class:`HindsightRelabel` relabels sampled transitions with goals achieved later in their own
trajectory (Andrychowicz et al., 2017, "Hindsight Experience Replay"), and
:func:`~msrs_torchrl.training.buffers.make_her_replay_buffer` builds the replay buffer it is meant for: a
:class:`~torchrl.data.TensorDictReplayBuffer` whose :class:`~torchrl.data.SliceSampler` returns
contiguous pieces of trajectories, so that the transform sees the future of every step it
relabels. :class:`GoalEnvReward` turns a Gymnasium ``GoalEnv``'s own ``compute_reward`` /
``compute_terminated`` into its reward function (``docs/her-library.md``, and
``examples/fetch_her.py`` on the Fetch tasks).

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

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs.transforms import Transform

__all__ = ["HindsightRelabel", "GoalEnvReward", "STRATEGIES"]

#: Goal-selection strategies of :class:`HindsightRelabel`.
STRATEGIES = ("future", "final", "episode")

RewardFn = Callable[[TensorDictBase], "torch.Tensor | tuple[torch.Tensor, torch.Tensor]"]
TerminatedFn = Callable[[TensorDictBase], torch.Tensor]


def run_bounds(start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last index of the run of every position, from ``start (n,)``: where a run
    begins (``start[0]`` is read as True). Vectorised: a running max and a reversed running min."""
    n = start.shape[0]
    arange = torch.arange(n, device=start.device)
    first = start.clone()
    first[:1] = True
    last = torch.ones_like(first)
    last[:-1] = first[1:]
    return torch.where(first, arange, 0).cummax(0).values, torch.where(last, arange, n).flip(0).cummin(0).values.flip(0)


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
        terminated_fn: the termination rule, ``terminated_fn(sub) -> terminated`` of shape
            ``(*b, 1)`` or ``(*b,)``, called on the relabelled transitions after ``reward_fn``
            (then ``done = terminated | truncated`` as above). ``None`` (default): termination is
            recomputed only when ``reward_fn`` returns ``(reward, terminated)``, otherwise the
            stored flags are kept, as torchrl's ``HERReplayBuffer`` does. Giving both a tuple
            from ``reward_fn`` and ``terminated_fn`` raises ``ValueError`` at sample time.
            :class:`GoalEnvReward` is both at once for a Gymnasium ``GoalEnv``.
        keep: return only this many transitions, drawn uniformly without replacement from the
            sampled batch (relabelling draws goals from the whole batch first), as a new 1-D
            batch. With a ``SliceSampler`` over whole episodes this gives a batch of
            transitions from many episodes, each with the episode's whole future to draw goals
            from. The batch shape changes, so use it in a plain ``ReplayBuffer``: a
            ``TensorDictReplayBuffer`` writes the sampled ``index`` into the batch after the
            transform and fails on the new shape. A batch of no more than ``keep``
            transitions is returned whole. Default ``None``: the batch is returned whole,
            relabelled in place.
        paired: the batch is ``2 b`` rows laid out as
            :class:`~msrs_torchrl.training.her_sampler.HindsightSampler` returns them: ``b``
            transitions, then for each the step whose ``("next", achieved_goal)`` is its
            hindsight goal (the sampler's ``strategy`` chose it; this transform's is not used).
            The first ``b`` rows are returned, ``her_ratio`` of them relabelled. Goals and
            trajectory ids are checked to pair up. Use it in a plain ``ReplayBuffer``, as for
            ``keep`` (which it excludes). Default ``False``.

    Raises:
        ValueError: ``her_ratio`` outside ``[0, 1]``, an unknown ``strategy``; at sample time a
            0-dim batch, goal shapes that differ, or a ``reward_fn`` output of the wrong size.
        KeyError: at sample time, when ``desired_goal_key``, ``("next", achieved_goal_key)``,
            ``reward_key`` or ``traj_key`` is missing from the batch.

    Examples:
        Episodes of a goal-conditioned task (Gymnasium-robotics keys), stored as a TorchRL
        collector writes them; the buffer samples 32 whole episodes and the transform returns
        256 transitions drawn among them, 80% of them relabelled:

        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer, SliceSampler
        >>> def reward_fn(td):  # 0 within 5 cm of the goal, -1 elsewhere (Fetch's rule)
        ...     d = (td["next", "achieved_goal"] - td["desired_goal"]).norm(dim=-1, keepdim=True)
        ...     return -(d > 0.05).float()
        >>> def episode(i, steps=50):  # one episode of a random walk towards a fixed goal
        ...     ag = torch.randn(steps + 1, 3).mul(0.02).cumsum(0)
        ...     last = torch.arange(steps).eq(steps - 1).unsqueeze(-1)
        ...     td = TensorDict({
        ...         "observation": torch.randn(steps, 10), "action": torch.rand(steps, 4),
        ...         "achieved_goal": ag[:-1], "desired_goal": torch.ones(steps, 3),
        ...         "collector": {"traj_ids": torch.full((steps,), i)},
        ...         "next": {"achieved_goal": ag[1:], "desired_goal": torch.ones(steps, 3),
        ...                  "terminated": torch.zeros(steps, 1, dtype=torch.bool),
        ...                  "truncated": last, "done": last}}, [steps])
        ...     td["next", "reward"] = reward_fn(td)
        ...     return td
        >>> rb = ReplayBuffer(
        ...     storage=LazyTensorStorage(100_000),
        ...     sampler=SliceSampler(slice_len=50, traj_key=("collector", "traj_ids"),
        ...                          truncated_key=None),  # keep the recomputed termination
        ...     batch_size=32 * 50,
        ...     transform=HindsightRelabel(reward_fn, keep=256),
        ... )
        >>> for i in range(10):
        ...     _ = rb.extend(episode(i))
        >>> batch = rb.sample()
        >>> batch.shape
        torch.Size([256])
        >>> bool((batch["next", "reward"] == reward_fn(batch)).all())  # rewards match the goals
        True
        >>> bool((batch["desired_goal"] == batch["next", "desired_goal"]).all())
        True

        Without ``keep``, every sampled slice is returned, relabelled in place; the project's
        own factory builds such a buffer (a ``TensorDictReplayBuffer``):

        >>> from msrs_torchrl.envs import BitFlippingEnv
        >>> from msrs_torchrl.training.buffers import make_her_replay_buffer
        >>> rb = make_her_replay_buffer(100_000, 320, 10, BitFlippingEnv.reward_fn)
        >>> isinstance(rb.transform[-1], HindsightRelabel)
        True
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
        terminated_fn: TerminatedFn | None = None,
        keep: int | None = None,
        paired: bool = False,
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
        if terminated_fn is not None and not callable(terminated_fn):
            raise TypeError(f"terminated_fn must be callable, got {type(terminated_fn).__name__}")
        if keep is not None and (isinstance(keep, bool) or int(keep) != keep or keep < 1):
            raise ValueError(f"keep must be a positive integer or None, got {keep!r}")
        self.generator = generator
        self.terminated_fn = terminated_fn
        self.keep = None if keep is None else int(keep)
        self.paired = bool(paired)
        if self.paired and self.keep is not None:
            raise ValueError("keep and paired exclude each other: a paired batch returns its first half")
        self._sampler_checked = False  # the first relabelled batch is checked for slices

    # -- replay-buffer interface ------------------------------------------------------------

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel ``tensordict`` (a sampled batch) in place and return it; with ``keep``, return
        a new 1-D batch of ``keep`` transitions drawn from it (relabelled) instead."""
        if tensordict.ndim == 0:
            raise ValueError("HindsightRelabel needs a batch with at least one dimension, got a 0-dim tensordict")
        if tensordict.numel() == 0 or (self.her_ratio == 0.0 and self.keep is None and not self.paired):
            return tensordict
        flat = tensordict if tensordict.ndim == 1 else tensordict.reshape(-1)
        n = flat.shape[0]
        next_ag = self._require(flat, _next(self.achieved_goal_key), "('next', achieved_goal_key)")
        goal = self._require(flat, self.desired_goal_key, "desired_goal_key")
        if next_ag.shape[1:] != goal.shape[1:]:
            raise ValueError(
                f"achieved goals {_next(self.achieved_goal_key)} have per-transition shape "
                f"{tuple(next_ag.shape[1:])} but {self.desired_goal_key!r} has {tuple(goal.shape[1:])}"
            )
        self._require(flat, self.reward_key, "reward_key")
        if self.traj_key is not None:
            self._require(flat, self.traj_key, "traj_key")

        device = next_ag.device
        rows = None  # flat index of every returned transition (None: all, in order)
        if self.paired:
            rows = self._pair_rows(flat, n)
            out = flat[: rows.shape[0]]  # a fresh gather from the storage: written in place
        elif self.keep is not None and self.keep < n:
            rows = torch.randperm(n, generator=self.generator, device=device)[: self.keep]
            out = flat[rows]  # a new batch; the sampled one is left as it is
        else:
            out = tensordict
        m = n if rows is None else rows.shape[0]
        relabel = torch.rand(m, generator=self.generator, device=device) < self.her_ratio
        pos = relabel.nonzero().squeeze(-1)  # positions in ``out``
        if pos.numel() == 0:
            return out
        idx = pos if rows is None else rows[pos]  # the same transitions in ``flat``
        if self.paired:
            src = idx + m  # the sampler's goal step of row i is row m + i
        else:
            seg_start, seg_end = self._segments(flat, tensordict.shape[-1], next_ag)
            if not self._sampler_checked:
                self._sampler_checked = True
                self._warn_without_slices(flat, seg_start, seg_end)
            src = self._goal_steps(idx, seg_start[idx], seg_end[idx])

        new_goal = next_ag[src].to(goal.dtype)
        out_flat = out if out.ndim == 1 else out.reshape(-1)
        own = rows is not None  # ``out`` is a fresh gather: its tensors can be written in place
        sub = out_flat[pos]
        sub.set(self.desired_goal_key, new_goal)
        next_goal_key = _next(self.desired_goal_key)
        has_next_goal = out_flat.get(next_goal_key, None) is not None
        if has_next_goal:
            sub.set(next_goal_key, new_goal)
        result = self.reward_fn(sub)
        if isinstance(result, (tuple, list)):
            if len(result) != 2:
                raise ValueError(f"reward_fn must return a reward or (reward, terminated), got {len(result)} values")
            reward, terminated = result
            if self.terminated_fn is not None:
                raise ValueError(
                    "reward_fn returned (reward, terminated) and terminated_fn is set too: "
                    "give the termination rule in one place"
                )
        else:
            reward = result
            terminated = None if self.terminated_fn is None else self.terminated_fn(sub)

        mm = out_flat.shape[0]
        self._write(out, self.desired_goal_key, out_flat.get(self.desired_goal_key), pos, new_goal, inplace=own)
        if has_next_goal:
            self._write(out, next_goal_key, out_flat.get(next_goal_key), pos, new_goal, inplace=own)
        self._write(out, self.reward_key, out_flat.get(self.reward_key), pos, reward, "reward", inplace=own)
        if terminated is not None:
            old_term = out_flat.get(self.terminated_key, None)
            if old_term is None:
                old_term = torch.zeros(mm, 1, dtype=torch.bool, device=device)
                stored = False
            else:
                stored = own
            done = self._write(out, self.terminated_key, old_term, pos, terminated, "terminated", inplace=stored)
            truncated = out_flat.get(self.truncated_key, None)
            if truncated is not None:
                done = done | truncated[pos].reshape(done.shape).to(done.dtype)
            old_done = out_flat.get(self.done_key, None)
            if old_done is None:
                self._write(out, self.done_key, old_term, pos, done)
            else:
                self._write(out, self.done_key, old_done, pos, done, inplace=own)
        return out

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
            f"traj_key={self.traj_key!r}, keep={self.keep}, paired={self.paired})"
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

    def _pair_rows(self, flat: TensorDictBase, n: int) -> torch.Tensor:
        """The first half's rows of a paired batch, after checking that its halves pair up."""
        if n % 2:
            raise ValueError(
                f"HindsightRelabel(paired=True) needs a batch of 2 b rows (transitions, then their goal "
                f"steps, as HindsightSampler samples them), got {n} rows"
            )
        b = n // 2
        if self.traj_key is not None:
            traj = _rows(flat.get(self.traj_key), n)
            if not bool((traj[:b] == traj[b:]).all()):
                raise ValueError(
                    "HindsightRelabel(paired=True): the second half of the batch is not from the first "
                    "half's trajectories; sample with HindsightSampler"
                )
        return torch.arange(b, device=flat.device)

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
        return run_bounds(start)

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
        inplace: bool = False,
    ) -> torch.Tensor:
        """Set ``key`` to ``old`` with rows ``idx`` replaced by ``values``; returns those rows.
        ``inplace``: ``old`` is ``td``'s own entry for ``key`` (1-D ``td``), written in place."""
        row_shape = old.shape[1:]
        values = torch.as_tensor(values, device=old.device)
        if what is not None and values.numel() != idx.numel() * math.prod(row_shape):
            raise ValueError(
                f"reward_fn returned a {what} of shape {tuple(values.shape)} for {idx.numel()} "
                f"relabelled transitions; expected {(idx.numel(), *row_shape)} to match {key!r}"
            )
        values = values.reshape(idx.shape[0], *row_shape).to(old.dtype)
        if inplace:
            old[idx] = values
            return values
        new = old.clone()
        new[idx] = values
        td.set(key, new.reshape(*td.shape, *row_shape))
        return values


def _goal_env(env: Any) -> Any:
    """The Gymnasium ``GoalEnv`` under ``env``: a Gymnasium env (wrapped or not), a TorchRL
    ``GymEnv`` or a ``TransformedEnv`` over one."""
    base = getattr(env, "base_env", env)  # TransformedEnv
    base = getattr(base, "_env", base)  # torchrl GymEnv keeps the gymnasium env as _env
    unwrapped = getattr(base, "unwrapped", base)
    if not callable(getattr(unwrapped, "compute_reward", None)):
        raise TypeError(
            f"{type(env).__name__} has no compute_reward(achieved_goal, desired_goal, info): "
            "pass a Gymnasium GoalEnv (or a TorchRL GymEnv over one)"
        )
    return unwrapped


def _as_column(value: Any, n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    out = torch.as_tensor(np.asarray(value), device=device)
    if out.numel() == 1 and n != 1:
        out = out.reshape(1).expand(n)
    return out.reshape(n, 1).to(dtype)


class GoalEnvReward:
    """A ``reward_fn`` for :class:`HindsightRelabel` from a Gymnasium ``GoalEnv``: the env's own
    ``compute_reward`` and, with ``terminated=True``, its ``compute_terminated``.

    Called on a batch of ``n`` relabelled transitions, it passes ``("next", achieved_goal)``
    and ``desired_goal`` as ``(n, *goal_shape)`` NumPy arrays (the vectorised call that
    gymnasium-robotics' Fetch, Hand and Maze tasks and SB3's ``HerReplayBuffer`` use) and
    returns the reward as an ``(n, 1)`` tensor, or ``(reward, terminated)`` so that the
    transform recomputes ``terminated`` and ``done`` too. A ``compute_terminated`` that returns
    one value (Fetch's ``False``: its episodes only end by the time limit) is broadcast to the
    batch; any other rule must be vectorised like ``compute_reward``.

    Args:
        env: a Gymnasium ``GoalEnv`` (wrappers are looked through), or a TorchRL ``GymEnv`` /
            ``TransformedEnv`` over one.

    Keyword Args:
        terminated: also return ``compute_terminated``. Default ``True``: the relabelled goal
            decides termination, so a transition that ended its episode by reaching the
            original goal does not keep a stale terminal flag under another goal.
        achieved_goal_key: default ``("next", "achieved_goal")``, the goal reached by the
            transition.
        desired_goal_key: default ``"desired_goal"``.
        info: the ``info`` argument passed to both calls. Default ``{}``.

    Examples:
        >>> import numpy as np
        >>> from tensordict import TensorDict
        >>> class Reach:  # the two methods of a GoalEnv that matter here
        ...     def compute_reward(self, achieved_goal, desired_goal, info):
        ...         d = np.linalg.norm(achieved_goal - desired_goal, axis=-1)
        ...         return np.where(d > 0.05, -1.0, 0.0)
        ...     def compute_terminated(self, achieved_goal, desired_goal, info):
        ...         return False
        >>> reward_fn = GoalEnvReward(Reach())
        >>> td = TensorDict({"desired_goal": torch.zeros(2, 3),
        ...                  "next": {"achieved_goal": torch.tensor([[0.0, 0, 0], [1, 0, 0]])}}, [2])
        >>> reward, terminated = reward_fn(td)
        >>> reward.squeeze(-1).tolist(), terminated.squeeze(-1).tolist()
        ([0.0, -1.0], [False, False])
        >>> relabel = HindsightRelabel(GoalEnvReward(Reach()))  # Gymnasium defaults for the keys
    """

    def __init__(
        self,
        env: Any,
        *,
        terminated: bool = True,
        achieved_goal_key: NestedKey = ("next", "achieved_goal"),
        desired_goal_key: NestedKey = "desired_goal",
        info: dict | None = None,
    ) -> None:
        self.env = _goal_env(env)
        self.terminated = bool(terminated)
        if self.terminated and not callable(getattr(self.env, "compute_terminated", None)):
            raise TypeError(f"{type(self.env).__name__} has no compute_terminated: pass terminated=False")
        self.achieved_goal_key = unravel_key(achieved_goal_key)
        self.desired_goal_key = unravel_key(desired_goal_key)
        self.info = {} if info is None else info

    def __call__(self, td: TensorDictBase) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        achieved = td.get(self.achieved_goal_key)
        desired = td.get(self.desired_goal_key)
        n = td.numel()
        ag = achieved.detach().cpu().reshape(n, *achieved.shape[td.ndim:]).numpy()
        dg = desired.detach().cpu().reshape(n, *desired.shape[td.ndim:]).numpy()
        reward = _as_column(self.env.compute_reward(ag, dg, self.info), n, torch.float32, achieved.device)
        if not self.terminated:
            return reward
        terminated = _as_column(self.env.compute_terminated(ag, dg, self.info), n, torch.bool, achieved.device)
        return reward, terminated

    def __repr__(self) -> str:
        return f"{type(self).__name__}({type(self.env).__name__}, terminated={self.terminated})"
