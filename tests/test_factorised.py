"""The module-factorised network: the environment's action numbering, equivariance over modules
1..n-1, any n with one set of weights, the mask, checkpoints, and a tiny run that learns."""

from __future__ import annotations

import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import load_policy, policy_state
from msrs_torchrl.config import compose_config, validate_config
from msrs_torchrl.networks import ModuleFactorisedNet, actor_network, make_actor
from msrs_torchrl.training import train

torch.set_num_threads(1)


def configurations(n: int, count: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    positions = lattice.random_configurations(n, count, generator=g)
    return positions, lattice.random_growth_goals(n, count, generator=g, avoid=positions)


def test_one_set_of_weights_for_any_number_of_modules():
    torch.manual_seed(0)
    net = ModuleFactorisedNet(width=32, layers=1, heads=4)
    for n in (3, 4, 6, 8, 10):
        positions, goals = configurations(n, 5)
        out = net(positions, goals)
        assert out.shape == (5, lattice.num_actions(n)) and torch.isfinite(out).all()
    positions, goals = configurations(4, 6)
    assert net(positions.reshape(2, 3, 4, 3), goals.reshape(2, 3, 4, 3)).shape == (2, 3, 4 * 48 + 1)


def test_permuting_modules_1_to_n_minus_1_permutes_their_logits():
    """Module i's move k is logit i * 48 + k: relabelling the modules moves their 48 logits."""
    torch.manual_seed(1)
    net = ModuleFactorisedNet(width=32, layers=2, heads=4).eval()
    n = 6
    positions, goals = configurations(n, 8, seed=2)
    permutation = torch.tensor([0, 3, 5, 1, 2, 4])  # module 0 stays: it is the frame's origin
    out = net(positions, goals)
    permuted = net(positions[:, permutation], goals[:, torch.randperm(n)])  # goal cells are a set
    per_module = out[:, :-1].reshape(8, n, 48)
    torch.testing.assert_close(permuted[:, :-1].reshape(8, n, 48), per_module[:, permutation], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(permuted[:, -1], out[:, -1], rtol=1e-4, atol=1e-5)


def test_masked_actor_on_the_factorised_network_picks_valid_actions():
    n = 5
    torch.manual_seed(3)
    actor = make_actor(n, lattice.num_actions(n), module=ModuleFactorisedNet(width=32, layers=1, heads=4))
    positions, goals = configurations(n, 64, seed=4)
    mask = lattice.valid_action_mask(positions)
    for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with set_exploration_type(mode):
            td = actor(TensorDict({"positions": positions, "desired_goal": goals, "action_mask": mask}, batch_size=[64]))
        assert mask.gather(-1, td["action"][:, None]).all()


def test_config_and_checkpoint_round_trip(tmp_path):
    cfg = compose_config("config", ["modules=3", "network.kind=factorised", "network.width=32", "network.heads=4"])
    validate_config(cfg)
    actor = make_actor(3, lattice.num_actions(3), module=ModuleFactorisedNet(32, int(cfg.network.layers), 4))
    torch.save(policy_state(cfg, actor_network(actor)), tmp_path / "policy.pt")
    loaded = load_policy(tmp_path / "policy.pt")
    assert isinstance(actor_network(loaded), ModuleFactorisedNet)
    positions, goals = configurations(3, 4)
    torch.testing.assert_close(actor_network(loaded)(positions, goals), actor_network(actor)(positions, goals))
    with pytest.raises(ValueError, match="network.heads"):
        validate_config(compose_config("config", ["network.width=30", "network.heads=4"]))


@pytest.mark.slow
def test_a_tiny_factorised_run_learns_three_modules(tmp_path):
    cfg = compose_config("config", [
        "modules=3", "epochs=12", "seed=0", "threads=1", "logger.progress=false", "network.kind=factorised",
        "network.width=64", "network.layers=1", "network.heads=4",
    ])
    validate_config(cfg)
    results = train(cfg, tmp_path)
    assert results["eval_success_sampled"] >= 0.8, results  # 0.87 measured, the same twice (25 s on one loaded core; 15 epochs: 0.925, 47 s)


TINY_RUN = ["collector.episodes_per_epoch=8", "gradient_steps_per_epoch=2", "buffer.batch_size=32", "buffer.slice_len=8",
            "eval.goals=4", "logger.progress=false", "threads=1", "epochs=1"]
FACTORISED = ["network.kind=factorised", "network.width=32", "network.layers=1", "network.heads=4"]


def test_a_factorised_run_starts_from_one_at_another_module_count_and_runs_at_any_n(tmp_path):
    from msrs_torchrl.checkpoint import initialise_from
    from msrs_torchrl.training import make_env, make_loss, make_models

    train(compose_config("config", ["modules=3", *TINY_RUN, *FACTORISED]), tmp_path / "m3")
    # A 4-module run built afresh, then initialised from the 3-module run: same weights.
    cfg = compose_config("config", ["modules=4", *TINY_RUN, *FACTORISED, f"network.init_from={tmp_path / 'm3' / 'checkpoints' / 'last.pt'}"])
    validate_config(cfg)
    env = make_env(cfg, 2, seed=0)
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    loss, _ = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    what = initialise_from(cfg.network.init_from, loss, actor_network(policy), 4, "factorised")
    assert what.startswith("actor, critics and target critics")
    saved = torch.load(tmp_path / "m3" / "checkpoints" / "last.pt", weights_only=False)
    for key, value in actor_network(policy).state_dict().items():
        torch.testing.assert_close(value, saved["actor"][key])
    for key, value in loss.state_dict().items():
        if "qvalue_network_params" in key:
            torch.testing.assert_close(value, saved["loss"][key])
    torch.testing.assert_close(loss.log_alpha.detach(), torch.tensor(cfg.loss.init_log_alpha))  # alpha starts afresh
    # train() itself takes the option, and the 3-module policy runs (and evaluates) at 5 modules
    assert train(cfg, tmp_path / "m4")["epochs"] == 1
    policy5 = load_policy(tmp_path / "m3" / "policy.pt", num_modules=5)
    assert policy5.num_modules == 5 and policy5.trained_num_modules == 3
    starts = lattice.sample_starts("random", 5, 4, torch.Generator().manual_seed(0))
    goals = lattice.sample_goals("growth", 5, 4, torch.Generator().manual_seed(1), avoid=starts)
    from msrs_torchrl.evaluation import run_episodes

    assert run_episodes(policy5, starts, goals, 8, mode="greedy").success.shape == (4,)


def test_init_from_refuses_an_mlp_of_another_size_and_another_kind(tmp_path):
    train(compose_config("config", ["modules=3", *TINY_RUN, "network.hidden_sizes=[16]"]), tmp_path / "mlp3")
    path = tmp_path / "mlp3" / "policy.pt"
    with pytest.raises(ValueError, match="an mlp network trained for 3 modules cannot start a 4-module run"):
        train(compose_config("config", ["modules=4", *TINY_RUN, "network.hidden_sizes=[16]", f"network.init_from={path}"]), tmp_path / "a")
    with pytest.raises(ValueError, match="a mlp network cannot start a network.kind=factorised run"):
        train(compose_config("config", ["modules=3", *TINY_RUN, *FACTORISED, f"network.init_from={path}"]), tmp_path / "b")
    with pytest.raises(ValueError, match="was trained for 3 modules, but 4 modules were asked for"):
        load_policy(path, num_modules=4)  # an MLP runs only at its own n
    # the same size from a policy file: the actor is loaded
    cfg = compose_config("config", ["modules=3", *TINY_RUN, "network.hidden_sizes=[16]", f"network.init_from={path}"])
    assert train(cfg, tmp_path / "c")["epochs"] == 1


def test_hand_written_attention_equals_torchs_multihead_attention():
    """The attention written with plain matmuls (vmap-friendly, transposed scores) is
    ``nn.MultiheadAttention`` with the same weights."""
    from msrs_torchrl.networks.factorised import _SelfAttention

    torch.manual_seed(5)
    ours = _SelfAttention(32, 4)
    theirs = torch.nn.MultiheadAttention(32, 4, batch_first=True)
    with torch.no_grad():
        theirs.in_proj_weight.copy_(ours.qkv.weight)
        theirs.in_proj_bias.copy_(ours.qkv.bias)
        theirs.out_proj.weight.copy_(ours.out.weight)
        theirs.out_proj.bias.copy_(ours.out.bias)
    x = torch.randn(6, 10, 32) * 3
    torch.testing.assert_close(ours(x), theirs(x, x, x, need_weights=False)[0], rtol=1e-4, atol=1e-5)


def test_checkpoints_with_multihead_attention_names_still_load():
    """Factorised networks saved before the hand-written attention named its weights as
    ``nn.MultiheadAttention`` does; they load into the same function."""
    torch.manual_seed(6)
    net = ModuleFactorisedNet(width=32, layers=2, heads=4)
    renamed = {"qkv.weight": "in_proj_weight", "qkv.bias": "in_proj_bias", "out.weight": "out_proj.weight", "out.bias": "out_proj.bias"}
    old_style = {}
    for key, value in net.state_dict().items():
        for new, old in renamed.items():
            if key.endswith("attention." + new):
                key = key.removesuffix(new) + old
        old_style[key] = value
    assert any("in_proj_weight" in k for k in old_style)
    loaded = ModuleFactorisedNet(width=32, layers=2, heads=4)
    loaded.load_state_dict(old_style)
    positions, goals = configurations(4, 3)
    torch.testing.assert_close(loaded(positions, goals), net(positions, goals))


@pytest.mark.parametrize("n", [4, 20, 50])
def test_neighbourhood_features_match_a_set_lookup(n):
    """The binary search that finds which of a token's 26 neighbouring cells hold a module or
    a goal cell answers as a plain set lookup does, at the sizes the curriculum reaches."""
    from msrs_torchrl.networks.factorised import _occupied_around

    positions, goals = configurations(n, 5, seed=n)
    offsets = [o for o in itertools.product((-1, 0, 1), repeat=3) if o != (0, 0, 0)]
    for others in (positions, goals):
        got = _occupied_around(positions, others)
        for b in range(positions.shape[0]):
            cells = {tuple(c) for c in others[b].tolist()}
            want = [[float((x + dx, y + dy, z + dz) in cells) for dx, dy, dz in offsets] for x, y, z in positions[b].tolist()]
            assert got[b].tolist() == want


def test_goal_tokens_with_their_neighbourhood_see_a_walled_in_goal_cell():
    """With ``goal_neighbourhood`` a goal token also reads which of its 26 neighbouring cells
    hold a module or a goal cell: an empty goal cell walled in on all six faces
    (``lattice.walled_in_cells``) has its six face-neighbour module bits set."""
    from msrs_torchrl.evaluation import displaced_module_pairs
    from msrs_torchrl.networks.factorised import (
        GOAL_TOKEN_FEATURES,
        _occupied_around,
        token_features,
    )

    starts, goals = displaced_module_pairs(20, 16, torch.Generator().manual_seed(0))
    _, narrow = token_features(starts, goals)
    _, wide = token_features(starts, goals, goal_neighbourhood=True)
    assert narrow.shape == (16, 20, GOAL_TOKEN_FEATURES) and wide.shape == (16, 20, GOAL_TOKEN_FEATURES + 52)
    torch.testing.assert_close(wide[..., :GOAL_TOKEN_FEATURES], narrow)
    torch.testing.assert_close(wide[..., GOAL_TOKEN_FEATURES:], torch.cat([_occupied_around(goals, starts), _occupied_around(goals, goals)], -1))
    offsets = [o for o in itertools.product((-1, 0, 1), repeat=3) if o != (0, 0, 0)]
    faces = [i for i, o in enumerate(offsets) if sum(map(abs, o)) == 1]
    empty = wide[..., GOAL_TOKEN_FEATURES - 2] == 0  # the goal token's "occupied" feature
    walled = empty & (wide[..., GOAL_TOKEN_FEATURES:][..., faces].sum(-1) == 6)
    assert walled.sum(-1).tolist() == lattice.walled_in_cells(starts, goals).tolist()
    assert walled.any()  # the displaced endgames wall some goal cells in


def test_a_widened_network_computes_what_it_was_widened_from(tmp_path):
    """``widened()`` adds the goal-neighbourhood inputs at zero weight: the same outputs, and a
    policy file of it (``network.goal_neighbourhood: true``) loads back as the same function."""
    torch.manual_seed(7)
    net = ModuleFactorisedNet(width=32, layers=2, heads=4).eval()
    wide = net.widened()
    assert wide.goal_neighbourhood and wide.goal_in.in_features == net.goal_in.in_features + 52
    positions, goals = configurations(6, 5, seed=8)
    torch.testing.assert_close(wide(positions, goals), net(positions, goals))
    with pytest.raises(ValueError, match="already"):
        wide.widened()
    cfg = compose_config("config", ["modules=6", "network.kind=factorised", "network.width=32", "network.goal_neighbourhood=true"])
    validate_config(cfg)
    torch.save(policy_state(cfg, wide), tmp_path / "policy.pt")
    loaded = actor_network(load_policy(tmp_path / "policy.pt"))
    assert loaded.goal_neighbourhood
    torch.testing.assert_close(loaded(positions, goals), net(positions, goals))
