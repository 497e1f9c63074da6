"""PettingZoo MPE's physics and two scenarios' rewards over Python floats: the same numbers, bit for bit.

An MPE step spends most of its time in NumPy calls on two-element arrays: ``np.sqrt(np.sum(np.square(d)))``
for every distance (``np.sum``'s Python wrapper alone is several microseconds), ``np.logaddexp`` for every
contact, and small array arithmetic in ``World.integrate_state``. On ``simple_spread_v3`` the reward
functions were about half of a step and the world's physics a third (profiled); with these
classes the step is about 4x faster than PettingZoo's ``parallel_env`` (``benchmarks/env_step_speed.py``).

The classes here do the same IEEE-754 double operations in the same order on Python floats, which round
exactly as NumPy's float64 does (``x * x`` is ``np.square``; a two-element ``np.sum`` is ``d0 * d0 + d1 *
d1``; ``math.sqrt`` and ``np.sqrt`` are both correctly rounded; ``np.logaddexp`` is still NumPy's), so
every position, velocity and reward is bit for bit PettingZoo 1.24.3's. Anything they do not cover takes
PettingZoo's own code: scripted agents, action noise, other than 2-D float64 states (``FastWorld.step``),
coincident colliders (a division by zero, where NumPy returns NaN with a warning), other scenarios' rewards.

:func:`install` switches an env's world and scenario to these classes (subclasses that only override
methods, so every attribute, ``copy.deepcopy`` and the snapshots of :mod:`sb3_marlsec.envs.state` are
unchanged). ``tests/test_mpe_fast.py`` and ``tests/test_envs.py`` check equality with the stock env, byte
for byte, on all nine scenarios.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pettingzoo.mpe._mpe_utils.core import World
from pettingzoo.mpe.simple_adversary.simple_adversary import Scenario as AdversaryScenario
from pettingzoo.mpe.simple_spread.simple_spread import Scenario as SpreadScenario

_F64 = np.dtype(np.float64)
_NO_FORCE = (0.0, 0.0)


def _xy(array: Any) -> list[float] | None:
    """A 2-D float64 position/velocity as two Python floats (``None`` for anything else)."""
    if type(array) is np.ndarray and array.dtype == _F64 and array.shape == (2,):
        return array.tolist()
    return None


class FastWorld(World):
    """``World`` whose :meth:`step` computes forces and integration over Python floats (same numbers)."""

    def step(self) -> None:
        agents = self.agents
        if self.dim_p != 2 or any(a.action_callback is not None or a.u_noise for a in agents):
            super().step()  # scripted agents or action noise (NumPy's global RNG): the stock step
            return
        entities = agents + self.landmarks
        pos, vel = [_xy(e.state.p_pos) for e in entities], [_xy(e.state.p_vel) for e in entities]
        force: list[list[float] | None] = [None] * len(entities)
        for i, agent in enumerate(agents):  # World.apply_action_force (noise 0.0)
            if agent.movable:
                u = _xy(agent.action.u)
                force[i] = None if u is None else [u[0] + 0.0, u[1] + 0.0]
        n_agents = len(agents)
        unusual = any(p is None for p in pos) or any(
            vel[i] is None or (i < n_agents and force[i] is None) for i, e in enumerate(entities) if e.movable
        )
        if unusual:  # not 2-D float64: NumPy's arithmetic (float32 rounds differently)
            super().step()
            return
        # World.apply_environment_force: every pair a < b of colliding entities, in order
        colliders = [i for i, e in enumerate(entities) if e.collide]
        for n, a in enumerate(colliders):
            entity_a = entities[a]
            for b in colliders[n + 1 :]:
                entity_b = entities[b]
                if entity_a is entity_b:
                    continue
                f_a = self._collision_force(entity_a, entity_b, pos[a], pos[b])
                for index, entity, f in ((a, entity_a, f_a), (b, entity_b, [-f_a[0], -f_a[1]])):
                    if entity.movable:  # ``p_force[i] = f + p_force[i]``, a missing force being 0.0
                        old = force[index] or _NO_FORCE
                        force[index] = [f[0] + old[0], f[1] + old[1]]
        # World.integrate_state
        dt, keep = self.dt, 1 - self.damping
        for i, entity in enumerate(entities):
            if not entity.movable:
                continue
            state = entity.state
            (p0, p1), (v0, v1) = pos[i], vel[i]  # type: ignore[misc]
            state.p_pos[0] = p0 + v0 * dt  # in place, as ``p_pos += p_vel * dt``
            state.p_pos[1] = p1 + v1 * dt
            v0, v1 = v0 * keep, v1 * keep
            f = force[i]
            if f is not None:
                mass = entity.mass
                v0 = v0 + (f[0] / mass) * dt
                v1 = v1 + (f[1] / mass) * dt
            if entity.max_speed is not None:
                speed = math.sqrt(v0 * v0 + v1 * v1)
                if speed > entity.max_speed:
                    v0 = v0 / speed * entity.max_speed
                    v1 = v1 / speed * entity.max_speed
            state.p_vel = np.array([v0, v1])
        for agent in agents:
            self.update_agent_state(agent)

    def _collision_force(self, entity_a: Any, entity_b: Any, pa: list[float], pb: list[float]) -> list[float]:
        """``World.get_collision_force``'s force on ``entity_a`` (``entity_b`` gets its negation)."""
        d0, d1 = pa[0] - pb[0], pa[1] - pb[1]
        dist = math.sqrt(d0 * d0 + d1 * d1)
        if dist == 0.0:  # NumPy divides by zero (NaN, with its warning): its own code
            f_a, f_b = self.get_collision_force(entity_a, entity_b)
            return (f_a if f_a is not None else -f_b).tolist()  # -(-force) is force, bit for bit
        dist_min = entity_a.size + entity_b.size
        k = self.contact_margin
        penetration = np.logaddexp(0, -(dist - dist_min) / k) * k
        c = self.contact_force
        return [float(c * d0 / dist * penetration), float(c * d1 / dist * penetration)]


def _dist(pa: list[float], pb: list[float]) -> float:
    """``np.sqrt(np.sum(np.square(pa - pb)))`` for two 2-D positions."""
    d0, d1 = pa[0] - pb[0], pa[1] - pb[1]
    return math.sqrt(d0 * d0 + d1 * d1)


def _positions(entities: list[Any]) -> list[list[float]] | None:
    out = []
    for e in entities:
        p = _xy(e.state.p_pos)
        if p is None:
            return None
        out.append(p)
    return out


class FastSpreadScenario(SpreadScenario):
    """``simple_spread``'s scenario with its distance-based rewards over Python floats."""

    def is_collision(self, agent1: Any, agent2: Any) -> bool:
        pos = _positions([agent1, agent2])
        if pos is None:
            return super().is_collision(agent1, agent2)
        return _dist(pos[0], pos[1]) < agent1.size + agent2.size

    def reward(self, agent: Any, world: Any) -> float:
        pos = _positions([agent, *world.agents])
        if pos is None:
            return super().reward(agent, world)
        rew: float = 0
        if agent.collide:
            mine = pos[0]
            for a, p in zip(world.agents, pos[1:], strict=True):
                hit = a is not agent and _dist(p, mine) < a.size + agent.size
                rew -= 1.0 if hit else 0.0  # ``rew -= 1.0 * (is_collision(a, agent) and a != agent)``
        return rew

    def global_reward(self, world: Any) -> float:
        agents = _positions(world.agents)
        marks = _positions(world.landmarks)
        if agents is None or marks is None:
            return super().global_reward(world)
        rew: float = 0
        for q in marks:
            rew -= min(_dist(p, q) for p in agents)
        return rew


class FastAdversaryScenario(AdversaryScenario):
    """``simple_adversary``'s scenario with its (shaped) rewards over Python floats."""

    def agent_reward(self, agent: Any, world: Any) -> float:
        adversaries, good = self.adversaries(world), self.good_agents(world)
        pos = _positions([*adversaries, *good])
        goals = _positions([a.goal_a for a in (*adversaries, *good)])
        if pos is None or goals is None:
            return super().agent_reward(agent, world)
        dists = [_dist(p, g) for p, g in zip(pos, goals, strict=True)]
        adv_rew = sum(dists[: len(adversaries)])
        pos_rew = -min(dists[len(adversaries) :])
        return pos_rew + adv_rew

    def adversary_reward(self, agent: Any, world: Any) -> float:
        pos = _positions([agent, agent.goal_a])
        if pos is None:
            return super().adversary_reward(agent, world)
        return -_dist(pos[0], pos[1])


_SCENARIOS: dict[type, type] = {SpreadScenario: FastSpreadScenario, AdversaryScenario: FastAdversaryScenario}


def install(raw_env: Any) -> None:
    """Switch a raw PettingZoo MPE env's world (any scenario) and scenario (``simple_spread``,
    ``simple_adversary``) to the float versions above; subclasses of them are left alone."""
    if type(raw_env.world) is World:
        raw_env.world.__class__ = FastWorld
    fast = _SCENARIOS.get(type(raw_env.scenario))
    if fast is not None:
        raw_env.scenario.__class__ = fast
