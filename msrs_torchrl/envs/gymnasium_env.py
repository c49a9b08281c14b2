"""A single-environment Gymnasium view of :class:`msrs_torchrl.MSRSEnv`.

Registered as ``msrs_torchrl/MSRS-v0``::

    import gymnasium, msrs_torchrl
    env = gymnasium.make("msrs_torchrl/MSRS-v0", num_modules=4)

The observation is a ``Dict`` with ``positions``, ``achieved_goal``, ``desired_goal``
(``(n, 3)`` int64) and ``action_mask`` (``48 n + 1`` int8). Gymnasium users and its
checker sample actions from the whole ``Discrete`` space, so by default an action that the
mask forbids is ignored and earns the no-op reward (``invalid_action="noop"``); pass
``invalid_action="raise"`` to make it an error instead.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from msrs_torchrl.envs.msrs import MSRSEnv, default_max_steps

__all__ = ["MSRSGymEnv"]


class MSRSGymEnv(gym.Env):
    """Gymnasium wrapper around one :class:`MSRSEnv` (batch size 1); same rules and reward."""

    metadata = {"render_modes": []}

    def __init__(self, num_modules: int = 4, max_steps: int | None = None, invalid_action: str = "noop", **kwargs):
        if max_steps is None:
            max_steps = default_max_steps(num_modules)
        self._env = MSRSEnv(
            num_modules=num_modules, batch_size=(1,), max_steps=max_steps, invalid_action=invalid_action, **kwargs
        )
        n, actions = num_modules, self._env.num_actions
        cells = gym.spaces.Box(low=-(n - 1), high=n - 1, shape=(n, 3), dtype=np.int64)
        self.observation_space = gym.spaces.Dict(
            {
                "positions": cells,
                "achieved_goal": cells,
                "desired_goal": cells,
                "action_mask": gym.spaces.MultiBinary(actions),
            }
        )
        self.action_space = gym.spaces.Discrete(actions)
        self._td = None

    @staticmethod
    def _to_obs(td: TensorDict) -> dict:
        return {
            "positions": td["positions"][0].numpy().astype(np.int64),
            "achieved_goal": td["achieved_goal"][0].numpy().astype(np.int64),
            "desired_goal": td["desired_goal"][0].numpy().astype(np.int64),
            "action_mask": td["action_mask"][0].numpy().astype(np.int8),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options`` may hold ``positions`` and/or ``desired_goal`` ((n, 3) integer arrays)."""
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        given = TensorDict({}, batch_size=[1])
        for key in ("positions", "desired_goal"):
            if options and options.get(key) is not None:
                given[key] = torch.as_tensor(np.asarray(options[key]))[None]
        self._td = self._env.reset(given if len(given.keys()) else None)
        return self._to_obs(self._td), {}

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        # Reject non-integers (1.5, "3", True) rather than truncating them with int().
        integral = np.ndim(action) == 0 and np.issubdtype(np.asarray(action).dtype, np.integer)
        if not integral or not self.action_space.contains(int(action)):
            raise ValueError(f"action must be an integer in [0, {self.action_space.n}), got {action!r}")
        self._td["action"] = torch.tensor([int(action)])
        out = self._env.step(self._td)["next"]
        self._td = out
        reward = float(out["reward"].item())
        terminated, truncated = bool(out["terminated"].item()), bool(out["truncated"].item())
        return self._to_obs(out), reward, terminated, truncated, {"is_success": terminated}
