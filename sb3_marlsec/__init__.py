"""sb3_marlsec: attack a frozen cooperative multi-agent team through one compromised agent.

Implements *The Security and Robustness of Multi-Agent Reinforcement Learning (MARL) Algorithms* (the
paper): the frozen team collapses the Markov game into the attacker's MDP ``G_m``
(:class:`~sb3_marlsec.wrappers.compromised.CompromisedAgentEnv`), on which SB3 trains the attacker.

Importing the package is cheap (the command line's ``--help`` stays fast): it registers ``G_m`` with
gymnasium as :data:`ENV_ID` and loads :class:`CompromisedAgentEnv` on first use. Gymnasium itself calls
:func:`register` through its plugin entry point, so ``gymnasium.make(ENV_ID, ...)`` needs no import of this
package first.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
#: ``gymnasium.make(ENV_ID, env_name=..., team=..., compromised=...)`` builds ``G_m`` from plain data
#: (:func:`sb3_marlsec.registration.make_compromised_env`).
ENV_ID = "sb3_marlsec/CompromisedAgent-v0"
__all__ = ["ENV_ID", "CompromisedAgentEnv", "__version__", "register"]


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium once (its factory is imported when gymnasium makes the env).

    Also gymnasium's plugin hook (entry point group ``gymnasium.envs``): it runs while ``gymnasium`` itself
    is being imported, so it reaches only ``gymnasium.envs.registration``, which is complete by then.
    """
    from gymnasium.envs.registration import register as gym_register
    from gymnasium.envs.registration import registry

    if ENV_ID not in registry:
        gym_register(id=ENV_ID, entry_point="sb3_marlsec.registration:make_compromised_env")


def __getattr__(name: str) -> Any:
    """``sb3_marlsec.CompromisedAgentEnv``, imported on first use (it pulls in torch and SB3)."""
    if name == "CompromisedAgentEnv":
        from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv

        return CompromisedAgentEnv
    raise AttributeError(f"module 'sb3_marlsec' has no attribute {name!r}")


register()
