"""Networks for every agent at once: stacked per-agent parameters and grouped matmuls.

A :class:`BatchedMLP` holds ``n`` independent MLPs as tensors of shape ``[n, in, out]`` and evaluates all of
them with one ``torch.baddbmm`` per layer, so updating the actors and critics of all agents is one set of
tensor operations instead of a Python loop over agents (issue: batched MADDPG). Agents whose inputs are
smaller are zero-padded; padded inputs meet weights that never receive a gradient, so each agent's
network is exactly an MLP over its own input.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch as th
from torch import nn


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

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``x``: ``[n_models, batch, in_dim]`` (or ``[batch, in_dim]``, shared by all models)."""
        return self.tail(self.first(x))

    def first(self, x: th.Tensor) -> th.Tensor:
        """The first layer's pre-activation ``x W_0 + b_0`` (``[n_models, batch, hidden_0]``)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n_models, -1, -1)
        weight, bias = self._layers[0]
        return th.baddbmm(bias, x, weight)

    def tail(self, pre: th.Tensor) -> th.Tensor:
        """The rest of the network from the first layer's pre-activation ``pre``.

        Splitting here lets a caller change part of the first layer's input cheaply: MADDPG's actor loss
        adds ``(a_i - a_i^buffer) W_0[a_i]`` to the critic's pre-activation on the buffer's joint action.
        """
        x = pre
        for weight, bias in self._layers[1:]:
            x = th.baddbmm(bias, th.relu(x), weight)
        return x

    def per_model_grad_norm_clip_(self, max_norm: float) -> None:
        """Clip each model's gradient to L2 norm ``max_norm`` separately (as a per-agent optimiser would)."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:
            return
        sq = sum(g.pow(2).reshape(self.n_models, -1).sum(dim=1) for g in grads)
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
