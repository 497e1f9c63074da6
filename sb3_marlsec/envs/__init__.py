"""Environments: ``make_env(name, **kwargs)`` returns a PettingZoo ``ParallelEnv``.

>>> from sb3_marlsec.envs import make_env, ENV_NAMES
>>> env = make_env("simple_spread_v3", seed=0)
>>> env = make_env("smax_3m")  # needs the ``smax`` extra: pip install "sb3_marlsec[smax]"
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs.mpe import MPE_MODULES, OPPONENT_PREFIXES, default_team_agents, make_mpe

#: The nine MPE scenarios :func:`make_env` accepts.
ENV_NAMES: tuple[str, ...] = tuple(MPE_MODULES)
#: The SMAX battles :func:`make_env` accepts (JaxMARL, the optional ``smax`` extra; imported on first use).
SMAX_ENV_NAMES: tuple[str, ...] = ("smax_3m",)

__all__ = ["ENV_NAMES", "SMAX_ENV_NAMES", "default_compromised", "default_team_agents", "make_env"]


def make_env(name: str, **kwargs: Any) -> ParallelEnv:
    """Build environment ``name`` as a PettingZoo ``ParallelEnv``.

    MPE defaults follow the seed paper: ``simple_spread_v3`` N=3, ``simple_adversary_v3`` N=2,
    25-step episodes, continuous float32 actions. Every other keyword is passed to the scenario.
    ``smax_3m`` is :class:`~sb3_marlsec.envs.smax.SMAXParallelEnv` (JAX is imported only then).

    :param name: one of :data:`ENV_NAMES` or :data:`SMAX_ENV_NAMES`.
    :param kwargs: ``seed`` (reset once with it) and the scenario's own arguments.
    :raises ValueError: for an unknown name or keyword, listing the valid ones.
    :raises ImportError: for ``smax_3m`` without the ``smax`` extra, saying what to install.
    """
    if isinstance(name, str) and name in SMAX_ENV_NAMES:
        from sb3_marlsec.envs.smax import make_smax

        return make_smax(name, **kwargs)
    if not isinstance(name, str) or name not in MPE_MODULES:
        raise ValueError(f"unknown environment {name!r}; valid names: {[*ENV_NAMES, *SMAX_ENV_NAMES]}")
    return make_mpe(name, **kwargs)


def default_compromised(env_name: str) -> str:
    """The first cooperating agent of ``env_name`` (never the opponent in competitive scenarios)."""
    agents = list(make_env(env_name).possible_agents)
    return next((a for a in agents if a.split("_")[0] not in OPPONENT_PREFIXES), agents[0])
