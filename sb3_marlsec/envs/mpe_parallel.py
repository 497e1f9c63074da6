"""PettingZoo's MPE parallel env, stepped without its wrappers' per-call overhead (bit for bit the same).

``pettingzoo.mpe.<scenario>.parallel_env()`` is ``aec_to_parallel_wrapper(OrderEnforcingWrapper(
ClipOutOfBoundsWrapper(raw_env)))``. Its ``step`` runs, for every agent, ``last()`` (which computes an
observation it throws away), the two wrappers' ``step`` (each attribute read through two ``__getattr__``
chains) and ``Box.contains`` on the action; with two or three agents that is about 40% of an MPE step
(``benchmarks/env_step_speed.py``). :class:`MPEParallelEnv` is that same wrapper with ``step`` written
against the raw env: the same calls to ``raw_env.step`` in the same order, the same clipping and warnings
for out-of-bounds actions, the same reward accumulation, the same returned dicts; the wasted ``last()`` is
skipped (MPE's ``observe`` only reads the world). Anything unusual (a step before reset or after the end, a
non-float32 action, an agent out of turn) goes through the stock code path, so its errors and warnings are
PettingZoo's own. The raw env's world and scenario are also switched to :mod:`sb3_marlsec.envs.mpe_fast`'s
float versions of MPE's physics and rewards (the same numbers). ``tests/test_envs.py`` and
``tests/test_mpe_fast.py`` check equality with the stock env on all nine scenarios.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.conversions import aec_to_parallel_wrapper
from pettingzoo.utils.env import AECEnv
from pettingzoo.utils.wrappers import ClipOutOfBoundsWrapper, OrderEnforcingWrapper

from sb3_marlsec.envs import mpe_fast
from sb3_marlsec.type_aliases import ActionDict


class MPEParallelEnv(aec_to_parallel_wrapper):
    """``aec_to_parallel_wrapper`` over ``OrderEnforcingWrapper(ClipOutOfBoundsWrapper(raw))`` with a
    direct ``step`` (see the module docstring); everything else is PettingZoo's.

    :param aec_env: PettingZoo's ``<scenario>.env(continuous_actions=True, ...)``.
    :raises ValueError: for any other wrapper chain.
    """

    def __init__(self, aec_env: AECEnv) -> None:
        if not (
            isinstance(aec_env, OrderEnforcingWrapper)
            and isinstance(aec_env.env, ClipOutOfBoundsWrapper)
            and aec_env.env.env is aec_env.unwrapped
        ):
            raise ValueError(
                f"MPEParallelEnv needs OrderEnforcingWrapper(ClipOutOfBoundsWrapper(raw_env)) "
                f"(continuous_actions=True), got {aec_env}"
            )
        super().__init__(aec_env)
        self._order = aec_env
        self._raw = aec_env.unwrapped
        mpe_fast.install(self._raw)  # physics and rewards over Python floats (bit for bit the same)
        agents = self._raw.possible_agents
        self._spaces: dict[str, spaces.Box] = {a: self._raw.action_space(a) for a in agents}
        self._bounds = {
            a: (space.low.ravel().tolist(), space.high.ravel().tolist()) for a, space in self._spaces.items()
        }

    def step(self, actions: ActionDict) -> tuple[dict, dict, dict, dict, dict]:
        raw, order = self._raw, self._order
        if (
            not order._has_reset
            or not raw.agents
            or raw.agent_selection != raw.agents[0]
            or not all(self._plain(agent, actions.get(agent)) for agent in raw.agents)
        ):
            return super().step(actions)
        rewards: defaultdict[str, Any] = defaultdict(int)
        for agent in raw.agents:  # MPE's agent selector cycles through them in this order
            order._has_updated = True  # OrderEnforcingWrapper.step
            raw.step(actions[agent])
            for other in raw.agents:
                rewards[other] += raw.rewards[other]
        terminations = dict(**raw.terminations)
        truncations = dict(**raw.truncations)
        infos = dict(**raw.infos)
        observations = {agent: raw.observe(agent) for agent in raw.agents}
        while raw.agents and (raw.terminations[raw.agent_selection] or raw.truncations[raw.agent_selection]):
            self.aec_env.step(None)  # the episode's end: the stock path (once per episode)
        self.agents = raw.agents
        return observations, rewards, terminations, truncations, infos

    def _plain(self, agent: str, action: Any) -> bool:
        """Whether ``action`` is a float32 array of the agent's shape inside its Box: then
        ``ClipOutOfBoundsWrapper`` passes it on untouched and the direct path is exact. The bounds are
        compared on Python floats (float32 widens exactly); a NaN fails both comparisons, as in
        ``Box.contains``."""
        space = self._spaces[agent]
        if not (
            type(action) is np.ndarray
            and action.dtype == space.dtype
            and action.shape == space.shape
            and not (self._raw.terminations[agent] or self._raw.truncations[agent])
        ):
            return False
        low, high = self._bounds[agent]
        return all(lo <= x <= hi for x, lo, hi in zip(action.ravel().tolist(), low, high, strict=True))
