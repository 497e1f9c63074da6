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
from sb3_marlsec.teams.maddpg import MADDPGTeam
from sb3_marlsec.teams.qmix import QMIXTeam
from sb3_marlsec.teams.sb3 import SB3Team
from sb3_marlsec.teams.uniform import RandomTeam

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
]

ZOO_PREFIX = "zoo:"


def as_team(obj: Any, env: ParallelEnv | None = None) -> Team:
    """Normalise anything policy-like into a :class:`Team`, once, at the door (STYLE.md §2).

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
        from sb3_marlsec import zoo  # late import: the zoo loader itself builds teams

        return zoo.load_team_id(obj[len(ZOO_PREFIX) :])
    if isinstance(obj, (str, os.PathLike)):
        return _team_from_checkpoint(obj) if is_torch_file(obj) else Team.load(obj)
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


def _team_from_checkpoint(path: str | os.PathLike[str]) -> Team:
    """The team of a MADDPG or QMIX training checkpoint (``marlsec train-team``'s ``checkpoint.pt``): read
    with torch's weights-only unpickler (tensors and plain data); unlike zoo files it has no sha256 to
    check against. QMIX's ``load`` restores the run's torch RNG state; the caller's is put back."""
    import torch as th

    from sb3_marlsec.marl import maddpg, qmix

    formats = [maddpg.CHECKPOINT_FORMAT, qmix.CHECKPOINT_FORMAT]
    try:
        state = th.load(path, weights_only=True, mmap=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for a bad file
        raise ValueError(f"{str(path)!r} is not a readable torch checkpoint ({formats}): {err}") from err
    kind = state.get("format") if isinstance(state, dict) else None
    if kind == maddpg.CHECKPOINT_FORMAT:
        return maddpg.MADDPG.team_from_checkpoint(path, state)
    if kind == qmix.CHECKPOINT_FORMAT:
        with th.random.fork_rng(devices=[]):  # QMIX.load restores the run's RNG state: keep the caller's
            team = qmix.QMIX.load(path).team  # builds the SMAX env: needs the smax extra
        team.set_source(path)
        return team
    raise ValueError(
        f"{str(path)!r} is a torch file but not a training checkpoint (format {kind!r}; valid: {formats}); "
        "a team is a saved team (.npz), a training checkpoint, or 'zoo:<algo>/<env>'"
    )
