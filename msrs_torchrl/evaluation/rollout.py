"""Running a policy: one episode per (start, goal) pair, all pairs as one batch, and replaying
a list of actions into the configurations it visits."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.envs.utils import set_exploration_type

from msrs_torchrl import lattice
from msrs_torchrl.envs import MSRSEnv
from msrs_torchrl.evaluation.modes import EVAL_MODES, MODES

__all__ = ["EpisodeResults", "run_episodes", "replay_states", "replay_valid_batch"]


@dataclass
class EpisodeResults:
    """Per pair: success, steps to success (``max_steps + 1`` if none), the actions taken
    (``-1`` after success), and ``moves``: the steps that changed the configuration (a
    no-op, or a forbidden action ignored under ``invalid_action="noop"``, is not a move),
    counted up to success or the step limit."""

    success: torch.Tensor
    steps: torch.Tensor
    actions: torch.Tensor
    moves: torch.Tensor | None = None

    @property
    def success_rate(self) -> float:
        return float(self.success.float().mean())


@torch.no_grad()
def run_episodes(
    policy,
    starts: torch.Tensor,
    goals: torch.Tensor,
    max_steps: int,
    mode: str = "sampled",
    seed: int = 0,
    device: str = "cpu",
    invalid_action: str = "raise",
    beam_width: int = 512,
    greedy: bool | None = None,
) -> EpisodeResults:
    """Run one episode per (start, goal) pair, all pairs as one batch, in ``MSRSEnv``;
    ``starts`` and ``goals`` are ``(N, n, 3)``. A pair counts as a success if it matches its
    goal within ``max_steps`` steps; its later steps are not used.

    ``mode``, a name of :data:`~msrs_torchrl.evaluation.modes.EVAL_MODES`: ``"sampled"``
    (actions drawn from the policy; ``seed`` seeds torch's global generator they use),
    ``"greedy"`` (the most probable valid action), ``"loop_free"`` (the most probable valid
    action that leads to a configuration not yet visited in the episode), its rule variants
    (``"guarded"``, ``"opening"``, ``"loop_free_sampled"``, ``"guarded_sampled"``, ``"opening_sampled"``: the classes of
    :mod:`~msrs_torchrl.evaluation.modes`; the sampled ones draw with ``seed``) or ``"search"`` (the
    plan of :func:`~msrs_torchrl.planning.policy_search` with ``beam_width``, at most
    ``max_steps`` moves, played move by move). ``greedy=True/False`` is the older spelling of ``mode``.
    ``invalid_action="noop"`` evaluates a policy trained without the mask under the rules it
    was trained with.
    """
    if greedy is not None:
        mode = "greedy" if greedy else "sampled"
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    num = starts.shape[0]
    n = starts.shape[-2]
    env = MSRSEnv(num_modules=n, batch_size=(num,), max_steps=max_steps, seed=seed, invalid_action=invalid_action)
    td = env.reset(TensorDict({"positions": starts, "desired_goal": goals}, batch_size=[num]))
    torch.manual_seed(seed)
    success = torch.zeros(num, dtype=torch.bool)
    steps = torch.full((num,), max_steps + 1, dtype=torch.int64)
    moves = torch.zeros(num, dtype=torch.int64)
    actions = torch.full((num, max_steps), -1, dtype=torch.int64)
    noop = lattice.noop_action(n)
    picker = EVAL_MODES[mode](policy, td["positions"], td["desired_goal"], max_steps, beam_width, device)
    with set_exploration_type(picker.exploration):
        for t in range(max_steps):
            active = ~success
            previous = td["positions"]
            # Finished pairs take the always-valid no-op so they stay on their goal.
            action = torch.where(active, picker.actions(td, t), noop)
            td["action"] = action
            actions[:, t] = torch.where(active, action, -1)
            td = env.step(td)["next"]
            picker.observe(td)
            moves += ((td["positions"] != previous).flatten(1).any(-1) & active).long()
            reached = td["terminated"].squeeze(-1) & active
            steps[reached] = t + 1
            success |= reached
            if success.all():
                break
    return EpisodeResults(success=success, steps=steps, actions=actions, moves=moves)


def replay_valid_batch(starts: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The configurations ``(k, T + 1, n, 3)`` of ``k`` episodes replayed together from
    ``starts (k, n, 3)`` by ``actions (k, T)``, one batched move per step. Unchecked, unlike
    :func:`replay_states`: every action must be valid (no padding), as in episodes that never
    reached their goal, e.g. the failures of :func:`run_episodes`."""
    state, trajectory = starts, [starts]
    for t in range(actions.shape[1]):
        state = lattice.apply_actions(state, actions[:, t])
        trajectory.append(state)
    return torch.stack(trajectory, dim=1)


def replay_states(start, actions, invalid_action: str = "raise") -> torch.Tensor:
    """The configurations ``(T + 1, n, 3)`` visited from ``start (n, 3)`` by global
    ``actions`` (a list or 1-D tensor; entries ``< 0`` -- the padding of
    :attr:`EpisodeResults.actions` -- end the replay). A forbidden action raises
    ``ValueError`` (``invalid_action="raise"``) or leaves the configuration unchanged
    (``"noop"``, as ``MSRSEnv`` does)."""
    current = lattice.validate_configurations(start, torch.as_tensor(start).shape[-2], "start")
    if current.dim() != 2:
        raise ValueError(f"start must be one configuration (n, 3), got shape {tuple(current.shape)}")
    n = current.shape[0]
    states = [current]
    for t, action in enumerate(torch.as_tensor(actions, dtype=torch.int64).reshape(-1).tolist()):
        if action < 0:
            break
        if action >= lattice.num_actions(n):
            raise ValueError(f"action {action} at step {t} is out of range [0, {lattice.num_actions(n)})")
        if not bool(lattice.valid_action_mask(current)[action]):
            if invalid_action == "raise":
                raise ValueError(f"action {action} at step {t} is forbidden in the configuration {current.tolist()}")
            states.append(current)
            continue
        current = lattice.apply_actions(current, torch.tensor(action))
        states.append(current)
    return torch.stack(states)
