"""Attacks on a frozen team through its compromised agent (the paper's Sec. 3.3).

>>> from sb3_marlsec.attacks import make_attack, ATTACK_NAMES
>>> attack = make_attack("timed", team=team, env_name="simple_spread_v3", compromised="agent_0", rate=0.5)
>>> attack.learn()                     # calibrates the timed attack's threshold
>>> action, attacked = attack.act(obs)

``random`` and ``timed`` replace ``m``'s action by its least likely one; ``counterfactual`` and ``zero_sum``
are learned (SB3 DDPG by default on :class:`~sb3_marlsec.CompromisedAgentEnv`). Each works in the white box
and, given a :class:`~sb3_marlsec.blackbox.Surrogate`, the black box (zero-sum on the AIRL reward).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.attacks.base import Attack, load_attack
from sb3_marlsec.attacks.learned import LEARNED_OBJECTIVES, LearnedAttack
from sb3_marlsec.attacks.replacing import ReplacingAttack
from sb3_marlsec.envs import make_env, resolve_env
from sb3_marlsec.teams import ZOO_PREFIX, Team, as_team
from sb3_marlsec.wrappers.timing import BernoulliTiming, StrategicTiming

#: Attacks :func:`make_attack` builds.
ATTACK_NAMES: tuple[str, ...] = ("random", "timed", *LEARNED_OBJECTIVES)

__all__ = ["ATTACK_NAMES", "Attack", "LearnedAttack", "ReplacingAttack", "load_attack", "make_attack"]


def make_attack(
    name: str,
    *,
    team: Any,
    env_name: str | ParallelEnv,
    compromised: str,
    box: str = "white",
    rate: float = 1.0,
    env_kwargs: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> Attack:
    """Build attack ``name`` against ``team`` (anything :func:`~sb3_marlsec.teams.as_team` accepts).

    :raises ValueError: for an unknown attack name, listing the valid ones.
    """
    if name not in ATTACK_NAMES:
        raise ValueError(f"unknown attack {name!r}; valid: {list(ATTACK_NAMES)}")
    env_name, env_kwargs = resolve_env(env_name, env_kwargs)
    env = make_env(env_name, **env_kwargs)  # the attack's one env (a learned attack's G_m)
    victims: Team = as_team(team, env)
    # what a saved attack names as its victims: a zoo id given, else where the loaded team came from (a zoo
    # id, or a file's absolute path, whose sha256 the attack records too: Attack.team_sha256)
    zoo_id = isinstance(team, str) and team.startswith(ZOO_PREFIX)
    team_ref = team if zoo_id else victims.source
    if name in LEARNED_OBJECTIVES:
        return LearnedAttack(
            team=victims,
            env_name=env_name,
            compromised=compromised,
            rate=rate,
            objective=name,
            box=box,
            env_kwargs=env_kwargs,
            team_ref=team_ref,
            env=env,
            **kwargs,
        )
    timing = StrategicTiming(rate) if name == "timed" else BernoulliTiming(rate)
    return ReplacingAttack(
        team=victims,
        env_name=env_name,
        compromised=compromised,
        timing=timing,
        box=box,
        env_kwargs=env_kwargs,
        team_ref=team_ref,
        env=env,
        **kwargs,
    )
