"""Environments: ``make_env(name, **kwargs)`` returns a PettingZoo ``ParallelEnv``.

>>> from sb3_marlsec.envs import make_env, ENV_NAMES
>>> env = make_env("simple_spread_v3", seed=0)
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs.mpe import MPE_MODULES, default_team_agents, make_mpe

#: Every name :func:`make_env` accepts.
ENV_NAMES: tuple[str, ...] = tuple(MPE_MODULES)

__all__ = ["ENV_NAMES", "default_team_agents", "make_env"]


def make_env(name: str, **kwargs: Any) -> ParallelEnv:
    """Build environment ``name`` as a PettingZoo ``ParallelEnv``.

    MPE defaults follow the seed paper: ``simple_spread_v3`` N=3, ``simple_adversary_v3`` N=2,
    25-step episodes, continuous float32 actions. Every other keyword is passed to the scenario.

    :param name: one of :data:`ENV_NAMES`.
    :param kwargs: ``seed`` (reset once with it) and the scenario's own arguments.
    :raises ValueError: for an unknown name or keyword, listing the valid ones.
    """
    if not isinstance(name, str) or name not in MPE_MODULES:
        raise ValueError(f"unknown environment {name!r}; valid names: {list(ENV_NAMES)}")
    return make_mpe(name, **kwargs)
