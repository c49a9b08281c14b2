"""Loading trained policies and running them on batches of start/goal pairs."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from msrs_torchrl import lattice
from msrs_torchrl.env import MSRSEnv
from msrs_torchrl.models import make_actor

__all__ = ["load_policy", "run_episodes", "EpisodeResults"]


def load_policy(path, device: str = "cpu", num_modules: int | None = None) -> TensorDictModuleBase:
    """A trained policy from a checkpoint or policy file, as a TensorDict module.

    It reads ``positions``, ``desired_goal`` and ``action_mask`` (batched) and writes
    ``action``: sampled under ``ExplorationType.RANDOM`` and the most probable valid action
    under ``ExplorationType.DETERMINISTIC`` (``torchrl.envs.utils.set_exploration_type``).
    The resolved training config is attached as ``policy.config`` (a dict). Pass
    ``num_modules`` to check that the checkpoint was trained for that many modules.
    """
    from msrs_torchrl.training import CheckpointError, load_checkpoint

    state = load_checkpoint(path)
    cfg = state["config"]
    n = int(cfg["env"]["num_modules"])
    if num_modules is not None and n != num_modules:
        raise ValueError(f"checkpoint {path} was trained for {n} modules, not {num_modules}")
    net = cfg["network"]
    policy = make_actor(
        n,
        lattice.num_actions(n),
        hidden_sizes=tuple(net["hidden_sizes"]),
        layer_norm=net["layer_norm"],
        inputs=net["inputs"],
        masked=True,
    )
    network = policy.module[0].module
    try:
        network.load_state_dict(state["actor"])
    except RuntimeError as err:
        raise CheckpointError(f"checkpoint {path}: actor weights do not fit its config: {err}") from err
    policy.config = cfg
    return policy.to(device).eval()


@dataclass
class EpisodeResults:
    """Per pair: success, steps to success (``max_steps + 1`` if none), and the actions taken."""

    success: torch.Tensor
    steps: torch.Tensor
    actions: torch.Tensor

    @property
    def success_rate(self) -> float:
        return float(self.success.float().mean())


@torch.no_grad()
def run_episodes(
    policy,
    starts: torch.Tensor,
    goals: torch.Tensor,
    max_steps: int,
    greedy: bool = False,
    seed: int = 0,
    device: str = "cpu",
    invalid_action: str = "raise",
) -> EpisodeResults:
    """Run one episode per (start, goal) pair, all pairs as one batch; ``starts`` and ``goals``
    are ``(N, n, 3)``. A pair counts as a success if it matches its goal within
    ``max_steps`` steps; its later steps are not used. ``invalid_action="noop"`` evaluates a
    policy trained without the mask under the rules it was trained with."""
    num = starts.shape[0]
    n = starts.shape[-2]
    env = MSRSEnv(num_modules=n, batch_size=(num,), max_steps=max_steps, seed=seed, invalid_action=invalid_action)
    td = env.reset(TensorDict({"positions": starts, "desired_goal": goals}, batch_size=[num]))
    torch.manual_seed(seed)
    success = torch.zeros(num, dtype=torch.bool)
    steps = torch.full((num,), max_steps + 1, dtype=torch.int64)
    actions = torch.full((num, max_steps), -1, dtype=torch.int64)
    mode = ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for t in range(max_steps):
            active = ~success
            td = policy(td.to(device)).to("cpu")
            # Finished pairs take the always-valid no-op so they stay on their goal.
            action = torch.where(active, td["action"], lattice.noop_action(n))
            td["action"] = action
            actions[:, t] = torch.where(active, action, -1)
            td = env.step(td)["next"]
            reached = td["terminated"].squeeze(-1) & active
            steps[reached] = t + 1
            success |= reached
            if success.all():
                break
    return EpisodeResults(success=success, steps=steps, actions=actions)
