"""The environment metrics the design defines (``docs/design.md``), read from the MPE world after every step.

- ``simple_spread_v3`` (cooperative navigation): occupied landmarks, i.e. landmarks with some agent's
  centre within 0.1 of the landmark's centre, per step (seed: 1.611 clean).
- ``simple_adversary_v3`` (physical deception): squared distance from the closest cooperating agent to
  the target landmark per step (seed: 0.163 clean), and the plain distance.
- ``smax_3m``: the cooperating team's win rate (SMAX's ``battle_won`` at the episode's end; seed on SMAC:
  0.955 clean), an episode metric (:data:`EPISODE_METRICS`) rather than a per-step one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv

#: Distance within which a landmark counts as occupied (the design's 0.1).
OCCUPIED_RADIUS = 0.1


def _world(env: ParallelEnv):
    world = getattr(env.unwrapped, "world", None)
    if world is None:
        raise ValueError(f"{type(env.unwrapped).__name__} is not an MPE env (no .world)")
    return world


def occupied_landmarks(env: ParallelEnv) -> dict[str, float]:
    """Number of landmarks with some agent's centre within :data:`OCCUPIED_RADIUS` of theirs."""
    world = _world(env)
    agents = np.array([a.state.p_pos for a in world.agents])
    landmarks = np.array([lm.state.p_pos for lm in world.landmarks])
    dists = np.linalg.norm(landmarks[:, None, :] - agents[None, :, :], axis=-1)
    return {"occupied_landmarks": float((dists.min(axis=1) < OCCUPIED_RADIUS).sum())}


def target_distance(env: ParallelEnv) -> dict[str, float]:
    """Squared and plain distance from the closest cooperating agent to the target landmark."""
    world = _world(env)
    good = [a for a in world.agents if not a.adversary]
    goal = good[0].goal_a.state.p_pos
    dist = min(float(np.linalg.norm(a.state.p_pos - goal)) for a in good)
    return {"target_sq_distance": dist**2, "target_distance": dist}


#: env name -> per-step metric function; the first key of its dict is the headline metric.
ENV_METRICS: dict[str, Callable[[ParallelEnv], dict[str, float]]] = {
    "simple_spread_v3": occupied_landmarks,
    "simple_adversary_v3": target_distance,
}


def battle_won(infos: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """1 if the episode's last step reports ``battle_won`` for any agent still in the battle, else 0."""
    return {"win_rate": float(any(bool(info.get("battle_won", False)) for info in infos.values()))}


#: env name -> metric of a whole episode, read from the last step's infos (recorded once per episode).
EPISODE_METRICS: dict[str, Callable[[Mapping[str, Mapping[str, Any]]], dict[str, float]]] = {
    "smax_3m": battle_won,
}

#: headline metric per env, and whether higher is better for the team.
HEADLINE: dict[str, tuple[str, bool]] = {
    "simple_spread_v3": ("occupied_landmarks", True),
    "simple_adversary_v3": ("target_sq_distance", False),
    "smax_3m": ("win_rate", True),
}
