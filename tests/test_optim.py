"""sb3_marlsec.marl.optim.FusedAdam: bit for bit torch's Adam(fused=True), state dict and all."""

from __future__ import annotations

import copy

import torch as th

from sb3_marlsec.marl import optim
from sb3_marlsec.marl.optim import FusedAdam
from sb3_marlsec.nn.batched import BatchedMLP


def _pair(lr=1e-2):
    th.manual_seed(0)
    net = BatchedMLP(3, 7, [6], 2)
    twin = BatchedMLP(3, 7, [6], 2)
    twin.load_state_dict(net.state_dict())
    return net, twin, FusedAdam(net.parameters(), lr=lr), th.optim.Adam(twin.parameters(), lr=lr, fused=True)


def _step(net, opt, grads):
    opt.zero_grad(set_to_none=True)
    for p, g in zip(net.parameters(), grads, strict=True):
        p.grad = None if g is None else g.clone()
    opt.step()


def _same(a, b):
    return all(th.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


def test_fused_adam_is_adam_bit_for_bit(monkeypatch):
    fallbacks = []
    adam_step = optim._adam_step
    monkeypatch.setattr(
        optim, "_adam_step", lambda opt, closure: fallbacks.append(1) or adam_step(opt, closure)
    )
    net, twin, ours, theirs = _pair()
    gen = th.Generator().manual_seed(1)
    for i in range(12):
        grads = [th.randn(p.shape, generator=gen) for p in net.parameters()]
        if i == 3:
            grads[1] = None  # a parameter without a gradient: Adam.step's own path, which skips it
        if i == 6:
            for opt in (ours, theirs):  # a changed step size (MADDPG.load sets the configured lr)
                opt.param_groups[0]["lr"] = 3e-3
        if i == 9:
            for opt in (ours, theirs):  # an option the kernel call fixes, changed between steps
                opt.param_groups[0]["maximize"] = True
        _step(net, ours, grads)
        _step(twin, theirs, grads)
        assert _same(net, twin), f"step {i}"
    assert len(fallbacks) == 2 + 3  # the first step, the one without a gradient, and the 3 maximising ones
    state, ref = ours.state_dict(), theirs.state_dict()
    assert state["param_groups"] == ref["param_groups"]
    for key, value in ref["state"].items():
        assert all(th.equal(value[k], state["state"][key][k]) for k in value)


def test_fused_adam_load_state_dict_resumes_exactly():
    net, twin, ours, theirs = _pair()
    gen = th.Generator().manual_seed(2)
    batches = [[th.randn(p.shape, generator=gen) for p in net.parameters()] for _ in range(6)]
    for grads in batches[:3]:
        _step(net, ours, grads)
        _step(twin, theirs, grads)
    resumed_net = BatchedMLP(3, 7, [6], 2)
    resumed_net.load_state_dict(net.state_dict())
    resumed = FusedAdam(resumed_net.parameters(), lr=1e-2)
    resumed.load_state_dict(copy.deepcopy(theirs.state_dict()))  # Adam's own state dict: the same format
    for grads in batches[3:]:
        _step(resumed_net, resumed, grads)
        _step(twin, theirs, grads)
    assert _same(resumed_net, twin)


def test_fused_adam_closure_and_groups_use_adam_step():
    th.manual_seed(0)
    w = th.nn.Parameter(th.randn(4))
    opt = FusedAdam([w], lr=0.1)

    def closure() -> float:
        w.grad = th.ones(4)
        return float(w.grad.sum())

    loss = opt.step(closure)
    assert loss == 4.0 and opt._lists is not None
    opt.add_param_group({"params": [th.nn.Parameter(th.randn(2))]})
    assert opt._lists is None
    w.grad = th.ones(4)
    opt.step()
    assert opt._lists is None  # two groups: Adam.step every time


def test_fused_adam_hooks_once_and_copies():
    net, twin, ours, theirs = _pair()
    calls = []
    ours.register_step_pre_hook(lambda *_: calls.append("pre"))
    ours.register_step_post_hook(lambda *_: calls.append("post"))
    for _ in range(2):  # a fallback step (the first), then a fast one
        _step(net, ours, [th.ones_like(p) for p in net.parameters()])
    assert calls == ["pre", "post", "pre", "post"]  # not twice through Adam.step's own wrapper
    clone = copy.deepcopy(ours)  # Optimizer pickles only its state: the copy rebuilds its lists
    assert clone._lists is None
    clone.step()


def test_zero_grad_is_torchs():
    """``set_to_none`` (the default) drops every gradient; ``set_to_none=False`` zeroes them in place."""
    net, twin, ours, theirs = _pair()
    for model, opt in ((net, ours), (twin, theirs)):
        model(th.randn(3, 4, 7)).sum().backward()
        opt.step()
        model(th.randn(3, 4, 7)).sum().backward()
        kept = [p.grad for p in model.parameters()]
        opt.zero_grad(set_to_none=False)
        assert all(p.grad is g and not p.grad.any() for p, g in zip(model.parameters(), kept, strict=True))
        opt.zero_grad()
        assert all(p.grad is None for p in model.parameters())


def test_fused_adam_steps_a_transposed_gradient_as_its_contiguous_copy():
    """torch's fused CPU kernel misreads a non-contiguous gradient; FusedAdam makes it contiguous first (on
    its first step, through Adam.step, and on the fast path after it)."""
    th.manual_seed(2)
    a = th.nn.Parameter(th.randn(3, 64, 8))
    b = th.nn.Parameter(a.detach().clone())
    ours, plain = FusedAdam([a], lr=1.0), th.optim.Adam([b], lr=1.0, foreach=False)
    for _ in range(3):  # the first step (Adam.step), then the fast path
        g = th.randn(3, 8, 64).transpose(1, 2)
        a.grad, b.grad = g, g.contiguous()
        ours.step()
        plain.step()
        th.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
