"""A team whose agents act uniformly at random: the weakest possible victim, and a test fixture."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.teams.base import Team, masked_probs
from sb3_marlsec.type_aliases import Action, ActionDict, AgentID, MaskDict, ObsDict, ProbsDict


class RandomTeam(Team):
    """Every agent samples uniformly from its action space, from the team's own generator.

    ``action_probs`` is uniform over each agent's discrete choices (or action dimensions for ``Box``).

    :param action_spaces: each agent's action space.
    :param observation_spaces: each agent's observation space, if known.
    :param seed: seed of the team's generator; ``reset(seed)`` reseeds it.
    """

    kind = "random"

    def __init__(
        self,
        *,
        action_spaces: Mapping[AgentID, spaces.Space],
        observation_spaces: Mapping[AgentID, spaces.Space] | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(action_spaces=action_spaces, observation_spaces=observation_spaces)
        for agent, space in self.action_spaces.items():
            if not isinstance(space, (spaces.Box, spaces.Discrete)):
                raise ValueError(
                    f"RandomTeam supports Box and Discrete spaces; agent {agent!r} has {space!r}"
                )
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    @classmethod
    def from_env(cls, env: ParallelEnv, *, seed: int | None = None) -> RandomTeam:
        """A random team for every agent of ``env``."""
        agents = env.possible_agents
        return cls(
            action_spaces={a: env.action_space(a) for a in agents},
            observation_spaces={a: env.observation_space(a) for a in agents},
            seed=seed,
        )

    def _sample(self, space: spaces.Space) -> Action:
        if isinstance(space, spaces.Discrete):
            return int(space.start + self.rng.integers(space.n))
        return self.rng.uniform(space.low, space.high).astype(space.dtype)

    def act(
        self, obs: ObsDict, deterministic: bool = True, action_masks: MaskDict | None = None
    ) -> ActionDict:
        """Uniform samples (over the available actions under ``action_masks``); random whatever
        ``deterministic`` says (it has no mode)."""
        masks = action_masks or {}
        actions: ActionDict = {}
        for agent in obs:
            space = self.action_spaces[agent]
            if isinstance(space, spaces.Discrete) and masks.get(agent) is not None:
                allowed = np.flatnonzero(np.asarray(masks[agent]))
                actions[agent] = int(space.start + self.rng.choice(allowed))
            else:
                actions[agent] = self._sample(space)
        return actions

    def action_probs(self, obs: ObsDict, action_masks: MaskDict | None = None) -> ProbsDict:
        masks = action_masks or {}
        probs = {}
        for agent in obs:
            space = self.action_spaces[agent]
            size = space.n if isinstance(space, spaces.Discrete) else int(np.prod(space.shape))
            probs[agent] = masked_probs(np.full(size, 1.0 / size), masks.get(agent))
        return probs

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def _config(self) -> dict[str, Any]:
        return {"seed": self.seed}

    @classmethod
    def _from_saved(cls, config, arrays, *, action_spaces, observation_spaces) -> RandomTeam:
        return cls(
            action_spaces=action_spaces, observation_spaces=observation_spaces, seed=config.get("seed")
        )
