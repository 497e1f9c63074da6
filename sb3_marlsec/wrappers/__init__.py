"""Wrappers: the compromised-agent MDP ``G_m`` and its pluggable objective and timing."""

from sb3_marlsec.wrappers.compromised import BOXES, CompromisedAgentEnv
from sb3_marlsec.wrappers.objectives import OBJECTIVES, Objective, ZeroSum, make_objective
from sb3_marlsec.wrappers.timing import TIMINGS, BernoulliTiming, Timing, make_timing

__all__ = [
    "BOXES",
    "OBJECTIVES",
    "TIMINGS",
    "BernoulliTiming",
    "CompromisedAgentEnv",
    "Objective",
    "Timing",
    "ZeroSum",
    "make_objective",
    "make_timing",
]
