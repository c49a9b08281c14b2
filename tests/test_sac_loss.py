"""The lean update equals TorchRL's ``DiscreteSACLoss`` with TorchRL's ``MaskedCategorical``
(the previous path) on a fixed batch, and stays finite on masked logits of -1e9."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch.distributions import Categorical
from torchrl.modules import MaskedCategorical as TorchRLMaskedCategorical
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import DiscreteSACLoss

from msrs_torchrl.config import compose_config
from msrs_torchrl.networks import LOG_PROB_FLOOR, NEG_INF, MaskedCategorical, actor_network
from msrs_torchrl.training import (
    make_buffer,
    make_collector,
    make_env,
    make_loss,
    make_models,
    tag_rows,
)
from msrs_torchrl.training.sac_loss import _split_head

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def setup():
    cfg = compose_config("config", ["modules=3", "collector.episodes_per_epoch=16", "network.hidden_sizes=[32,32]",
                                    "buffer.batch_size=64", "buffer.slice_len=8"])
    torch.manual_seed(0)
    env = make_env(cfg, 16, seed=0)
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    lean, _ = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    buffer = make_buffer(cfg, env.base_env.reward_function(), 2 * 16 * 10, seed=0)
    collector = make_collector(cfg, env, policy, epochs=2)
    for epoch, data in enumerate(collector):
        buffer.extend(tag_rows(data, epoch).reshape(-1))
    collector.shutdown()
    # The previous path: TorchRL's masked distribution and loss over the same network.
    logits = TensorDictModule(actor_network(policy), in_keys=["positions", "desired_goal"], out_keys=["logits"])
    reference_actor = ProbabilisticActor(
        logits, in_keys={"logits": "logits", "mask": "action_mask"}, distribution_class=TorchRLMaskedCategorical,
        distribution_kwargs={"neg_inf": NEG_INF}, spec=env.action_spec,
    )
    reference = DiscreteSACLoss(
        actor_network=reference_actor, qvalue_network=qvalue, action_space="categorical",
        num_actions=env.base_env.num_actions, num_qvalue_nets=2, loss_function="l2",
        alpha_init=math.exp(cfg.loss.init_log_alpha), target_entropy_weight=cfg.loss.target_entropy_weight,
        delay_qvalue=True,
    )
    reference.make_value_estimator(gamma=cfg.loss.gamma)
    reference.load_state_dict(lean.state_dict())  # same critics (both copies), targets and alpha
    batch = buffer.sample()
    batch["next", "done"][::5] = True  # truncated transitions too: done without terminated bootstraps
    return lean, reference, batch


def gradients(loss, total):
    for p in loss.parameters():
        p.grad = None
    total.backward()
    return [p.grad.clone() if p.grad is not None else torch.zeros_like(p) for p in loss.parameters()]


def test_actor_step_equals_the_reference_losses_and_gradients(setup):
    lean, reference, batch = setup
    ours, theirs = lean(batch.clone(), actor_step=True), reference(batch.clone())
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"):
        torch.testing.assert_close(ours[key], theirs[key], rtol=1e-5, atol=1e-6, msg=key)
    ours_grad = gradients(lean, ours["loss_qvalue"] + ours["loss_actor"] + ours["loss_alpha"])
    theirs_grad = gradients(reference, theirs["loss_qvalue"] + theirs["loss_actor"] + theirs["loss_alpha"])
    assert len(ours_grad) == len(theirs_grad)
    for a, b in zip(ours_grad, theirs_grad):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_critic_step_computes_only_the_critic_loss(setup):
    lean, reference, batch = setup
    ours = lean(batch.clone(), actor_step=False)
    assert set(ours.keys()) == {"loss_qvalue"}
    theirs = reference(batch.clone())
    torch.testing.assert_close(ours["loss_qvalue"], theirs["loss_qvalue"], rtol=1e-5, atol=1e-6)
    for a, b in zip(gradients(lean, ours["loss_qvalue"]), gradients(reference, theirs["loss_qvalue"])):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_finite_losses_and_gradients_on_heavily_masked_batches(setup):
    lean, _, batch = setup
    batch = batch.clone()
    for key in ("action_mask", ("next", "action_mask")):
        mask = torch.zeros_like(batch[key])
        mask[..., -1] = True  # only the no-op is valid
        batch[key] = mask
    batch["action"] = torch.full_like(batch["action"], mask.shape[-1] - 1)
    out = lean(batch, actor_step=True)
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy"):
        assert torch.isfinite(out[key]).all(), key
    for grad in gradients(lean, out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]):
        assert torch.isfinite(grad).all()


def test_masked_categorical_probabilities_floors_and_modes():
    logits = torch.tensor([[3.0, -200.0, 1.0, 0.5], [0.0, 0.0, 0.0, 0.0]], requires_grad=True)
    mask = torch.tensor([[True, True, False, True], [False, False, False, True]])
    dist = MaskedCategorical(logits, mask, neg_inf=NEG_INF)
    assert (dist.probs[~mask] == 0).all()
    torch.testing.assert_close(dist.probs.sum(-1), torch.ones(2))
    assert (dist.logits >= LOG_PROB_FLOOR).all() and torch.isfinite(dist.logits).all()
    assert dist.mode.tolist() == [0, 3] and dist.deterministic_sample.tolist() == [0, 3]
    reference = TorchRLMaskedCategorical(logits=logits, mask=mask, neg_inf=NEG_INF)
    torch.testing.assert_close(dist.probs, reference.probs)
    samples = dist.sample((2000,))
    assert mask.gather(-1, samples.T).all()  # never a masked action
    valid = torch.tensor([0, 3])
    torch.testing.assert_close(dist.log_prob(valid), reference.log_prob(valid))
    (dist.probs * dist.logits).sum().backward()
    assert torch.isfinite(logits.grad).all()


def test_direct_path_is_taken_and_equals_torchrls_path(setup):
    """The networks called on plain tensors (the training path, the critics' output layer on
    the taken action's row only) give TorchRL's helpers' losses and gradients (every action
    value), on a batch holding both terminated and truncated transitions."""
    lean, _, batch = setup
    assert lean._direct_networks() is not None  # a make_actor actor: the direct path
    assert _split_head(lean.qvalue_network.module) is not None  # the MLP critics: the taken action's row
    terminated, done = batch["next", "terminated"], batch["next", "done"]
    assert terminated.any() and (done & ~terminated).any()
    ours = lean(batch.clone(), actor_step=True)
    theirs = lean._torchrl_forward(batch.clone(), actor_step=True)
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy"):
        torch.testing.assert_close(ours[key], theirs[key], rtol=1e-5, atol=1e-6, msg=key)
    total = lambda out: out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]  # noqa: E731
    for a, b in zip(gradients(lean, total(ours)), gradients(lean, total(theirs))):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_unmasked_actor_in_the_loss_equals_the_reference():
    """``mask.in_loss=false`` (the published code's loss): a plain ``Categorical`` actor."""
    cfg = compose_config("config", ["modules=3", "collector.episodes_per_epoch=8", "network.hidden_sizes=[16]",
                                    "buffer.batch_size=32", "buffer.slice_len=8", "mask.in_loss=false"])
    torch.manual_seed(1)
    env = make_env(cfg, 8, seed=1)
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    lean, _ = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    assert lean._direct_networks() is not None and lean._direct_networks()[1].distribution_class is Categorical  # no mask
    buffer = make_buffer(cfg, env.base_env.reward_function(), 8 * 10, seed=1)
    collector = make_collector(cfg, env, policy, epochs=1)
    for epoch, data in enumerate(collector):
        buffer.extend(tag_rows(data, epoch).reshape(-1))
    collector.shutdown()
    reference = DiscreteSACLoss(
        actor_network=loss_actor, qvalue_network=qvalue, action_space="categorical",
        num_actions=env.base_env.num_actions, num_qvalue_nets=2, loss_function="l2",
        alpha_init=math.exp(cfg.loss.init_log_alpha), target_entropy_weight=cfg.loss.target_entropy_weight,
        delay_qvalue=True,
    )
    reference.make_value_estimator(gamma=cfg.loss.gamma)
    reference.load_state_dict(lean.state_dict())
    batch = buffer.sample()
    ours, theirs = lean(batch.clone(), actor_step=True), reference(batch.clone())
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "entropy"):
        torch.testing.assert_close(ours[key], theirs[key], rtol=1e-5, atol=1e-6, msg=key)


def test_inverse_cdf_sampler_draws_the_masked_distribution():
    """Collection's sampler: never a masked action, the categorical's frequencies (chi-square),
    sample shapes as torch's, and the mode where rounding would land past the valid actions."""
    from scipy.stats import chisquare

    torch.manual_seed(0)
    logits = torch.tensor([[2.0, 0.0, -1.0, 1.0, 0.5], [0.0, 0.0, 0.0, 0.0, 0.0]])
    mask = torch.tensor([[True, False, True, True, False], [False, True, False, False, True]])
    dist = MaskedCategorical(logits, mask, neg_inf=NEG_INF, sampler="inverse_cdf")
    draws = dist.sample((20000,))
    assert draws.shape == (20000, 2) and mask.gather(-1, draws.T).all()
    for row in range(2):
        counts = torch.bincount(draws[:, row], minlength=5).double()
        valid = mask[row]
        expected = dist.probs[row, valid].double()
        expected = expected / expected.sum() * 20000  # float32 probabilities sum to 1 within 1e-7
        assert chisquare(counts[valid].numpy(), expected.numpy()).pvalue > 1e-3
    assert dist.sample().shape == (2,)
    with pytest.raises(ValueError, match="sampler"):
        MaskedCategorical(logits, mask, sampler="gumbel")


def test_collection_samples_inverse_cdf_and_evaluation_multinomial(tmp_path):
    cfg = compose_config("config", ["modules=3", "network.hidden_sizes=[16]"])
    env = make_env(cfg, 4, seed=0)
    policy, _, _ = make_models(cfg, env.action_spec)
    assert policy.module[1].distribution_kwargs["sampler"] == "inverse_cdf"
    from msrs_torchrl.checkpoint import load_policy, policy_state

    torch.save(policy_state(cfg, actor_network(policy)), tmp_path / "policy.pt")
    assert load_policy(tmp_path / "policy.pt").module[1].distribution_kwargs["sampler"] == "multinomial"


def test_compiled_losses_equal_the_eager_ones(setup):
    """``compile=true`` compiles the direct path's tensor function: same losses and gradients.
    Traced by dynamo and AOTAutograd as ``compile=true`` does, run without inductor's code
    generation (``aot_eager``: 40 s less on a cold cache); ``test_train.py`` trains with the
    inductor default."""
    lean, _, batch = setup

    def losses_and_gradients(actor_step):
        lean.zero_grad(set_to_none=True)
        out = lean(batch.clone(), actor_step=actor_step)
        total = out["loss_qvalue"] + (out["loss_actor"] + out["loss_alpha"] if actor_step else 0)
        total.backward()
        return out, [None if p.grad is None else p.grad.clone() for p in lean.parameters()]

    eager = [losses_and_gradients(actor_step) for actor_step in (True, False)]
    lean.compile_losses(backend="aot_eager")
    try:
        compiled = [losses_and_gradients(actor_step) for actor_step in (True, False)]
    finally:
        del lean.__dict__["_compiled_losses"]  # the fixture's loss back to eager
    for (out, grads), (comp_out, comp_grads) in zip(eager, compiled):
        assert set(out.keys()) == set(comp_out.keys())
        for key in out.keys():
            torch.testing.assert_close(comp_out[key], out[key], rtol=1e-4, atol=1e-5)
        assert sum(g is not None for g in grads) > 0
        for a, b in zip(grads, comp_grads):
            assert (a is None) == (b is None)
            if a is not None:
                torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-5)
