"""MADDPG's hyperparameters (:class:`MADDPGConfig`) and the precision of its update's matrix products."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any

import torch as th

from sb3_marlsec.hyperparams import check_value_types

#: oneDNN's float32 matmul precision (``torch.backends.mkldnn.matmul.fp32_precision``) for each choice
_ONEDNN_PRECISION = {"highest": "ieee", "medium": "bf16"}
#: :attr:`MADDPGConfig.matmul_precision`'s choices (:func:`torch.set_float32_matmul_precision`'s names)
MATMUL_PRECISIONS = tuple(_ONEDNN_PRECISION)


@contextlib.contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    """CPU float32 matrix products at ``precision`` (:data:`MATMUL_PRECISIONS`) inside the block: oneDNN's
    ``torch.backends.mkldnn.matmul.fp32_precision`` (``"medium"``: ``"bf16"``), restored exactly after it,
    whatever ends the block; nothing is set where the products already run at it (``"none"``: torch's
    default, float32). Process-wide while it lasts (torch's setting is global)."""
    if precision not in _ONEDNN_PRECISION:
        raise ValueError(f"matmul precision must be one of {list(MATMUL_PRECISIONS)}, got {precision!r}")
    backend = th.backends.mkldnn.matmul
    previous, wanted = backend.fp32_precision, _ONEDNN_PRECISION[precision]
    if previous == wanted or (precision == "highest" and previous == "none"):
        yield
        return
    try:
        backend.fp32_precision = wanted
        yield
    finally:
        backend.fp32_precision = previous


def bf16_products_available() -> bool:
    """Whether oneDNN runs float32 products on bfloat16 inputs on this CPU (AVX512-BF16 or AMX): where it
    does not, ``matmul_precision="medium"`` leaves the products float32 (torch's own fallback)."""
    return th.backends.mkldnn.is_available() and bool(th.ops.mkldnn._is_mkldnn_bf16_supported())


@dataclass(frozen=True)
class MADDPGConfig:
    """MADDPG hyperparameters (defaults: the original paper's, Lowe et al. 2017, App. ``openai/maddpg``).

    :param learning_rate: Adam step size of actors and critics.
    :param gamma: discount.
    :param batch_size: transitions per update.
    :param net_arch: hidden sizes of actors and critics.
    :param critic_net_arch: hidden sizes of the critics if they differ from the actors' (SB3's ``qf``
        against ``pi``); ``None``: ``net_arch``. The critics are most of an update's arithmetic (twin critics
        and their targets: about four fifths of it at 128x128), so a smaller critic is the cheaper knob.
    :param tau: soft target update rate.
    :param train_freq: env steps (summed over parallel envs) between updates.
    :param gradient_steps: updates each time.
    :param buffer_size: replay capacity.
    :param learning_starts: env steps before the first update.
    :param max_grad_norm: per-agent gradient norm clip.
    :param actor_reg: weight of the squared-logit regulariser on the actor (reference code: 1e-3).
    :param n_envs: parallel envs stepped in lockstep (one batched actor call for all).
    :param local_critic: agents trained with a decentralised critic ``Q_i(o_i, a_i)`` instead (DDPG, the
        baseline of Lowe et al. 2017, Sec. 5 and Table 4, e.g. a DDPG adversary against MADDPG agents):
        their critic's first layer keeps zero weights on every other agent's observation and action.
    :param twin_critics: two critics per agent, the TD target from the smaller of the two target critics
        and the actor trained on the first (MATD3: Ackermann et al. 2019, after TD3's clipped double-Q,
        Fujimoto et al. 2018, Eq. 10), against the critic's overestimation.
    :param policy_delay: critic updates per actor and target update (TD3's delayed policy update; 1: every
        update, as MADDPG).
    :param share_parameters: one actor and one critic (and their targets) for each kind of agent, the
        name without its ``_<n>`` (parameter sharing, Gupta et al. 2017, Sec. 3; Terry et al. 2020):
        simple_spread's three agents share one, simple_adversary's two cooperating agents one and its
        adversary its own. Each update then learns from every agent of a kind. Every critic reads its own
        agent first: ``Q(o_i, o_-i, a_i, a_-i)``, the others in the env's order (as MPE lists other agents
        in an observation). Losses are averaged over the agents of a kind.
    :param team_from_target: the team (:attr:`MADDPG.team`: evaluation, best checkpoint, zoo export) is the
        target actor, the Polyak average of the actor's recent weights (rate ``tau``), not the last actor.
    :param critic_state: the centralised critics also read the world's physical state (every entity's
        position, every movable entity's velocity, no messages: :func:`~sb3_marlsec.envs.state.world_state`),
        which Lowe et al.
        2017 (Sec. 4.1) allow in ``Q_i(x, a_1..a_N)``: "x could consist of the observations of all agents
        ... however, we could also include additional state information if available". simple_adversary's
        observations hold no velocity, so a critic of observations alone cannot tell an agent that is
        settling on a landmark from one that is about to overshoot it. Training only: the actors, and so
        the team, still read their own observations. MPE envs only.
    :param matmul_precision: the precision of the update's float32 matrix products on CPU (oneDNN's
        ``torch.backends.mkldnn.matmul.fp32_precision``, set for :meth:`MADDPG.train_step` only):
        ``"highest"``, full float32; ``"medium"``, the inputs of the products that torch hands to oneDNN (all
        but the smallest: every one of an update at batch 1024) rounded to bfloat16 and summed in float32,
        on a CPU's bfloat16 units (AMX, AVX512-BF16), as mixed-precision training does (Kalamkar et al. 2019,
        "A Study of BFLOAT16 for Deep Learning Training"). Values, gradients and optimiser state stay float32
        tensors; collection, evaluation and the team act in float32 either way. Where oneDNN has no
        bfloat16 support torch keeps float32, and where it only emulates it ``"medium"`` can be slower.
    """

    learning_rate: float = 1e-2
    gamma: float = 0.95
    batch_size: int = 1024
    net_arch: tuple[int, ...] = (64, 64)
    critic_net_arch: tuple[int, ...] | None = None
    tau: float = 0.01
    train_freq: int = 100
    gradient_steps: int = 1
    buffer_size: int = 1_000_000
    learning_starts: int = 25_600
    max_grad_norm: float = 0.5
    actor_reg: float = 1e-3
    n_envs: int = 8
    local_critic: tuple[str, ...] = ()
    twin_critics: bool = False
    policy_delay: int = 1
    share_parameters: bool = False
    team_from_target: bool = False
    critic_state: bool = False
    matmul_precision: str = "highest"

    def __post_init__(self) -> None:
        for name in ("batch_size", "train_freq", "gradient_steps", "buffer_size", "n_envs", "policy_delay"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("twin_critics", "share_parameters", "team_from_target", "critic_state"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.matmul_precision not in MATMUL_PRECISIONS:
            raise ValueError(
                f"matmul_precision must be one of {list(MATMUL_PRECISIONS)}, got {self.matmul_precision!r}"
            )
        if not 0 < self.gamma <= 1 or not 0 < self.tau <= 1 or self.learning_rate <= 0:
            raise ValueError(f"need 0 < gamma <= 1, 0 < tau <= 1, learning_rate > 0; got {self}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MADDPGConfig:
        """Build from plain data (YAML), naming unknown keys."""
        valid = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - valid)
        if unknown:
            raise ValueError(f"unknown MADDPG hyperparameter(s) {unknown}; valid: {sorted(valid)}")
        check_value_types(data, {f.name: f.default for f in fields(cls)}, "MADDPG hyperparameter")
        values = dict(data)
        for key in ("net_arch", "critic_net_arch"):
            if key not in values or (key == "critic_net_arch" and values[key] is None):
                continue
            sizes = values[key]
            if not isinstance(sizes, list | tuple) or not all(
                isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in sizes
            ):
                raise ValueError(f"{key} must be a list of layer sizes >= 1, e.g. [64, 64]; got {sizes!r}")
            values[key] = tuple(sizes)
        if "local_critic" in values:
            names = values["local_critic"] or ()
            if not isinstance(names, str | list | tuple) or not all(isinstance(a, str) for a in names):
                raise ValueError(f"local_critic must be an agent name or a list of them, got {names!r}")
            values["local_critic"] = (names,) if isinstance(names, str) else tuple(names)
        return cls(**values)
