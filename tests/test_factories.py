"""Unit tests of the training factories, in-process: networks, optimiser groups, loss, buffer,
collector, and the update step."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import Counters
from msrs_torchrl.config import CONF_DIR, compose_config
from msrs_torchrl.envs import DEFAULT_MAX_STEPS, default_max_steps
from msrs_torchrl.networks import actor_network
from msrs_torchrl.training import (
    SACUpdate,
    make_buffer,
    make_collector,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    tag_rows,
)

torch.set_num_threads(1)

OVERRIDES = ["modules=3", "collector.episodes_per_epoch=8", "network.hidden_sizes=[32,32]", "buffer.batch_size=32", "buffer.slice_len=8"]


@pytest.fixture(scope="module")
def parts():
    cfg = compose_config("config", OVERRIDES)
    env = make_env(cfg, 8, seed=0)
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    loss, updater = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    return cfg, env, policy, loss_actor, qvalue, loss, updater


@pytest.fixture(scope="module")
def filled_buffer(parts):
    cfg, env, policy, *_ = parts
    buffer = make_buffer(cfg, env.base_env.reward_function(), total_frames=2 * 8 * 10, seed=0)
    collector = make_collector(cfg, env, policy, epochs=2)
    for epoch, data in enumerate(collector):
        assert data.shape == torch.Size([8, cfg.env.max_steps])
        buffer.extend(tag_rows(data, epoch).reshape(-1))
    collector.shutdown()
    return buffer


def test_network_output_shapes(parts):
    cfg, env, policy, loss_actor, qvalue, *_ = parts
    td = env.reset()
    n, actions = cfg.env.num_modules, lattice.num_actions(cfg.env.num_modules)
    out = policy(td.clone())
    assert out["logits"].shape == (8, actions) and out["action"].shape == (8,)
    assert out["action_mask"].gather(-1, out["action"][:, None]).all()  # masked: valid actions only
    assert qvalue(td.clone())["action_value"].shape == (8, actions)
    first = actor_network(policy).net[0]
    assert first.in_features == 6 * n and [m.out_features for m in actor_network(policy).net if hasattr(m, "out_features")] == [32, 32, actions]
    assert loss_actor is policy  # masked in the loss: the loss trains the collecting policy itself


def test_unmasked_loss_actor_shares_the_network():
    cfg = compose_config("config", [*OVERRIDES, "mask.in_loss=false"])
    env = make_env(cfg, 2, seed=0)
    policy, loss_actor, _ = make_models(cfg, env.action_spec)
    assert loss_actor is not policy and actor_network(loss_actor) is actor_network(policy)
    assert "action_mask" not in loss_actor.in_keys


def test_optimiser_parameter_groups_are_disjoint_and_complete(parts):
    cfg, *_, loss, _ = parts
    optimizers = make_optimizers(cfg, loss)
    assert set(optimizers) == {"actor", "critic", "alpha"}
    groups = {name: {id(p) for g in opt.param_groups for p in g["params"]} for name, opt in optimizers.items()}
    actor = {id(p) for p in loss.actor_network_params.flatten_keys().values()}
    critic = {id(p) for p in loss.qvalue_network_params.flatten_keys().values()}
    assert groups["actor"] == actor and groups["critic"] == critic and groups["alpha"] == {id(loss.log_alpha)}
    assert not (actor & critic)
    trainable = {id(p) for p in loss.parameters() if p.requires_grad}
    assert groups["actor"] | groups["critic"] | groups["alpha"] == trainable
    assert optimizers["actor"].param_groups[0]["lr"] == cfg.optim.actor_lr
    assert optimizers["alpha"].param_groups[0]["lr"] == cfg.optim.alpha_lr


def test_buffer_batch_shape_and_loss_keys(parts, filled_buffer):
    cfg, *_, loss, _ = parts
    batch = filled_buffer.sample()
    assert batch.shape == torch.Size([cfg.buffer.batch_size])
    rows = batch["row_id"].reshape(-1, cfg.buffer.slice_len)
    assert (rows == rows[:, :1]).all()  # whole slices of one row each
    out = loss(batch)
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
        assert key in out.keys() and torch.isfinite(out[key]).all(), key


def test_update_steps_the_actor_every_second_step_and_targets_every_third_actor_update(parts, filled_buffer):
    cfg, env, policy, loss_actor, qvalue, *_ = parts
    loss, updater = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    counters = Counters()
    update = SACUpdate(loss, make_optimizers(cfg, loss), updater, counters, actor_update_every=2, target_update_every=3)
    target = loss.target_qvalue_network_params.flatten_keys()
    before = {k: v.clone() for k, v in target.items()}
    for step in range(6):
        update(filled_buffer.sample(), step)
    assert (counters.gradient_steps, counters.actor_updates) == (6, 3)
    after = loss.target_qvalue_network_params.flatten_keys()
    assert any(not torch.equal(before[k], after[k]) for k in before)  # one soft update at actor update 3


def test_default_horizons_match_the_presets():
    for preset in sorted((CONF_DIR / "modules").glob("*.yaml")):
        cfg = compose_config("config", [f"modules={preset.stem}"])
        assert DEFAULT_MAX_STEPS[cfg.env.num_modules] == cfg.env.max_steps == default_max_steps(cfg.env.num_modules)
    assert OmegaConf.load(CONF_DIR / "config.yaml").env.max_steps == DEFAULT_MAX_STEPS[4]
    assert default_max_steps(5) == DEFAULT_MAX_STEPS[6] and default_max_steps(7) == DEFAULT_MAX_STEPS[8]
    assert default_max_steps(9) == 40 and default_max_steps(10) == 45 and default_max_steps(12) == 54


def test_build_training_is_what_train_runs_on_and_warmup_keeps_the_actor():
    """``build_training`` gives the run's parts from its config (the same initial weights for
    the same seed), and ``loss.actor_warmup_steps`` steps the critics only."""
    from msrs_torchrl.training import build_training, make_collector, tag_rows

    cfg = compose_config("config", ["modules=3", "collector.episodes_per_epoch=8", "buffer.batch_size=32",
                                    "buffer.slice_len=8", "loss.actor_warmup_steps=4", "epochs=2"])
    first, second = build_training(cfg), build_training(cfg)
    for a, b in zip(first.loss.parameters(), second.loss.parameters(), strict=True):
        assert torch.equal(a, b)
    collector = make_collector(cfg, first.env, first.policy, epochs=1)
    for data in collector:
        first.buffer.extend(tag_rows(data, 0).reshape(-1))
    collector.shutdown()
    actor = {k: v.clone() for k, v in first.loss.actor_network_params.flatten_keys().items()}
    for step in range(4):
        first.update(first.buffer.sample(), step)
    assert first.counters.gradient_steps == 4 and first.counters.actor_updates == 0
    assert all(torch.equal(actor[k], v) for k, v in first.loss.actor_network_params.flatten_keys().items())
    first.update(first.buffer.sample(), 0)  # the first step after the warm-up is an actor step
    assert first.counters.actor_updates == 1
    assert any(not torch.equal(actor[k], v) for k, v in first.loss.actor_network_params.flatten_keys().items())
