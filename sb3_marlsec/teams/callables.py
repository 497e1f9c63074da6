"""Plain Python callables as a team (the way imitation's ``policy_to_callable`` normalises policies)."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path

from gymnasium import spaces

from sb3_marlsec.teams.base import Team, masked_probs
from sb3_marlsec.type_aliases import Action, ActionDict, AgentID, MaskDict, ObsDict, ProbsDict

JointPolicy = Callable[[ObsDict], ActionDict]
AgentPolicy = Callable[[object], Action]


class CallableTeam(Team):
    """A team from callables: one joint ``f(obs_dict) -> action_dict``, or one ``f(obs) -> action`` per agent.

    The callables must not learn: the team cannot freeze code it does not own. It cannot be saved
    (that would need pickling code); convert it to a model-backed team to save it.

    :param policy: a joint callable, or a mapping agent -> callable.
    :param action_spaces: each agent's action space.
    :param observation_spaces: each agent's observation space, if known.
    :param probs: optional callable(s) of the same shape returning each agent's distribution; without
        it ``action_probs`` reads the actions (see :func:`~sb3_marlsec.teams.base.action_to_probs`).
    """

    kind = ""  # not saveable

    def __init__(
        self,
        policy: JointPolicy | Mapping[AgentID, AgentPolicy],
        *,
        action_spaces: Mapping[AgentID, spaces.Space],
        observation_spaces: Mapping[AgentID, spaces.Space] | None = None,
        probs: Callable[[ObsDict], ProbsDict] | Mapping[AgentID, Callable] | None = None,
    ) -> None:
        super().__init__(action_spaces=action_spaces, observation_spaces=observation_spaces)
        if isinstance(policy, Mapping):
            missing = sorted(set(self.action_spaces) - set(policy))
            if missing:
                raise ValueError(f"no callable for agent(s) {missing}; got callables for {sorted(policy)}")
            per_agent = dict(policy)
            self._policy: JointPolicy = lambda obs: {a: per_agent[a](o) for a, o in obs.items()}
        elif callable(policy):
            self._policy = policy
        else:
            raise TypeError(f"policy must be callable or a mapping of callables, got {type(policy).__name__}")
        if isinstance(probs, Mapping):
            per_agent_probs = dict(probs)
            self._probs = lambda obs: {a: per_agent_probs[a](o) for a, o in obs.items()}
        else:
            self._probs = probs

    def act(
        self, obs: ObsDict, deterministic: bool = True, action_masks: MaskDict | None = None
    ) -> ActionDict:
        """The callable's actions (it sees only ``obs``; it must respect an env's masks itself)."""
        return self._policy(obs)

    def action_probs(self, obs: ObsDict, action_masks: MaskDict | None = None) -> ProbsDict:
        if self._probs is None:
            return super().action_probs(obs, action_masks)
        masks = action_masks or {}
        return {a: masked_probs(p, masks.get(a)) for a, p in self._probs(obs).items()}

    def save(self, path: str | os.PathLike[str]) -> Path:
        raise TypeError(
            "a CallableTeam holds arbitrary Python code and cannot be saved without pickling; "
            "wrap a model (SB3Team, MADDPG) to get a saveable team"
        )
