"""Single-environment Gymnasium views of :class:`msrs_torchrl.MSRSEnv`.

Registered ids (``import msrs_torchrl`` registers them)::

    import gymnasium, msrs_torchrl
    env = gymnasium.make("msrs_torchrl/MSRS-v0", num_modules=4)        # MSRSGymEnv
    env = gymnasium.make("msrs_torchrl/MSRSGoal-v0", num_modules=4)    # MSRSGoalEnv (GoalEnv keys)
    envs = gymnasium.make_vec("msrs_torchrl/MSRS-v0", num_envs=8)      # MSRSVectorEnv, one batched env

Keyword arguments (the same for ``make`` and ``make_vec``):

* ``num_modules`` (4): modules in the satellite, 2 to ``lattice.MAX_MODULES``;
* ``max_steps`` (the preset's horizon, :func:`~msrs_torchrl.envs.msrs.default_max_steps`):
  steps before ``truncated``;
* ``invalid_action`` (``"noop"``): Gymnasium users and its checker sample actions from the
  whole ``Discrete`` space, so an action that the mask forbids is ignored and earns the no-op
  reward; ``"raise"`` makes it a ``ValueError``;
* every other :class:`~msrs_torchrl.MSRSEnv` argument: ``goal_sampler``, ``start``,
  ``start_positions``, ``episodes_per_goal``, ``reward`` (a
  :class:`~msrs_torchrl.envs.GoalReward`; or its constants ``distance_scale``,
  ``success_reward``, ``noop_reward``), ``seed``.

The observation is a ``Dict`` with ``positions`` (``observation`` in the goal view),
``achieved_goal``, ``desired_goal`` (``(n, 3)`` int64, module 0's frame) and ``action_mask``
(``48 n + 1`` int8); the action is ``Discrete(48 n + 1)``, the no-op last. ``action_masks()``
returns the mask as bool, the convention of sb3-contrib's ``MaskablePPO``. ``reset`` takes
``options={"positions": ..., "desired_goal": ...}`` ((n, 3) integer arrays) to start from /
plan to given configurations.
"""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from msrs_torchrl import lattice
from msrs_torchrl.envs.msrs import MSRSEnv, default_max_steps
from msrs_torchrl.envs.reward import goal_reward  # noqa: F401  (the docstring names it)

__all__ = ["MSRSGymEnv", "MSRSGoalEnv", "PREVIOUS_KEY"]

#: The ``info`` key holding the configuration before the step, which the shaped reward needs.
PREVIOUS_KEY = "previous_achieved_goal"
RESET_OPTIONS = ("positions", "desired_goal")


def make_batched_env(num_modules: int, num_envs: int, max_steps: int | None, invalid_action: str, **kwargs) -> MSRSEnv:
    """The :class:`MSRSEnv` behind a view, with the preset's horizon when ``max_steps`` is None."""
    if max_steps is None:
        max_steps = default_max_steps(num_modules)
    return MSRSEnv(
        num_modules=num_modules, batch_size=(num_envs,), max_steps=max_steps, invalid_action=invalid_action, **kwargs
    )


def single_observation_space(env: MSRSEnv, configuration_key: str) -> gym.spaces.Dict:
    n = env.num_modules
    cells = gym.spaces.Box(low=-(n - 1), high=n - 1, shape=(n, 3), dtype=np.int64)
    return gym.spaces.Dict(
        {
            configuration_key: cells,
            "achieved_goal": cells,
            "desired_goal": cells,
            "action_mask": gym.spaces.MultiBinary(env.num_actions),
        }
    )


def batched_observations(td: TensorDict, configuration_key: str) -> dict[str, np.ndarray]:
    """The observation dict of every environment in ``td``, shaped ``(num_envs, ...)``."""
    return {
        configuration_key: td["positions"].numpy().astype(np.int64),
        "achieved_goal": td["achieved_goal"].numpy().astype(np.int64),
        "desired_goal": td["desired_goal"].numpy().astype(np.int64),
        "action_mask": td["action_mask"].numpy().astype(np.int8),
    }


def reset_tensordict(env: MSRSEnv, options: Mapping | None, allowed: tuple[str, ...] = RESET_OPTIONS) -> TensorDict:
    """``options``' ``positions`` / ``desired_goal`` (one ``(n, 3)`` configuration or one per
    environment), validated and broadcast to the env's batch, for ``MSRSEnv.reset``."""
    given = TensorDict({}, batch_size=env.batch_size)
    if options is None:
        return given
    if not isinstance(options, Mapping):
        raise ValueError(f"options must be a dict, got {type(options).__name__}")
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown reset options {unknown}; expected some of {list(allowed)}")
    n, batch = env.num_modules, tuple(env.batch_size)
    for key in RESET_OPTIONS:
        if options.get(key) is None:
            continue
        cells = lattice.validate_configurations(
            np.asarray(options[key]), n, key, require_module0_at_origin=key == "positions", batch_shape=batch
        )
        given[key] = cells.expand(*batch, n, 3).clone()
    return given


def _as_configurations(value, num_modules: int, name: str) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim < 2 or array.shape[-2:] != (num_modules, 3):
        raise ValueError(f"{name} must have shape (*batch, {num_modules}, 3), got {array.shape}")
    # contiguous: torch.as_tensor refuses views with negative strides (goals[::-1])
    if np.issubdtype(array.dtype, np.integer):
        return np.ascontiguousarray(array, dtype=np.int64)
    if np.issubdtype(array.dtype, np.floating) and np.array_equal(array, np.round(array)):
        return np.ascontiguousarray(array, dtype=np.int64)  # floats of whole cells are fine
    raise ValueError(f"{name} must hold integer coordinates, got dtype {array.dtype}")


def _previous_configurations(info, shape: tuple[int, ...]) -> np.ndarray:
    """``info[PREVIOUS_KEY]`` from one info dict (Gymnasium, a vector env's dict of arrays)
    or from a sequence / array of them (SB3's HerReplayBuffer), shaped ``shape``."""
    missing = ValueError(
        f"compute_reward needs info[{PREVIOUS_KEY!r}] (the configuration before the step, which "
        f"step() puts in info); with SB3's HerReplayBuffer pass replay_buffer_kwargs=dict(copy_info_dict=True)"
    )
    if isinstance(info, Mapping):
        if PREVIOUS_KEY not in info:
            raise missing
        previous = np.asarray(info[PREVIOUS_KEY])
    else:
        infos = np.asarray(info, dtype=object).ravel()
        if any(not isinstance(item, Mapping) or PREVIOUS_KEY not in item for item in infos):
            raise missing
        previous = np.stack([np.asarray(item[PREVIOUS_KEY]) for item in infos]) if len(infos) else np.empty((0, *shape[-2:]))
    if previous.size != int(np.prod(shape)):
        raise ValueError(
            f"info[{PREVIOUS_KEY!r}] holds {previous.size // 3} cells for achieved_goal of shape {shape}: "
            f"pass one info per transition"
        )
    return previous.reshape(shape)


def compute_goal_reward(env: MSRSEnv, achieved_goal, desired_goal, info) -> np.ndarray:
    """The step reward of transitions ``info[PREVIOUS_KEY] -> achieved_goal`` under
    ``desired_goal``, float32 ``(*batch,)`` (a scalar for one transition), via :func:`goal_reward`."""
    n = env.num_modules
    after = _as_configurations(achieved_goal, n, "achieved_goal")
    goal = _as_configurations(desired_goal, n, "desired_goal")
    if goal.shape != after.shape:
        raise ValueError(f"desired_goal has shape {goal.shape}, achieved_goal {after.shape}: they must match")
    before = _as_configurations(_previous_configurations(info, after.shape), n, PREVIOUS_KEY)
    reward, _ = env.reward.compute(torch.as_tensor(before), torch.as_tensor(after), torch.as_tensor(goal))
    reward = reward.squeeze(-1).numpy()
    return reward[()] if reward.ndim == 0 else reward  # one transition: a float32 scalar


def check_action(action, num_actions: int) -> int:
    # Reject non-integers (1.5, "3", True) rather than truncating them with int().
    integral = np.ndim(action) == 0 and np.issubdtype(np.asarray(action).dtype, np.integer)
    if not integral or not 0 <= int(action) < num_actions:
        raise ValueError(f"action must be an integer in [0, {num_actions}), got {action!r}")
    return int(action)


class MSRSGymEnv(gym.Env):
    """Gymnasium view of one :class:`MSRSEnv` (batch size 1): same rules, reward and seeding.

    ``info`` of a step holds ``is_success`` (``terminated``); ``action_masks()`` returns the
    ``48 n + 1`` valid-action flags (bool) of the current configuration, equal to the
    observation's ``action_mask``, for sb3-contrib's ``MaskablePPO``. Keyword arguments:
    see the module docstring.
    """

    metadata = {"render_modes": []}
    #: The observation key of the current configuration.
    configuration_key = "positions"

    def __init__(self, num_modules: int = 4, max_steps: int | None = None, invalid_action: str = "noop", **kwargs):
        self._env = make_batched_env(num_modules, 1, max_steps, invalid_action, **kwargs)
        self.observation_space = single_observation_space(self._env, self.configuration_key)
        self.action_space = gym.spaces.Discrete(self._env.num_actions)
        self._td = None

    @property
    def num_modules(self) -> int:
        return self._env.num_modules

    def _to_obs(self, td: TensorDict) -> dict:
        return {key: value[0] for key, value in batched_observations(td, self.configuration_key).items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options`` may hold ``positions`` and/or ``desired_goal`` ((n, 3) integer arrays)."""
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        given = reset_tensordict(self._env, options)
        self._td = self._env.reset(given if len(given.keys()) else None)
        return self._to_obs(self._td), {}

    def action_masks(self) -> np.ndarray:
        """The valid actions of the current configuration, bool ``(48 n + 1,)``."""
        if self._td is None:
            raise RuntimeError("call reset() before action_masks()")
        return self._td["action_mask"][0].numpy().astype(bool)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        previous = self._td["positions"][0].numpy().astype(np.int64)
        self._td["action"] = torch.tensor([check_action(action, self.action_space.n)])
        out = self._env.step(self._td)["next"]
        self._td = out
        reward = float(out["reward"].item())
        terminated, truncated = bool(out["terminated"].item()), bool(out["truncated"].item())
        return self._to_obs(out), reward, terminated, truncated, self._step_info(terminated, previous)

    def _step_info(self, terminated: bool, previous: np.ndarray) -> dict:
        return {"is_success": terminated}


class MSRSGoalEnv(MSRSGymEnv):
    """The GoalEnv view (``msrs_torchrl/MSRSGoal-v0``), for SB3's ``HerReplayBuffer``.

    As :class:`MSRSGymEnv`, with the GoalEnv convention: the observation's configuration is
    under ``observation`` (beside ``achieved_goal``, ``desired_goal`` and ``action_mask``), a
    step's ``info`` also holds ``previous_achieved_goal`` (the configuration before the step),
    and ``compute_reward(achieved_goal, desired_goal, info)`` recomputes the step reward
    exactly, for one transition or a batch. The shaped reward depends on the configuration
    before the step, which the GoalEnv signature carries only in ``info``: SB3's
    ``HerReplayBuffer`` needs ``copy_info_dict=True``.
    """

    configuration_key = "observation"

    def _step_info(self, terminated: bool, previous: np.ndarray) -> dict:
        return {"is_success": terminated, PREVIOUS_KEY: previous}

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The reward of steps ``info["previous_achieved_goal"] -> achieved_goal`` under
        ``desired_goal``: ``achieved_goal`` / ``desired_goal`` ``(*batch, n, 3)``, ``info`` one
        dict (of arrays for a batch) or one dict per transition. Returns float32 ``(*batch,)``."""
        return compute_goal_reward(self._env, achieved_goal, desired_goal, info)
