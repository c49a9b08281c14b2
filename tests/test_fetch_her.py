"""examples/fetch_her.py on FetchReach-v4: a few hundred env steps through the example's own
code path (TorchRL GymEnv, Collector, SACLoss, the replay buffers), relabelled transitions
checked against the env's own ``compute_reward``, and a checkpoint resumed.

Needs the ``robotics`` extra (``pip install -e ".[robotics]"``); skipped without it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("gymnasium_robotics")
pytest.importorskip("mujoco")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import fetch_her  # noqa: E402


def small(buffer: str, **kw) -> fetch_her.Config:
    return fetch_her.Config(
        steps=300, buffer=buffer, learning_starts=200, eval_every=100, eval_episodes=1,
        hidden=[16, 16], batch_size=64, slices=8, capacity=10_000, **kw,
    )


@pytest.mark.parametrize("buffer", fetch_her.BUFFERS)
def test_fetch_reach_relabelled_rewards_match_compute_reward(buffer):
    run = fetch_her.Run(small(buffer))
    history = run.train(log=False)
    assert run.steps == 300 and run.episodes == 6
    assert run.updates == 50  # utd 0.5 over the 100 steps after learning_starts
    assert [row["steps"] for row in history] == [0, 100, 200, 300]
    goal_env = run.env.base_env._env.unwrapped
    stored = run.rb.storage[: len(run.rb)]
    stored_goals = {tuple(g) for g in stored["desired_goal"].tolist()}
    for _ in range(3):
        batch = run.rb.sample()
        assert batch.shape == torch.Size([64])
        expected = goal_env.compute_reward(batch["next", "achieved_goal"].numpy(), batch["desired_goal"].numpy(), {})
        assert np.array_equal(batch["next", "reward"].squeeze(-1).numpy(), expected.astype(np.float32))
        assert torch.equal(batch["desired_goal"], batch["next", "desired_goal"])
        relabelled = [tuple(g) not in stored_goals for g in batch["desired_goal"].tolist()]
        assert 0.6 < np.mean(relabelled) <= 1.0  # her_ratio 0.8
        # Fetch never terminates: done is the time limit alone, relabelled or not
        assert not batch["next", "terminated"].any()
        assert torch.equal(batch["next", "done"], batch["next", "truncated"])


@pytest.mark.parametrize("buffer", ["ours", "ours-paired"])
def test_relabelled_goals_are_future_goals_of_the_same_episode(buffer):
    run = fetch_her.Run(small(buffer))
    run.train(log=False)
    stored = run.rb.storage[: len(run.rb)]
    where = {}
    for i, (traj, goal) in enumerate(zip(stored["collector", "traj_ids"].tolist(), stored["next", "achieved_goal"].tolist())):
        where.setdefault(tuple(goal), []).append((traj, i % fetch_her.EPISODE_STEPS))
    stored_goals = {tuple(g) for g in stored["desired_goal"].tolist()}
    batch = run.rb.sample()
    # the step of each sampled transition, from its observation (unique per stored step)
    step_of = {tuple(o): i % fetch_her.EPISODE_STEPS for i, o in enumerate(stored["observation"].tolist())}
    for goal, traj, obs in zip(batch["desired_goal"].tolist(), batch["collector", "traj_ids"].tolist(), batch["observation"].tolist()):
        if tuple(goal) in stored_goals:
            continue
        assert any(t == traj and s >= step_of[tuple(obs)] for t, s in where[tuple(goal)])


def test_checkpoint_resumes_where_it_stopped(tmp_path):
    cfg = small("ours", checkpoint_every=100)
    cfg.steps = 200
    first = fetch_her.Run(cfg, tmp_path)
    first.train(log=False)
    assert (tmp_path / "state.pt").exists() and (tmp_path / "history.json").exists()
    cfg2 = small("ours", checkpoint_every=100)
    resumed = fetch_her.Run(cfg2, tmp_path)
    assert resumed.steps == 200 and len(resumed.rb) == 200 and resumed.episodes == 4
    resumed.train(log=False)
    assert resumed.steps == 300 and resumed.updates == 50
    assert [row["steps"] for row in resumed.history] == [0, 100, 200, 300]
    ids = resumed.rb.storage[: len(resumed.rb)]["collector", "traj_ids"].unique()
    assert ids.tolist() == list(range(6))  # one id per episode across the resume


def test_random_eps_replaces_collected_actions_but_not_evaluated_ones():
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    run = fetch_her.Run(small("ours", random_eps=1.0))
    policy = run.collection_policy()
    td = run.env.reset()
    low, high = run.env.action_spec.space.low, run.env.action_spec.space.high
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        mode = run.actor(td.clone())["action"]
        assert torch.equal(policy(td.clone())["action"], mode)  # evaluation: the actor alone
    with set_exploration_type(ExplorationType.RANDOM):
        drawn = torch.stack([policy(td.clone())["action"] for _ in range(200)])
    assert ((drawn >= low) & (drawn <= high)).all()
    # uniform on [-1, 1]: the mean of 200 draws is within 0.3 of 0 (sd 0.04) in every dimension
    assert drawn.mean(0).abs().max() < 0.3 and drawn.std(0).min() > 0.45
    assert fetch_her.Run(small("ours")).collection_policy() is not None


def test_sigterm_stops_after_the_episode_with_a_checkpoint(tmp_path, monkeypatch):
    import os
    import signal

    cfg = small("ours", checkpoint_every=100)
    run = fetch_her.Run(cfg, tmp_path)
    add = run.add_episode

    def add_then_signal(data):
        add(data)
        if run.episodes == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(run, "add_episode", add_then_signal)
    before = signal.getsignal(signal.SIGTERM)
    run.train(log=False)
    assert run.stop_signal == signal.SIGTERM and run.steps == 150
    assert signal.getsignal(signal.SIGTERM) is before  # the previous handler is back
    resumed = fetch_her.Run(small("ours", checkpoint_every=100), tmp_path)
    assert resumed.steps == 150 and len(resumed.rb) == 150 and resumed.episodes == 3
    resumed.train(log=False)
    assert resumed.steps == 300 and resumed.stop_signal is None
    assert [row["steps"] for row in resumed.history] == [0, 100, 200, 300]


def test_fetch_compare_contacts_reads_a_checkpointed_run(tmp_path, capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import fetch_compare

    assert fetch_compare.run_name("ours", 0.3) == "ours-eps0.3" and fetch_compare.run_name("ours") == "ours"
    assert fetch_compare.label("ours-eps0.3") == "HindsightRelabel (ours), 30% random actions"
    cfg = small("ours", checkpoint_every=100)
    cfg.steps = 200
    fetch_her.Run(cfg, tmp_path).train(log=False)
    fetch_compare.main(["contacts", str(tmp_path), "--parts", "2"])
    rows = capsys.readouterr().out.strip().splitlines()
    assert rows[0] == f"{tmp_path.name}: 4 episodes (200 steps)" and len(rows) == 5
    # FetchReach's achieved goal is the gripper: random actions move it in every episode
    assert rows[3].startswith("| 0-2 | 1.000 |") and rows[4].startswith("| 2-4 | 1.000 |")
    with pytest.raises(SystemExit, match="no checkpointed buffer"):
        fetch_compare.main(["contacts", str(tmp_path / "missing")])


def test_fetch_compare_names_runs_by_their_settings(tmp_path, monkeypatch):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import fetch_compare

    assert fetch_compare.run_name("ours-paired", 0.3, "w2") == "ours-paired-eps0.3+w2"
    assert fetch_compare.run_name("ours", 0.0, "w2") == "ours+w2"
    assert fetch_compare.label("ours-paired-eps0.3+w2") == (
        "HindsightSampler + HindsightRelabel(paired) (ours), 30% random actions (w2)")
    monkeypatch.setattr(fetch_compare, "DATA", tmp_path)
    for name in ("ours", "ours-eps0.3", "ours-paired-eps0.3+w2", "ours+w2"):
        (tmp_path / f"FetchPush-v4_{name}_s0.json").write_text(f'{{"variant": "{name}"}}')
    runs = fetch_compare.load("FetchPush-v4")
    assert sorted(runs) == ["ours", "ours+w2", "ours-eps0.3", "ours-paired-eps0.3+w2"]
    assert all(len(records) == 1 and records[0]["variant"] == name for name, records in runs.items())
    with pytest.raises(SystemExit, match="--tag 'a_b'"):
        fetch_compare.main(["run", "--env", "FetchReach-v4", "--variants", "ours", "--tag", "a_b", "--seeds", "0"])


def test_td3_trains_a_deterministic_actor_that_explores_only_when_collecting(tmp_path):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    cfg = small("ours-paired", algo="td3", noise=0.2, action_l2=1.0, checkpoint_every=100)
    run = fetch_her.Run(cfg, tmp_path)
    td = run.env.reset()
    policy = run.collection_policy()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        mode = run.actor(td.clone())["action"]
        assert torch.equal(policy(td.clone())["action"], mode)  # evaluation: the actor alone
    with set_exploration_type(ExplorationType.RANDOM):
        noisy = torch.stack([policy(td.clone())["action"] for _ in range(200)])
    assert ((noisy >= -1) & (noisy <= 1)).all()
    # noise of std 0.2 around the actor's action (clipped at the bounds): sd 0.1 to 0.25
    spread = noisy.std(0)
    assert (spread > 0.1).all() and (spread < 0.25).all()
    before = [p.detach().clone() for p in run.actor.parameters()]
    run.train(log=False)
    losses = run.update()
    assert {"loss_actor", "loss_qvalue", "loss_action_l2"} <= set(losses)
    assert run.updates > 0 and any(not torch.equal(a, b) for a, b in zip(before, run.actor.parameters()))
    resumed = fetch_her.Run(cfg, tmp_path)  # the checkpoint of the same algorithm resumes
    assert resumed.steps == 300 and resumed.history == run.history
    with pytest.raises(ValueError, match="a checkpoint of --algo td3, not sac"):
        fetch_her.Run(small("ours-paired", checkpoint_every=100), tmp_path)
    with pytest.raises(SystemExit):
        fetch_her.parse_args(["--action-l2", "1.0"])  # sac has no action penalty
