"""sb3_marlsec: attack a frozen cooperative multi-agent team through one compromised agent.

Implements *Compromised-agent attacks on c-MARL* (the seed thesis, ``shared/seed-paper``): the frozen team
collapses the Markov game into the attacker's MDP ``G_m`` (:class:`CompromisedAgentEnv`), on which SB3
trains the attacker.
"""

from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv
from sb3_marlsec.wrappers.registration import ENV_ID, register

__version__ = "0.1.0"
__all__ = ["ENV_ID", "CompromisedAgentEnv", "__version__"]

register()
