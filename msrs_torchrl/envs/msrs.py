"""``MSRSEnv``: a batched, TensorDict-native TorchRL environment for the pivoting cube lattice."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from msrs_torchrl import lattice
from msrs_torchrl.envs.lattice_backend import make_lattice
from msrs_torchrl.envs.reward import GoalReward
from msrs_torchrl.lattice import reference

__all__ = ["MSRSEnv", "START_MODES", "INVALID_ACTION_MODES", "DEFAULT_MAX_STEPS", "default_max_steps", "invalid_action_mode"]

START_MODES = (*lattice.START_SAMPLERS, "given")
INVALID_ACTION_MODES = ("raise", "noop")

#: Episode horizons of the presets (``conf/modules/*.yaml``; a test keeps the two equal).
DEFAULT_MAX_STEPS = {3: 10, 4: 16, 6: 25, 8: 36, 10: 45, 14: 80, 20: 160}


def default_max_steps(num_modules: int) -> int:
    """The preset's horizon for ``num_modules``; between presets up to 8 modules, the next
    larger preset's; 9 to 13, 4.5 steps per module (the 8-module preset's ratio, which the
    10-module preset keeps); above 14, ``0.4 n^2`` to the nearest ten, as at 14 (80): plans
    from the line grow faster than n there (the lower bound's mean is 20 moves at 10 modules,
    41 at 14 and 86 at 20, ``benchmarks/large_n.py``)."""
    if num_modules in DEFAULT_MAX_STEPS:
        return DEFAULT_MAX_STEPS[num_modules]
    larger = [n for n in DEFAULT_MAX_STEPS if num_modules < n <= 8]
    if larger:
        return DEFAULT_MAX_STEPS[min(larger)]
    return int(4.5 * num_modules) if num_modules < 14 else int(round(0.04 * num_modules**2) * 10)


def invalid_action_mode(masked: bool) -> str:
    """How an environment treats forbidden actions: masked policies never pick one, so one is
    a bug (``"raise"``); unmasked ones (the paper's ablation) have them ignored (``"noop"``)."""
    return "raise" if masked else "noop"


class MSRSEnv(EnvBase):
    """Goal-conditioned reconfiguration of ``num_modules`` pivoting cubes, batched.

    Observation keys (all shaped ``(*batch_size, ...)``): ``positions`` (n, 3) int64 in
    module 0's frame, ``achieved_goal`` (equal to ``positions``), ``desired_goal`` (n, 3)
    int64, ``action_mask`` (48 n + 1) bool. The action is ``Categorical(48 n + 1)``
    numbered as in the spec (no-op last). ``terminated`` is success, ``truncated`` is
    ``max_steps`` reached.

    Args:
        num_modules: modules in the satellite (>= 2).
        batch_size: environments stepped together.
        max_steps: step limit per episode (the paper: 16 for 4 modules, 25 for 6).
        goal_sampler: ``"growth"`` (the paper's random growth), ``"uniform"`` (uniform
            over every cell set of n face-connected cells that contains the origin) or
            ``"mixed"`` (each goal from either with probability 1/2).
        start: ``"line"`` (the paper's line along y), ``"random"`` (a random labelled
            configuration), ``"mixed"`` (either with probability 1/2) or ``"given"``
            (``start_positions`` for every environment).
        start_positions: the configuration for ``start="given"``.
        episodes_per_goal: a new goal is drawn after this many episodes of an environment
            (the published code: 10 for 4 modules, 15 for 6).
        reward: the reward (:class:`~msrs_torchrl.envs.GoalReward`; the spec's by default).
        distance_scale, success_reward, noop_reward: the reward's constants, when no
            ``reward`` is given (the older spelling).
        invalid_action: ``"raise"`` (a forbidden action is an error naming the
            environments and actions) or ``"noop"`` (it leaves the configuration
            unchanged and earns the no-op reward: the paper's ablation without a mask).
        seed: seed of the environment's ``torch.Generator``.
        reference_lattice: run the first implementation (``lattice.reference``: matmul mask,
            hop-based cut modules, batch-first distance, goal matching by sorting, goals
            grown on cells, every reset's mask recomputed, every observation's mask copied)
            instead of the table-driven lattice: the slower path, kept so that tests and
            ``benchmarks/env_throughput.py`` can compare. Both give identical rollouts for
            the same seed.

    The environment is stateful: it keeps each environment's configuration, goal and
    step count, so ``step`` reads only ``action`` from its input. ``reset(td)`` with
    ``positions`` and/or ``desired_goal`` in ``td`` starts from / plans to those (for the
    environments flagged by ``"_reset"`` when it is present). A tensordict carried over from
    a step therefore restarts from where it is: for fresh draws pass ``None`` or one holding
    only ``"_reset"`` (as TorchRL's collectors and ``step_and_maybe_reset`` do).
    """

    batch_locked = True

    def __init__(
        self,
        num_modules: int = 4,
        batch_size: Sequence[int] | torch.Size = (1,),
        max_steps: int = 16,
        goal_sampler: str = "growth",
        start: str = "line",
        start_positions=None,
        episodes_per_goal: int = 1,
        reward: GoalReward | None = None,
        distance_scale: float = 40.0,
        success_reward: float = 10.0,
        noop_reward: float = -1.0,
        invalid_action: str = "raise",
        device: torch.device | str | None = None,
        seed: int | None = None,
        reference_lattice: bool = False,
    ):
        if isinstance(num_modules, bool) or not isinstance(num_modules, int):
            raise TypeError(f"num_modules must be an int, got {num_modules!r}")
        if not 2 <= num_modules <= lattice.MAX_MODULES:
            raise ValueError(f"num_modules must be in [2, {lattice.MAX_MODULES}], got {num_modules}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        if isinstance(episodes_per_goal, bool) or not isinstance(episodes_per_goal, int) or episodes_per_goal < 1:
            raise ValueError(f"episodes_per_goal must be an int >= 1, got {episodes_per_goal!r}")
        if goal_sampler not in lattice.GOAL_SAMPLERS:
            raise ValueError(f"goal_sampler must be one of {lattice.GOAL_SAMPLERS}, got {goal_sampler!r}")
        if start not in START_MODES:
            raise ValueError(f"start must be one of {START_MODES}, got {start!r}")
        if invalid_action not in INVALID_ACTION_MODES:
            raise ValueError(f"invalid_action must be one of {INVALID_ACTION_MODES}, got {invalid_action!r}")
        batch_size = torch.Size(batch_size)
        if any(b < 1 for b in batch_size):
            raise ValueError(f"batch_size must be positive, got {tuple(batch_size)}")
        super().__init__(batch_size=batch_size, device=device)
        self.num_modules = num_modules
        self.num_actions = lattice.num_actions(num_modules)
        self.max_steps = max_steps
        self.goal_sampler = goal_sampler
        self.start = start
        self.episodes_per_goal = episodes_per_goal
        self.reward = reward if reward is not None else GoalReward(
            float(distance_scale), float(success_reward), float(noop_reward))
        self.invalid_action = invalid_action
        if start == "given":
            if start_positions is None:
                raise ValueError('start="given" needs start_positions')
            self.start_positions = lattice.validate_configurations(start_positions, num_modules, "start_positions")
            if self.start_positions.dim() != 2:
                raise ValueError("start_positions must be one configuration of shape (n, 3)")
        elif start_positions is not None:
            raise ValueError(f'start_positions is only used with start="given", not start={start!r}')
        else:
            self.start_positions = lattice.line_configuration(num_modules)
        self.reference_lattice = bool(reference_lattice)
        self._make_specs()
        self._num_envs = batch_size.numel()
        flat = (self._num_envs,)
        n = num_modules
        self._positions = torch.zeros(*flat, n, 3, dtype=torch.int64, device=self.device)
        self._goals = torch.zeros(*flat, n, 3, dtype=torch.int64, device=self.device)
        self._distance = torch.zeros(flat, dtype=torch.float32, device=self.device)
        self._steps = torch.zeros(flat, dtype=torch.int64, device=self.device)
        self._episodes_on_goal = torch.full(flat, episodes_per_goal, dtype=torch.int64, device=self.device)
        self._mask = torch.zeros(*flat, self.num_actions, dtype=torch.bool, device=self.device)
        fixed_start = self.start_positions if start in ("line", "given") else None
        self._lattice = make_lattice(self.reference_lattice, n, self._num_envs, self.device, fixed_start)
        self._generator = torch.Generator()
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        n, shape = self.num_modules, self.batch_size
        cells = Bounded(low=-(n - 1), high=n - 1, shape=(*shape, n, 3), dtype=torch.int64, device=self.device)
        self.observation_spec = Composite(
            positions=cells,
            achieved_goal=cells.clone(),
            desired_goal=cells.clone(),
            action_mask=Binary(n=self.num_actions, shape=(*shape, self.num_actions), dtype=torch.bool, device=self.device),
            shape=shape,
            device=self.device,
        )
        self.action_spec = Categorical(self.num_actions, shape=shape, dtype=torch.int64, device=self.device)
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=shape, device=self.device
        )

    def _assert_tensordict_shape(self, tensordict: TensorDictBase) -> None:
        # TorchRL raises a bare RuntimeError here; a mismatched batch is bad input, so make it
        # a ValueError (still a RuntimeError for callers that catch TorchRL's) naming the shapes.
        if tensordict.batch_size != self.batch_size:
            raise _BatchSizeError(
                f"expected a tensordict with this environment's batch_size {tuple(self.batch_size)}, got "
                f"batch size {tuple(tensordict.batch_size)}: positions, desired_goal and action must be "
                f"shaped (*batch_size, ...)"
            )

    # ------------------------------------------------------------------ seeding

    def _set_seed(self, seed: int | None):
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._generator.manual_seed(int(seed))
        return seed

    def get_rng_state(self) -> torch.Tensor:
        """The state of the generator behind starts and goals (for checkpoints)."""
        return self._generator.get_state()

    def set_rng_state(self, state: torch.Tensor) -> None:
        """Restore a state from :meth:`get_rng_state`: the draws continue where they stopped."""
        self._generator.set_state(state)

    # ------------------------------------------------------------------ reset

    def _draw_goals(self, count: int, avoid: torch.Tensor) -> torch.Tensor:
        if self.reference_lattice and self.goal_sampler == "growth":  # the first implementation, same draws
            goals = reference.reference_random_growth_goals(self.num_modules, count, self._generator, avoid=avoid.cpu())
        else:
            goals = lattice.sample_goals(self.goal_sampler, self.num_modules, count, self._generator, avoid=avoid.cpu())
        return goals.to(self.device)

    def _draw_starts(self, count: int) -> torch.Tensor:
        if self.start in ("line", "given"):  # the line is start_positions too; neither draws
            return self.start_positions.to(self.device).expand(count, -1, -1).clone()
        return lattice.sample_starts(self.start, self.num_modules, count, self._generator).to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.num_modules
        reset = None
        given_positions = given_goals = None
        if tensordict is not None:
            reset = tensordict.get("_reset", None)
            if "positions" in tensordict.keys():
                given_positions = lattice.validate_configurations(
                    tensordict.get("positions"), n, "positions", batch_shape=self.batch_size
                ).to(self.device)
            if "desired_goal" in tensordict.keys():
                given_goals = lattice.validate_configurations(
                    tensordict.get("desired_goal"), n, "desired_goal",
                    require_module0_at_origin=False, batch_shape=self.batch_size,
                ).to(self.device)
        if reset is None:
            idx = torch.arange(self._num_envs, device=self.device)
        else:
            idx = reset.reshape(self._num_envs, -1).any(-1).nonzero().squeeze(-1)
        count = idx.numel()
        if count:
            if given_positions is not None:
                starts = given_positions.expand(*self.batch_size, n, 3).reshape(-1, n, 3)[idx]
            else:
                starts = self._draw_starts(count)
            if given_goals is not None:
                goals = given_goals.expand(*self.batch_size, n, 3).reshape(-1, n, 3)[idx]
                trivial = lattice.matches_goal(starts, goals)
                if trivial.any():
                    raise ValueError(
                        f"desired_goal already matches the start configuration for environments "
                        f"{idx[trivial].tolist()[:8]}"
                    )
                self._episodes_on_goal[idx] = 0
            else:
                goals = self._goals[idx]
                stale = self._episodes_on_goal[idx] >= self.episodes_per_goal
                if self.reference_lattice or not stale.all():  # a kept goal must not be the new start
                    stale |= lattice.matches_goal(starts, goals)
                if stale.any():
                    goals[stale] = self._draw_goals(int(stale.sum()), starts[stale])
                    self._episodes_on_goal[idx[stale]] = 0
            self._episodes_on_goal[idx] += 1
            self._positions[idx] = starts
            self._goals[idx] = goals
            self._steps[idx] = 0
            fixed = given_positions is None and self.start in ("line", "given")
            distance, mask = self._lattice.reset(idx, starts, goals, fixed)
            self._distance[idx] = distance
            if self.reference_lattice:
                self._mask[idx] = mask  # as first written: in place, every observation a clone
            else:
                # Observations hand the mask out without a copy, so it is never written in place.
                self._mask = self._mask.index_put((idx,), mask)
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return self._observation(done=false, terminated=false.clone(), truncated=false.clone())

    def _observation(self, **extra) -> TensorDict:
        shape, n = self.batch_size, self.num_modules
        positions = self._positions.reshape(*shape, n, 3)
        return TensorDict(
            {
                "positions": positions.clone(),
                "achieved_goal": positions.clone(),
                "desired_goal": self._goals.reshape(*shape, n, 3).clone(),
                "action_mask": self._observed_mask().reshape(*shape, self.num_actions),
                **extra,
            },
            batch_size=shape,
            device=self.device,
        )

    def _observed_mask(self) -> torch.Tensor:
        # A step replaces the mask and a reset writes a new one (table path): no copy needed.
        return self._mask.clone() if self.reference_lattice else self._mask

    # ------------------------------------------------------------------ step

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(self._num_envs).long()
        out_of_range = (action < 0) | (action >= self.num_actions)
        if out_of_range.any():
            bad = out_of_range.nonzero().squeeze(-1)[:8]
            raise ValueError(
                f"actions out of range [0, {self.num_actions}) at environments {bad.tolist()}: "
                f"{action[bad].tolist()}"
            )
        allowed = self._mask.gather(1, action[:, None]).squeeze(1)
        if not allowed.all():
            if self.invalid_action == "raise":
                bad = (~allowed).nonzero().squeeze(-1)[:8]
                raise ValueError(
                    f"invalid actions (forbidden by the action mask) at environments {bad.tolist()}: "
                    f"actions {action[bad].tolist()}"
                )
            # The no-mask ablation: a forbidden move does nothing and earns the no-op reward.
            action = torch.where(allowed, action, lattice.noop_action(self.num_modules))
        positions, distance, success, mask = self._lattice.step(self._positions, self._goals, action)
        unchanged = action == lattice.noop_action(self.num_modules)
        # D(s, g) is cached from the previous step, so a step computes one distance.
        reward = self.reward.shaped(success, unchanged, self._distance - distance)
        self._positions = positions
        self._distance = distance
        self._mask = mask
        self._steps += 1
        truncated = (self._steps >= self.max_steps) & ~success
        shape = (*self.batch_size, 1)
        terminated = success.reshape(shape)
        truncated = truncated.reshape(shape)
        return self._observation(
            reward=reward.reshape(shape),
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
        )

    # ------------------------------------------------------------------ HER support

    def compute_reward(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Recompute ``(reward, terminated)`` of stored transitions under their ``desired_goal``.

        Reads ``achieved_goal``, ``("next", "achieved_goal")`` and ``desired_goal`` from a
        tensordict of any batch shape; uses this environment's reward constants. This is the
        ``reward_fn`` for :class:`msrs_torchrl.HindsightRelabel`.
        """
        return self.reward_function()(tensordict)

    def reward_function(self):
        """A picklable ``reward_fn(td) -> (reward, terminated)``: this env's :class:`GoalReward`."""
        return self.reward


class _BatchSizeError(ValueError, RuntimeError):
    """A tensordict whose batch size is not the environment's."""
