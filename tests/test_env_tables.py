"""MSRSEnv on the table-driven lattice with cached resets gives exactly the rollouts of the
reference path (``reference_lattice=True``: reference lattice, every reset recomputed)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import ActionMask

from msrs_torchrl import MSRSEnv, lattice

KEYS = (
    "positions",
    "desired_goal",
    "action_mask",
    "action",
    ("next", "positions"),
    ("next", "action_mask"),
    ("next", "reward"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "done"),
)


def collect(reference_lattice: bool, steps: int = 30, **kwargs):
    """``steps`` of ``step_and_maybe_reset`` with uniform valid actions from a fixed seed."""
    env = MSRSEnv(seed=0, reference_lattice=reference_lattice, **kwargs)
    generator = torch.Generator().manual_seed(1)
    td, out = env.reset(), []
    for _ in range(steps):
        noise = torch.rand(td["action_mask"].shape, generator=generator)
        td["action"] = noise.masked_fill_(~td["action_mask"], -1.0).argmax(-1)
        data, td = env.step_and_maybe_reset(td)
        out.append(data.clone())
    return torch.stack(out, dim=-1)


def assert_same_rollouts(a, b):
    for key in KEYS:
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize(
    "kwargs",
    [
        {"num_modules": 4, "batch_size": (16,), "max_steps": 5},
        {"num_modules": 6, "batch_size": (32,), "max_steps": 6, "episodes_per_goal": 3},
        {"num_modules": 5, "batch_size": (16,), "max_steps": 4, "start": "random", "goal_sampler": "uniform"},
        {
            "num_modules": 4,
            "batch_size": (2, 4),
            "max_steps": 3,
            "start": "given",
            "start_positions": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
        },
        {"num_modules": 8, "batch_size": (8,), "max_steps": 4, "invalid_action": "noop"},
        {"num_modules": 2, "batch_size": (8,), "max_steps": 3},
    ],
)
def test_same_rollouts_as_the_reference_path(kwargs):
    new, old = collect(False, **kwargs), collect(True, **kwargs)
    assert_same_rollouts(new, old)
    assert new["next", "done"].any()  # resets happened inside the window
    # and the masks are the lattice's own
    assert torch.equal(new["next", "action_mask"], lattice.valid_action_mask(new["next", "positions"]))


def test_same_torchrl_rollouts_as_the_reference_path():
    def rollout(reference_lattice):
        env = TransformedEnv(MSRSEnv(6, batch_size=(4,), max_steps=5, seed=3, reference_lattice=reference_lattice), ActionMask())
        torch.manual_seed(123)
        return env.rollout(14, break_when_any_done=False)

    assert_same_rollouts(rollout(False), rollout(True))


def test_resets_to_given_positions_recompute_the_mask():
    """The cached start mask is only for the line / given start, not for positions passed to reset."""
    start = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]])
    for reference_lattice in (False, True):
        env = MSRSEnv(4, batch_size=(3,), seed=0, reference_lattice=reference_lattice)
        td = env.reset(TensorDict({"positions": start.expand(3, 4, 3).clone()}, [3]))
        assert torch.equal(td["action_mask"], lattice.valid_action_mask(start).expand(3, -1))
        td = env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [True]])}, [3]))
        line_mask = lattice.valid_action_mask(lattice.line_configuration(4))
        assert torch.equal(td["action_mask"][0], line_mask)
        # a no-op shows every environment's state (TorchRL pads the rows not reset)
        td["action"] = torch.full((3,), lattice.noop_action(4))
        masks = env.step(td)["next", "action_mask"]
        assert torch.equal(masks, torch.stack([line_mask, lattice.valid_action_mask(start), line_mask]))


def test_observed_masks_are_not_changed_by_later_steps_or_resets():
    """The table path hands its mask out without a copy: nothing may write into it afterwards."""
    env = MSRSEnv(4, batch_size=(6,), max_steps=2, seed=0)
    td = env.reset()
    first = td["action_mask"]
    kept = first.clone()
    td["action"] = torch.full((6,), lattice.noop_action(4))
    data, td = env.step_and_maybe_reset(td)
    data, td = env.step_and_maybe_reset(td.set("action", torch.full((6,), lattice.noop_action(4))))  # all reset
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]] * 3)}, [6]))
    assert torch.equal(first, kept)
    assert torch.equal(data["action_mask"], kept)
