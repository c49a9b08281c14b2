"""HindsightRelabel, make_her_replay_buffer and BitFlippingEnv.

Most tests run on "coded" collector-like data: the achieved goal of the state after step ``t``
of trajectory ``j`` is ``[j, t + 1]``, so every relabelled goal says which trajectory and step it
was taken from, and the stored desired goal is ``[-1, -1]`` so relabelled rows are recognisable.
"""

from __future__ import annotations

import contextlib
import warnings

import pytest
import torch
from scipy.stats import chi2_contingency
from tensordict import TensorDict
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import (
    HERReplayBuffer,
    LazyTensorStorage,
    RandomSampler,
    SliceSampler,
    TensorDictReplayBuffer,
)
from torchrl.envs.utils import check_env_specs, step_mdp

from msrs_torchrl.envs import BitFlippingEnv
from msrs_torchrl.training import ROW_KEY, HindsightRelabel, make_her_replay_buffer, tag_rows

TRAJ = ("collector", "traj_ids")


# --------------------------------------------------------------------------- coded data


def coded_batches(num_envs=6, frames=7, num_batches=8, max_len=9, seed=0):
    """Collector-like ``[num_envs, frames]`` batches of random-length episodes.

    Trajectory ids are unique across environments and stable across batches (as the
    collector's). Returns the batches and ``piece[j, t]``: the batch in which step ``t`` of
    trajectory ``j`` is stored (-1 where there is no such step).
    """
    g = torch.Generator().manual_seed(seed)
    traj = torch.arange(num_envs)
    step = torch.zeros(num_envs, dtype=torch.long)
    length = torch.randint(1, max_len + 1, (num_envs,), generator=g)
    next_id = num_envs
    batches, records = [], []
    for b in range(num_batches):
        ids = torch.empty(num_envs, frames, dtype=torch.long)
        steps = torch.empty_like(ids)
        done = torch.empty(num_envs, frames, dtype=torch.bool)
        for t in range(frames):
            ids[:, t], steps[:, t] = traj, step
            done[:, t] = step + 1 >= length
            step = step + 1
            ended = done[:, t].nonzero().squeeze(-1)
            traj = traj.clone()
            traj[ended] = next_id + torch.arange(ended.numel())
            next_id += ended.numel()
            step[ended] = 0
            length[ended] = torch.randint(1, max_len + 1, (ended.numel(),), generator=g)
        records.append((ids.clone(), steps.clone(), b))
        shape = (num_envs, frames)
        sentinel = torch.full((*shape, 2), -1, dtype=torch.long)
        batches.append(
            TensorDict(
                {
                    "achieved_goal": torch.stack([ids, steps], -1),
                    "desired_goal": sentinel,
                    "step_count": steps.unsqueeze(-1),
                    "action": torch.zeros(shape, dtype=torch.long),
                    TRAJ: ids,
                    "next": {
                        "achieved_goal": torch.stack([ids, steps + 1], -1),
                        "desired_goal": sentinel.clone(),
                        "reward": torch.zeros(*shape, 1),
                        "done": done.unsqueeze(-1),
                        "terminated": done.unsqueeze(-1).clone(),
                        "truncated": torch.zeros(*shape, 1, dtype=torch.bool),
                    },
                },
                batch_size=shape,
            )
        )
    piece = torch.full((next_id, max_len), -1, dtype=torch.long)
    for ids, steps, b in records:
        piece[ids, steps] = b
    return batches, piece


def coded_reward(td):
    """Reward = the goal's state index (t' + 1); terminated when the goal is the next state."""
    goal = td["desired_goal"]
    return goal[..., 1:].float(), (td["next", "achieved_goal"] == goal).all(-1, keepdim=True)


def fill(rb, batches):
    for data in batches:
        rb.extend(data.reshape(-1))
    return rb


def decode(sample):
    """(relabelled mask, trajectory and step of each row, source trajectory and step t')."""
    goal = sample["desired_goal"]
    rel = goal[:, 0] != -1
    traj, step = sample[TRAJ], sample["step_count"].squeeze(-1)
    return rel, traj, step, goal[:, 0], goal[:, 1] - 1


# --------------------------------------------------------------------------- BitFlippingEnv


@pytest.mark.parametrize("batch_size", [(), (5,), (2, 3)])
def test_bit_flipping_specs(batch_size):
    check_env_specs(BitFlippingEnv(6, batch_size=batch_size, seed=0))


def test_bit_flipping_dynamics_and_seeding():
    env = BitFlippingEnv(8, batch_size=(32,), seed=3)
    td = env.reset()
    assert (td["observation"] != td["desired_goal"]).any(-1).all(), "an episode started solved"
    roll = env.rollout(20, break_when_any_done=False)
    flips = (roll["next", "observation"] != roll["observation"]).sum(-1)
    assert (flips == 1).all()
    action_bit = roll["next", "observation"].gather(-1, roll["action"].unsqueeze(-1))
    assert (action_bit != roll["observation"].gather(-1, roll["action"].unsqueeze(-1))).all()
    success = (roll["next", "observation"] == roll["desired_goal"]).all(-1, keepdim=True)
    assert (roll["next", "terminated"] == success).all()
    assert (roll["next", "reward"] == success.float() - 1).all()
    assert (roll["achieved_goal"] == roll["observation"]).all()
    # truncated after max_steps = n_bits steps; the step counter restarts with each episode
    assert (roll["next", "truncated"] == ((roll["next", "step_count"] >= 8) & ~success)).all()
    assert (roll["next", "done"] == (roll["next", "terminated"] | roll["next", "truncated"])).all()
    assert roll["next", "done"].any()
    # same seed, same rollout (with the same policy randomness)
    torch.manual_seed(0)
    a = BitFlippingEnv(8, batch_size=(4,), seed=1).rollout(12, break_when_any_done=False)
    torch.manual_seed(0)
    b = BitFlippingEnv(8, batch_size=(4,), seed=1).rollout(12, break_when_any_done=False)
    assert (a == b).all()


def test_bit_flipping_partial_reset_keeps_other_envs():
    env = BitFlippingEnv(10, batch_size=(4,), seed=0)
    td = env.reset()
    td["action"] = torch.tensor([0, 1, 2, 3])
    state = step_mdp(env.step(td))
    reset = torch.tensor([True, False, True, False])
    fresh = env.reset(state.clone().set("_reset", reset.unsqueeze(-1)))
    for key in ["observation", "desired_goal", "step_count"]:
        assert (fresh[key][~reset] == state[key][~reset]).all()
    assert (fresh["step_count"].squeeze(-1) == torch.tensor([0, 1, 0, 1])).all()
    assert (fresh["observation"][reset] != fresh["desired_goal"][reset]).any(-1).all()


# --------------------------------------------------------------------------- transform basics


def test_constructor_validation():
    with pytest.raises(ValueError, match="her_ratio"):
        HindsightRelabel(coded_reward, her_ratio=1.5)
    with pytest.raises(ValueError, match="her_ratio"):
        HindsightRelabel(coded_reward, her_ratio=-0.1)
    with pytest.raises(ValueError, match="strategy"):
        HindsightRelabel(coded_reward, strategy="random")
    with pytest.raises(TypeError, match="reward_fn"):
        HindsightRelabel(None)
    with pytest.raises(ValueError, match="multiple of slice_len"):
        make_her_replay_buffer(100, 100, 16, coded_reward)


def test_missing_keys_and_bad_reward_are_named():
    batch = coded_batches(num_batches=1)[0][0].reshape(-1)
    for key in ["desired_goal", ("next", "achieved_goal"), TRAJ, ("next", "reward")]:
        with pytest.raises(KeyError, match=str(key[-1] if isinstance(key, tuple) else key)):
            HindsightRelabel(coded_reward)(batch.exclude(key))
    with pytest.raises(ValueError, match="reward of shape"):
        HindsightRelabel(lambda td: torch.zeros(3), her_ratio=1.0)(batch.clone())
    with pytest.raises(ValueError, match="per-transition shape"):
        bad = batch.clone()
        bad["desired_goal"] = torch.zeros(batch.shape[0], 3, dtype=torch.long)
        HindsightRelabel(coded_reward)(bad)
    # at sample time, through the buffer
    rb = make_her_replay_buffer(1000, 14, 7, coded_reward)
    rb.extend(batch.exclude("desired_goal", ("next", "desired_goal")))
    with pytest.raises(KeyError, match="desired_goal"):
        rb.sample()


def test_extend_does_not_modify_data_and_sample_relabels():
    batches, _ = coded_batches()
    rb = fill(make_her_replay_buffer(1000, 63, 9, coded_reward, her_ratio=1.0), batches)
    stored = rb.storage[: len(rb)]
    flat = torch.cat([b.reshape(-1) for b in batches])
    assert (stored.exclude("index") == flat).all()
    assert (stored["index"] == torch.arange(len(flat))).all()
    sample = rb.sample()
    assert (sample["desired_goal"] != -1).all()
    # sampling relabels a copy: the storage still holds the original goals
    assert (rb.storage[: len(rb)]["desired_goal"] == -1).all()


def test_training_layout_full_slices_of_rows_with_goals_inside_each_episode():
    """Training's layout: ``slice_key`` row ids (``tag_rows``), strict slices of every row, yet
    relabelled goals from the sampled step's own episode, at or after it."""
    batches, _ = coded_batches(frames=9, max_len=5)
    rb = make_her_replay_buffer(
        1000, 27, 9, coded_reward, her_ratio=1.0, slice_key=ROW_KEY,
        generator=torch.Generator().manual_seed(0), relabel_generator=torch.Generator().manual_seed(1),
    )
    for epoch, data in enumerate(batches):
        rb.extend(tag_rows(data, epoch).reshape(-1))
    for _ in range(5):
        sample = rb.sample()
        assert sample.shape == torch.Size([27])  # strict: every slice is a whole row of 9 steps
        rows = sample[ROW_KEY].reshape(3, 9)
        assert (rows == rows[:, :1]).all()
        rel, traj, step, source, t_goal = decode(sample)
        assert rel.all() and (source == traj).all() and (t_goal >= step).all()


def test_her_ratio_zero_leaves_batches_unchanged():
    batches, _ = coded_batches()
    rb = fill(make_her_replay_buffer(1000, 63, 9, coded_reward, her_ratio=0.0), batches)
    for _ in range(5):
        sample = rb.sample()
        from_storage = rb.storage[sample["index"].squeeze(-1)]
        assert (sample.exclude("index") == from_storage.exclude("index")).all()
    data = batches[0].reshape(-1)
    assert (HindsightRelabel(coded_reward, her_ratio=0.0)(data.clone()) == data).all()


# --------------------------------------------------------------------------- goal provenance


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
@pytest.mark.parametrize("layout", ["runs-by-step", "runs-by-index", "fragmented"])
def test_goals_come_from_the_right_steps(strategy, layout):
    batches, piece = coded_batches(seed=1)
    gen = torch.Generator().manual_seed(7)
    kwargs = {"step_key": "step_count"} if layout == "fragmented" else {}
    relabel_kwargs = {"step_key": None} if layout == "runs-by-index" else {}
    # slice_len >= episode length and >= collector frames: every slice is a whole run
    rb = make_her_replay_buffer(
        1000, 90, 9, coded_reward, her_ratio=0.8, strategy=strategy, generator=gen,
        relabel_kwargs=relabel_kwargs, **kwargs,
    )
    fill(rb, batches)
    num_traj, max_len = piece.shape
    steps = torch.arange(max_len)
    stored = piece >= 0
    # last_of_piece[j, t]: step t of trajectory j is the last one in its collector batch
    last_of_piece = stored & (torch.cat([piece[:, 1:], torch.full((num_traj, 1), -2)], 1) != piece)
    seen_past = seen_future = relabelled = total = 0
    for _ in range(30):
        sample = rb.sample()
        rel, traj, step, src_traj, src = decode(sample)
        relabelled, total = relabelled + int(rel.sum()), total + rel.numel()
        assert (src_traj[rel] == traj[rel]).all(), "goal from another trajectory"
        j, t, tp = traj[rel], step[rel], src[rel]
        in_batch = torch.isin(j * max_len + tp, traj * max_len + step)
        assert in_batch.all(), "goal from a step the sampler did not return"
        # where the goal may come from: with storage indices, the run of storage the row is in
        # (one collector batch); with step numbers, anywhere in the stored trajectory, as
        # slices that continue each other in time are joined
        same = piece[j] == piece[j, t].unsqueeze(-1) if layout == "runs-by-index" else stored[j]
        first = torch.where(same, steps, max_len).min(-1).values
        last = torch.where(same, steps, -1).max(-1).values
        assert (tp >= first).all() and (tp <= last).all()
        if strategy == "future":
            assert (tp >= t).all(), "future goal from the past"
        elif strategy == "final":
            assert (tp == last).all() if layout != "runs-by-step" else last_of_piece[j, tp].all()
        else:
            seen_past += int((tp < t).sum())
            seen_future += int((tp > t).sum())
        # rewards and termination recomputed for the new goal, flags of the others unchanged
        assert (sample["next", "desired_goal"] == sample["desired_goal"]).all()
        assert (sample["next", "reward"].squeeze(-1) == torch.where(rel, src + 1, 0).float()).all()
        term = sample["next", "terminated"].squeeze(-1)
        assert (term[rel] == (tp == t)).all()
        stored_done = rb.storage[sample["index"].squeeze(-1)]["next", "done"].squeeze(-1)
        assert (term[~rel] == stored_done[~rel]).all()
        assert (sample["next", "done"] == sample["next", "terminated"]).all()  # truncated is False
    assert num_traj > 20 and 0.7 < relabelled / total < 0.9
    if strategy == "episode":
        assert seen_past > 0 and seen_future > 0


@pytest.mark.parametrize("contiguity", ["step", "index", "goals"])
def test_non_contiguous_pieces_of_one_trajectory_are_separate_segments(contiguity):
    # one trajectory, steps 4..6 then 1..2 (the sampler drew two slices of it in that order)
    steps = torch.tensor([4, 5, 6, 1, 2])
    n = steps.numel()
    batch = TensorDict(
        {
            "achieved_goal": torch.stack([torch.zeros(n, dtype=torch.long), steps], -1),
            "desired_goal": torch.full((n, 2), -1),
            "step_count": steps.unsqueeze(-1),
            "index": steps + 10,
            TRAJ: torch.zeros(n, dtype=torch.long),
            "next": {
                "achieved_goal": torch.stack([torch.zeros(n, dtype=torch.long), steps + 1], -1),
                "reward": torch.zeros(n, 1),
            },
        },
        [n],
    )
    drop = {"step": ["index"], "index": ["step_count"], "goals": ["index", "step_count"]}[contiguity]
    batch = batch.exclude(*drop)
    transform = HindsightRelabel(
        coded_reward, her_ratio=1.0, strategy="episode", generator=torch.Generator().manual_seed(0)
    )
    for _ in range(50):
        src = transform(batch.clone())["desired_goal"][:, 1] - 1
        assert ((src[:3] >= 4) & (src[:3] <= 6)).all() and ((src[3:] >= 1) & (src[3:] <= 2)).all()
    # contiguous pieces are joined: steps 4..6 then 7..8
    batch = batch.clone()
    joined = torch.tensor([4, 5, 6, 7, 8])
    batch["achieved_goal"][:, 1] = joined
    batch["next", "achieved_goal"][:, 1] = joined + 1
    if "step_count" in batch.keys():
        batch["step_count"] = joined.unsqueeze(-1)
    if "index" in batch.keys():
        batch["index"] = joined + 10
    srcs = torch.stack([transform(batch.clone())["desired_goal"][:, 1] - 1 for _ in range(50)])
    assert srcs.min() == 4 and srcs.max() == 8


def test_two_dimensional_batches_relabel_within_rows():
    batch = coded_batches(num_envs=5, frames=6, num_batches=1, max_len=30)[0][0]  # [5, 6]
    transform = HindsightRelabel(coded_reward, her_ratio=1.0, strategy="final", traj_key=None)
    out = transform(batch.exclude("step_count").clone())
    assert out.shape == batch.shape
    src = out["desired_goal"][..., 1] - 1
    # no traj ids used: rows and done flags delimit the segments; final = the episode's last
    # step within the row
    ids, steps = batch[TRAJ], batch["step_count"].squeeze(-1)
    same = ids.unsqueeze(-1) == ids.unsqueeze(-2)
    expected = torch.where(same, steps.unsqueeze(-2), -1).max(-1).values
    assert (out["desired_goal"][..., 0] == ids).all()
    assert (src == expected).all()
    assert (expected != steps[:, -1:]).any()  # some episodes end inside a row


def test_short_slices_limit_the_future():
    batches, _ = coded_batches(frames=20, max_len=20, seed=2)
    rb = fill(make_her_replay_buffer(2000, 64, 4, coded_reward, her_ratio=1.0), batches)
    for _ in range(10):
        rel, traj, step, src_traj, src = decode(rb.sample())
        assert rel.all() and (src_traj == traj).all()
        assert ((src >= step) & (src - step < 4)).all()


@pytest.mark.parametrize("her_ratio", [0.3, 0.8, 1.0])
def test_relabelled_fraction_is_binomial(her_ratio):
    batches, _ = coded_batches(num_envs=16, frames=9, num_batches=10, seed=3)
    rb = make_her_replay_buffer(
        5000, 450, 9, coded_reward, her_ratio=her_ratio, generator=torch.Generator().manual_seed(1)
    )
    fill(rb, batches)
    rel = torch.cat([decode(rb.sample())[0] for _ in range(20)])
    # transitions relabelled with their own step (t' = t) still change the goal: all are visible
    frac, n = rel.float().mean().item(), rel.numel()
    sigma = (her_ratio * (1 - her_ratio) / n) ** 0.5
    assert abs(frac - her_ratio) <= 5 * sigma + 1e-9, (frac, her_ratio, n)


def test_a_sampler_of_single_transitions_is_named_once():
    """Under a RandomSampler each transition stands alone in its batch: "future" can only be
    its own next goal. The transform says so once, naming the fix; slices raise nothing."""
    batches, _ = coded_batches(num_envs=16, frames=9, num_batches=10, seed=4)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(2000), sampler=RandomSampler(), batch_size=128)
    rb.append_transform(HindsightRelabel(coded_reward, her_ratio=1.0))
    fill(rb, batches)
    with pytest.warns(UserWarning, match=r"own next achieved goal: sample slices .*SliceSampler"):
        rel, _, step, _, src = decode(rb.sample())
    assert (src[rel] == step[rel]).all()  # the degenerate relabelling the warning is about
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rb.sample()  # once per transform
        sliced = fill(make_her_replay_buffer(2000, 128, 8, coded_reward, her_ratio=1.0), batches)
        for _ in range(5):
            sliced.sample()


def test_default_slice_sampler_would_overwrite_termination():
    """Why make_her_replay_buffer uses truncated_key=None: torchrl writes the sampler's
    done / terminated / truncated into the batch after the transform ran."""
    batches, _ = coded_batches()
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(1000),
        sampler=SliceSampler(slice_len=9, traj_key=TRAJ, strict_length=False),
        batch_size=90,
    )
    rb.append_transform(HindsightRelabel(coded_reward, her_ratio=1.0))
    sample = fill(rb, batches).sample()
    rel, _, step, _, src = decode(sample)
    stored = rb.storage[sample["index"].squeeze(-1)]
    assert (sample["next", "terminated"] == stored["next", "terminated"]).all()
    assert ((src == step) != stored["next", "terminated"].squeeze(-1)).any()


def test_dumps_loads_roundtrip(tmp_path):
    batches, _ = coded_batches()

    def build(seed):
        return make_her_replay_buffer(
            1000, 63, 9, coded_reward, generator=torch.Generator().manual_seed(seed),
            step_key="step_count",
        )

    rb, twin = fill(build(0), batches), fill(build(0), batches)
    assert (rb.sample() == twin.sample()).all()  # seeded: reproducible
    rb.dumps(tmp_path / "rb")
    restored = build(123)
    restored.loads(tmp_path / "rb")
    assert len(restored) == len(rb)
    assert (restored.storage[: len(rb)] == rb.storage[: len(rb)]).all()
    for _ in range(3):
        a, b = rb.sample(), restored.sample()
        assert a.shape == b.shape and (a == b).all()
    rel, traj, step, src_traj, src = decode(b)
    assert rel.any() and (src_traj[rel] == traj[rel]).all() and (src[rel] >= step[rel]).all()


# --------------------------------------------------------------------------- vs torchrl's HER


def _fixed_length_storage(num_traj=400, length=8):
    n = num_traj * length
    j = torch.arange(n) // length
    t = torch.arange(n) % length
    done = (t == length - 1).unsqueeze(-1)
    return TensorDict(
        {
            "achieved_goal": torch.stack([j, t], -1),
            "desired_goal": torch.full((n, 2), -1),
            "step_count": t.unsqueeze(-1),
            TRAJ: j,
            "next": {
                "achieved_goal": torch.stack([j, t + 1], -1),
                "desired_goal": torch.full((n, 2), -1),
                "reward": torch.zeros(n, 1),
                "done": done,
                "terminated": done.clone(),
            },
        },
        [n],
    )


def _offset_counts(rb, length, batches=40):
    """Histogram over (t, k - t) of relabelled rows, k = state index of the goal."""
    counts = torch.zeros(length, length + 2, dtype=torch.long)
    relabelled = total = 0
    for _ in range(batches):
        s = rb.sample()
        goal = s["desired_goal"]
        rel = goal[:, 0] != -1
        t = s["step_count"].squeeze(-1)[rel]
        d = goal[rel, 1] - t  # in 0..length; 1 = the transition's own next state
        counts.index_put_((t, d), torch.ones_like(t), accumulate=True)
        relabelled += int(rel.sum())
        total += rel.numel()
    return counts, relabelled / total, total


def _torchrl_her(data, strategy, achieved_goal_key):
    rb = HERReplayBuffer(
        reward_fn=lambda td: coded_reward(td)[0],
        her_ratio=0.8,
        strategy=strategy,
        achieved_goal_key=achieved_goal_key,
        storage=LazyTensorStorage(len(data)),
        sampler=RandomSampler(),
        batch_size=512,
    )
    rb.extend(data)
    return rb


def _same_distribution(a, b):
    cells = (a + b).flatten() > 0
    table = torch.stack([a.flatten()[cells], b.flatten()[cells]]).numpy()
    return chi2_contingency(table).pvalue


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_goal_distribution_matches_torchrl_her(strategy):
    length = 8
    data = _fixed_length_storage(length=length)
    torch.manual_seed(0)  # HERReplayBuffer draws from the global RNG
    ours = make_her_replay_buffer(
        len(data), 512, length, coded_reward, strategy=strategy,
        generator=torch.Generator().manual_seed(0),
    )
    ours.extend(data)
    ref = _torchrl_her(data, strategy, ("next", "achieved_goal"))
    ours_counts, ours_frac, n = _offset_counts(ours, length)
    ref_counts, ref_frac, _ = _offset_counts(ref, length)
    assert _same_distribution(ours_counts, ref_counts) > 1e-3
    assert abs(ours_frac - 0.8) < 5 * (0.16 / n) ** 0.5 and abs(ref_frac - 0.8) < 0.01
    if strategy == "future":
        # the test can fail: torchrl's default (current achieved_goal) is one state earlier,
        # and "episode" draws from the past too
        shifted = _offset_counts(_torchrl_her(data, strategy, "achieved_goal"), length)[0]
        assert _same_distribution(ours_counts, shifted) < 1e-6
        episode = _offset_counts(_torchrl_her(data, "episode", ("next", "achieved_goal")), length)[0]
        assert _same_distribution(ours_counts, episode) < 1e-6


# --------------------------------------------------------------------------- environments


def test_recomputed_rewards_match_bit_flipping_env():
    env = BitFlippingEnv(6, batch_size=(16,), seed=0)
    rb = make_her_replay_buffer(
        5000, 120, 6, BitFlippingEnv.reward_fn, generator=torch.Generator().manual_seed(0)
    )
    for data in Collector(env, None, frames_per_batch=16 * 5, total_frames=16 * 5 * 6):
        rb.extend(data.reshape(-1))
    for _ in range(5):
        sample = rb.sample()
        stored = rb.storage[sample["index"].squeeze(-1)]
        rel = (sample["desired_goal"] != stored["desired_goal"]).any(-1)
        assert rel.float().mean() > 0.5
        # the environment itself, stepped from the stored state towards the new goal
        check = BitFlippingEnv(6, batch_size=(int(rel.sum()),), seed=0)
        state = sample[rel].select("observation", "desired_goal", "step_count", "action")
        out = check.step(state)
        assert (out["next", "reward"] == sample["next", "reward"][rel]).all()
        assert (out["next", "terminated"] == sample["next", "terminated"][rel]).all()
        done = sample["next", "terminated"] | sample["next", "truncated"]
        assert (sample["next", "done"][rel] == done[rel]).all()
        assert (sample[~rel] == stored[~rel].update({"index": sample[~rel]["index"]})).all()
        # relabelling creates successes the stored data rarely has
        assert sample["next", "terminated"][rel].float().mean() > 0.1


def test_recomputed_rewards_match_msrs_env():
    from torchrl.envs import ActionMask, TransformedEnv

    from msrs_torchrl import envs as msrs
    from msrs_torchrl import lattice

    env = msrs.MSRSEnv(num_modules=4, batch_size=(8,), max_steps=16, seed=0)
    roll = TransformedEnv(env, ActionMask()).rollout(24, break_when_any_done=False)
    # trajectory ids from the done flags, unique across environments (as a collector's)
    ends = roll["next", "done"].squeeze(-1).long()
    starts = torch.cat([torch.zeros_like(ends[:, :1]), ends[:, :-1]], 1).cumsum(1)
    roll[TRAJ] = starts + 100 * torch.arange(8).unsqueeze(-1)
    rb = make_her_replay_buffer(
        1000, 64, 16, env.compute_reward, generator=torch.Generator().manual_seed(0)
    )
    rb.extend(roll.reshape(-1))
    for _ in range(3):
        sample = rb.sample()
        stored = rb.storage[sample["index"].squeeze(-1)]
        rel = (sample["desired_goal"] != stored["desired_goal"]).flatten(1).any(-1)
        # the environment refuses to start on its goal: leave out the transitions that do
        rel &= ~lattice.matches_goal(sample["positions"], sample["desired_goal"])
        k = int(rel.sum())
        assert k > 0
        check = msrs.MSRSEnv(num_modules=4, batch_size=(k,), max_steps=16, seed=1)
        td = check.reset(
            TensorDict(
                positions=sample["positions"][rel], desired_goal=sample["desired_goal"][rel],
                batch_size=[k],
            )
        )
        td["action"] = sample["action"][rel]
        out = check.step(td)
        assert torch.allclose(out["next", "reward"], sample["next", "reward"][rel], atol=1e-6)
        assert (out["next", "terminated"] == sample["next", "terminated"][rel]).all()


# --------------------------------------------------------------------------- a learner


class _EpsilonGreedy(nn.Module):
    def __init__(self, qnet, n_bits, epsilon, generator=None):
        super().__init__()
        self.qnet, self.n_bits, self.epsilon, self.generator = qnet, n_bits, epsilon, generator

    def forward(self, td):
        with torch.no_grad():
            action = self.qnet(torch.cat([td["observation"], td["desired_goal"]], -1)).argmax(-1)
        if self.epsilon > 0:
            explore = torch.rand(action.shape, generator=self.generator) < self.epsilon
            random = torch.randint(0, self.n_bits, action.shape, generator=self.generator)
            action = torch.where(explore, random, action)
        return td.set("action", action)


def _mlp(n_bits, hidden=256):
    return nn.Sequential(
        nn.Linear(2 * n_bits, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, n_bits),
    )


def _success_rate(qnet, n_bits, seed, envs=512):
    env = BitFlippingEnv(n_bits, batch_size=(envs,), seed=seed)
    with torch.no_grad():
        roll = env.rollout(n_bits, _EpsilonGreedy(qnet, n_bits, 0.0), break_when_any_done=False)
    # within n_bits steps the first episode either succeeds or is truncated
    return roll["next", "terminated"].any(1).float().mean().item()


def _train_double_dqn(her_ratio, n_bits=10, num_envs=64, iterations=15, updates=40, seed=0):
    gamma, tau = 0.98, 0.05
    torch.manual_seed(seed)
    qnet, target = _mlp(n_bits), _mlp(n_bits)
    target.load_state_dict(qnet.state_dict())
    optim = torch.optim.Adam(qnet.parameters(), lr=1e-3)
    policy = _EpsilonGreedy(qnet, n_bits, 0.2, torch.Generator().manual_seed(seed))
    rb = make_her_replay_buffer(
        100_000, 32 * n_bits, n_bits, BitFlippingEnv.reward_fn, her_ratio=her_ratio,
        generator=torch.Generator().manual_seed(seed + 1),
    )
    frames = num_envs * n_bits
    collector = Collector(
        BitFlippingEnv(n_bits, batch_size=(num_envs,), seed=seed), policy,
        frames_per_batch=frames, total_frames=frames * iterations,
        auto_register_policy_transforms=False,
    )
    for data in collector:
        rb.extend(data.reshape(-1))
        for _ in range(updates):
            s = rb.sample()
            obs = torch.cat([s["observation"], s["desired_goal"]], -1)
            nxt = torch.cat([s["next", "observation"], s["next", "desired_goal"]], -1)
            with torch.no_grad():
                best = qnet(nxt).argmax(-1, keepdim=True)
                bootstrap = target(nxt).gather(-1, best) * (~s["next", "terminated"]).float()
                y = (s["next", "reward"] + gamma * bootstrap).clamp(-1 / (1 - gamma), 0)
            q = qnet(obs).gather(-1, s["action"].unsqueeze(-1))
            loss = nn.functional.smooth_l1_loss(q, y)
            optim.zero_grad()
            loss.backward()
            optim.step()
            with torch.no_grad():
                for p, p_target in zip(qnet.parameters(), target.parameters(), strict=True):
                    p_target.lerp_(p, tau)
    collector.shutdown()
    return _success_rate(qnet, n_bits, seed=1000 + seed)


@contextlib.contextmanager
def _one_thread():
    # small networks on a shared 2-core machine: more threads only add contention
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def test_dqn_with_her_solves_10_bit_flipping():
    with _one_thread():
        with_her = _train_double_dqn(0.8)
        without = _train_double_dqn(0.0)
    assert with_her >= 0.9, with_her
    assert without < with_her - 0.3, (without, with_her)
