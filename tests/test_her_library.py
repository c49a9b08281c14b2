"""HindsightRelabel as a library part, away from the lattice: a TorchRL env of another shape
(continuous actions, dict observations, success ends the episode), the Gymnasium GoalEnv
reward, the ``keep`` and ``terminated_fn`` arguments, the docstring examples, and minimal
reproductions of how torchrl's own ``HERReplayBuffer`` (0.14.1) behaves differently.

No MuJoCo needed; the whole file runs in a few seconds.
"""

from __future__ import annotations

import doctest

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import (
    Bounded,
    Composite,
    HERReplayBuffer,
    LazyTensorStorage,
    ReplayBuffer,
    SliceSampler,
    TensorDictReplayBuffer,
    Unbounded,
)
from torchrl.envs import EnvBase, StepCounter, TransformedEnv
from torchrl.envs.libs.gym import GymWrapper

from msrs_torchrl.training import her as her_module
from msrs_torchrl.training import her_sampler as her_sampler_module
from msrs_torchrl.training.her import GoalEnvReward, HindsightRelabel
from msrs_torchrl.training.her_sampler import HindsightSampler

RADIUS = 0.1
MAX_STEPS = 20
TRAJ = ("collector", "traj_ids")


class PointGoalEnv(EnvBase):
    """A point in the plane pushed by a continuous action; the goal is a point to reach.

    Observations are a dict (``observation``: position and velocity, ``achieved_goal``,
    ``desired_goal``); reaching within ``RADIUS`` gives reward 0 and *terminates* the episode
    (every other step gives -1), so stale terminal flags matter here, unlike on Fetch.
    """

    def __init__(self, seed: int = 0) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite(
            observation=Unbounded(shape=(4,)),
            achieved_goal=Unbounded(shape=(2,)),
            desired_goal=Unbounded(shape=(2,)),
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,))
        self.reward_spec = Unbounded(shape=(1,))
        self._set_seed(seed)

    @staticmethod
    def reward_fn(td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """(reward, terminated) of a transition under its desired goal."""
        hit = (td["next", "achieved_goal"] - td["desired_goal"]).norm(dim=-1, keepdim=True) < RADIUS
        return hit.float() - 1.0, hit

    def _obs(self) -> TensorDict:
        return TensorDict(
            observation=torch.cat([self.pos, self.vel]), achieved_goal=self.pos.clone(), desired_goal=self.goal.clone()
        )

    def _reset(self, tensordict=None) -> TensorDict:
        self.pos = torch.rand(2, generator=self.rng) * 2 - 1
        self.vel = torch.zeros(2)
        self.goal = torch.rand(2, generator=self.rng) * 2 - 1
        return self._obs()

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        self.vel = 0.5 * self.vel + 0.1 * tensordict["action"]
        self.pos = (self.pos + self.vel).clamp(-1, 1)
        out = self._obs()
        hit = (self.pos - self.goal).norm() < RADIUS
        out["reward"] = (hit.float() - 1.0).reshape(1)
        out["terminated"] = hit.reshape(1)
        out["done"] = hit.reshape(1)
        return out

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator().manual_seed(int(seed or 0))


def make_env(seed: int = 0) -> TransformedEnv:
    return TransformedEnv(PointGoalEnv(seed), StepCounter(max_steps=MAX_STEPS))


def collect(frames: int, seed: int = 0) -> TensorDictBase:
    """Random-action episodes from a TorchRL collector, as they come (1-D, ``traj_ids``)."""
    torch.manual_seed(seed)
    env = make_env(seed)
    collector = Collector(env, None, frames_per_batch=frames, total_frames=frames, auto_register_policy_transforms=False)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    return data


@pytest.fixture(scope="module")
def data() -> TensorDictBase:
    return collect(1000)


def test_point_env_is_a_valid_torchrl_env():
    from torchrl.envs.utils import check_env_specs

    check_env_specs(make_env(), seed=0)


def slice_buffer(data: TensorDictBase, relabel: HindsightRelabel, slices: int, keep_shape: bool = False):
    cls = TensorDictReplayBuffer if keep_shape else ReplayBuffer
    rb = cls(
        storage=LazyTensorStorage(len(data)),
        sampler=SliceSampler(slice_len=MAX_STEPS, traj_key=TRAJ, truncated_key=None, strict_length=False),
        batch_size=slices * MAX_STEPS,
        transform=relabel,
    )
    rb.extend(data)
    return rb


def goal_sources(data: TensorDictBase) -> dict[tuple, list[tuple[int, int]]]:
    """(trajectory, step) of every next achieved goal in ``data``, keyed by its value."""
    where: dict[tuple, list[tuple[int, int]]] = {}
    steps = data["step_count"].squeeze(-1)
    for i, (traj, goal) in enumerate(zip(data[TRAJ].tolist(), data["next", "achieved_goal"].tolist())):
        where.setdefault(tuple(goal), []).append((traj, int(steps[i])))
    return where


def test_relabelled_batch_is_consistent_on_a_continuous_dict_env(data):
    torch.manual_seed(0)
    relabel = HindsightRelabel(PointGoalEnv.reward_fn, keep=128, generator=torch.Generator().manual_seed(1))
    rb = slice_buffer(data, relabel, slices=16)
    assert 0.7 < share_relabelled_checked(rb, data, 128) < 0.9  # her_ratio 0.8


def share_relabelled_checked(rb, data: TensorDictBase, size: int, rounds: int = 5) -> float:
    """Sample ``rounds`` batches of ``size`` from ``rb`` (filled with ``data``), check every row
    (reward, termination and done match its goal; a relabelled goal is one its own trajectory
    reached at that step or later: "future"), and return the share of rows relabelled."""
    sources = goal_sources(data)
    stored_goals = {tuple(g) for g in data["desired_goal"].tolist()}
    relabelled = 0
    for _ in range(rounds):
        batch = rb.sample()
        assert batch.shape == torch.Size([size])
        reward, terminated = PointGoalEnv.reward_fn(batch)
        assert torch.equal(batch["next", "reward"], reward)  # reward matches the goal, every row
        assert torch.equal(batch["next", "terminated"], terminated)  # so does termination
        assert torch.equal(batch["next", "done"], terminated | batch["next", "truncated"])
        assert torch.equal(batch["desired_goal"], batch["next", "desired_goal"])
        for goal, traj, step in zip(batch["desired_goal"].tolist(), batch[TRAJ].tolist(), batch["step_count"].squeeze(-1).tolist()):
            if tuple(goal) in stored_goals:
                continue  # kept its own goal
            relabelled += 1
            assert any(t == traj and s >= step for t, s in sources[tuple(goal)])
    return relabelled / (rounds * size)


def test_keep_draws_transitions_from_many_slices(data):
    relabel = HindsightRelabel(PointGoalEnv.reward_fn, keep=64, generator=torch.Generator().manual_seed(0))
    rb = slice_buffer(data, relabel, slices=32)
    batch = rb.sample()
    assert batch.shape == torch.Size([64])
    assert batch[TRAJ].unique().numel() > 16  # not a few whole slices
    with pytest.raises(ValueError, match="keep"):
        HindsightRelabel(PointGoalEnv.reward_fn, keep=0)
    # a TensorDictReplayBuffer writes the sampled index after the transform: the new shape fails
    with pytest.raises(RuntimeError, match="shape"):
        slice_buffer(data, HindsightRelabel(PointGoalEnv.reward_fn, keep=64), slices=8, keep_shape=True).sample()


def test_terminated_fn_recomputes_termination_and_is_given_once(data):
    def reward_only(td):
        return PointGoalEnv.reward_fn(td)[0]

    def terminated_fn(td):
        return PointGoalEnv.reward_fn(td)[1]

    rb = slice_buffer(data, HindsightRelabel(reward_only, terminated_fn=terminated_fn, her_ratio=1.0), slices=8)
    batch = rb.sample()
    assert torch.equal(batch["next", "terminated"], terminated_fn(batch))
    assert torch.equal(batch["next", "done"], batch["next", "terminated"] | batch["next", "truncated"])
    # without a termination rule, the stored flags stay, as in torchrl's HERReplayBuffer: under
    # "future" a transition that reaches its new goal is not terminated (the env would have
    # ended there), under "episode" a terminal one keeps its flag under a goal it missed
    kept = slice_buffer(data, HindsightRelabel(reward_only, her_ratio=1.0), slices=64).sample()
    assert ((kept["next", "reward"] == 0) & ~kept["next", "terminated"]).any()
    kept = slice_buffer(data, HindsightRelabel(reward_only, her_ratio=1.0, strategy="episode"), slices=64).sample()
    assert (kept["next", "terminated"] & (kept["next", "reward"] < 0)).any()
    both = slice_buffer(data, HindsightRelabel(PointGoalEnv.reward_fn, terminated_fn=terminated_fn), slices=4)
    with pytest.raises(ValueError, match="one place"):
        both.sample()
    with pytest.raises(TypeError, match="terminated_fn"):
        HindsightRelabel(reward_only, terminated_fn=1)


class TinyGoalEnv(gym.Env):
    """A Gymnasium GoalEnv in one dimension (no MuJoCo): move a point to the goal."""

    metadata: dict = {"render_modes": []}

    def __init__(self) -> None:
        box = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Dict(observation=box, achieved_goal=box, desired_goal=box)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.abs(achieved_goal - desired_goal)[..., 0] > 0.05).astype(np.float32)

    def compute_terminated(self, achieved_goal, desired_goal, info):
        return np.abs(achieved_goal - desired_goal)[..., 0] <= 0.05

    def _obs(self):
        return {"observation": self.x.copy(), "achieved_goal": self.x.copy(), "desired_goal": self.g.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        self.g = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        self.x = np.clip(self.x + 0.2 * np.asarray(action, np.float32), -1, 1)
        obs = self._obs()
        terminated = bool(self.compute_terminated(obs["achieved_goal"], obs["desired_goal"], {}))
        return obs, float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], {})), terminated, False, {}


def test_goal_env_reward_reads_the_env_through_torchrl_wrappers():
    env = GymWrapper(gym.wrappers.TimeLimit(TinyGoalEnv(), 10))
    reward_fn = GoalEnvReward(TransformedEnv(env, StepCounter()))
    assert isinstance(reward_fn.env, TinyGoalEnv)
    td = TensorDict(
        {"desired_goal": torch.tensor([[0.0], [0.0], [0.5]]), "next": {"achieved_goal": torch.tensor([[0.0], [0.5], [0.52]])}},
        [3],
    )
    reward, terminated = reward_fn(td)
    assert reward.tolist() == [[0.0], [-1.0], [0.0]] and reward.dtype == torch.float32
    assert terminated.tolist() == [[True], [False], [True]]
    assert GoalEnvReward(env, terminated=False)(td).shape == (3, 1)
    # a 2-D batch and a constant termination rule (Fetch's compute_terminated returns False)
    td2 = td.expand(2, 3).clone()

    class Constant(TinyGoalEnv):
        def compute_terminated(self, achieved_goal, desired_goal, info):
            return False

    r2, t2 = GoalEnvReward(Constant())(td2)
    assert r2.shape == (6, 1) and not t2.any()
    with pytest.raises(TypeError, match="compute_reward"):
        GoalEnvReward(object())


def test_goal_env_reward_in_a_buffer_matches_the_env():
    env = GymWrapper(gym.wrappers.TimeLimit(TinyGoalEnv(), 10))
    env.set_seed(0)
    collector = Collector(env, None, frames_per_batch=300, total_frames=300, auto_register_policy_transforms=False)
    data = next(iter(collector)).reshape(-1)
    collector.shutdown()
    rb = ReplayBuffer(
        storage=LazyTensorStorage(300),
        sampler=SliceSampler(slice_len=10, traj_key=TRAJ, truncated_key=None, strict_length=False),
        batch_size=200,
        transform=HindsightRelabel(GoalEnvReward(env), keep=50),
    )
    rb.extend(data)
    batch = rb.sample()
    goal_env = TinyGoalEnv()
    expected = goal_env.compute_reward(batch["next", "achieved_goal"].numpy(), batch["desired_goal"].numpy(), {})
    assert np.array_equal(batch["next", "reward"].squeeze(-1).numpy(), expected)


def test_docstring_examples_run():
    result = doctest.testmod(her_module, optionflags=doctest.ELLIPSIS, verbose=False)
    assert result.attempted >= 10 and result.failed == 0


# -- HindsightSampler + HindsightRelabel(paired=True) ------------------------------------------


def paired_buffer(data: TensorDictBase, sampler: HindsightSampler, relabel: HindsightRelabel, batch: int, capacity: int | None = None):
    rb = ReplayBuffer(storage=LazyTensorStorage(capacity or len(data)), sampler=sampler, batch_size=batch, transform=relabel)
    rb.extend(data)
    return rb


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_hindsight_sampler_pairs_steps_of_the_same_piece(data, strategy):
    """The second half of a sample is, row by row, a step of the first half's trajectory piece
    placed as the strategy says; every admissible offset of "future" is drawn."""
    rb = ReplayBuffer(storage=LazyTensorStorage(len(data)), sampler=HindsightSampler(strategy), batch_size=512,
                      generator=torch.Generator().manual_seed(0))
    rb.extend(data)
    traj = data[TRAJ]
    done = data["next", "done"].squeeze(-1)
    offsets = set()
    for _ in range(20):
        index = rb._sampler.sample(rb._storage, 512)[0]
        t, g = index[:512], index[512:]
        assert torch.equal(traj[t], traj[g])  # same trajectory
        lo, hi = torch.minimum(t, g), torch.maximum(t, g)
        for a, b in zip(lo.tolist(), hi.tolist()):
            assert not done[a:b].any()  # no episode end between them: the same piece
        if strategy == "future":
            assert (g >= t).all()
            offsets |= set((g - t).tolist())
        if strategy == "final":
            assert (done[g] | (g == len(data) - 1) | (traj[(g + 1).clamp(max=len(data) - 1)] != traj[g])).all()
    if strategy == "future":
        assert offsets == set(range(MAX_STEPS))  # 0 (its own goal) to the whole episode


def test_paired_relabelling_matches_its_goal_steps(data):
    relabel = HindsightRelabel(PointGoalEnv.reward_fn, paired=True, generator=torch.Generator().manual_seed(1))
    rb = paired_buffer(data, HindsightSampler(), relabel, 256)
    rb._sampler._rng = torch.Generator().manual_seed(2)
    assert 0.7 < share_relabelled_checked(rb, data, 256) < 0.9  # her_ratio 0.8


def test_hindsight_sampler_follows_writes_and_wraps():
    """Pieces are recomputed after every write; once the storage wraps, goals still come from
    the transition's own episode."""
    rb = ReplayBuffer(storage=LazyTensorStorage(12), sampler=HindsightSampler(), batch_size=64,
                      transform=HindsightRelabel(_reward, her_ratio=1.0, paired=True))
    for i in range(5):
        rb.extend(_episode(i).set(TRAJ, torch.full((5,), i)))
        batch = rb.sample()
        assert torch.equal(batch["next", "reward"], _reward(batch))
        # goals are 100 i + 1 ... 100 i + 5 for episode i: never another episode's
        assert ((batch["desired_goal"] // 100) == batch[TRAJ].unsqueeze(-1)).all()
        assert (batch["desired_goal"] >= batch["next", "achieved_goal"]).all()  # "future"


def test_hindsight_sampler_updates_pieces_around_writes_as_a_full_pass_would():
    """The pieces kept after each write (recomputed around the written slots only) equal a full
    recomputation, over random episode lengths, writes that end mid-episode, and wrap-around."""
    gen = torch.Generator().manual_seed(0)
    storage = LazyTensorStorage(97)
    rb = ReplayBuffer(storage=storage, sampler=HindsightSampler(), batch_size=8)
    traj, step = 0, 0
    for _ in range(60):
        k = int(torch.randint(1, 30, (1,), generator=gen))
        ids, done = [], []
        for _ in range(k):
            ids.append(traj)
            step += 1
            end = bool(torch.rand(1, generator=gen) < 0.15)
            done.append(end)
            if end:
                traj, step = traj + 1, 0
        ids = torch.tensor(ids)
        batch = TensorDict({TRAJ: ids, ("next", "done"): torch.tensor(done).unsqueeze(-1),
                            "x": torch.zeros(k)}, [k])
        rb.extend(batch)
        rb.sample()
        kept = rb._sampler
        full = HindsightSampler()
        full._pieces(storage, len(storage))
        assert torch.equal(kept._start, full._start) and torch.equal(kept._end, full._end)


def test_paired_mode_refuses_what_it_cannot_read(data):
    with pytest.raises(ValueError, match="exclude"):
        HindsightRelabel(PointGoalEnv.reward_fn, paired=True, keep=8)
    with pytest.raises(ValueError, match="unknown strategy"):
        HindsightSampler("random")
    relabel = HindsightRelabel(PointGoalEnv.reward_fn, paired=True)
    with pytest.raises(ValueError, match="2 b rows"):
        relabel(data[:7].clone())
    with pytest.raises(ValueError, match="not from the first half's trajectories"):
        relabel(data[:100].clone())  # slices of a SliceSampler, not pairs
    empty = ReplayBuffer(storage=LazyTensorStorage(10), sampler=HindsightSampler(), batch_size=4)
    with pytest.raises(RuntimeError):
        empty.sample()
    no_ids = ReplayBuffer(storage=LazyTensorStorage(10), sampler=HindsightSampler(), batch_size=4)
    no_ids.extend(_episode(0))
    with pytest.raises(KeyError, match="traj_key"):
        no_ids.sample()
    flat = ReplayBuffer(storage=LazyTensorStorage(10, ndim=2), sampler=HindsightSampler(), batch_size=4)
    flat.extend(torch.stack([_episode(0).set(TRAJ, torch.zeros(5, dtype=torch.long))] * 2))
    with pytest.raises(ValueError, match="1-D storage"):
        flat.sample()


def test_sampler_docstring_example_runs():
    result = doctest.testmod(her_sampler_module, optionflags=doctest.ELLIPSIS, verbose=False)
    assert result.attempted >= 5 and result.failed == 0


# -- torchrl's HERReplayBuffer (0.14.1), minimal reproductions ---------------------------------


def _episode(i: int, steps: int = 5) -> TensorDict:
    ag = torch.arange(steps + 1, dtype=torch.float32).unsqueeze(-1) + 100 * i
    last = torch.arange(steps).eq(steps - 1).unsqueeze(-1)
    return TensorDict(
        {
            "achieved_goal": ag[:-1],
            "desired_goal": torch.full((steps, 1), -1.0),
            "next": {
                "achieved_goal": ag[1:],
                "desired_goal": torch.full((steps, 1), -1.0),
                "reward": torch.full((steps, 1), -1.0),
                "done": last,
                "terminated": last,
            },
        },
        [steps],
    )


def _reward(td):
    return -(td["next", "achieved_goal"] != td["desired_goal"]).float()


def test_torchrl_her_final_goal_is_not_the_final_state_with_default_keys():
    """With its default ``achieved_goal_key``, "final" relabels with the achieved goal of the
    state *before* the last step (and "future" never draws the episode's last state); passing
    ``("next", "achieved_goal")`` gives the final state, as in the HER paper and SB3."""
    for key, expected in (("achieved_goal", 4.0), (("next", "achieved_goal"), 5.0)):
        rb = HERReplayBuffer(_reward, her_ratio=1.0, strategy="final", achieved_goal_key=key, storage=LazyTensorStorage(10), batch_size=64)
        rb.extend(_episode(0))
        assert rb.sample()["desired_goal"].unique().tolist() == [expected]
    ours = slice_buffer(_episode(0).set(TRAJ, torch.zeros(5, dtype=torch.long)), HindsightRelabel(_reward, her_ratio=1.0, strategy="final"), 1)
    ours._sampler = SliceSampler(slice_len=5, traj_key=TRAJ, truncated_key=None)
    ours._batch_size = 5
    assert ours.sample()["desired_goal"].unique().tolist() == [5.0]


def test_torchrl_her_keeps_stale_terminal_flags():
    """It rewrites goal and reward only: a transition that ended its episode under the old goal
    stays terminated under a new goal it did not reach (reward -1, terminated True)."""
    rb = HERReplayBuffer(_reward, her_ratio=1.0, strategy="episode", achieved_goal_key=("next", "achieved_goal"), storage=LazyTensorStorage(10), batch_size=200)
    rb.extend(_episode(0))
    batch = rb.sample()
    stale = batch["next", "terminated"] & (batch["next", "reward"] < 0)
    assert stale.any()


@pytest.mark.xfail(raises=RuntimeError, strict=True, reason="torchrl 0.14.1: HERReplayBuffer's episode cache key holds the storage's "
                   "tensor cursor; once the storage is full, comparing two keys raises 'Boolean value of Tensor with more than one value "
                   "is ambiguous' after any extend() of more than one transition")
def test_torchrl_her_samples_after_the_storage_wraps():
    rb = HERReplayBuffer(_reward, storage=LazyTensorStorage(10), batch_size=4)
    rb.extend(_episode(0))
    rb.extend(_episode(1))  # full now
    rb.sample()
    rb.extend(_episode(2))  # wraps
    rb.sample()


def test_ours_samples_after_the_storage_wraps():
    rb = ReplayBuffer(
        storage=LazyTensorStorage(10),
        sampler=SliceSampler(slice_len=5, traj_key=TRAJ, truncated_key=None, strict_length=False),
        batch_size=10,
        transform=HindsightRelabel(_reward, her_ratio=1.0, keep=4),
    )
    for i in range(3):
        rb.extend(_episode(i).set(TRAJ, torch.full((5,), i)))
        batch = rb.sample()
        assert torch.equal(batch["next", "reward"], _reward(batch))


def test_importing_the_relabeller_loads_nothing_of_the_lattice():
    """A project that reuses the transform gets the transform: in a fresh interpreter,
    ``msrs_torchrl.training.her`` loads no other module of the package, no Hydra, no SciPy."""
    import subprocess
    import sys

    code = ("import sys, msrs_torchrl.training.her, msrs_torchrl.training.her_sampler; "
            "print(sorted(m for m in sys.modules if m.startswith('msrs_torchrl'))); "
            "print([m for m in ('hydra', 'scipy', 'omegaconf') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded, heavy = out.stdout.strip().splitlines()
    assert loaded == "['msrs_torchrl', 'msrs_torchrl.training', 'msrs_torchrl.training.her', 'msrs_torchrl.training.her_sampler']"
    assert heavy == "[]"
