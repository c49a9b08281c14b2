"""Vectorised Gymnasium views: ``num_envs`` environments stepped as ONE batched :class:`MSRSEnv`.

Registered as the ``vector_entry_point`` of both ids, so ``make_vec`` uses them by default::

    import gymnasium, msrs_torchrl
    envs = gymnasium.make_vec("msrs_torchrl/MSRS-v0", num_envs=8, vectorization_mode="vector_entry_point")
    envs = gymnasium.make_vec("msrs_torchrl/MSRSGoal-v0", num_envs=8)   # MSRSGoalVectorEnv

Keyword arguments: ``num_envs`` and ``autoreset_mode`` (``AutoresetMode.NEXT_STEP``,
Gymnasium's default, or ``AutoresetMode.DISABLED``; their string values work too), then those
of the single view (``num_modules``, ``max_steps``, ``invalid_action`` and the other
:class:`~msrs_torchrl.MSRSEnv` arguments; see :mod:`msrs_torchrl.envs.gymnasium_env`).
``vectorization_mode="sync"`` / ``"async"`` still build N single environments instead.

* Observations are the single view's, stacked: ``(num_envs, n, 3)`` configurations and a
  ``(num_envs, 48 n + 1)`` int8 ``action_mask``; ``action_masks()`` returns the mask as bool.
  Rewards are float64 ``(num_envs,)``; ``info`` is Gymnasium's dict of arrays with ``_key``
  masks: ``is_success`` (and ``previous_achieved_goal`` in the goal view).
* Next-step autoreset: a step after an environment's ``terminated or truncated`` resets it
  (its action is ignored) and returns its first observation with reward 0, ``terminated`` and
  ``truncated`` False, and no ``info`` entries. With ``DISABLED``, stepping an ended environment
  is an error; restart it with ``reset(options={"reset_mask": mask})``.
* ``reset(seed=s)`` seeds the ONE generator behind every environment's starts and goals, so
  ``num_envs=1`` reproduces ``MSRSGymEnv`` seeded ``s``, and ``num_envs=N`` the batched
  ``MSRSEnv(batch_size=(N,), seed=s)``; it is not N single environments seeded ``s, s+1, ...``
  (what ``"sync"`` gives). ``options`` may hold ``positions`` / ``desired_goal`` (one ``(n, 3)``
  configuration for all, or ``(num_envs, n, 3)``) and ``reset_mask`` (bool ``(num_envs,)``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict

from msrs_torchrl import lattice
from msrs_torchrl.envs.gymnasium_env import (
    PREVIOUS_KEY,
    RESET_OPTIONS,
    batched_observations,
    compute_goal_reward,
    make_batched_env,
    reset_tensordict,
    single_observation_space,
)

__all__ = ["MSRSVectorEnv", "MSRSGoalVectorEnv", "SUPPORTED_AUTORESET_MODES"]

SUPPORTED_AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)
_OBSERVATION_KEYS = ("positions", "achieved_goal", "desired_goal", "action_mask")


def _autoreset_mode(value) -> AutoresetMode:
    try:
        mode = AutoresetMode(value)
    except ValueError:
        mode = None
    if mode not in SUPPORTED_AUTORESET_MODES:
        supported = [m.value for m in SUPPORTED_AUTORESET_MODES]
        raise ValueError(f"autoreset_mode must be one of {supported}, got {value!r}")
    return mode


class MSRSVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` environments of the Gymnasium view, backed by one ``MSRSEnv`` of batch size
    ``num_envs``: a step is one batched step, with no Python loop over environments. See the
    module docstring for keyword arguments, autoreset and seeding."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    #: The observation key of the current configuration.
    configuration_key = "positions"

    def __init__(
        self,
        num_envs: int = 1,
        num_modules: int = 4,
        max_steps: int | None = None,
        invalid_action: str = "noop",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        mode = _autoreset_mode(autoreset_mode)
        self.num_envs = int(num_envs)
        self._env = make_batched_env(num_modules, self.num_envs, max_steps, invalid_action, **kwargs)
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.single_observation_space = single_observation_space(self._env, self.configuration_key)
        self.single_action_space = gym.spaces.Discrete(self._env.num_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._noop = lattice.noop_action(num_modules)
        self._td = None  # the last observation of every environment
        self._autoreset = np.zeros(self.num_envs, dtype=bool)  # ended last step: reset on the next

    @property
    def num_modules(self) -> int:
        return self._env.num_modules

    @property
    def autoreset_mode(self) -> AutoresetMode:
        return self.metadata["autoreset_mode"]

    def _observations(self) -> dict[str, np.ndarray]:
        return batched_observations(self._td, self.configuration_key)

    def _merge(self, fresh: TensorDict, keep: TensorDict, reset: np.ndarray) -> TensorDict:
        # MSRSEnv.reset pads the environments it did not reset; take those from ``keep``.
        flags = torch.as_tensor(reset)
        return TensorDict(
            {
                key: torch.where(flags.view(-1, *[1] * (fresh[key].dim() - 1)), fresh[key], keep[key])
                for key in _OBSERVATION_KEYS
            },
            batch_size=fresh.batch_size,
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset every environment, or those of ``options["reset_mask"]``; see the module docstring."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed must be an int or None (one generator serves every environment), got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        if seed is not None:
            self._env.set_seed(int(seed))
        given = reset_tensordict(self._env, options, allowed=(*RESET_OPTIONS, "reset_mask"))
        mask = None if options is None else options.get("reset_mask")
        if mask is None:
            self._td = self._env.reset(given if len(given.keys()) else None).select(*_OBSERVATION_KEYS)
            self._autoreset[:] = False
            return self._observations(), {}
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) with a True, "
                f"got dtype {mask.dtype} shape {mask.shape}"
            )
        if self._td is None and not mask.all():
            raise RuntimeError("call reset() without reset_mask before resetting some environments")
        given["_reset"] = torch.as_tensor(mask)[:, None]
        fresh = self._env.reset(given)
        self._td = fresh.select(*_OBSERVATION_KEYS) if mask.all() else self._merge(fresh, self._td, mask)
        self._autoreset[mask] = False
        return self._observations(), {}

    def action_masks(self) -> np.ndarray:
        """The valid actions of every environment's configuration, bool ``(num_envs, 48 n + 1)``."""
        if self._td is None:
            raise RuntimeError("call reset() before action_masks()")
        return self._td["action_mask"].numpy().astype(bool)

    def _check_actions(self, actions) -> torch.Tensor:
        array = np.asarray(actions)
        if array.shape != (self.num_envs,) or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(
                f"actions must be an integer array of shape ({self.num_envs},), "
                f"got dtype {array.dtype} shape {array.shape}"
            )
        bad = np.flatnonzero((array < 0) | (array >= self.single_action_space.n))
        if bad.size:
            raise ValueError(
                f"actions must be in [0, {self.single_action_space.n}), got {array[bad[:8]].tolist()} "
                f"at environments {bad[:8].tolist()}"
            )
        return torch.as_tensor(array.astype(np.int64))

    def step(self, actions):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        actions = self._check_actions(actions)
        pending = self._autoreset.copy()
        if pending.any() and self.autoreset_mode == AutoresetMode.DISABLED:
            raise ValueError(
                f"environments {np.flatnonzero(pending)[:8].tolist()} have ended: reset them with "
                f"reset(options={{'reset_mask': mask}}) before stepping (autoreset_mode=Disabled)"
            )
        previous = self._td["positions"].numpy().astype(np.int64)
        flags = torch.as_tensor(pending)
        # Environments that ended last step are reset instead of moved (next-step autoreset):
        # the no-op (always valid) leaves them as they are until the reset below replaces them.
        action = torch.where(flags, torch.full_like(actions, self._noop), actions)
        out = self._env.step(TensorDict({"action": action}, batch_size=[self.num_envs]))["next"]
        reward = out["reward"][:, 0].numpy().astype(np.float64)
        terminated = out["terminated"][:, 0].numpy().copy()
        truncated = out["truncated"][:, 0].numpy().copy()
        self._td = out.select(*_OBSERVATION_KEYS)
        if pending.any():
            fresh = self._env.reset(TensorDict({"_reset": flags[:, None]}, batch_size=[self.num_envs]))
            self._td = self._merge(fresh, self._td, pending)
            reward[pending] = 0.0
            terminated[pending] = False
            truncated[pending] = False
        self._autoreset = terminated | truncated
        stepped = ~pending
        info = {"is_success": terminated.copy(), "_is_success": stepped.copy()}
        info.update(self._extra_info(previous, stepped))
        return self._observations(), reward, terminated, truncated, info

    def _extra_info(self, previous: np.ndarray, stepped: np.ndarray) -> dict:
        return {}


class MSRSGoalVectorEnv(MSRSVectorEnv):
    """The vectorised GoalEnv view (``make_vec("msrs_torchrl/MSRSGoal-v0")``): the configuration
    under ``observation``, ``info["previous_achieved_goal"]`` ``(num_envs, n, 3)``, and
    ``compute_reward`` as in :class:`~msrs_torchrl.envs.gymnasium_env.MSRSGoalEnv` (it takes
    this env's ``info`` dict of arrays as it is)."""

    configuration_key = "observation"

    def _extra_info(self, previous: np.ndarray, stepped: np.ndarray) -> dict:
        return {PREVIOUS_KEY: previous, f"_{PREVIOUS_KEY}": stepped.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The reward of steps ``info["previous_achieved_goal"] -> achieved_goal`` under
        ``desired_goal``, float32 ``(*batch,)``; see ``MSRSGoalEnv.compute_reward``."""
        return compute_goal_reward(self._env, achieved_goal, desired_goal, info)
