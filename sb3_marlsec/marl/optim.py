"""Adam for MADDPG's batched update: ``torch.optim.Adam(fused=True)`` with its per-step bookkeeping done once.

Every ``Adam.step`` gathers its parameters, gradients and states into lists and groups them by device and
dtype before it calls one fused kernel (``torch._fused_adam_``): about 0.2 ms of Python per step on this
machine, a few percent of a MADDPG update at batch 1024 (two steps per update). :class:`FusedAdam` keeps those
lists after its first step and calls the same kernel with the same arguments, so every number is bit for bit
``Adam``'s (``tests/test_optim.py``). Anything else (several groups, ``amsgrad``, weight decay, a parameter
without a gradient, a ``GradScaler``, a closure) goes through ``Adam.step`` itself.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch as th

_Lists = tuple[list[th.Tensor], list[th.Tensor], list[th.Tensor], list[th.Tensor]]


class FusedAdam(th.optim.Adam):
    """``torch.optim.Adam(params, lr=lr, fused=True)`` (Kingma & Ba 2015, Algorithm 1), with the same state
    dict, whose steps after the first skip ``Adam.step``'s regrouping of its tensors.

    :param params: the parameters (one group).
    :param lr: step size.
    """

    def __init__(self, params: Iterable[th.Tensor], lr: float) -> None:
        self._lists: _Lists | None = None
        super().__init__(params, lr=lr, fused=True)

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        super().add_param_group(param_group)
        self._lists = None

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        self._lists = None  # the state tensors were replaced

    def __setstate__(self, state: dict[str, Any]) -> None:  # copy.deepcopy, pickle
        super().__setstate__(state)
        self._lists = None

    @th.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """One Adam step. A gradient not laid out contiguously (a transposed view) is made contiguous first:
        torch 2.13's fused CPU kernel reads such a gradient as if it were contiguous (one step at lr 1 was
        off by up to 2.0 against the same gradient copied), which autograd never hands it but a
        gradient set by hand can be."""
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is not None and not p.grad.is_contiguous():
                    p.grad = p.grad.contiguous()
        lists = self._lists
        grads = None if lists is None else [p.grad for p in lists[0]]
        if closure is not None or grads is None or not self._plain() or any(g is None for g in grads):
            loss = _adam_step(self, closure)
            self._lists = self._gather()
            return loss
        params, exp_avgs, exp_avg_sqs, steps = lists
        group = self.param_groups[0]
        beta1, beta2 = group["betas"]
        th._foreach_add_(steps, 1)  # what Adam's fused path does, in its order
        th._fused_adam_(
            params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=group["eps"],
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )
        return None

    def zero_grad(self, set_to_none: bool = True) -> None:
        """``Optimizer.zero_grad``; with ``set_to_none`` (the default) each ``grad`` is set to ``None``
        directly, without torch's per-call profiler record."""
        if not set_to_none:
            super().zero_grad(set_to_none)
            return
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None

    def _plain(self) -> bool:
        """One group with the options the kernel call above passes (checked every step: they may change)."""
        if len(self.param_groups) != 1:
            return False
        group = self.param_groups[0]
        return not (
            group["amsgrad"]
            or group["maximize"]
            or group["weight_decay"]
            or group["capturable"]
            or group["differentiable"]
            or group.get("decoupled_weight_decay", False)
            or isinstance(group["betas"][0], th.Tensor)
            or isinstance(group["betas"][1], th.Tensor)
            or getattr(self, "grad_scale", None) is not None  # a GradScaler's
            or getattr(self, "found_inf", None) is not None
        )

    def _gather(self) -> _Lists | None:
        """The lists for the kernel, or ``None`` where this configuration needs ``Adam.step``."""
        if not self._plain():
            return None
        params = list(self.param_groups[0]["params"])
        if len({(p.device, p.dtype) for p in params}) != 1:
            return None
        states = [self.state.get(p, {}) for p in params]
        if not all("exp_avg" in s for s in states):  # a parameter that has never had a gradient
            return None
        return (
            params,
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [s["step"] for s in states],
        )


def _adam_step(optimizer: FusedAdam, closure: Callable[[], float] | None) -> float | None:
    """``Adam.step`` itself, without the hooks wrapper torch puts on it (``FusedAdam.step``'s runs them)."""
    step = th.optim.Adam.step
    return (step.__wrapped__ if getattr(step, "hooked", False) else step)(optimizer, closure)
