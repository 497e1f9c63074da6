"""sb3_marlsec: attack a frozen cooperative multi-agent team through one compromised agent.

Implements *The Security and Robustness of Multi-Agent Reinforcement Learning (MARL) Algorithms* (the
paper): the frozen team collapses the Markov game into the attacker's MDP ``G_m``
(:class:`CompromisedAgentEnv`), on which SB3 trains the attacker. Importing the package registers ``G_m``
with gymnasium as :data:`ENV_ID`.
"""

import gymnasium as gym

from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv

__version__ = "0.1.0"
#: ``gymnasium.make(ENV_ID, env_name=..., team=..., compromised=...)`` builds ``G_m`` from plain data
#: (:func:`sb3_marlsec.registration.make_compromised_env`).
ENV_ID = "sb3_marlsec/CompromisedAgent-v0"
__all__ = ["ENV_ID", "CompromisedAgentEnv", "__version__", "register"]


def register() -> None:
    """Register :data:`ENV_ID` once (its factory is imported when gymnasium first makes the env)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="sb3_marlsec.registration:make_compromised_env")


register()
