import copy
import json
import os
import signal
import warnings

import numpy as np
import pytest
import torch as th
import yaml

from sb3_marlsec import CompromisedAgentEnv
from sb3_marlsec.cli import main
from sb3_marlsec.envs import ENV_NAMES, make_env
from sb3_marlsec.marl import MADDPG
from sb3_marlsec.marl import maddpg as maddpg_mod
from sb3_marlsec.marl.maddpg import algorithm as maddpg_algorithm
from sb3_marlsec.nn import batched as batched_mod
from sb3_marlsec.nn import layout as layout_mod
from sb3_marlsec.nn.batched import BatchedMLP, GroupedMLP
from sb3_marlsec.nn.layout import AgentLayout, gumbel_softmax, segmented_softmax
from sb3_marlsec.teams import MADDPGTeam, Team
from sb3_marlsec.testing import check_compromised_env, check_team

TINY = {
    "n_envs": 2,
    "batch_size": 32,
    "learning_starts": 100,
    "train_freq": 50,
    "net_arch": [16],
    "buffer_size": 2000,
}


def tiny(env_name="simple_spread_v3", seed=0, **kw):
    return MADDPG(env_name, seed=seed, **{**TINY, **kw})


@pytest.mark.parametrize("critic_state", [False, True])
@pytest.mark.parametrize("env_name", ENV_NAMES)
def test_tiny_run_on_every_scenario(env_name, critic_state):
    algo = tiny(env_name, critic_state=critic_state).learn(300)
    assert algo.num_timesteps >= 300 and algo.num_updates > 0
    check_team(make_env(env_name), algo.team, n_steps=30)


def test_same_seed_same_curve_and_resume_is_exact(tmp_path):
    straight = tiny(seed=3).learn(400)
    again = tiny(seed=3).learn(400)
    np.testing.assert_array_equal(straight.episode_returns, again.episode_returns)
    interrupted = tiny(seed=3).learn(200)
    interrupted.save(tmp_path / "ckpt.pt")
    resumed = MADDPG.load(tmp_path / "ckpt.pt").learn(400)
    np.testing.assert_array_equal(straight.episode_returns, resumed.episode_returns)
    for key, value in straight.team.parameters().items():
        np.testing.assert_array_equal(value, resumed.team.parameters()[key])
    other = tiny(seed=4).learn(400)
    assert not np.array_equal(straight.episode_returns, other.episode_returns)


@pytest.mark.parametrize("shared", [False, True])
def test_team_and_checkpoint_team_leave_torchs_global_random_stream_alone(tmp_path, shared):
    algo = tiny(share_parameters=shared)
    path = algo.save(tmp_path / "ckpt.pt", include_buffer=False)
    th.manual_seed(5)
    expected = th.rand(3)
    th.manual_seed(5)
    team, from_checkpoint = algo.team, MADDPG.team_from_checkpoint(path)
    assert th.equal(th.rand(3), expected)
    for key, value in team.parameters().items():
        np.testing.assert_array_equal(value, from_checkpoint.parameters()[key])


def test_team_save_load_identical_actions_and_frozen(tmp_path):
    algo = tiny().learn(200)
    team = algo.team
    loaded = Team.load(team.save(tmp_path / "team.npz"))
    assert isinstance(loaded, MADDPGTeam)
    env = make_env("simple_spread_v3")
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        a, b = team.act(obs), loaded.act(obs)
        for agent in a:
            np.testing.assert_array_equal(a[agent], b[agent])
        obs, *_ = env.step(a)
    before = loaded.parameters()
    algo.learn(400)  # the trainer goes on; the exported teams do not
    for key, value in before.items():
        np.testing.assert_array_equal(value, team.parameters()[key])
    gm = CompromisedAgentEnv(make_env("simple_spread_v3"), loaded, "agent_0", attack_rate=0.5)
    check_compromised_env(gm, n_episodes=1)


def test_action_probs_are_the_softmax_of_logits():
    team = tiny().team
    obs, _ = make_env("simple_spread_v3").reset(seed=0)
    logits = team._logits(obs)[:, 0, :]
    for a, (agent, p) in enumerate(team.action_probs(obs).items()):
        np.testing.assert_allclose(p, th.softmax(logits[a, :5], -1).numpy(), rtol=1e-5)
        np.testing.assert_allclose(team.act(obs)[agent], p, rtol=1e-5)


def test_batched_mlp_equals_separate_mlps():
    th.manual_seed(0)
    net = BatchedMLP(3, 4, [5], 2)
    x = th.randn(3, 7, 4)
    out = net(x)
    for i in range(3):
        h = th.relu(x[i] @ net.weights[0][i] + net.biases[0][i])
        np.testing.assert_allclose(
            out[i].detach(), (h @ net.weights[1][i] + net.biases[1][i]).detach(), atol=1e-6
        )
    out[0].sum().backward()  # only model 0's parameters get a gradient
    assert net.weights[0].grad[1:].abs().sum() == 0 and net.weights[0].grad[0].abs().sum() > 0


def _autograd_mlp(layers, x, *, input_relu=False):
    """BatchedMLP's computation as autograd's own graph of ``baddbmm`` and ``relu`` (the reference)."""
    h = th.relu(x) if input_relu else x
    for i, (w, b) in enumerate(layers):
        h = th.baddbmm(b, h, w)
        if i < len(layers) - 1:
            h = th.relu(h)
    return h


@pytest.mark.parametrize("hidden", [[], [6], [5, 7]])
@pytest.mark.parametrize("shared_input", [False, True])
@pytest.mark.parametrize("out_dim", [1, 2])  # 1: a critic (the backward's outer-product branch)
def test_batched_mlp_function_is_bit_for_bit_autograd(hidden, shared_input, out_dim):
    """The hand-written backward (in-place ReLU gradients) gives autograd's exact bits: outputs, every
    parameter's gradient and the input's gradient (through ``tail``'s leading ReLU too, and through the
    ``delta`` that ``tail`` adds to its input in place)."""
    th.manual_seed(1)
    net = BatchedMLP(3, 4, hidden, out_dim)
    x = th.randn(9, 4) if shared_input else th.randn(3, 9, 4)
    upstream = th.randn(3, 9, out_dim)

    def grads(fn):
        net.zero_grad(set_to_none=True)
        out = fn()
        (out * upstream).sum().backward()
        return out.detach(), [p.grad.clone() for p in net.parameters()]

    x3 = x.unsqueeze(0).expand(3, -1, -1) if shared_input else x
    out, got = grads(lambda: net(x))
    ref_out, want = grads(lambda: _autograd_mlp(net._layers, x3))
    assert th.equal(out, ref_out) and all(th.equal(a, b) for a, b in zip(got, want, strict=True))

    pre = th.randn(3, 9, hidden[0] if hidden else 2, requires_grad=True)
    net.requires_grad_(False)  # as MADDPG's actor loss: only the input needs a gradient
    grad_tail = th.autograd.grad((net.tail(pre) * upstream).sum(), pre)[0]
    ref = _autograd_mlp(net._layers[1:], pre, input_relu=True) if hidden else pre
    assert th.equal(grad_tail, th.autograd.grad((ref * upstream).sum(), pre)[0])
    # MADDPG's actor loss: pre + delta @ delta_weight, summed in pre's memory (pre is given up)
    base = th.randn(3, 9, hidden[0] if hidden else out_dim)
    delta = th.randn(3, 9, 5, requires_grad=True)
    delta_weight = th.randn(3, 5, base.shape[2], requires_grad=True)
    ref = th.baddbmm(base, delta, delta_weight)
    ref = _autograd_mlp(net._layers[1:], ref, input_relu=True) if hidden else ref
    out = net.tail(base.clone(), delta, delta_weight)
    assert th.equal(out, ref)
    got = th.autograd.grad((out * upstream).sum(), [delta, delta_weight])
    want = th.autograd.grad((ref * upstream).sum(), [delta, delta_weight])
    assert all(th.equal(a, b) for a, b in zip(got, want, strict=True))
    with th.no_grad():
        assert th.equal(net.tail(base.clone(), delta, delta_weight), ref)
    with pytest.raises(ValueError, match="must not require a gradient"):  # it would be overwritten
        net.tail(pre, delta, delta_weight)
    with pytest.raises(ValueError, match="delta and delta_weight together"):
        net.tail(base.clone(), delta)
    with th.no_grad():  # the no-graph path (teams, targets): the same values
        assert th.equal(net(x), ref_out)
    net.requires_grad_(True)
    # the same with the network's own parameters learning and a fixed delta_weight (the saved-tensor split)
    fixed = delta_weight.detach()
    ref = th.baddbmm(base, delta, fixed)
    ref = _autograd_mlp(net._layers[1:], ref, input_relu=True) if hidden else ref
    out = net.tail(base.clone(), delta, fixed)
    inputs = [delta, *net.parameters()]
    got = th.autograd.grad((out * upstream).sum(), inputs, allow_unused=True)
    want = th.autograd.grad((ref * upstream).sum(), inputs, allow_unused=True)
    assert th.equal(out, ref)
    assert all((a is None and b is None) or th.equal(a, b) for a, b in zip(got, want, strict=True))
    with pytest.raises(RuntimeError, match="first-order only"):  # not a silently wrong second derivative
        th.autograd.grad(net(x3.clone().requires_grad_()).sum(), list(net.parameters()), create_graph=True)


@pytest.mark.parametrize("out_dim", [1, 5])  # a critic's Q, an actor's logits: narrow layers
def test_batched_mlp_narrow_products_on_a_large_batch(out_dim):
    """At a batch of at least ``_MIN_ROWS`` rows the narrow products (the last layer, its weight gradient,
    the actor loss's gradient through ``delta``) run transposed: the values and every gradient equal
    autograd's graph of the direct ``baddbmm`` products up to float32 rounding (the transposed products sum
    in another order), the outputs are bit for bit the module's own ops (``_affine`` per layer), and the
    no-graph path (targets, teams) gives the same bits as the graph path."""
    th.manual_seed(2)
    batch, hidden = batched_mod._MIN_ROWS + 6, [64, 64]
    assert batched_mod._narrow(batch, out_dim) and not batched_mod._narrow(batched_mod._MIN_ROWS - 1, out_dim)
    assert not batched_mod._narrow(batch, batched_mod._NARROW)
    net = BatchedMLP(3, 7, hidden, out_dim)
    x = th.randn(3, batch, 7)
    upstream = th.randn(3, batch, out_dim)

    def grads(fn):
        net.zero_grad(set_to_none=True)
        out = fn()
        (out * upstream).sum().backward()
        return out.detach(), [p.grad.clone() for p in net.parameters()]

    out, got = grads(lambda: net(x))
    ref_out, want = grads(lambda: _autograd_mlp(net._layers, x))  # the direct products
    th.testing.assert_close(out, ref_out, rtol=1e-5, atol=1e-6)
    for a, b in zip(got, want, strict=True):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert out.stride(2) == batch  # the transposed product's layout: the narrow path was taken
    h = x
    for i, (w, b) in enumerate(net._layers):  # the module's forward, op for op
        h = batched_mod._affine(b, h, w)
        h = h.relu() if i < len(net._layers) - 1 else h
    assert th.equal(out, h.detach())
    with th.no_grad():
        assert th.equal(net(x), out)
        few = x[:, : batched_mod._MIN_ROWS - 1]  # fewer rows (a team's act): the direct products, bit for bit
        assert th.equal(net(few), _autograd_mlp(net._layers, few))
    # the actor loss's path: tail with a delta (its gradient is a narrow product: 5 action entries)
    base = th.randn(3, batch, hidden[0])
    delta = th.randn(3, batch, 5, requires_grad=True)
    delta_weight = th.randn(3, 5, hidden[0])
    net.requires_grad_(False)
    out = net.tail(base.clone(), delta, delta_weight)
    ref = _autograd_mlp(net._layers[1:], th.baddbmm(base, delta, delta_weight), input_relu=True)
    th.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
    (got_delta,) = th.autograd.grad((out * upstream).sum(), delta)
    (want_delta,) = th.autograd.grad((ref * upstream).sum(), delta)
    th.testing.assert_close(got_delta, want_delta, rtol=1e-4, atol=1e-6)
    net.requires_grad_(True)


@pytest.mark.parametrize("hidden", [[], [6, 5], [64, 64], [64, 8]])  # [64, 8]: a narrow weight gradient
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("batch", [9, batched_mod._MIN_ROWS + 6])  # the direct and the narrow products
def test_squared_error_grad_is_autograds_bit_for_bit(hidden, shared, batch):
    """A critic's TD regression without a graph (``squared_error_grad_``) sets autograd's exact gradients
    of ``sum_i w_i mean_b (Q_i - y_i)^2`` and returns the per-agent MSEs: unweighted and weighted, a shared
    input and per-agent inputs, per-agent and shared (grouped) parameters, accumulating into existing
    gradients as ``backward`` does."""
    th.manual_seed(3)
    in_dim = 70  # at least _MIN_ROWS: the first layer's weight gradient is narrow where hidden[0] < 16
    net = GroupedMLP([0, 1, 0], in_dim, hidden, 1) if shared else BatchedMLP(3, in_dim, hidden, 1)
    target = th.randn(3, batch)
    for x in (th.randn(batch, in_dim), th.randn(3, batch, in_dim)):
        for weight in (None, th.tensor([0.5, 1.0, 0.5])):
            net.zero_grad(set_to_none=True)
            per_agent = (net(x).squeeze(-1) - target).pow(2).mean(dim=1)
            loss = per_agent.sum() if weight is None else (per_agent * weight).sum()
            loss.backward()
            want = [p.grad.clone() for p in net.parameters()]
            net.zero_grad(set_to_none=True)
            mse = net.squared_error_grad_(x, target, weight)
            assert th.equal(mse, per_agent.detach())
            assert all(th.equal(p.grad, g) for p, g in zip(net.parameters(), want, strict=True))
            assert all(  # autograd's layout (fused Adam reads a transposed gradient wrongly)
                p.grad.is_contiguous() and p.grad.stride() == g.stride()
                for p, g in zip(net.parameters(), want, strict=True)
            )
            net.squared_error_grad_(x, target, weight)  # a second call accumulates, as backward would
            assert all(th.equal(p.grad, g + g) for p, g in zip(net.parameters(), want, strict=True))
            assert not any(p.grad.requires_grad for p in net.parameters())


@pytest.mark.parametrize("hidden", [[], [64, 8]])
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("batch", [9, batched_mod._MIN_ROWS + 6])
def test_forward_with_tape_and_backward_grad_are_autograds_bit_for_bit(hidden, shared, batch):
    """A forward without a graph and its backward from a given output gradient (an actor's 5 logits; the
    upstream gradient contiguous or transposed) give ``forward``'s outputs and ``out.backward(grad)``'s
    parameter gradients, in the parameters' layout; a frozen parameter gets none."""
    th.manual_seed(6)
    net = GroupedMLP([0, 1, 0], 70, hidden, 5) if shared else BatchedMLP(3, 70, hidden, 5)
    x = th.randn(3, batch, 70)
    upstream = th.randn(3, batch, 5)
    for up in (upstream, upstream.transpose(1, 2).contiguous().transpose(1, 2)):
        net.zero_grad(set_to_none=True)
        want_out = net(x)
        want_out.backward(up)
        want = [p.grad.clone() for p in net.parameters()]
        net.zero_grad(set_to_none=True)
        out, tape = net.forward_with_tape(x)
        assert th.equal(out, want_out.detach()) and not out.requires_grad
        net.backward_grad_(tape, up)
        for p, g in zip(net.parameters(), want, strict=True):
            assert th.equal(p.grad, g) and p.grad.is_contiguous()
    net.zero_grad(set_to_none=True)
    net.biases[0].requires_grad_(False)
    net(x).backward(upstream)
    want = {name: p.grad.clone() for name, p in net.named_parameters() if p.grad is not None}
    net.zero_grad(set_to_none=True)
    net.backward_grad_(net.forward_with_tape(x)[1], upstream)
    assert net.biases[0].grad is None and "biases.0" not in want
    assert all(th.equal(p.grad, want[name]) for name, p in net.named_parameters() if name != "biases.0")


@pytest.mark.parametrize("hidden", [[5], [6, 5], [64, 64]])
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("batch", [9, batched_mod._MIN_ROWS + 6])
def test_tail_delta_grad_is_autograds_bit_for_bit(hidden, shared, batch):
    """MADDPG's actor loss through the critic without a graph: ``tail_delta_grad`` returns ``tail``'s output
    and autograd's exact gradient with respect to the own-action ``delta``, and leaves the critic without
    gradients."""
    th.manual_seed(4)
    net = GroupedMLP([0, 1, 0], 7, hidden, 1) if shared else BatchedMLP(3, 7, hidden, 1)
    base = th.randn(3, batch, hidden[0])
    delta = th.randn(3, batch, 5, requires_grad=True)
    delta_weight = th.randn(3, 5, hidden[0])
    upstream = th.randn(3, 1, 1).expand(-1, batch, -1)  # -w_i / B for each agent, as MADDPG passes it
    net.requires_grad_(False)
    ref = net.tail(base.clone(), delta, delta_weight)
    (want,) = th.autograd.grad((ref * upstream).sum(), delta)
    net.requires_grad_(True)
    out, got = net.tail_delta_grad(base.clone(), delta.detach(), delta_weight, upstream)
    assert th.equal(out, ref.detach()) and th.equal(got, want)
    assert all(p.grad is None for p in net.parameters()) and not got.requires_grad
    with pytest.raises(ValueError, match="must not require a gradient"):
        net.tail_delta_grad(base.clone().requires_grad_(), delta.detach(), delta_weight, upstream)
    one_layer = BatchedMLP(3, 7, [], 1)  # no hidden layer: out = pre + delta @ delta_weight
    pre = th.randn(3, batch, 1)
    dw = th.randn(3, 5, 1)
    ref = one_layer.tail(pre.clone(), delta, dw)
    (want,) = th.autograd.grad((ref * upstream).sum(), delta)
    out, got = one_layer.tail_delta_grad(pre.clone(), delta.detach(), dw, upstream)
    assert th.equal(out, ref.detach()) and th.equal(got, want)


def _autograd_update_grads(algo, batch):
    """The update written with autograd (``loss.backward()`` through the critics, and through the
    critic's tail for the actor loss): the critics' and then the actors' clipped gradients."""
    cfg = algo.config
    with th.no_grad():
        next_logits = algo.actor_target(batch.next_obs.transpose(0, 1))
        next_actions = gumbel_softmax(next_logits, algo.masks, algo.generator, fast=True).transpose(0, 1)
        next_in = algo._critic_input(batch.next_obs, next_actions, batch.next_state)
        q_next = algo.critic_target(next_in).squeeze(-1)
        for _, target_net in algo.critics[1:]:
            q_next = th.minimum(q_next, target_net(next_in).squeeze(-1))
        target = batch.rewards.T + cfg.gamma * (1.0 - batch.dones).unsqueeze(0) * q_next
    critic_in = algo._critic_input(batch.obs, batch.actions, batch.state)
    loss = sum(
        algo._over_agents((critic(critic_in).squeeze(-1) - target).pow(2).mean(dim=1))
        for critic, _ in algo.critics
    )
    algo.critic_opt.zero_grad(set_to_none=True)
    loss.backward()  # the local critics' hook masks their first layer
    for critic, _ in algo.critics:
        critic.per_model_grad_norm_clip_(cfg.max_grad_norm)
    critic_grads = [p.grad.clone() for critic, _ in algo.critics for p in critic.parameters()]
    algo.critic_opt.step()
    logits = algo.actor(batch.obs.transpose(0, 1))
    own = gumbel_softmax(logits, algo.masks, algo.generator, fast=True)
    algo.critic.requires_grad_(False)
    base = algo.critic.first(critic_in)
    own_weights = algo.critic.weights[0][algo.agent_rows, algo.own_rows]
    q_pi = algo.critic.tail(base, own - batch.actions.transpose(0, 1), own_weights).squeeze(-1)
    real = th.where(algo.act_mask, logits, 0.0) if algo._act_padded else logits
    reg = real.pow(2).sum(-1) / algo._act_counts
    actor_loss = algo._over_agents(-q_pi.mean(dim=1) + cfg.actor_reg * reg.mean(dim=1))
    algo.actor_opt.zero_grad(set_to_none=True)
    actor_loss.backward()
    algo.critic.requires_grad_(True)
    algo.actor.per_model_grad_norm_clip_(cfg.max_grad_norm)
    return critic_grads, [p.grad.clone() for p in algo.actor.parameters()], loss.item(), actor_loss.item()


@pytest.mark.parametrize(
    ("env_name", "kw"),
    [
        ("simple_spread_v3", {"batch_size": 70}),  # at least _MIN_ROWS: the narrow products
        ("simple_spread_v3", {"twin_critics": True, "share_parameters": True}),
        ("simple_adversary_v3", {"critic_state": True, "twin_critics": True}),  # padded observations
        ("simple_world_comm_v3", {"local_critic": ["leadadversary_0"]}),  # two action segments, padding
        ("simple_reference_v3", {"net_arch": []}),  # no hidden layer
        (
            "simple_adversary_v3",
            {"twin_critics": True, "local_critic": ["adversary_0"], "critic_net_arch": [64, 8]},
        ),
        # the direct actor step: shared at batch >= 64 (the written-out softmax, index_add_ on a narrow
        # layer), no hidden layer, narrow hidden layers, another regulariser weight
        ("simple_spread_v3", {"share_parameters": True, "batch_size": 70, "actor_reg": 0.37}),
        ("simple_spread_v3", {"net_arch": [], "batch_size": 70}),
        ("simple_adversary_v3", {"net_arch": [64, 8], "batch_size": 70, "share_parameters": True}),
    ],
)
def test_update_gradients_are_the_autograd_updates_bit_for_bit(env_name, kw):
    """``train_step`` computes the critics' gradients and the actors' without autograd's graph (where the
    actions have several segments or padding: autograd from the own action back); its clipped gradients,
    losses and parameters after the step are bit for bit those of the same update written with
    ``loss.backward()``."""
    algo = tiny(env_name, **kw).learn(300)
    batch = algo.buffer.sample(algo.config.batch_size, np.random.default_rng(5))
    ref = tiny(env_name, **kw).learn(300)  # the same run (not a deepcopy: that drops the local critics' hook)
    want_critic, want_actor, want_closs, want_aloss = _autograd_update_grads(ref, batch)
    seen = {}
    for name in ("critic_opt", "actor_opt"):
        opt = getattr(algo, name)

        def step(*args, name=name, opt=opt, inner=opt.step, **kwargs):
            seen[name] = [p.grad.clone() for p in opt.param_groups[0]["params"]]
            return inner(*args, **kwargs)

        opt.step = step
    losses = algo.train_step(batch)
    assert all(th.equal(a, b) for a, b in zip(seen["critic_opt"], want_critic, strict=True))
    assert all(th.equal(a, b) for a, b in zip(seen["actor_opt"], want_actor, strict=True))
    assert losses == {"critic_loss": want_closs, "actor_loss": want_aloss}
    ref.actor_opt.step()  # the reference stopped before the actor's step and the targets' Polyak step
    with th.no_grad():
        for net, tgt in [(ref.actor, ref.actor_target), *ref.critics]:
            th._foreach_lerp_(tgt._params, net._params, ref.config.tau)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        for p, q in zip(getattr(algo, name).parameters(), getattr(ref, name).parameters(), strict=True):
            assert th.equal(p, q), name  # after the optimiser steps too (a gradient's layout matters there)


def test_per_agent_gradient_clipping():
    th.manual_seed(0)
    net = BatchedMLP(2, 3, [4], 1)
    (net(th.randn(2, 5, 3)) * th.tensor([100.0, 0.01]).view(2, 1, 1)).sum().backward()
    net.per_model_grad_norm_clip_(0.5)
    norms = [sum(p.grad[i].pow(2).sum() for p in net.parameters()).sqrt().item() for i in range(2)]
    assert norms[0] == pytest.approx(0.5, rel=1e-4) and norms[1] < 0.5
    # bit for bit the per-model sum of squares in parameters() order (a reordered sum changes MADDPG's
    # runs), on a net whose every model is clipped
    net = BatchedMLP(8, 6, [32, 32], 1)
    (net(th.randn(8, 64, 6)) * 100).sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.per_model_grad_norm_clip_(0.5)
    sq = sum(g.pow(2).view(8, -1).sum(dim=1) for g in grads)
    scale = (0.5 / (sq.sqrt() + 1e-6)).clamp(max=1.0)
    assert bool((scale < 1).all())
    clipped = [g * scale.view(8, 1, 1) for g in grads]
    assert all(th.equal(p.grad, g) for p, g in zip(net.parameters(), clipped, strict=True))


@pytest.mark.parametrize("dtype", [th.float32, th.float64])
@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_short_softmax_is_the_written_out_graph_bit_for_bit(k, dtype):
    """The fast softmax over up to 5 entries (MADDPG's updates) gives autograd's numbers for the written-out
    ``exp(x - max) / sum``, values and gradients, also with a masked (``finfo.min``) entry, a transposed
    upstream gradient and a transposed input (which takes the written-out path)."""
    gen = th.Generator().manual_seed(k)

    def written_out(x):
        e = (x - x.amax(dim=-1, keepdim=True).detach()).exp()
        return e / e.sum(dim=-1, keepdim=True)

    for shape in [(3, 1024, k), (2, 7, k), (1, 1, k)]:
        x = (th.randn(shape, generator=gen, dtype=dtype) * 4).requires_grad_()
        if k > 1:
            with th.no_grad():
                x[0, :, -1] = th.finfo(dtype).min
        got, want = layout_mod._softmax(x), written_out(x)
        assert th.equal(got, want)
        upstream = th.randn(shape, generator=gen, dtype=dtype)
        flipped = th.randn(shape[::-1], generator=gen, dtype=dtype).permute(2, 1, 0)  # not contiguous
        for up in (upstream, flipped):
            (ours,) = th.autograd.grad(got, x, up, retain_graph=True)
            assert th.equal(ours, th.autograd.grad(want, x, up, retain_graph=True)[0])
        xt = x.detach().transpose(0, 1).requires_grad_()
        assert th.equal(layout_mod._softmax(xt), written_out(xt))
    with pytest.raises(RuntimeError, match="first-order only"):  # not a silently dropped second derivative
        th.autograd.grad(layout_mod._softmax(x).sum(), x, create_graph=True)


@pytest.mark.parametrize("dtype", [th.float32, th.float64])
@pytest.mark.parametrize("k", [1, 5, 6])  # 6: past _SHORT, the written-out graph
def test_softmax_with_grad_is_autograds_through_softmax_bit_for_bit(k, dtype):
    """``softmax_with_grad`` (MADDPG's actor step without a graph) gives ``_softmax``'s values and, for any
    upstream gradient, autograd's gradient through ``_softmax``: a contiguous input (``_ShortSoftmax`` up to
    5 entries), a transposed one (the written-out graph, as a narrow product's logits take), contiguous and
    transposed upstream gradients."""
    gen = th.Generator().manual_seed(10 + k)
    contiguous = th.randn(3, 70, k, generator=gen, dtype=dtype) * 4
    transposed = (th.randn(3, k, 70, generator=gen, dtype=dtype) * 4).transpose(1, 2)
    for x in (contiguous, transposed):
        x = x.detach().requires_grad_()
        want = layout_mod._softmax(x)
        got, grad_of = layout_mod.softmax_with_grad(x.detach())
        assert th.equal(got, want.detach()) and not got.requires_grad
        upstream = th.randn(3, 70, k, generator=gen, dtype=dtype)
        for up in (upstream, upstream.transpose(1, 2).contiguous().transpose(1, 2)):
            (ref,) = th.autograd.grad(want, x, up, retain_graph=True)
            assert th.equal(grad_of(up), ref)


def test_segments_and_padding():
    layout = AgentLayout(("speaker", "leader"), (3, 8), (3, 9))
    masks = layout.segment_masks()
    logits = th.randn(2, 4, 9)
    probs = segmented_softmax(logits, masks)
    np.testing.assert_allclose(probs[0, :, :3].sum(-1), 1.0, rtol=1e-6)
    assert probs[0, :, 3:].abs().sum() == 0
    np.testing.assert_allclose(probs[1, :, :5].sum(-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(probs[1, :, 5:].sum(-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(segmented_softmax(logits, masks, fast=True), probs, atol=1e-6)
    sample = gumbel_softmax(logits, masks, th.Generator().manual_seed(0))
    assert sample[0, :, 3:].abs().sum() == 0 and th.all(sample >= 0)


def test_bad_hyperparameters():
    with pytest.raises(ValueError, match=r"unknown MADDPG hyperparameter\(s\) \['lr'\]"):
        MADDPG("simple_spread_v3", lr=0.1)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        MADDPG("simple_spread_v3", batch_size=0)


def test_critic_net_arch_sizes_only_the_critics(tmp_path):
    """``critic_net_arch`` (SB3's ``qf``) shapes the critics and their targets, the actors keep ``net_arch``;
    it survives a checkpoint, and a load that would change it is refused by name."""
    algo = tiny("simple_spread_v3", net_arch=[16], critic_net_arch=[8, 4], twin_critics=True).learn(400)
    assert algo.num_updates > 0
    for net in (algo.critic, algo.critic_target, algo.critic2, algo.critic2_target):
        assert [tuple(w.shape[1:]) for w in net.weights] == [(algo.layout.critic_dim, 8), (8, 4), (4, 1)]
    assert [tuple(w.shape[1:]) for w in algo.actor.weights] == [(18, 16), (16, 5)]
    assert algo.team.hidden == (16,)
    algo.save(tmp_path / "ckpt.pt")
    loaded = MADDPG.load(tmp_path / "ckpt.pt")
    assert loaded.config.critic_net_arch == (8, 4)
    assert all(
        th.equal(a, b) for a, b in zip(loaded.critic.parameters(), algo.critic.parameters(), strict=True)
    )
    with pytest.raises(
        ValueError, match=r"critic_net_arch is part of a checkpoint's networks \(saved: \(8, 4\)"
    ):
        MADDPG.load(tmp_path / "ckpt.pt", critic_net_arch=[8])
    same = tiny("simple_spread_v3", net_arch=[16]).learn(200)  # critics as the actors (unset)
    same.save(tmp_path / "same.pt")
    assert MADDPG.load(tmp_path / "same.pt", critic_net_arch=[16]).config.critic_net_arch == (16,)
    with pytest.raises(ValueError, match=r"critic_net_arch must be a list of layer sizes >= 1.*'big'"):
        MADDPG("simple_spread_v3", critic_net_arch="big")
    default = MADDPG("simple_spread_v3", n_envs=1, net_arch=[16])
    assert default.config.critic_net_arch is None and default.critic.weights[0].shape[-1] == 16


@pytest.mark.parametrize("local", ["adversary_0", "agent_1"])
def test_local_critic_reads_only_its_own_observation_and_action(tmp_path, local):
    """A DDPG critic (Lowe et al. 2017, Table 4's decentralised baseline): its first layer never gets weight
    on the others' inputs, through training and a checkpoint round trip; the other critics stay
    centralised."""
    algo = tiny("simple_adversary_v3", local_critic=[local]).learn(400)
    assert algo.num_updates > 0
    lay = algo.layout
    a = lay.agents.index(local)
    obs_start = int(sum(lay.obs_dims[:a]))
    act_start = int(sum(lay.obs_dims) + sum(lay.act_dims[:a]))
    outside = th.ones(lay.critic_dim, dtype=th.bool)
    outside[obs_start : obs_start + lay.obs_dims[a]] = False
    outside[act_start : act_start + lay.act_dims[a]] = False
    others = [i for i in range(lay.n_agents) if i != a]

    def check(trainer):
        for net in (trainer.critic, trainer.critic_target):
            first = net.weights[0].detach()
            assert th.count_nonzero(first[a, outside]) == 0 and th.count_nonzero(first[a, ~outside]) > 0
            assert all(th.count_nonzero(first[i, outside]) > 0 for i in others)  # still centralised

    check(algo)
    algo.save(tmp_path / "ckpt.pt")
    resumed = MADDPG.load(tmp_path / "ckpt.pt").learn(600)
    assert resumed.config.local_critic == (local,) and resumed.num_updates > algo.num_updates
    check(resumed)
    copied = copy.deepcopy(resumed)  # torch drops tensor hooks on a deepcopy: the update masks by itself
    check(copied.learn(800))
    with pytest.raises(ValueError, match="local_critic is part of a checkpoint"):
        MADDPG.load(tmp_path / "ckpt.pt", local_critic=[])
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['adversary'\].*valid: \['adversary_0'"):
        MADDPG("simple_adversary_v3", local_critic=["adversary"])


def train_team_argv(out, *extra, timesteps=400):
    """``marlsec train-team`` on simple_spread_v3 for ``timesteps`` steps into ``out``, no TensorBoard."""
    return [
        "train-team",
        "--algo",
        "maddpg",
        "--env",
        "simple_spread_v3",
        "--timesteps",
        str(timesteps),
        "--out",
        str(out),
        "--no-tensorboard",
        *extra,
    ]


def test_train_team_cli_checkpoints_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    hp = [
        f"{k}={v}" for k, v in {**TINY, "eval_freq": 100, "eval_episodes": 2, "checkpoint_freq": 100}.items()
    ]
    argv = train_team_argv(out, "--hp", *hp, timesteps=200)
    assert main(argv) == 0
    assert {"config.yml", "checkpoint.pt", "team.npz", "best_team.npz", "evaluations.jsonl"} <= {
        p.name for p in out.iterdir()
    }
    capsys.readouterr()
    assert main(argv) == 2 and "already holds a checkpoint" in capsys.readouterr().err  # never overwritten
    other_env = ["train-team", "--algo", "maddpg", "--env", "simple_adversary_v3", "--timesteps", "300"]
    assert main([*other_env, "--out", str(out), "--resume", "--no-tensorboard"]) == 2
    assert "is a maddpg run on simple_spread_v3, not maddpg on simple_adversary_v3" in capsys.readouterr().err
    assert main([*argv[:6], "300", "--out", str(out), "--resume", "--no-tensorboard"]) == 0
    assert MADDPG.load(out / "checkpoint.pt").num_timesteps == 300
    assert isinstance(Team.load(out / "team.npz"), MADDPGTeam)


def test_interrupted_training_keeps_its_checkpoint(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    hp = [
        f"{k}={v}"
        for k, v in {**TINY, "eval_freq": 1000, "eval_episodes": 2, "checkpoint_freq": 1000}.items()
    ]
    calls = {"n": 0}
    original = MADDPG.train_step

    def interrupt_after_three(self, batch):
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt("simulated Ctrl-C")
        return original(self, batch)

    monkeypatch.setattr(MADDPG, "train_step", interrupt_after_three)
    argv = train_team_argv(out, "--hp", *hp)
    assert main(argv) == 130 and "--resume" in capsys.readouterr().err
    saved = MADDPG.load(out / "checkpoint.pt")
    assert 0 < saved.num_timesteps < 400 and saved.num_updates == 3
    monkeypatch.setattr(MADDPG, "train_step", original)
    assert (
        main(
            [
                "train-team",
                "--algo",
                "maddpg",
                "--env",
                "simple_spread_v3",
                "--out",
                str(out),
                "--resume",
                "--no-tensorboard",
            ]
        )
        == 0
    )
    assert MADDPG.load(out / "checkpoint.pt").num_timesteps >= 400


def test_a_signal_stops_training_at_a_round_boundary_and_resume_is_exact(tmp_path, monkeypatch, capsys):
    # Ctrl-C or SIGTERM while an update runs: training stops at the end of that round of episodes, and the
    # resumed run is the uninterrupted one, step for step (evaluations, returns, weights)
    hp = [
        f"{k}={v}" for k, v in {**TINY, "eval_freq": 100, "eval_episodes": 2, "checkpoint_freq": 1000}.items()
    ]

    argv = train_team_argv

    assert main(argv(tmp_path / "straight", "--hp", *hp)) == 0
    calls = {"n": 0}
    original = MADDPG.train_step

    def signal_during_the_fourth(self, batch):
        calls["n"] += 1
        if calls["n"] == 4:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, batch)

    monkeypatch.setattr(MADDPG, "train_step", signal_during_the_fourth)
    assert main(argv(tmp_path / "stopped", "--hp", *hp)) == 130
    assert "stopping at the end of this round" in capsys.readouterr().err
    saved = MADDPG.load(tmp_path / "stopped" / "checkpoint.pt")
    assert 0 < saved.num_timesteps < 400 and saved.num_timesteps % (2 * 25) == 0  # a round boundary
    monkeypatch.setattr(MADDPG, "train_step", original)
    assert main(argv(tmp_path / "stopped", "--resume")) == 0
    assert main(argv(tmp_path / "stopped", "--resume")) == 0  # finished: nothing more, no second evaluation
    assert main(argv(tmp_path / "stopped", "--resume", "--seed", "3")) == 2
    assert "is a seed-0 run; --resume keeps it, not --seed 3" in capsys.readouterr().err
    (tmp_path / "killed").mkdir()  # a run killed before its first checkpoint left results behind
    (tmp_path / "killed" / "evaluations.jsonl").write_text('{"timesteps": 100}\n')
    assert main(argv(tmp_path / "killed", "--hp", *hp)) == 2
    assert "holds an earlier run's files ['evaluations.jsonl'] but no checkpoint" in capsys.readouterr().err
    straight, resumed = (MADDPG.load(tmp_path / d / "checkpoint.pt") for d in ("straight", "stopped"))
    np.testing.assert_array_equal(straight.episode_returns, resumed.episode_returns)
    assert straight.num_updates == resumed.num_updates
    for key, value in straight.team.parameters().items():
        np.testing.assert_array_equal(value, resumed.team.parameters()[key])

    def evaluations(d):
        lines = (tmp_path / d / "evaluations.jsonl").read_text().splitlines()
        return [(r["timesteps"], r["team_reward"]) for r in map(json.loads, lines)]

    assert evaluations("straight") == evaluations("stopped")
    assert [t for t, _ in evaluations("straight")] == [100, 200, 300, 400]


def _mlp_of(weights, biases):
    def f(x):
        for j, (w, b) in enumerate(zip(weights, biases, strict=True)):
            x = x @ w + b
            x = th.relu(x) if j < len(weights) - 1 else x
        return x

    return f


def _clipped(grads, max_norm):
    norm = th.sqrt(sum(g.pow(2).sum() for g in grads)).item()
    return [g * min(1.0, max_norm / (norm + 1e-6)) for g in grads]


@pytest.mark.parametrize("env_name", ["simple_spread_v3", "simple_adversary_v3", "simple_world_comm_v3"])
def test_batched_update_equals_per_agent_update(env_name):
    """train_step's gradients (split first critic layer, one op for all agents) = the textbook per-agent
    MADDPG update: agent i's critic on the full input, then its actor through the just-updated critic."""
    algo = tiny(env_name, batch_size=64).learn(200)
    lay, cfg, n = algo.layout, algo.config, algo.layout.n_agents
    batch = algo.buffer.sample(64, np.random.default_rng(1))
    critic_before = [p.detach().clone() for p in (*algo.critic.weights, *algo.critic.biases)]
    actor_before = [p.detach().clone() for p in (*algo.actor.weights, *algo.actor.biases)]
    gen = th.Generator()
    gen.set_state(algo.generator.get_state())
    with th.no_grad():  # the same noise draws as train_step, in its order, with the targets before it
        next_actions = gumbel_softmax(algo.actor_target(batch.next_obs.transpose(0, 1)), algo.masks, gen)
        q_next = algo.critic_target(algo._critic_input(batch.next_obs, next_actions.transpose(0, 1)))
    noise = th.rand((n, 64, lay.max_act), generator=gen).clamp(1e-10, 1.0 - 1e-7)
    algo.train_step(batch)

    k_c, k_a = len(algo.critic.weights), len(algo.actor.weights)
    for i in range(n):
        leaves = [p[i].clone().requires_grad_(True) for p in critic_before]
        critic = _mlp_of(leaves[:k_c], leaves[k_c:])
        y = batch.rewards[:, i] + cfg.gamma * (1 - batch.dones) * q_next[i].squeeze(-1)
        loss = (critic(algo._critic_input(batch.obs, batch.actions)).squeeze(-1) - y).pow(2).mean()
        want = _clipped(th.autograd.grad(loss, leaves), cfg.max_grad_norm)
        got = [p.grad[i] for p in (*algo.critic.weights, *algo.critic.biases)]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-6)

        updated = [p[i].detach() for p in (*algo.critic.weights, *algo.critic.biases)]
        a_leaves = [p[i].clone().requires_grad_(True) for p in actor_before]
        logits = _mlp_of(a_leaves[:k_a], a_leaves[k_a:])(batch.obs[:, i])
        own = segmented_softmax((logits - th.log(-th.log(noise[i]))).unsqueeze(0), algo.masks[:, i : i + 1])[
            0
        ]
        joint = batch.actions.clone()
        joint[:, i] = own
        q = _mlp_of(updated[:k_c], updated[k_c:])(algo._critic_input(batch.obs, joint)).squeeze(-1)
        a_loss = -q.mean() + cfg.actor_reg * logits[:, : lay.act_dims[i]].pow(2).mean()
        want = _clipped(th.autograd.grad(a_loss, a_leaves), cfg.max_grad_norm)
        got = [p.grad[i] for p in (*algo.actor.weights, *algo.actor.biases)]
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-6)


@pytest.mark.filterwarnings("ignore:matmul_precision='medium'")  # on a CPU without bfloat16 units
def test_resume_may_change_only_the_step_size_and_matmul_precision(tmp_path):
    from sb3_marlsec.runs.team import train_team

    out = tmp_path / "run"
    run = {"eval_freq": 1000, "eval_episodes": 2, "checkpoint_freq": 1000}
    train_team(
        "maddpg", "simple_spread_v3", timesteps=200, out=out, overrides={**TINY, **run}, tensorboard=False
    )
    with pytest.raises(
        ValueError,
        match=r"cannot change 'batch_size' \(saved 32, given 64\).*\['learning_rate', "
        r"'matmul_precision'\]",
    ):
        train_team(
            "maddpg", "simple_spread_v3", timesteps=300, out=out, resume=True, overrides={"batch_size": 64}
        )
    with pytest.raises(ValueError, match=r"unknown hyperparameter 'lr' for maddpg; valid: \["):
        train_team("maddpg", "simple_spread_v3", timesteps=300, out=out, resume=True, overrides={"lr": 0.1})
    same = {"batch_size": TINY["batch_size"], "learning_rate": 3e-4}  # repeating a saved value is fine
    train_team(
        "maddpg", "simple_spread_v3", timesteps=300, out=out, resume=True, overrides=same, tensorboard=False
    )
    resumed = MADDPG.load(out / "checkpoint.pt")
    assert resumed.num_timesteps == 300 and resumed.config.learning_rate == 3e-4
    for opt in (resumed.actor_opt, resumed.critic_opt):
        assert [g["lr"] for g in opt.param_groups] == [3e-4]  # the optimiser steps with the new rate
    assert yaml.safe_load((out / "config.yml").read_text())["hyperparams"]["learning_rate"] == 3e-4
    train_team(  # the update's precision too (a speed setting)
        "maddpg",
        "simple_spread_v3",
        timesteps=400,
        out=out,
        resume=True,
        overrides={"matmul_precision": "medium"},
        tensorboard=False,
    )
    resumed = MADDPG.load(out / "checkpoint.pt")
    assert resumed.num_timesteps == 400 and resumed.config.matmul_precision == "medium"
    assert yaml.safe_load((out / "config.yml").read_text())["hyperparams"]["matmul_precision"] == "medium"
    # a run saved before a hyperparameter existed (its config.yml lacks it) trained with the default
    config = yaml.safe_load((out / "config.yml").read_text())
    del config["hyperparams"]["critic_net_arch"]
    (out / "config.yml").write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match=r"cannot change 'critic_net_arch' \(saved None, given \[8\]\)"):
        train_team("maddpg", "simple_spread_v3", out=out, resume=True, overrides={"critic_net_arch": [8]})


def test_checkpoints_written_during_learn_carry_the_elapsed_wall_time():
    algo, seen = MADDPG("simple_spread_v3", seed=0, **TINY), []
    algo.learn(
        200, callback=lambda a: seen.append(a.state_dict(include_buffer=False)["counters"]["wall_time"])
    )
    assert len(seen) >= 2 and 0 < seen[0] < seen[-1] <= algo.wall_time


def test_twin_critics_take_the_smaller_target_and_delay_the_actor(tmp_path):
    """MATD3 (Ackermann et al. 2019; TD3's clipped double-Q, Fujimoto et al. 2018, Eq. 10): both critics
    regress on ``r + gamma * min(Q1', Q2')``; with ``policy_delay=2`` the actor and the targets move only on
    every second update; the second critic keeps a ``local_critic`` mask; a resume is exact."""
    algo = tiny("simple_adversary_v3", twin_critics=True, policy_delay=2, local_critic=["adversary_0"])
    algo.learn(200)
    assert algo.num_updates > 0
    if algo.num_updates % 2:  # next: an update of the critics only
        algo.train_step(algo.buffer.sample(64, np.random.default_rng(0)))
    with th.no_grad():  # make the two targets differ a lot, one lower for some agents, the other for others
        algo.critic2_target.biases[-1][0] -= 50.0
        algo.critic_target.biases[-1][1:] -= 50.0
    batch = algo.buffer.sample(64, np.random.default_rng(1))
    gen = th.Generator()
    gen.set_state(algo.generator.get_state())
    with th.no_grad():
        next_actions = gumbel_softmax(algo.actor_target(batch.next_obs.transpose(0, 1)), algo.masks, gen)
        next_in = algo._critic_input(batch.next_obs, next_actions.transpose(0, 1))
        q_min = th.minimum(algo.critic_target(next_in), algo.critic2_target(next_in)).squeeze(-1)
        y = batch.rewards.T + algo.config.gamma * (1 - batch.dones) * q_min
        now_in = algo._critic_input(batch.obs, batch.actions)
        want = sum((c(now_in).squeeze(-1) - y).pow(2).mean(dim=1).sum() for c in (algo.critic, algo.critic2))

    def snapshot(*nets):
        return [p.detach().clone() for net in nets for p in net.parameters()]

    def same(nets, before):
        return all(th.equal(p, q) for p, q in zip(snapshot(*nets), before, strict=True))

    delayed = (algo.actor, algo.actor_target, algo.critic_target, algo.critic2_target)
    before, critic2 = [snapshot(net) for net in delayed], snapshot(algo.critic2)
    losses = algo.train_step(batch)  # update 2k+1: critics only
    np.testing.assert_allclose(losses["critic_loss"], want.item(), rtol=1e-5)
    assert "actor_loss" not in losses and "actor_loss" in algo.last_losses  # logs keep the last one
    assert all(same([net], b) for net, b in zip(delayed, before, strict=True))
    assert not same([algo.critic2], critic2)  # the second critic learns
    assert "actor_loss" in algo.train_step(batch)  # update 2k+2: the actor and every target too
    assert not any(same([net], b) for net, b in zip(delayed, before, strict=True))  # each one moved
    outside = algo.critic_input_mask[0, :, 0] == 0  # adversary_0 (agent 0) reads only its own input
    assert outside.any()
    for net in (algo.critic2, algo.critic2_target):
        assert th.count_nonzero(net.weights[0][0, outside]) == 0 and th.count_nonzero(net.weights[0][1:]) > 0

    def twin():
        return tiny("simple_adversary_v3", seed=5, twin_critics=True, policy_delay=2)

    straight = twin().learn(500)
    interrupted = twin().learn(250)
    if interrupted.num_updates % 2 == 0:  # resume in the middle of a delay cycle
        interrupted = twin().learn(300)
    assert interrupted.num_updates % 2 == 1
    interrupted.save(tmp_path / "ckpt.pt")
    resumed = MADDPG.load(tmp_path / "ckpt.pt").learn(500)
    np.testing.assert_array_equal(straight.episode_returns, resumed.episode_returns)
    for name in ("critic2", "critic2_target"):
        for p, q in zip(
            getattr(straight, name).parameters(), getattr(resumed, name).parameters(), strict=True
        ):
            assert th.equal(p, q)
    with pytest.raises(ValueError, match="twin_critics is part of a checkpoint"):
        MADDPG.load(tmp_path / "ckpt.pt", twin_critics=False)
    with pytest.raises(ValueError, match="policy_delay must be >= 1"):
        MADDPG("simple_spread_v3", policy_delay=0)


def test_team_from_target_is_the_polyak_averaged_actor():
    algo = tiny(team_from_target=True).learn(300)
    last = tiny().learn(300)  # same seed, same curve: only the exported team differs
    np.testing.assert_array_equal(algo.episode_returns, last.episode_returns)
    for key, value in algo.team.parameters().items():
        np.testing.assert_array_equal(value, algo.actor_target.state_dict()[key].numpy())
        assert not np.array_equal(value, last.team.parameters()[key])
        np.testing.assert_array_equal(last.team.parameters()[key], last.actor.state_dict()[key].numpy())
    with pytest.raises(ValueError, match="'team_from_target' must be true or false, got 'yes'"):
        MADDPG("simple_spread_v3", team_from_target="yes")


def test_both_trainers_import_from_marl():
    """The public API: ``from sb3_marlsec.marl import MADDPG, QMIX`` (QMIX's module loads without JAX)."""
    from sb3_marlsec.marl import QMIX, QMIXConfig, qmix

    assert QMIX is qmix.QMIX and QMIXConfig is qmix.QMIXConfig
    with pytest.raises(ImportError, match="cannot import name 'DDPG'"):
        from sb3_marlsec.marl import DDPG  # noqa: F401


@pytest.mark.parametrize("env_name", ["simple_spread_v3", "simple_adversary_v3"])
def test_shared_parameters_one_network_per_kind_reading_its_own_agent_first(tmp_path, env_name):
    """``share_parameters`` (Gupta et al. 2017; Terry et al. 2020): one actor and one critic per kind of
    agent (simple_spread: one for all three; simple_adversary: the adversary's and the two cooperating
    agents'); agent i's critic input is ``(o_i, o_-i, a_i, a_-i)``; the update is the textbook one averaged
    over a kind's agents; teams, checkpoints and resumes work as without sharing."""
    algo = tiny(env_name, share_parameters=True, batch_size=64).learn(300)
    lay, cfg, n = algo.layout, algo.config, algo.layout.n_agents
    groups = [0, 0, 0] if env_name == "simple_spread_v3" else [0, 1, 1]
    assert algo.model_of == groups and algo.num_updates > 0
    for net in (algo.actor, algo.critic, algo.actor_target, algo.critic_target):
        assert all(p.shape[0] == max(groups) + 1 for p in net.parameters())
    batch = algo.buffer.sample(64, np.random.default_rng(1))
    flat = tiny(env_name)._critic_input(batch.obs, batch.actions)  # unshared: (o_1..o_N, a_1..a_N)
    shared = algo._critic_input(batch.obs, batch.actions)
    assert shared.shape == (n, 64, lay.critic_dim)
    for i in range(n):
        order = [i, *(j for j in range(n) if j != i)]
        obs = [batch.obs[:, j, : lay.obs_dims[j]] for j in order]
        want = th.cat(obs + [batch.actions[:, j] for j in order], dim=1)
        assert th.equal(shared[i], want)
        assert th.equal(shared[i].sort(dim=1).values, flat.sort(dim=1).values)  # a permutation of it

    # the actor gradient: each kind's mean of its agents' textbook actor losses, clipped per kind
    if algo.num_updates % cfg.policy_delay:
        algo.train_step(batch)
    actor_before = [p.detach().clone() for p in (*algo.actor.weights, *algo.actor.biases)]
    gen = th.Generator()
    gen.set_state(algo.generator.get_state())
    th.rand((n, 64, lay.max_act), generator=gen)  # train_step's target-action noise comes first
    noise = th.rand((n, 64, lay.max_act), generator=gen).clamp(1e-10, 1.0 - 1e-7)
    algo.train_step(batch)
    k = len(algo.actor.weights)
    for g in sorted(set(groups)):
        members = [i for i in range(n) if groups[i] == g]
        critic = _mlp_of(
            [w[g].detach() for w in algo.critic.weights], [b[g].detach() for b in algo.critic.biases]
        )
        leaves = [p[g].clone().requires_grad_(True) for p in actor_before]
        loss = 0.0
        for i in members:
            logits = _mlp_of(leaves[:k], leaves[k:])(batch.obs[:, i])
            own = th.softmax(logits - th.log(-th.log(noise[i])), dim=-1)
            joint = batch.actions.clone()
            joint[:, i] = own
            critic_in = tiny(env_name)._critic_input(batch.obs, joint)[:, algo.shared_index[i]]
            q = critic(critic_in).squeeze(-1)
            loss = loss + (-q.mean() + cfg.actor_reg * logits.pow(2).mean()) / len(members)
        want = _clipped(th.autograd.grad(loss, leaves), cfg.max_grad_norm)
        got = [p.grad[g] for p in (*algo.actor.weights, *algo.actor.biases)]
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)

    team = algo.team  # a per-agent team: each agent plays its kind's actor
    assert isinstance(team.actor, BatchedMLP) and team.actor.weights[0].shape[0] == n
    obs = th.randn(n, 5, lay.max_obs)
    with th.no_grad():
        assert th.equal(team.actor(obs), algo.actor(obs))
    algo.save(tmp_path / "ckpt.pt")
    from_ckpt = MADDPG.team_from_checkpoint(tmp_path / "ckpt.pt")
    for key, value in team.parameters().items():
        np.testing.assert_array_equal(value, from_ckpt.parameters()[key])
    straight = tiny(env_name, seed=2, share_parameters=True).learn(600)
    tiny(env_name, seed=2, share_parameters=True).learn(300).save(tmp_path / "half.pt")
    resumed = MADDPG.load(tmp_path / "half.pt").learn(600)
    np.testing.assert_array_equal(straight.episode_returns, resumed.episode_returns)
    pairs = zip(straight.critic.parameters(), resumed.critic.parameters(), strict=True)
    assert all(th.equal(p, q) for p, q in pairs)
    with pytest.raises(ValueError, match="share_parameters is part of a checkpoint"):
        MADDPG.load(tmp_path / "ckpt.pt", share_parameters=False)


def test_shared_parameters_kinds_and_refusals(monkeypatch):
    from sb3_marlsec.nn.layout import agent_kind, kind_groups

    assert [agent_kind(a) for a in ("adversary_0", "leadadversary_0", "agent_12", "eve", "a_b")] == [
        "adversary",
        "leadadversary",
        "agent",
        "eve",
        "a_b",
    ]
    assert kind_groups(["leadadversary_0", "adversary_0", "adversary_1", "agent_0", "agent_1"]) == [
        0,
        1,
        1,
        2,
        2,
    ]
    for env_name in ENV_NAMES:  # every MPE scenario's agents of a kind are alike
        if env_name.startswith("simple"):
            assert MADDPG(env_name, share_parameters=True, n_envs=1).model_of == kind_groups(
                make_env(env_name).possible_agents
            )
    unlike = AgentLayout(("agent_0", "agent_1"), (4, 6), (5, 5))
    monkeypatch.setattr(AgentLayout, "from_spaces", classmethod(lambda cls, o, a: unlike))
    with pytest.raises(
        ValueError, match=r"among the 'agent' agents of simple_v3, but their .* differ: .*'agent_1': \(6, 5\)"
    ):
        MADDPG("simple_v3", share_parameters=True)
    interleaved = AgentLayout(("agent_0", "adversary_0", "agent_1"), (4, 4, 4), (5, 5, 5))
    monkeypatch.setattr(AgentLayout, "from_spaces", classmethod(lambda cls, o, a: interleaved))
    with pytest.raises(
        ValueError, match=r"other agents' kinds in the same order.*'agent_1': \['agent', 'adversary'\]"
    ):
        MADDPG("simple_v3", share_parameters=True)
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"which a local_critic cannot; got local_critic=\['agent_0'\]"):
        MADDPG("simple_spread_v3", share_parameters=True, local_critic=["agent_0"])
    with pytest.raises(ValueError, match="'share_parameters' must be true or false"):
        MADDPG("simple_spread_v3", share_parameters=1)


def test_world_state_is_every_position_then_every_movable_velocity():
    from sb3_marlsec.envs.state import world_state, world_state_dim

    env = make_env("simple_adversary_v3")
    env.reset(seed=3)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    world = env.unwrapped.world
    assert world_state_dim(env) == 2 * len(world.entities) + 2 * len(world.agents) == 16
    state = world_state(env, np.zeros(16, dtype=np.float32))
    expected = [e.state.p_pos for e in world.entities] + [a.state.p_vel for a in world.agents]
    np.testing.assert_array_equal(state, np.concatenate(expected).astype(np.float32))
    assert np.abs(state[10:]).max() > 0  # velocities after a step


def test_critic_state_feeds_the_world_state_to_the_critics_only(tmp_path):
    from sb3_marlsec.envs.state import world_state_dim

    algo = tiny("simple_adversary_v3", critic_state=True)
    lay = algo.layout
    assert algo.state_dim == world_state_dim(make_env("simple_adversary_v3")) == 16
    for net in (algo.critic, algo.critic_target):
        assert net.weights[0].shape[1] == lay.critic_dim + 16
    assert algo.actor.weights[0].shape[1] == lay.max_obs  # the actors (the team) read observations only
    algo.learn(400)
    buf = algo.buffer
    # each round's first transitions start from a reset: the next transition's state is this one's next_state
    n_envs = algo.config.n_envs
    np.testing.assert_array_equal(buf.state[n_envs : 2 * n_envs], buf.next_state[:n_envs])
    assert np.abs(buf.state[: buf.size, 10:]).max() > 0  # velocities were recorded
    # the critic reads them: its value moves with the state columns alone
    batch = buf.sample(8, np.random.default_rng(0))
    q = algo.critic(algo._critic_input(batch.obs, batch.actions, batch.state))
    q_other = algo.critic(algo._critic_input(batch.obs, batch.actions, batch.state + 1.0))
    assert not th.equal(q, q_other)
    with pytest.raises(ValueError, match="world state"):
        algo._critic_input(batch.obs, batch.actions)
    # checkpoints carry the states; resume is exact
    straight = tiny("simple_adversary_v3", critic_state=True).learn(600)
    half = tiny("simple_adversary_v3", critic_state=True).learn(300)
    half.save(tmp_path / "ckpt.pt")
    resumed = MADDPG.load(tmp_path / "ckpt.pt").learn(600)
    np.testing.assert_array_equal(straight.episode_returns, resumed.episode_returns)
    np.testing.assert_array_equal(straight.buffer.state, resumed.buffer.state)
    for key, value in straight.team.parameters().items():
        np.testing.assert_array_equal(value, resumed.team.parameters()[key])
    with pytest.raises(ValueError, match="critic_state"):
        MADDPG.load(tmp_path / "ckpt.pt", critic_state=False)
    check_team(make_env("simple_adversary_v3"), resumed.team, n_steps=30)


def test_critic_state_refusals():
    with pytest.raises(ValueError, match="critic_state.* must be true or false"):
        tiny(critic_state="yes")
    with pytest.raises(ValueError, match="share_parameters"):
        tiny(critic_state=True, share_parameters=True)
    from sb3_marlsec.marl.buffer import JointReplayBuffer

    buf = JointReplayBuffer(10, 2, 3, 5, state_dim=4)
    z = np.zeros
    with pytest.raises(ValueError, match="state_dim=4"):
        buf.add(z((1, 2, 3)), z((1, 2, 5)), z((1, 2)), z((1, 2, 3)), z(1))
    plain = JointReplayBuffer(10, 2, 3, 5)
    with pytest.raises(ValueError, match="state_dim=0"):
        plain.add(z((1, 2, 3)), z((1, 2, 5)), z((1, 2)), z((1, 2, 3)), z(1), z((1, 4)), z((1, 4)))
    with pytest.raises(ValueError, match="state_dim=0"):  # a lone state is refused too, not dropped
        plain.add(z((1, 2, 3)), z((1, 2, 5)), z((1, 2)), z((1, 2, 3)), z(1), z((1, 4)))
    with pytest.raises(ValueError, match="state_dim=4"):
        buf.add(z((1, 2, 3)), z((1, 2, 5)), z((1, 2)), z((1, 2, 3)), z(1), z((1, 4)))
    with pytest.raises(ValueError, match="world states"):
        plain.load_state_dict(buf.state_dict())


def test_a_local_critic_reads_no_world_state():
    algo = tiny("simple_adversary_v3", critic_state=True, local_critic=["adversary_0"])
    algo.learn(400)
    state_rows = slice(algo.layout.critic_dim, None)
    assert th.count_nonzero(algo.critic.weights[0][0, state_rows]) == 0  # adversary_0 is agent 0
    assert th.count_nonzero(algo.critic.weights[0][1, state_rows]) > 0


def test_critic_state_rows_are_the_states_of_their_observations():
    # simple_spread's observation starts with the agent's own velocity and position: each stored state row
    # must hold exactly those of the observation it was stored with (and next_state those of next_obs)
    algo = tiny("simple_spread_v3", critic_state=True, n_envs=3, buffer_size=250).learn(900)  # wraps
    buf, n = algo.buffer, algo.buffer.size
    assert n == 250
    for obs, state in ((buf.obs[:n], buf.state[:n]), (buf.next_obs[:n], buf.next_state[:n])):
        for a in range(3):
            np.testing.assert_array_equal(state[:, 2 * a : 2 * a + 2], obs[:, a, 2:4])  # positions
            np.testing.assert_array_equal(state[:, 12 + 2 * a : 14 + 2 * a], obs[:, a, 0:2])  # velocities


def test_critic_state_the_target_reads_next_state_and_the_critic_state():
    algo = tiny("simple_adversary_v3", critic_state=True, twin_critics=True).learn(400)
    seen = {}
    for name in ("critic_target", "critic2_target"):
        getattr(algo, name).register_forward_pre_hook(
            lambda _m, args, name=name: seen.setdefault(name, args[0])
        )
    for name in ("critic", "critic2"):  # the TD regression runs without forward (squared_error_grad_)
        net = getattr(algo, name)

        def record(x, *args, name=name, regress=net.squared_error_grad_, **kwargs):
            seen.setdefault(name, x)
            return regress(x, *args, **kwargs)

        net.squared_error_grad_ = record
    batch = algo.buffer.sample(16, np.random.default_rng(1))
    algo.train_step(batch)
    rows = slice(algo.layout.critic_dim, None)
    for name in ("critic_target", "critic2_target"):
        np.testing.assert_array_equal(seen[name][..., rows], batch.next_state)
    for name in ("critic", "critic2"):
        np.testing.assert_array_equal(seen[name][..., rows], batch.state)
    assert not th.equal(batch.state, batch.next_state)


@pytest.mark.filterwarnings("ignore:matmul_precision='medium'")  # on a CPU without bfloat16 units
def test_matmul_precision_is_validated_and_set_for_the_update_only(monkeypatch, tmp_path):
    with pytest.raises(
        ValueError, match=r"matmul_precision must be one of \['highest', 'medium'\], got 'low'"
    ):
        MADDPG("simple_spread_v3", matmul_precision="low")
    backend = th.backends.mkldnn.matmul
    before = backend.fp32_precision
    algo = tiny(matmul_precision="medium")
    seen: dict[str, set] = {"update": set(), "collection": set()}
    update, explore = algo._train_step, algo._explore

    def spy_update(batch):
        seen["update"].add(backend.fp32_precision)
        return update(batch)

    def spy_explore(obs):
        seen["collection"].add(backend.fp32_precision)
        return explore(obs)

    monkeypatch.setattr(algo, "_train_step", spy_update)
    monkeypatch.setattr(algo, "_explore", spy_explore)
    algo.learn(300)
    assert seen == {"update": {"bf16"}, "collection": {before}}  # collection, evaluation, the team: float32
    assert backend.fp32_precision == before  # restored exactly

    def fails(batch):
        raise RuntimeError("an update that fails")

    monkeypatch.setattr(algo, "_train_step", fails)
    with pytest.raises(RuntimeError, match="an update that fails"):
        algo.train_step(algo.buffer.sample(8, algo.rng))
    assert backend.fp32_precision == before
    # "highest" is float32 even where the process asked for bfloat16 products
    highest = tiny(matmul_precision="highest").learn(150)
    seen["update"].clear()
    monkeypatch.setattr(highest, "_train_step", spy_update)
    backend.fp32_precision = "bf16"
    try:
        highest.train_step(highest.buffer.sample(8, highest.rng))
        assert seen["update"] == {"ieee"} and backend.fp32_precision == "bf16"
    finally:
        backend.fp32_precision = before
    # resume may switch it (a speed setting, like the step size)
    path = highest.save(tmp_path / "ckpt.pt")
    assert MADDPG.load(path, matmul_precision="medium").config.matmul_precision == "medium"


def test_medium_matmul_precision_warns_where_the_cpu_has_no_bfloat16_units(monkeypatch):
    monkeypatch.setattr(maddpg_algorithm, "bf16_products_available", lambda: False)
    with pytest.warns(UserWarning, match="no bfloat16 matrix units.*stay float32"):
        tiny(matmul_precision="medium")
    monkeypatch.setattr(maddpg_algorithm, "bf16_products_available", lambda: True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tiny(matmul_precision="medium")
    monkeypatch.setattr(maddpg_algorithm, "bf16_products_available", lambda: False)
    with warnings.catch_warnings(record=True) as caught_highest:
        warnings.simplefilter("always")
        tiny(matmul_precision="highest")  # the default says nothing
    assert not [w for w in caught + caught_highest if "matmul_precision" in str(w.message)]


@pytest.mark.skipif(
    not maddpg_mod.bf16_products_available(),
    reason="oneDNN has no bfloat16 support on this CPU (torch keeps float32 products)",
)
def test_medium_matmul_precision_rounds_the_products_and_is_reproducible():
    highest = tiny(seed=3).learn(400)
    medium = tiny(seed=3, matmul_precision="medium").learn(400)
    again = tiny(seed=3, matmul_precision="medium").learn(400)
    np.testing.assert_array_equal(medium.episode_returns, again.episode_returns)
    assert not np.array_equal(highest.episode_returns, medium.episode_returns)
    # the same update on the same batch: bfloat16-rounded inputs, float32 sums (close, not equal)
    a, b = tiny(seed=5).learn(200), tiny(seed=5).learn(200)
    b.config = type(b.config).from_dict({**vars(b.config), "matmul_precision": "medium"})
    batch = a.buffer.sample(32, np.random.default_rng(0))
    a.train_step(batch), b.train_step(batch)
    for p, q in zip(a.critic.parameters(), b.critic.parameters(), strict=True):
        assert not th.equal(p, q)
        th.testing.assert_close(p, q, rtol=0, atol=2e-3)


def test_an_env_from_make_env_stands_for_its_name():
    algo = MADDPG(make_env("simple_spread_v3", max_cycles=10), seed=0, n_envs=1)
    assert algo.env_name == "simple_spread_v3" and algo.env_kwargs == {"max_cycles": 10}
