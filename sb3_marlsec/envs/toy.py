"""A tiny deterministic PettingZoo env for fast tests (in the spirit of SB3's ``IdentityEnv``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class MatchingEnv(ParallelEnv):
    """Discrete coordination game: each step shows every agent a one-hot target; each agent that plays
    it earns 1, shared by the whole team (so one agent can hurt the others).

    Action masks in ``infos[agent]["action_mask"]`` forbid action ``n_actions - 1`` (``masked=True``).
    Agent ``agent_0`` can drop out early (``drop_out_at``), as a unit dies in a battle.

    :param n_agents: number of agents (``agent_0``...).
    :param n_actions: number of discrete actions.
    :param max_steps: episode length (truncation).
    :param masked: whether the last action is forbidden by the action mask.
    :param drop_out_at: step after which ``agent_0`` terminates, or None.
    """

    metadata = {"render_modes": [], "name": "matching_v0", "is_parallelizable": True}

    def __init__(
        self,
        n_agents: int = 2,
        n_actions: int = 3,
        max_steps: int = 5,
        *,
        masked: bool = False,
        drop_out_at: int | None = None,
    ) -> None:
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self.n_actions, self.max_steps, self.masked, self.drop_out_at = (
            n_actions,
            max_steps,
            masked,
            drop_out_at,
        )
        self.render_mode = None
        self._obs_space = spaces.Box(0.0, 1.0, shape=(n_actions,), dtype=np.float32)
        self._act_space = spaces.Discrete(n_actions)
        self.rng = np.random.default_rng()
        self.t = 0
        self.target = 0

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space

    def _observe(self) -> dict[str, np.ndarray]:
        high = self.n_actions - 1 if self.masked else self.n_actions
        self.target = int(self.rng.integers(high))
        one_hot = np.zeros(self.n_actions, dtype=np.float32)
        one_hot[self.target] = 1.0
        return {a: one_hot.copy() for a in self.agents}

    def _infos(self) -> dict[str, dict[str, Any]]:
        if not self.masked:
            return {a: {} for a in self.agents}
        mask = np.ones(self.n_actions, dtype=np.int8)
        mask[-1] = 0
        return {a: {"action_mask": mask.copy()} for a in self.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        return self._observe(), self._infos()

    def step(self, actions: dict[str, Any]):
        hits = sum(int(actions[a]) == self.target for a in self.agents)
        self.t += 1
        truncated = self.t >= self.max_steps
        rewards = {a: float(hits) for a in self.agents}
        terms = {a: False for a in self.agents}
        if self.drop_out_at is not None and self.t >= self.drop_out_at and "agent_0" in self.agents:
            terms["agent_0"] = True
        truncs = {a: truncated for a in self.agents}
        infos = self._infos()
        live = [a for a in self.agents if not (terms[a] or truncs[a])]
        previous = self.agents
        self.agents = live
        obs_all = self._observe() if live else {}
        obs = {a: obs_all.get(a, np.zeros(self.n_actions, dtype=np.float32)) for a in previous}
        return obs, rewards, terms, truncs, infos
