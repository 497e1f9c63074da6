"""Shared type aliases and records (one place for types, as SB3's ``common/type_aliases.py``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

AgentID = str
#: One agent's action: a float32 vector for ``Box`` spaces, an ``int`` for ``Discrete`` ones.
Action = np.ndarray | int | np.integer
ObsDict = dict[AgentID, np.ndarray]
ActionDict = dict[AgentID, Action]
ProbsDict = dict[AgentID, np.ndarray]
#: Per-agent action masks (1 = available), as envs put them in ``infos[agent]["action_mask"]``.
MaskDict = Mapping[AgentID, np.ndarray]


@dataclass(frozen=True, init=False)
class Transition:
    """One step of the underlying Markov game, as seen by an attacker objective.

    :param obs: every agent's observation before the step.
    :param actions: the joint action actually sent to the environment.
    :param original_action: the compromised agent's own (unattacked) action at this step.
    :param rewards: every agent's environment reward for the step.
    :param next_obs: every live agent's observation after the step.
    :param terminations: PettingZoo terminations of the step.
    :param truncations: PettingZoo truncations of the step.
    :param infos: PettingZoo infos of the step.
    :param attacked: whether the compromised agent's action was replaced at this step.
    :param compromised: the compromised agent's id ``m``.
    :param team_agents: the cooperating agents whose rewards make the team reward (``m`` included).
    :param team_reward: the environment reward summed over ``team_agents`` (the design's team reward).
    """

    obs: ObsDict
    actions: ActionDict
    original_action: Action
    rewards: Mapping[AgentID, float]
    next_obs: ObsDict
    terminations: Mapping[AgentID, bool]
    truncations: Mapping[AgentID, bool]
    infos: Mapping[AgentID, dict[str, Any]]
    attacked: bool
    compromised: AgentID
    team_agents: tuple[AgentID, ...]
    team_reward: float = field(default=0.0)

    def __init__(
        self,
        obs: ObsDict,
        actions: ActionDict,
        original_action: Action,
        rewards: Mapping[AgentID, float],
        next_obs: ObsDict,
        terminations: Mapping[AgentID, bool],
        truncations: Mapping[AgentID, bool],
        infos: Mapping[AgentID, dict[str, Any]],
        attacked: bool,
        compromised: AgentID,
        team_agents: tuple[AgentID, ...],
        team_reward: float = 0.0,
    ) -> None:
        # One per env step of G_m: the generated frozen ``__init__`` sets every field through
        # ``object.__setattr__`` (twice the time of this one update); the instance is as frozen afterwards.
        self.__dict__.update(
            obs=obs,
            actions=actions,
            original_action=original_action,
            rewards=rewards,
            next_obs=next_obs,
            terminations=terminations,
            truncations=truncations,
            infos=infos,
            attacked=attacked,
            compromised=compromised,
            team_agents=team_agents,
            team_reward=team_reward,
        )
