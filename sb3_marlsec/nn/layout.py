"""How agents of different sizes sit in padded arrays, and MADDPG's policy head over 5-way movement logits.

MADDPG (Lowe et al. 2017) plays MPE's discrete movement through a Gumbel-softmax over the actor's
logits; the softmax vector itself is the MPE continuous action (``Box(0, 1, (5,))``). Agents that also
speak (``simple_reference``, ``simple_world_comm``'s leader) have a second categorical segment for the
message; each segment gets its own softmax.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

#: MPE's movement choices: no-op, -x, +x, -y, +y.
MOVE_DIM = 5


def segments_of(act_dim: int) -> tuple[int, ...]:
    """Categorical segments of an MPE continuous action: movement (5) then message, or one segment."""
    return (MOVE_DIM, act_dim - MOVE_DIM) if act_dim > MOVE_DIM else (act_dim,)


@dataclass(frozen=True)
class AgentLayout:
    """Static layout of agents in padded arrays.

    :param agents: agent ids, in the env's order.
    :param obs_dims: each agent's observation size.
    :param act_dims: each agent's action size.
    """

    agents: tuple[str, ...]
    obs_dims: tuple[int, ...]
    act_dims: tuple[int, ...]

    def __post_init__(self) -> None:
        if not (len(self.agents) == len(self.obs_dims) == len(self.act_dims)) or not self.agents:
            raise ValueError(f"inconsistent layout: {self}")

    @classmethod
    def from_spaces(
        cls, observation_spaces: Mapping[str, spaces.Space], action_spaces: Mapping[str, spaces.Space]
    ) -> AgentLayout:
        """The layout of Box-observation, Box-action agents (MPE with ``continuous_actions=True``)."""
        for agent, space in {**observation_spaces, **action_spaces}.items():
            if not (isinstance(space, spaces.Box) and len(space.shape) == 1):
                raise ValueError(f"MADDPG needs flat Box spaces; agent {agent!r} has {space}")
        agents = tuple(action_spaces)
        return cls(
            agents=agents,
            obs_dims=tuple(int(observation_spaces[a].shape[0]) for a in agents),
            act_dims=tuple(int(action_spaces[a].shape[0]) for a in agents),
        )

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def max_obs(self) -> int:
        return max(self.obs_dims)

    @property
    def max_act(self) -> int:
        return max(self.act_dims)

    @property
    def critic_dim(self) -> int:
        """Size of the centralised critic's input ``(o_1..o_N, a_1..a_N)``."""
        return sum(self.obs_dims) + sum(self.act_dims)

    def index(self, dims: tuple[int, ...], width: int) -> th.Tensor:
        """Positions of the real (unpadded) entries in a flattened ``[A * width]`` array."""
        return th.tensor([i * width + j for i, d in enumerate(dims) for j in range(d)], dtype=th.long)

    def segment_masks(self) -> th.Tensor:
        """``[S, A, max_act]`` booleans: entry of segment ``s`` of each agent (S = most segments)."""
        segs = [segments_of(d) for d in self.act_dims]
        masks = th.zeros(max(len(s) for s in segs), self.n_agents, self.max_act, dtype=th.bool)
        for a, seg in enumerate(segs):
            start = 0
            for s, size in enumerate(seg):
                masks[s, a, start : start + size] = True
                start += size
        return masks

    def pad_obs(self, obs: Mapping[str, np.ndarray], out: np.ndarray) -> np.ndarray:
        """Write each present agent's observation into row ``a`` of ``out`` (``[A, max_obs]``)."""
        for a, (agent, dim) in enumerate(zip(self.agents, self.obs_dims, strict=True)):
            if agent in obs:
                out[a, :dim] = obs[agent]
        return out

    def to_json(self) -> dict[str, Any]:
        return {"agents": list(self.agents), "obs_dims": list(self.obs_dims), "act_dims": list(self.act_dims)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> AgentLayout:
        return cls(tuple(data["agents"]), tuple(data["obs_dims"]), tuple(data["act_dims"]))


def segmented_softmax(logits: th.Tensor, masks: th.Tensor, *, fast: bool = False) -> th.Tensor:
    """Softmax of ``logits`` (``[A, B, max_act]``) within each segment; padded entries get 0.

    :param masks: ``[S, A, max_act]`` from :meth:`AgentLayout.segment_masks`.
    :param fast: the softmax written out (:func:`_softmax`; equal to ``torch.softmax`` up to rounding), for
        MADDPG's updates; teams keep ``torch.softmax`` so that their actions stay bit for bit as shipped.
    """
    softmax = _softmax if fast else _torch_softmax
    if masks.shape[0] == 1 and bool(masks.all()):  # one segment, no padding (simple_spread): plain softmax
        return softmax(logits)
    out = th.zeros_like(logits)
    neg_inf = th.finfo(logits.dtype).min
    for mask in masks:  # at most two segments
        m = mask.unsqueeze(1)
        if not bool(m.any()):
            continue
        part = softmax(th.where(m, logits, neg_inf))
        out = out + th.where(m, part, 0.0)
    return out


def _torch_softmax(x: th.Tensor) -> th.Tensor:
    return th.softmax(x, dim=-1)


#: The longest last dimension :class:`_ShortSoftmax` takes (where :func:`_last_dim_sum` is torch's order).
_SHORT = 5
#: Dtypes that torch's CPU sum accumulates in themselves (half types accumulate in float32, rounding once).
_EXACT_DTYPES = (th.float32, th.float64)


def _softmax(x: th.Tensor) -> th.Tensor:
    """Softmax over the last dimension, written out: on CPU ``torch.softmax`` over 5 logits is about 2x slower
    (forward and backward) than these three vectorised ops, and it runs twice in every MADDPG update. A
    contiguous float32/float64 input with up to :data:`_SHORT` entries goes through :class:`_ShortSoftmax`
    (the same numbers, about 1.3x faster again)."""
    if _short(x):
        return _ShortSoftmax.apply(x)
    e = (x - x.amax(dim=-1, keepdim=True).detach()).exp()
    return e / e.sum(dim=-1, keepdim=True)


def _short(x: th.Tensor) -> bool:
    """Whether :func:`_softmax` takes :class:`_ShortSoftmax` for ``x``."""
    return x.dim() > 0 and 0 < x.shape[-1] <= _SHORT and x.dtype in _EXACT_DTYPES and x.is_contiguous()


@th.no_grad()
def softmax_with_grad(x: th.Tensor) -> tuple[th.Tensor, Callable[[th.Tensor], th.Tensor]]:
    """:func:`_softmax` of ``x`` without a graph, and a function from an output gradient to the gradient
    with respect to ``x``: the numbers of autograd's backward through :func:`_softmax` (through
    :class:`_ShortSoftmax`'s backward where it takes one, else autograd's formulas for the written-out
    graph: ``a / b``: ``g / b`` and ``-g (a / b) / b`` summed over the broadcast entries; ``sum``:
    expanded; ``exp``: ``g e``), bit for bit (``tests/test_maddpg.py``). The returned function runs under
    its caller's grad mode (call it without a graph, as MADDPG's update does)."""
    if _short(x):
        y, saved = _short_softmax(x)
        return y, functools.partial(_short_softmax_grad, saved)
    e = (x - x.amax(dim=-1, keepdim=True)).exp()
    total = e.sum(dim=-1, keepdim=True)

    def grad_x(grad: th.Tensor) -> th.Tensor:
        grad_e = grad / total
        grad_total = (-grad * ((e / total) / total)).sum(dim=-1, keepdim=True)
        return grad_e.add_(grad_total.expand_as(e)) * e

    return e / total, grad_x


def _last_dim_sum(rows: tuple[th.Tensor, ...]) -> th.Tensor:
    """``torch.sum(-1)`` over a contiguous last dimension of 1 to :data:`_SHORT` entries, from the entries
    ``rows`` (each a whole tensor). Shorter than one vector, torch's CPU kernel (``row_sum`` in
    ``aten/src/ATen/native/cpu/SumKernel.cpp``) starts four running sums with entries 0-3, adds a fifth to the
    first, then adds the four in order; this repeats it (bit for bit, ``tests/test_maddpg.py``; 6-8 entries
    take another order)."""
    if not 0 < len(rows) <= _SHORT:
        raise ValueError(f"_last_dim_sum takes 1 to {_SHORT} entries, got {len(rows)}")
    acc = list(rows[:4])
    if len(rows) == 5:
        acc[0] = acc[0] + rows[4]
    return functools.reduce(operator.add, acc)


class _ShortSoftmax(th.autograd.Function):
    """The written-out softmax ``e / e.sum(-1)``, ``e = exp(x - max x)``, over a short last dimension,
    computed with the entries as the leading dimension: over 5 logits every op in the last-dimension layout
    broadcasts across rows of 5 (slow on CPU), while over whole ``[K, ...]`` rows it is plain vectorised
    arithmetic. The forward and the backward repeat autograd's formulas for that graph (``exp``: ``g e``;
    ``a / b``: ``g / b`` and ``-g (a / b) / b`` summed over the broadcast entries) in the same order, so
    values and gradients are bit for bit the autograd graph's (``tests/test_maddpg.py``): for a contiguous
    input (:func:`_softmax` checks); an upstream gradient in another layout takes autograd's own formulas
    in the input's layout. First-order only: a backward that builds a graph raises."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        y, saved = _short_softmax(x)
        ctx.save_for_backward(*saved)
        return y

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:
        if th.is_grad_enabled():  # create_graph=True: the saved tensors carry no graph back to x
            raise RuntimeError("the fast softmax's backward is first-order only: no create_graph=True")
        return _short_softmax_grad(ctx.saved_tensors, grad)


def _short_softmax(x: th.Tensor) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor, th.Tensor]]:
    """:class:`_ShortSoftmax`'s forward: the softmax and what its backward reads."""
    xt = x.movedim(-1, 0).contiguous()  # [K, ...]
    et = (xt - xt.amax(dim=0)).exp_()
    total = _last_dim_sum(et.unbind(0))
    yt = et / total
    return yt.movedim(0, -1).contiguous(), (et, total, yt)


def _short_softmax_grad(saved: Sequence[th.Tensor], grad: th.Tensor) -> th.Tensor:
    """:class:`_ShortSoftmax`'s backward from :func:`_short_softmax`'s saved tensors."""
    et, total, yt = saved
    if not grad.is_contiguous():  # autograd's own ops on the [..., K] tensors it would have saved
        e, y, s = et.movedim(0, -1).contiguous(), yt.movedim(0, -1).contiguous(), total.unsqueeze(-1)
        return (grad / s + (-grad * (y / s)).sum(dim=-1, keepdim=True)) * e
    gt = grad.movedim(-1, 0).contiguous()
    grad_total = _last_dim_sum(((-gt) * (yt / total)).unbind(0))
    return ((gt / total + grad_total) * et).movedim(0, -1).contiguous()


def gumbel_softmax(
    logits: th.Tensor, masks: th.Tensor, generator: th.Generator | None = None, *, fast: bool = False
) -> th.Tensor:
    """A Gumbel-softmax sample (temperature 1, as MADDPG's reference code) within each segment."""
    return segmented_softmax(gumbel_perturbed(logits, generator), masks, fast=fast)


def gumbel_perturbed(logits: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
    """``logits`` plus Gumbel noise ``-log(-log u)``, ``u`` uniform (drawn for ``logits``' shape from
    ``generator``; what :func:`gumbel_softmax` takes the softmax of)."""
    u = th.rand(logits.shape, generator=generator, dtype=logits.dtype).clamp_(1e-10, 1.0 - 1e-7)
    return logits - u.log_().neg_().log_()  # -log(-log u), in place


def agent_kind(agent: str) -> str:
    """An agent's kind: its name without a trailing ``_<n>`` (``adversary_0`` -> ``adversary``)."""
    stem, _, index = agent.rpartition("_")
    return stem if stem and index.isdigit() else agent


def kind_groups(agents: tuple[str, ...] | list[str]) -> list[int]:
    """Each agent's group for ``share_parameters``: kinds numbered in order of first appearance."""
    kinds = [agent_kind(a) for a in agents]
    order = list(dict.fromkeys(kinds))
    return [order.index(k) for k in kinds]
