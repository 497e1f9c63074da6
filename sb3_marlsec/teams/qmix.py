"""A trained QMIX team (Rashid et al. 2018) as a frozen ``Team``: the shared recurrent agent network.

``act`` is greedy over the available actions; ``action_probs`` is the softmax of the agent's Q-values over
its available actions (DESIGN.md §4 for value-based teams). The team keeps each agent's GRU state and its
previous action between calls (:meth:`reset` clears them at an episode start), as the network was trained.
Pass the env's action masks (``infos[agent]["action_mask"]``) as ``action_masks``; without them every
action counts as available.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_marlsec.marl.qmix import RNNAgent, agent_inputs
from sb3_marlsec.teams.base import Team
from sb3_marlsec.type_aliases import ActionDict, AgentID, ObsDict, ProbsDict


class QMIXTeam(Team):
    """The agent network of a QMIX run, frozen (a copy with gradients off).

    :param agent: the shared :class:`~sb3_marlsec.marl.qmix.RNNAgent` (copied).
    :param action_spaces: each agent's ``Discrete`` action space (agent ids in the env's order).
    :param observation_spaces: each agent's observation space.
    """

    kind = "qmix"

    def __init__(self, agent: RNNAgent, *, action_spaces, observation_spaces) -> None:
        super().__init__(action_spaces=action_spaces, observation_spaces=observation_spaces)
        self.n_actions = int(next(iter(self.action_spaces.values())).n)
        self.obs_dim = int(next(iter(self.observation_spaces.values())).shape[0])
        self.network = RNNAgent(agent.fc1.in_features, agent.hidden, self.n_actions)
        self.network.load_state_dict(agent.state_dict())
        self.network.requires_grad_(False)
        self.network.eval()
        self.reset()

    @classmethod
    def from_network(cls, agent: RNNAgent, agents: list[AgentID], obs_dim: int, n_actions: int) -> QMIXTeam:
        box = spaces.Box(-1.0, 1.0, (obs_dim,), np.float32)
        return cls(
            agent,
            action_spaces={a: spaces.Discrete(n_actions) for a in agents},
            observation_spaces={a: box for a in agents},
        )

    def reset(self, seed: int | None = None) -> None:
        n = len(self.agents)
        self._hidden = th.zeros(n, self.network.hidden)
        self._last = th.full((n,), -1, dtype=th.long)
        self._q: dict[AgentID, np.ndarray] = {}
        self._obs_id: int | None = None

    def _q_values(self, obs: ObsDict) -> dict[AgentID, np.ndarray]:
        """One recurrent step per observation (cached: ``act`` and ``action_probs`` of the same ``obs``)."""
        if self._obs_id == id(obs) and self._q:
            return self._q
        rows = np.zeros((len(self.agents), self.obs_dim), np.float32)
        for i, agent in enumerate(self.agents):
            if agent in obs:
                rows[i] = obs[agent]
        with th.no_grad():
            q, hidden = self.network(agent_inputs(rows, self._last, self.n_actions), self._hidden)
        live = th.tensor([a in obs for a in self.agents]).unsqueeze(-1)
        self._hidden = th.where(live, hidden, self._hidden)
        self._q = {a: q[i].numpy().astype(np.float64) for i, a in enumerate(self.agents) if a in obs}
        self._obs_id = id(obs)
        return self._q

    def observe_actions(self, actions: Mapping[AgentID, Any]) -> None:
        """The actions actually played this step (the next step's network input)."""
        for i, agent in enumerate(self.agents):
            if agent in actions:
                self._last[i] = int(np.asarray(actions[agent]).reshape(-1)[0])

    def act(
        self,
        obs: ObsDict,
        deterministic: bool = True,
        action_masks: Mapping[AgentID, np.ndarray] | None = None,
    ) -> ActionDict:
        """Greedy available action per agent (``deterministic=False`` samples ``action_probs``)."""
        probs = self.action_probs(obs, action_masks)
        if deterministic:
            actions = {a: int(np.argmax(p)) for a, p in probs.items()}
        else:
            actions = {a: int(np.random.default_rng().choice(len(p), p=p)) for a, p in probs.items()}
        self.observe_actions(actions)
        return actions

    def action_probs(
        self, obs: ObsDict, action_masks: Mapping[AgentID, np.ndarray] | None = None
    ) -> ProbsDict:
        """Softmax of each agent's Q-values over its available actions."""
        out = {}
        for agent, q in self._q_values(obs).items():
            mask = None if action_masks is None else action_masks.get(agent)
            allowed = np.ones_like(q, bool) if mask is None else np.asarray(mask).astype(bool)
            z = np.where(allowed, q, -np.inf)
            z = np.exp(z - z.max())
            out[agent] = z / z.sum()
        return out

    def parameters(self) -> dict[str, np.ndarray]:
        return {k: v.detach().numpy().copy() for k, v in self.network.state_dict().items()}

    def _config(self) -> dict[str, Any]:
        return {"hidden": self.network.hidden, "input_dim": self.network.fc1.in_features}

    @classmethod
    def _from_saved(cls, config, arrays, *, action_spaces, observation_spaces) -> QMIXTeam:
        n_actions = int(next(iter(action_spaces.values())).n)
        agent = RNNAgent(int(config["input_dim"]), int(config["hidden"]), n_actions)
        agent.load_state_dict({k: th.from_numpy(v) for k, v in arrays.items()})
        return cls(agent, action_spaces=action_spaces, observation_spaces=observation_spaces)
