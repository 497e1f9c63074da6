"""Networks for every agent at once: stacked per-agent parameters and grouped matmuls.

A :class:`BatchedMLP` holds ``n`` independent MLPs as tensors of shape ``[n, in, out]`` and evaluates all of
them with one ``torch.baddbmm`` per layer, so updating the actors and critics of all agents is one set of
tensor operations instead of a Python loop over agents. Agents whose inputs are smaller are zero-padded;
padded inputs meet weights that never receive a gradient, so each agent's network is exactly an MLP over
its own input.

Forward and backward are one :class:`torch.autograd.Function` (:class:`_BatchedMLPFunction`) whose ReLUs and
ReLU gradients run in place: the same operations as autograd's graph of ``baddbmm`` and ``relu`` (without
the narrow products below, the gradients are bit for bit autograd's, ``tests/test_maddpg.py``), without a
fresh ``[n, batch, hidden]`` buffer per ReLU and its gradient. At MADDPG's batch of 1024 the update is
bound by memory traffic, not arithmetic (measured on an Intel machine), so those buffers were a large
part of it (``benchmarks/maddpg_speed.py``).

A product whose result has fewer than 16 columns and at least 64 rows is computed transposed,
``(B^T A^T)^T`` (:func:`_bmm`, :func:`_affine`): on a batch of at least 64 an actor's logits, a
critic's Q and the actor loss's gradient through its action; and the weight gradient of such a layer
wherever its input has at least 64 units (its rows), whatever the batch. The same products, but MKL's batched
kernels are slow with few output columns: on this project's AMD EPYC machine (AVX2) a ``[3, 1024, 64] @
[3, 64, 1]`` product took 217 us, its transpose 59 us, a 64-column layer 296 us. The transposed form may sum
in another order, so its values can differ from the direct form's in the last float32 place; the
hand-written backward then matches autograd's graph of the direct products to rounding, not bit for bit
(``tests/test_maddpg.py``). A team's act and the exploration step (one row, ``n_envs`` rows) keep the
direct products, bit for bit. A transposed result is a view; the network's output then is a view
made inside the autograd Function, which torch refuses to modify in place (MADDPG never does).

MADDPG's update runs without autograd's graph: a critic's TD regression
(:meth:`BatchedMLP.squared_error_grad_`), the actor loss's way through the critic to the own action
(:meth:`BatchedMLP.tail_delta_grad`) and, where the actions are one segment without padding, the actor's
own forward and backward (:meth:`BatchedMLP.forward_with_tape`, :meth:`BatchedMLP.backward_grad_`; other
action layouts keep autograd from the own action back) call the same forward and backward
(:func:`_forward`, :func:`_backward`) directly and start from the gradient autograd would hand them,
computed by its formulas in its order, so their gradients are bit for bit ``loss.backward()``'s
(``tests/test_maddpg.py``). On the AMD EPYC machine the default 64x64 update at batch 1024 runs x1.096
faster this way than through autograd's graph with one torch thread, x1.103 with two.
"""

from __future__ import annotations

import functools
import itertools
import math
import operator
from collections.abc import Sequence
from typing import Any, NamedTuple

import torch as th
from torch import nn

#: a product ``[n, rows, k] @ [n, k, cols]`` runs transposed where ``cols < _NARROW``, ``rows >= _MIN_ROWS``
_NARROW = 16
_MIN_ROWS = 64


def _narrow(rows: int, cols: int) -> bool:
    """Whether a product with a ``rows x cols`` result runs transposed (few columns, many rows)."""
    return cols < _NARROW and rows >= _MIN_ROWS


def _bmm(a: th.Tensor, b: th.Tensor) -> th.Tensor:
    """``a @ b`` over the leading dimension; for a narrow result ``(b^T a^T)^T``, a transposed view (made
    contiguous, the default update was 2-4% slower in an A/B run: the copy cost more than it saved)."""
    if _narrow(a.shape[1], b.shape[2]):
        return b.transpose(1, 2).bmm(a.transpose(1, 2)).transpose(1, 2)
    return a.bmm(b)


def _affine(bias: th.Tensor, h: th.Tensor, weight: th.Tensor) -> th.Tensor:
    """``bias + h @ weight`` (``torch.baddbmm``); for a narrow result ``(bias^T + weight^T h^T)^T``, a
    transposed view."""
    if _narrow(h.shape[1], weight.shape[2]):
        out = th.baddbmm(bias.transpose(1, 2), weight.transpose(1, 2), h.transpose(1, 2))
        return out.transpose(1, 2)
    return th.baddbmm(bias, h, weight)


def _network_input(
    x: th.Tensor, input_relu: bool, delta: th.Tensor | None, delta_weight: th.Tensor | None
) -> th.Tensor:
    """The first layer's input: ``x`` (``+ delta @ delta_weight``, summed in ``x``'s memory), ReLU'd if asked
    (in place on that sum, which is this call's own; a new tensor for the caller's ``x``)."""
    if delta is None:
        return th.relu(x) if input_relu else x
    h = x.baddbmm_(delta, delta_weight)
    return h.relu_() if input_relu else h


def _forward(
    x: th.Tensor,
    input_relu: bool,
    delta: th.Tensor | None,
    delta_weight: th.Tensor | None,
    params: Sequence[th.Tensor],
) -> tuple[th.Tensor, list[th.Tensor]]:
    """The network on ``x`` (see :class:`_BatchedMLPFunction`) and each layer's input after its ReLU (what
    :func:`_backward` needs)."""
    n_layers = len(params) // 2
    h = _network_input(x, input_relu, delta, delta_weight)
    inputs = [h]  # each layer's input (after its ReLU), for the weight gradients and ReLU masks
    for layer in range(n_layers):
        h = _affine(params[2 * layer + 1], h, params[2 * layer])
        if layer < n_layers - 1:
            h.relu_()  # baddbmm's backward needs its inputs, not its output
            inputs.append(h)
    return h, inputs


def _backward(
    inputs: Sequence[th.Tensor],
    weights: Sequence[th.Tensor],
    grad: th.Tensor,
    input_relu: bool,
    need_params: Sequence[bool],
    need_input: bool,
) -> tuple[list[th.Tensor | None], th.Tensor | None]:
    """Autograd's formulas for ``baddbmm`` (``dW = h^T g``, ``db = sum g``, ``dh = g W^T``) and ``relu``
    (``threshold_backward`` on the ReLU's output, written into the freshly made ``dh``), from the output
    gradient ``grad`` down: ``(weight_0, bias_0, weight_1, ...)`` gradients where ``need_params`` asks (else
    ``None``), and the gradient with respect to the network's input (through its ReLU where ``input_relu``;
    ``None`` unless ``need_input``). A narrow layer's weight gradient is a transposed view (:func:`_bmm`)."""
    n_layers = len(weights)
    grads: list[th.Tensor | None] = [None] * (2 * n_layers)
    grad_x = None
    for layer in range(n_layers - 1, -1, -1):
        h = inputs[layer]
        if need_params[2 * layer]:
            grads[2 * layer] = _bmm(h.transpose(1, 2), grad)
        if need_params[2 * layer + 1]:
            grads[2 * layer + 1] = grad.sum(dim=1, keepdim=True)
        if layer == 0 and not need_input:
            break
        if grad.shape[2] == 1:  # a one-unit layer (a critic's Q): an outer product, the same products
            grad = grad * weights[layer].transpose(1, 2)
        else:
            # W^T made contiguous first: the same products, about 10% faster than a transposed operand
            grad = grad.bmm(weights[layer].transpose(1, 2).contiguous())
        if layer > 0 or input_relu:  # through the ReLU that made h, in place
            th.ops.aten.threshold_backward.grad_input(grad, h, 0.0, grad_input=grad)
        grad_x = grad
    return grads, grad_x


class _BatchedMLPFunction(th.autograd.Function):
    """``[relu] -> (baddbmm, relu)* -> baddbmm`` over stacked per-model weights, with a hand-written backward.

    Inputs: ``x`` ``[n, batch, in]``, ``input_relu`` (apply a ReLU to ``x`` first), ``delta`` and
    ``delta_weight`` (``None``, or the network's input is ``x + delta @ delta_weight``, computed in ``x``'s
    memory: ``x`` must be a tensor without a graph that its caller gives up), then ``weight_0, bias_0,
    weight_1, ...``. The backward (:func:`_backward`) repeats autograd's formulas for ``baddbmm`` and
    ``relu``, but writes the ReLU gradient into the freshly made ``dh`` instead of a new buffer.
    First-order only: a backward that builds a graph (``create_graph=True``, for a gradient penalty) raises,
    and ``torch.func`` is not supported; MADDPG needs neither.
    """

    @staticmethod
    def forward(
        ctx: Any,
        x: th.Tensor,
        input_relu: bool,
        delta: th.Tensor | None,
        delta_weight: th.Tensor | None,
        *params: th.Tensor,
    ) -> th.Tensor:
        h, inputs = _forward(x, input_relu, delta, delta_weight, params)
        ctx.input_relu = input_relu
        ctx.has_delta = delta is not None
        extra = (delta, delta_weight) if delta is not None else ()
        ctx.save_for_backward(*inputs, *params[0::2], *extra)
        return h

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> tuple[th.Tensor | None, ...]:
        if th.is_grad_enabled():  # create_graph=True: the in-place ReLU gradient below is not differentiable
            raise RuntimeError(
                "BatchedMLP's backward is first-order only: no create_graph=True (higher-order gradients)"
            )
        saved = ctx.saved_tensors
        if ctx.has_delta:
            saved, (delta, delta_weight) = saved[:-2], saved[-2:]
        n_layers = len(saved) // 2
        inputs, weights = saved[:n_layers], saved[n_layers:]
        needs = ctx.needs_input_grad
        grads, grad_x = _backward(
            inputs, weights, grad, ctx.input_relu, needs[4:], needs[0] or needs[2] or needs[3]
        )
        grad_delta = _bmm(grad_x, delta_weight.transpose(1, 2)) if needs[2] else None  # baddbmm's formulas
        grad_delta_weight = delta.transpose(1, 2).bmm(grad_x) if needs[3] else None
        return (grad_x if needs[0] else None, None, grad_delta, grad_delta_weight, *grads)


class Tape(NamedTuple):
    """A forward pass kept for :meth:`BatchedMLP.backward_grad_`: each layer's input (the network's input,
    then each hidden layer's output after its ReLU), and each agent's weights."""

    inputs: list[th.Tensor]
    weights: list[th.Tensor]


class BatchedMLP(nn.Module):
    """``n_models`` MLPs ``in_dim -> hidden... -> out_dim`` with ReLU, evaluated together.

    Initialised like ``torch.nn.Linear`` (uniform in ``±1/sqrt(fan_in)``), independently per model.

    :param n_models: number of independent networks (one per agent).
    :param in_dim: input size (the largest agent's, inputs padded with zeros).
    :param hidden: hidden layer sizes.
    :param out_dim: output size.
    """

    def __init__(self, n_models: int, in_dim: int, hidden: Sequence[int], out_dim: int) -> None:
        super().__init__()
        dims = [in_dim, *hidden, out_dim]
        self.n_models = n_models
        self.n_agents = n_models  # the networks evaluated (one per agent; GroupedMLP: agents share models)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(dims):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(th.empty(n_models, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(th.empty(n_models, 1, fan_out).uniform_(-bound, bound)))
        # (weight, bias) per layer as a plain tuple for the forward pass: indexing or slicing a ParameterList
        # costs tens of microseconds a call (a team's act is three tiny layers). The same Parameter objects,
        # so ``load_state_dict`` (in place) and ``requires_grad_`` reach them.
        self._layers = tuple(zip(self.weights, self.biases, strict=True))
        self._params = (*self.weights, *self.biases)  # self.parameters()' order, without its module walk

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``x``: ``[n_models, batch, in_dim]`` (or ``[batch, in_dim]``, shared by all models)."""
        return self._run(self._per_agent(x), self._agent_layers(self._layers), input_relu=False)

    def _per_agent(self, x: th.Tensor) -> th.Tensor:
        """``x`` as ``[n_agents, batch, in_dim]``: a ``[batch, in_dim]`` input expanded, shared by all."""
        return x.unsqueeze(0).expand(self.n_agents, -1, -1) if x.dim() == 2 else x

    def first(self, x: th.Tensor) -> th.Tensor:
        """The first layer's pre-activation ``x W_0 + b_0`` (``[n_models, batch, hidden_0]``)."""
        ((weight, bias),) = self._agent_layers(self._layers[:1])
        return _affine(bias, self._per_agent(x), weight)

    def tail(
        self, pre: th.Tensor, delta: th.Tensor | None = None, delta_weight: th.Tensor | None = None
    ) -> th.Tensor:
        """The rest of the network from the first layer's pre-activation ``pre`` (plus ``delta @
        delta_weight``, ``[n, batch, k] @ [n, k, hidden_0]``, where given).

        Splitting here lets a caller change part of the first layer's input cheaply: MADDPG's actor loss
        adds ``(a_i - a_i^buffer) W_0[a_i]`` to the critic's pre-activation on the buffer's joint action.
        With a ``delta`` the sum is made in ``pre``'s own memory (and its ReLU too): ``pre`` is overwritten,
        so it must be a tensor without a graph that the caller does not need again.
        """
        if (delta is None) != (delta_weight is None):
            raise ValueError("tail: pass delta and delta_weight together, or neither")
        if delta is not None and pre.requires_grad:  # the only caller that passes _run a delta
            raise ValueError("tail: with a delta, pre is overwritten and must not require a gradient")
        if len(self._layers) == 1:
            return pre if delta is None else pre.baddbmm_(delta, delta_weight)
        return self._run(
            pre, self._agent_layers(self._layers[1:]), input_relu=True, delta=(delta, delta_weight)
        )

    @th.no_grad()
    def squared_error_grad_(
        self, x: th.Tensor, target: th.Tensor, weight: th.Tensor | None = None
    ) -> th.Tensor:
        """The gradient of the regression loss ``sum_i w_i mean_b (f_i(x)_b - target_ib)^2`` accumulated into
        each parameter's ``grad``, as ``loss.backward()`` would, but computed directly: no autograd graph,
        the same formulas in autograd's order (``mean``: ``g / batch``; ``pow``: ``g * (2 d)``; then
        :func:`_backward`), so the gradients are bit for bit autograd's (``tests/test_maddpg.py``).

        A critic's TD regression is a plain function of its own parameters, so its update needs none of the
        engine's bookkeeping: a 64x64 critic's regression took 697 -> 355 us at batch 8 and 3447 -> 3076 us
        at batch 1024 (one thread, the AMD EPYC machine; the whole update about 2.6% faster).

        :param x: ``[n_agents, batch, in_dim]`` (or ``[batch, in_dim]``, shared by all).
        :param target: ``[n_agents, batch]`` regression targets (no gradient).
        :param weight: ``[n_agents]`` loss weights (``None``: all 1).
        :return: each agent's mean squared error, ``[n_agents]``.
        """
        out, tape = self.forward_with_tape(x)
        diff = out.squeeze(-1) - target
        mse = diff.pow(2).mean(dim=1)
        coef = (
            th.ones(self.n_agents, 1, dtype=diff.dtype, device=diff.device)
            if weight is None
            else weight.unsqueeze(1)
        )
        self.backward_grad_(tape, ((coef / diff.shape[1]) * (2.0 * diff)).unsqueeze(-1))  # autograd's order
        return mse

    @th.no_grad()
    def forward_with_tape(self, x: th.Tensor) -> tuple[th.Tensor, Tape]:
        """:meth:`forward` without an autograd graph, and what :meth:`backward_grad_` needs from it."""
        layers = self._agent_layers(self._layers)
        out, inputs = _forward(self._per_agent(x), False, None, None, [t for layer in layers for t in layer])
        return out, Tape(inputs, [w for w, _ in layers])

    @th.no_grad()
    def backward_grad_(self, tape: Tape, grad: th.Tensor) -> None:
        """The gradient of ``sum(out * grad)`` for :meth:`forward_with_tape`'s ``out``, accumulated into each
        parameter's ``grad`` that requires one (as ``out.backward(grad)`` would, bit for bit: the same
        :func:`_backward`, gradients stored in the parameters' layout)."""
        own = [t for layer in self._layers for t in layer]
        grads, _ = _backward(
            tape.inputs, tape.weights, grad, False, [p.requires_grad for p in own], need_input=False
        )
        for param, g in zip(own, grads, strict=True):
            if g is None:
                continue
            g = self._model_grad(g)
            if param.grad is None:
                # in the parameter's layout, as autograd's accumulation makes it (a narrow layer's weight
                # gradient is a transposed view; the clipping's sums round by the layout)
                param.grad = g.contiguous()
            else:
                param.grad.add_(g)

    @th.no_grad()
    def tail_delta_grad(
        self, pre: th.Tensor, delta: th.Tensor, delta_weight: th.Tensor, grad_out: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`tail` with a ``delta``, and the gradient of ``sum(out * grad_out)`` with respect to
        ``delta`` (autograd's formulas, bit for bit), computed directly: no graph, no parameter gradients.

        MADDPG's actor loss reaches the actors only through ``delta`` (their actions), so the critic needs no
        graph there. ``pre`` is overwritten, as in :meth:`tail`.

        :return: the output ``[n, batch, out_dim]`` and ``d/d delta`` ``[n, batch, k]``.
        """
        if pre.requires_grad:
            raise ValueError("tail_delta_grad: pre is overwritten and must not require a gradient")
        layers = self._agent_layers(self._layers[1:])
        if not layers:  # no hidden layer: out = pre + delta @ delta_weight (baddbmm_'s backward)
            return pre.baddbmm_(delta, delta_weight), grad_out.bmm(delta_weight.transpose(1, 2))
        out, inputs = _forward(pre, True, delta, delta_weight, [t for layer in layers for t in layer])
        _, grad_x = _backward(
            inputs, [w for w, _ in layers], grad_out, True, [False] * (2 * len(layers)), need_input=True
        )
        return out, _bmm(grad_x, delta_weight.transpose(1, 2))

    def _agent_layers(self, layers: tuple[tuple[nn.Parameter, nn.Parameter], ...]) -> tuple[Any, ...]:
        """Each agent's (weight, bias) per layer: here the models' own (GroupedMLP gathers its groups')."""
        return layers

    def _model_grad(self, grad: th.Tensor) -> th.Tensor:
        """A parameter's gradient from the per-agent one (:meth:`_agent_layers`' backward): the same here."""
        return grad

    def unshared(self) -> BatchedMLP:
        """The per-agent networks as a plain ``BatchedMLP`` (this one; :class:`GroupedMLP` makes a copy)."""
        return self

    @staticmethod
    def _run(
        x: th.Tensor,
        layers: tuple[tuple[nn.Parameter, nn.Parameter], ...],
        *,
        input_relu: bool,
        delta: tuple[th.Tensor | None, th.Tensor | None] = (None, None),
    ) -> th.Tensor:
        params = [t for layer in layers for t in layer]
        if th.is_grad_enabled() and (
            x.requires_grad
            or (delta[0] is not None and (delta[0].requires_grad or delta[1].requires_grad))
            or any(p.requires_grad for p in params)
        ):
            return _BatchedMLPFunction.apply(x, input_relu, *delta, *params)
        # no graph to build (a team's act, targets): the same operations, every ReLU in place
        h = _network_input(x, input_relu, *delta)
        # every layer has the batch's rows: a team's act (one row) takes baddbmm itself, without the check
        affine = _affine if h.shape[1] >= _MIN_ROWS else th.baddbmm
        for i, (weight, bias) in enumerate(layers):
            h = affine(bias, h, weight)
            if i < len(layers) - 1:
                h.relu_()
        return h

    def per_model_grad_norm_clip_(self, max_norm: float) -> None:
        """Clip each model's gradient to L2 norm ``max_norm`` separately (as a per-agent optimiser would)."""
        grads = [p.grad for p in self._params if p.grad is not None]
        if not grads:
            return
        # every gradient is [n_models, rows, cols]; summed in parameters()' order (the bits depend on it)
        sq = functools.reduce(operator.add, (s.sum(dim=(1, 2)) for s in th._foreach_pow(grads, 2)))
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0).view(-1, 1, 1)
        th._foreach_mul_(grads, [scale] * len(grads))


class GroupedMLP(BatchedMLP):
    """MLPs shared within groups of agents (parameter sharing: Gupta et al. 2017, "Cooperative Multi-Agent
    Control Using Deep Reinforcement Learning", Sec. 3; Terry et al. 2020, "Revisiting Parameter Sharing in
    Multi-Agent Deep Reinforcement Learning"), with :class:`BatchedMLP`'s interface over agents.

    It holds one model per group (``[n_groups, in, out]`` parameters) and evaluates agent ``i`` with its
    group's, ``model_of[i]``: the forward pass gathers every agent's parameters (``index_select``, whose
    backward sums the agents' gradients into their group's), so inputs and outputs are ``[n_agents, batch,
    dim]`` exactly as for a per-agent ``BatchedMLP``. :meth:`unshared` makes that per-agent ``BatchedMLP``
    (for a frozen team).

    :param model_of: each agent's group index (``0..n_groups - 1``, every group used).
    :param in_dim: input size.
    :param hidden: hidden layer sizes.
    :param out_dim: output size.
    """

    def __init__(self, model_of: Sequence[int], in_dim: int, hidden: Sequence[int], out_dim: int) -> None:
        n_groups = max(model_of) + 1
        if sorted(set(model_of)) != list(range(n_groups)):
            raise ValueError(f"model_of must use every group 0..{n_groups - 1}, got {list(model_of)}")
        super().__init__(n_groups, in_dim, hidden, out_dim)
        self.register_buffer("model_of", th.tensor(list(model_of), dtype=th.long), persistent=False)
        self.n_agents = len(model_of)

    def _agent_layers(self, layers: tuple[tuple[nn.Parameter, nn.Parameter], ...]) -> tuple[Any, ...]:
        return tuple((w.index_select(0, self.model_of), b.index_select(0, self.model_of)) for w, b in layers)

    def _model_grad(self, grad: th.Tensor) -> th.Tensor:
        """Each group's gradient, the sum of its agents' (``index_select``'s backward: ``index_add_`` into
        zeros, in the agents' order)."""
        return grad.new_zeros((self.n_models, *grad.shape[1:])).index_add_(0, self.model_of, grad)

    def unshared(self) -> BatchedMLP:
        """A per-agent :class:`BatchedMLP`: each agent a copy of its group's parameters (a new module)."""
        weights = list(self.weights)
        hidden = [w.shape[2] for w in weights[:-1]]
        out = BatchedMLP(self.n_agents, weights[0].shape[1], hidden, weights[-1].shape[2])
        with th.no_grad():
            for dst, src in zip(out.parameters(), self.parameters(), strict=True):
                dst.copy_(src.index_select(0, self.model_of))
        return out


def make_mlp(
    model_of: list[int], shared: bool, in_dim: int, hidden: tuple[int, ...], out_dim: int
) -> BatchedMLP:
    """Every agent's network: one per group of ``model_of`` if ``shared``, else one per agent."""
    if shared:
        return GroupedMLP(model_of, in_dim, hidden, out_dim)
    return BatchedMLP(len(model_of), in_dim, hidden, out_dim)
