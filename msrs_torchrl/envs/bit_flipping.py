"""Batched bit-flipping environment: the classic sparse-reward HER benchmark.

Andrychowicz et al. (2017), "Hindsight Experience Replay", section 3.1: the state is a vector of
``n_bits`` bits, the goal another one, an action flips one bit, and the reward is ``0`` when the
state equals the goal and ``-1`` otherwise. Without hindsight relabelling an off-policy learner
almost never sees a success once ``n_bits`` is larger than about 10; with HER it solves it. The
project uses it to check :class:`~msrs_torchrl.training.her.HindsightRelabel` outside the lattice.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["BitFlippingEnv"]


class BitFlippingEnv(EnvBase):
    """``n_bits`` bits, flip one per step, reach the goal bits.

    The environment is stateless: the whole state (``observation``, ``desired_goal``,
    ``step_count``) travels in the tensordict, so :meth:`step` works on any tensordict that holds
    it, not only on the output of :meth:`reset`.

    Keys (every leading dimension is ``batch_size``):

    - ``observation``, ``achieved_goal`` (a copy of ``observation``), ``desired_goal``:
      ``(*batch, n_bits)`` float32 in {0, 1};
    - ``step_count``: ``(*batch, 1)`` int64, the number of steps taken in the episode (the name
      and shape of torchrl's ``StepCounter``, and ``SliceSampler``'s default ``step_key``; do not
      also append a ``StepCounter``);
    - ``action``: ``(*batch,)`` int64 in ``[0, n_bits)``, the index of the bit to flip;
    - ``("next", "reward")``: ``(*batch, 1)`` float32, ``0`` on success and ``-1`` otherwise;
    - ``("next", "terminated")``: success; ``("next", "truncated")``: ``max_steps`` steps taken
      without success; ``("next", "done")`` is their union.

    A reset draws the state uniformly and a goal that differs from it in at least one bit.
    Partial resets (a ``"_reset"`` entry) are honoured by torchrl: the values returned for the
    environments that are not reset are discarded.

    Args:
        n_bits: number of bits. Default: 10.
        max_steps: episode length before truncation. Default: ``n_bits`` (the paper's choice:
            every goal is reachable in at most ``n_bits`` flips).
        batch_size: batch shape of the environment, e.g. ``(64,)``.
        device: device of the tensors.
        seed: seed of the environment's own ``torch.Generator`` (also settable with
            :meth:`set_seed`). ``None`` seeds it from the global RNG.
    """

    batch_locked = True

    def __init__(
        self,
        n_bits: int = 10,
        max_steps: int | None = None,
        *,
        batch_size: torch.Size | tuple[int, ...] | int = (),
        device: torch.device | str | None = None,
        seed: int | None = None,
    ) -> None:
        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        if n_bits < 1:
            raise ValueError(f"n_bits must be >= 1, got {n_bits}")
        max_steps = n_bits if max_steps is None else max_steps
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        super().__init__(batch_size=torch.Size(batch_size), device=device)
        self.n_bits = n_bits
        self.max_steps = max_steps
        self.rng = torch.Generator(device=self.device)
        if seed is None:
            seed = int(torch.randint(0, 2**62, ()))
        self.set_seed(seed)

        bs = self.batch_size
        bits = Binary(n=n_bits, shape=(*bs, n_bits), device=self.device, dtype=torch.float32)
        self.observation_spec = Composite(
            observation=bits,
            achieved_goal=bits.clone(),
            desired_goal=bits.clone(),
            step_count=Bounded(
                0, max_steps, shape=(*bs, 1), dtype=torch.int64, device=self.device
            ),
            shape=bs,
        )
        self.action_spec = Categorical(n_bits, shape=bs, device=self.device)
        self.reward_spec = Unbounded(shape=(*bs, 1), device=self.device)
        done = Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=done, terminated=done.clone(), truncated=done.clone(), shape=bs
        )

    # -- reward ---------------------------------------------------------------

    @staticmethod
    def reward_fn(td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(reward, terminated)`` of the transitions in ``td`` for their ``desired_goal``.

        Reads ``("next", "achieved_goal")`` and ``desired_goal``; returns a ``(*b, 1)`` float32
        reward (``0`` on success, ``-1`` otherwise) and a ``(*b, 1)`` bool success flag. This is
        the ``reward_fn`` of :class:`~msrs_torchrl.training.her.HindsightRelabel` for this environment.
        """
        return BitFlippingEnv._reward(td.get(("next", "achieved_goal")), td.get("desired_goal"))

    @staticmethod
    def _reward(achieved: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        success = (achieved == goal).all(-1, keepdim=True)
        return success.to(torch.float32) - 1.0, success

    # -- EnvBase --------------------------------------------------------------

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        # A fresh state for the whole batch; on a partial reset torchrl keeps these values only
        # where "_reset" is True, so drawing n_bits random numbers per environment is all the
        # waste there is.
        bs, n = self.batch_size, self.n_bits
        obs = torch.randint(0, 2, (*bs, n), generator=self.rng, device=self.device)
        # goal = obs XOR a non-zero mask, so that no episode starts solved
        mask = torch.randint(0, 2, (*bs, n), generator=self.rng, device=self.device)
        forced = torch.randint(0, n, (*bs, 1), generator=self.rng, device=self.device)
        empty = mask.sum(-1, keepdim=True) == 0
        mask = torch.where(
            empty & (torch.arange(n, device=self.device) == forced), torch.ones_like(mask), mask
        )
        obs = obs.to(torch.float32)
        goal = (obs.to(torch.int64) ^ mask).to(torch.float32)
        false = torch.zeros((*bs, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            observation=obs,
            achieved_goal=obs.clone(),
            desired_goal=goal,
            step_count=torch.zeros((*bs, 1), dtype=torch.int64, device=self.device),
            done=false,
            terminated=false.clone(),
            truncated=false.clone(),
            batch_size=bs,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        goal = tensordict.get("desired_goal")
        steps = tensordict.get("step_count") + 1
        action = tensordict.get("action").to(torch.int64).unsqueeze(-1)
        flipped = 1.0 - obs.gather(-1, action)
        obs = obs.scatter(-1, action, flipped)
        reward, terminated = self._reward(obs, goal)
        truncated = (steps >= self.max_steps) & ~terminated
        return TensorDict(
            observation=obs,
            achieved_goal=obs.clone(),
            desired_goal=goal.clone(),
            step_count=steps,
            reward=reward,
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
            batch_size=self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.randint(0, 2**62, ()))
        self.rng.manual_seed(int(seed))
