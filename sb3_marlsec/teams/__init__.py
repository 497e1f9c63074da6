"""Frozen victim teams: the ``Team`` protocol and its adapters.

>>> from sb3_marlsec.teams import Team, RandomTeam, SB3Team, CallableTeam, as_team
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_marlsec.serialization import is_torch_file
from sb3_marlsec.teams.base import TEAM_KINDS, Team, action_to_probs, check_team_fits
from sb3_marlsec.teams.callables import CallableTeam
from sb3_marlsec.teams.checkpoints import team_from_checkpoint
from sb3_marlsec.teams.maddpg import MADDPGTeam
from sb3_marlsec.teams.qmix import QMIXTeam
from sb3_marlsec.teams.sb3 import SB3Team
from sb3_marlsec.teams.uniform import RandomTeam
from sb3_marlsec.zoo_manifest import ZOO_ENV_VAR, ZOO_PREFIX, get_entry, verified_path

__all__ = [
    "TEAM_KINDS",
    "CallableTeam",
    "MADDPGTeam",
    "QMIXTeam",
    "RandomTeam",
    "SB3Team",
    "Team",
    "action_to_probs",
    "as_team",
    "load_zoo_team",
]


def load_zoo_team(entry_id: str, *, root: str | os.PathLike[str] | None = None) -> Team:
    """Load the zoo's team entry ``entry_id`` (``"<algo>/<env>"``), sha256-checked, never unpickled."""
    team = Team.load(verified_path(get_entry(entry_id, kind="team", root=root)))
    if root is None and ZOO_ENV_VAR not in os.environ:  # the packaged zoo: an attack names the id
        team.source, team.source_sha256 = f"{ZOO_PREFIX}{entry_id}", None  # (the zoo checks its sha256s)
    return team


def as_team(obj: Any, env: ParallelEnv | None = None) -> Team:
    """Normalise anything policy-like into a :class:`Team`, once, at the door: inner code sees only ``Team``.

    :param obj: a ``Team``; a saved team's path; ``"zoo:<algo>/<env>"``; an SB3 model or policy
        (shared by all of ``env``'s agents); a mapping agent -> SB3 model; or a joint callable
        ``f(obs_dict) -> action_dict`` (spaces taken from ``env``).
    :param env: the PettingZoo env, needed for shared models and callables; where given, the team must
        fit it (:func:`~sb3_marlsec.teams.base.check_team_fits`).
    """
    team = _as_team(obj, env)
    if env is not None:
        check_team_fits(team, env)
    return team


def _as_team(obj: Any, env: ParallelEnv | None) -> Team:
    if isinstance(obj, Team):
        return obj
    if isinstance(obj, str) and obj.startswith(ZOO_PREFIX):
        return load_zoo_team(obj[len(ZOO_PREFIX) :])
    if isinstance(obj, (str, os.PathLike)):
        return team_from_checkpoint(obj) if is_torch_file(obj) else Team.load(obj)
    if isinstance(obj, Mapping) and all(isinstance(m, (BaseAlgorithm, BasePolicy)) for m in obj.values()):
        return SB3Team(obj)
    if env is None:
        raise ValueError(f"turning a {type(obj).__name__} into a team needs the env (env=...)")
    agents = list(env.possible_agents)
    if isinstance(obj, (BaseAlgorithm, BasePolicy)):
        return SB3Team(obj, agents=agents)
    if callable(obj):
        return CallableTeam(
            obj,
            action_spaces={a: env.action_space(a) for a in agents},
            observation_spaces={a: env.observation_space(a) for a in agents},
        )
    raise TypeError(
        f"cannot make a team from {type(obj).__name__}; expected a Team, a path, 'zoo:<id>', "
        "an SB3 model/policy, a mapping agent -> model, or a callable"
    )
