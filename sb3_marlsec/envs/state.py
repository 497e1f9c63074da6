"""Exact snapshots of an MPE env's state, for the white-box counterfactual branch (the paper's Eq. 14).

``snapshot(env)`` records everything an MPE step reads or writes (entity positions, velocities and
messages; the AEC bookkeeping; the parallel wrapper's live agents; the RNG); ``restore(env, snap)``
puts it back, so that stepping, restoring and stepping again gives bit for bit what one step gives.
A full ``copy.deepcopy`` of the wrapped env is ~4 ms and loses the AEC wrapper state; this is cheap.

Envs that snapshot themselves (``snapshot_state()`` / ``restore_state(snap)``, as ``smax_3m`` does: its
JAX state is immutable, so a snapshot is a few references) are dispatched to their own methods.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv

_RAW_FIELDS = (
    "agents",
    "rewards",
    "_cumulative_rewards",
    "terminations",
    "truncations",
    "infos",
    "steps",
    "agent_selection",
    "current_actions",
)


@dataclass(frozen=True)
class EnvSnapshot:
    """The state of an MPE env at one moment (see :func:`snapshot`)."""

    entities: tuple[tuple[np.ndarray, np.ndarray, np.ndarray | None], ...]
    raw: dict[str, Any]
    selector: dict[str, Any]
    rng: dict[str, Any]
    parallel_agents: list[str]


def check_snapshots(env: ParallelEnv) -> None:
    """Raise ``ValueError`` unless :func:`snapshot` supports ``env``."""
    if not hasattr(env, "snapshot_state"):
        _raw(env)


def _raw(env: ParallelEnv) -> Any:
    raw = env.unwrapped
    if getattr(raw, "world", None) is None or not hasattr(env, "aec_env"):
        raise ValueError(
            f"state snapshots need a PettingZoo MPE parallel env (make_env); got {type(env).__name__} "
            f"over {type(raw).__name__}"
        )
    return raw


def _copy_or_none(state: Any, name: str) -> np.ndarray | None:
    value = getattr(state, name, None)
    return None if value is None else np.array(value, copy=True)


def snapshot(env: ParallelEnv) -> Any:
    """Record the full state of an MPE ``env`` from :func:`~sb3_marlsec.envs.make_env` (or of an env that
    snapshots itself)."""
    if hasattr(env, "snapshot_state"):
        return env.snapshot_state()
    raw = _raw(env)
    entities = tuple(
        (np.array(e.state.p_pos, copy=True), np.array(e.state.p_vel, copy=True), _copy_or_none(e.state, "c"))
        for e in raw.world.entities
    )
    return EnvSnapshot(
        entities=entities,
        raw={name: copy.deepcopy(getattr(raw, name)) for name in _RAW_FIELDS},
        selector=copy.deepcopy(vars(raw._agent_selector)),
        rng=copy.deepcopy(raw.np_random.bit_generator.state),
        parallel_agents=list(env.agents),
    )


def restore(env: ParallelEnv, snap: Any) -> None:
    """Put ``env`` back into the state ``snap`` recorded."""
    if hasattr(env, "restore_state"):
        env.restore_state(snap)
        return
    raw = _raw(env)
    for entity, (pos, vel, comm) in zip(raw.world.entities, snap.entities, strict=True):
        entity.state.p_pos = pos.copy()
        entity.state.p_vel = vel.copy()
        if comm is not None:  # landmarks have no message
            entity.state.c = comm.copy()
    for name, value in snap.raw.items():
        setattr(raw, name, copy.deepcopy(value))
    vars(raw._agent_selector).update(copy.deepcopy(snap.selector))
    raw.np_random.bit_generator.state = copy.deepcopy(snap.rng)
    env.agents = list(snap.parallel_agents)


def world_state_dim(env: ParallelEnv) -> int:
    """Size of :func:`world_state` for an MPE ``env``: 2-D positions of every entity and velocities of every
    movable one."""
    world = _raw(env).world
    return sum(e.state.p_pos.size + (e.state.p_vel.size if e.movable else 0) for e in world.entities)


def world_state(env: ParallelEnv, out: np.ndarray) -> np.ndarray:
    """Write the MPE world's physical state into ``out`` (``[world_state_dim(env)]``): every entity's
    absolute position (agents, then landmarks), then every movable entity's velocity.

    What an agent's observation may lack (simple_adversary's observations carry no velocity at all), for a
    centralised critic that is given "additional state information" beside the observations (Lowe et al.
    2017, Sec. 4.1: ``x`` may hold more than ``(o_1, ..., o_N)``). Never an actor's input.
    """
    entities = _raw(env).world.entities
    values = [e.state.p_pos for e in entities] + [e.state.p_vel for e in entities if e.movable]
    out[:] = np.concatenate(values)
    return out
