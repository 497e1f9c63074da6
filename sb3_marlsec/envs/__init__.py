"""Environments: ``make_env(name, **kwargs)`` returns a PettingZoo ``ParallelEnv``.

>>> from sb3_marlsec.envs import make_env, ENV_NAMES
>>> env = make_env("simple_spread_v3", seed=0)
>>> env = make_env("smax_3m")  # needs the ``smax`` extra: pip install "sb3_marlsec[smax]"
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs.mpe import MPE_MODULES, OPPONENT_PREFIXES, default_team_agents, make_mpe

#: The nine MPE scenarios :func:`make_env` accepts.
ENV_NAMES: tuple[str, ...] = tuple(MPE_MODULES)
#: The SMAX battles :func:`make_env` accepts (JaxMARL, the optional ``smax`` extra; imported on first use).
SMAX_ENV_NAMES: tuple[str, ...] = ("smax_3m",)

__all__ = [
    "ENV_NAMES",
    "SMAX_ENV_NAMES",
    "default_compromised",
    "default_team_agents",
    "env_spec",
    "make_env",
    "resolve_env",
]


def make_env(name: str, **kwargs: Any) -> ParallelEnv:
    """Build environment ``name`` as a PettingZoo ``ParallelEnv``.

    MPE defaults follow the paper: ``simple_spread_v3`` N=3, ``simple_adversary_v3`` N=2,
    25-step episodes, continuous float32 actions. Every other keyword is passed to the scenario.
    ``smax_3m`` is :class:`~sb3_marlsec.envs.smax.SMAXParallelEnv` (JAX is imported only then).

    :param name: one of :data:`ENV_NAMES` or :data:`SMAX_ENV_NAMES`.
    :param kwargs: ``seed`` (reset once with it) and the scenario's own arguments.
    :raises ValueError: for an unknown name or keyword, listing the valid ones.
    :raises ImportError: for ``smax_3m`` without the ``smax`` extra, saying what to install.
    """
    if isinstance(name, str) and name in SMAX_ENV_NAMES:
        from sb3_marlsec.envs.smax import make_smax

        env = make_smax(name, **kwargs)
    elif not isinstance(name, str) or name not in MPE_MODULES:
        raise ValueError(f"unknown environment {name!r}; valid names: {[*ENV_NAMES, *SMAX_ENV_NAMES]}")
    else:
        env = make_mpe(name, **kwargs)
    # what env_spec reads back: how to build this env again (its reset seed is not part of it)
    env.marlsec_spec = (name, {k: v for k, v in kwargs.items() if k != "seed"})
    return env


def env_spec(env: str | ParallelEnv) -> tuple[str, dict[str, Any]]:
    """The name and keyword arguments that build ``env`` again: ``(env, {})`` for a name, and for an env
    made by :func:`make_env` what it was made with (functions that play fresh episodes take either).

    :raises TypeError: for anything else, naming the types accepted.
    """
    if isinstance(env, str):
        return env, {}
    spec = getattr(env, "marlsec_spec", None)
    if not isinstance(env, ParallelEnv) or spec is None:
        raise TypeError(
            f"expected an env name (one of {[*ENV_NAMES, *SMAX_ENV_NAMES]}) or an env made by "
            f"sb3_marlsec.envs.make_env, got {type(env).__name__}"
        )
    name, kwargs = spec
    return name, dict(kwargs)


def resolve_env(
    env: str | ParallelEnv, env_kwargs: Mapping[str, Any] | None = None
) -> tuple[str, dict[str, Any]]:
    """:func:`env_spec` of ``env`` with ``env_kwargs`` on top: what a function taking ``env_name`` and
    ``env_kwargs`` builds its episodes' envs from."""
    name, kwargs = env_spec(env)
    return name, {**kwargs, **dict(env_kwargs or {})}


def default_compromised(env_name: str) -> str:
    """The first cooperating agent of ``env_name`` (never the opponent in competitive scenarios)."""
    agents = list(make_env(env_name).possible_agents)
    return next((a for a in agents if a.split("_")[0] not in OPPONENT_PREFIXES), agents[0])
