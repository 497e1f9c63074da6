"""A trained QMIX team (Rashid et al. 2018) as a frozen ``Team``: the shared recurrent agent network.

``act`` is greedy over the available actions; ``action_probs`` is the softmax of the agent's Q-values over its
available actions (the design's ``pi_j`` for value-based teams). The team keeps each agent's GRU state and its
previous action between calls (:meth:`reset` clears them at an episode start), as the network was trained:
``act`` advances them one step; ``action_probs`` of the observation just acted on reads that same step, and of
any other observation the step ``act`` would take next, without advancing. The previous action fed to the
network is the team's own unless :meth:`observe_actions` reports the one actually played (a compromised
agent's). Pass the env's action masks (``infos[agent]["action_mask"]``) as ``action_masks``; without them
every action counts as available.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_marlsec.nn.rnn import RNNAgent, agent_inputs
from sb3_marlsec.teams.base import Team, overwritten_init
from sb3_marlsec.type_aliases import ActionDict, AgentID, ObsDict, ProbsDict


class QMIXTeam(Team):
    """The agent network of a QMIX run, frozen (a copy with gradients off).

    :param agent: the shared :class:`~sb3_marlsec.nn.rnn.RNNAgent` (copied).
    :param action_spaces: each agent's ``Discrete`` action space (agent ids in the env's order).
    :param observation_spaces: each agent's observation space.
    """

    kind = "qmix"
    recurrent = True

    def __init__(self, agent: RNNAgent, *, action_spaces, observation_spaces) -> None:
        super().__init__(action_spaces=action_spaces, observation_spaces=observation_spaces)
        self.n_actions = int(next(iter(self.action_spaces.values())).n)
        self.obs_dim = int(next(iter(self.observation_spaces.values())).shape[0])
        with overwritten_init():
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
        #: the step ``act`` last took: its observations, Q-values and the state before it
        self._acted: dict[AgentID, tuple[np.ndarray, np.ndarray]] = {}

    def _step(
        self, obs: ObsDict, hidden: th.Tensor, last: th.Tensor
    ) -> tuple[dict[AgentID, np.ndarray], th.Tensor]:
        rows = np.zeros((len(self.agents), self.obs_dim), np.float32)
        for i, agent in enumerate(self.agents):
            if agent in obs:
                rows[i] = obs[agent]
        with th.no_grad():
            q, new = self.network(agent_inputs(rows, last, self.n_actions), hidden)
        live = th.tensor([a in obs for a in self.agents]).unsqueeze(-1)
        qs = {a: q[i].numpy().astype(np.float64) for i, a in enumerate(self.agents) if a in obs}
        return qs, th.where(live, new, hidden)

    def q_values(self, obs: ObsDict) -> dict[AgentID, np.ndarray]:
        """Each agent's Q-values (all actions, unmasked): of the step just acted on if ``obs`` is its
        observation, else of the next step (without advancing the recurrent state)."""
        return {a: q.copy() for a, q in self._q_values(obs).items()}

    def _q_values(self, obs: ObsDict) -> dict[AgentID, np.ndarray]:
        """Q-values of the step just acted on if ``obs`` is its observation, else of the next step."""
        if obs and all(a in self._acted and np.array_equal(self._acted[a][0], obs[a]) for a in obs):
            return {a: self._acted[a][1] for a in obs}
        return self._step(obs, self._hidden, self._last)[0]

    def get_state(self) -> tuple[th.Tensor, th.Tensor, dict]:
        return self._hidden.clone(), self._last.clone(), dict(self._acted)

    def set_state(self, state: tuple[th.Tensor, th.Tensor, dict]) -> None:
        hidden, last, acted = state
        self._hidden, self._last, self._acted = hidden.clone(), last.clone(), dict(acted)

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
        """Greedy available action per agent (``deterministic=False`` samples ``action_probs``); advances
        the recurrent state one step."""
        qs, self._hidden = self._step(obs, self._hidden, self._last)
        self._acted = {a: (np.array(obs[a], copy=True), q) for a, q in qs.items()}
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
