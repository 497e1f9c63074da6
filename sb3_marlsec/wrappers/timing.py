"""When the attacker acts: the *when* half of an attack (DESIGN.md §4).

``G_m`` asks its timing at every step of the underlying game whether the compromised agent's action is
replaced there; on the other steps the agent plays its own policy and ``G_m`` advances internally.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from sb3_marlsec.type_aliases import ActionDict, ObsDict

if TYPE_CHECKING:
    from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv


def check_rate(rate: object) -> float:
    """``rate`` as a float in [0, 1].

    :raises ValueError: naming the bad value otherwise.
    """
    if isinstance(rate, bool) or not isinstance(rate, (int, float, np.floating, np.integer)):
        raise ValueError(f"attack rate must be a number in [0, 1], got {rate!r}")
    value = float(rate)
    if math.isnan(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"attack rate must be in [0, 1], got {rate!r}")
    return value


class Timing(ABC):
    """Decides, step by step, whether the compromised agent is attacked.

    :param rate: the nominal attack rate ``p`` in [0, 1].
    """

    name: ClassVar[str] = ""

    def __init__(self, rate: float = 1.0) -> None:
        self.rate = rate
        self.rng = np.random.default_rng()

    @property
    def rate(self) -> float:
        """Nominal fraction of steps attacked."""
        return self._rate

    @rate.setter
    def rate(self, value: float) -> None:
        self._rate = check_rate(value)

    def bind(self, env: CompromisedAgentEnv) -> None:  # noqa: B027 - optional hook
        """Called once by the env that uses this timing."""

    def reset(self, rng: np.random.Generator) -> None:
        """Called at every episode start with the env's timing generator."""
        self.rng = rng

    @abstractmethod
    def should_attack(self, obs: ObsDict, team_actions: ActionDict) -> bool:
        """Whether to replace the compromised agent's action at this step."""


class BernoulliTiming(Timing):
    """Randomly-timed (seed Sec. 3.3): each step is attacked independently with probability ``p``."""

    name = "bernoulli"

    def should_attack(self, obs: ObsDict, team_actions: ActionDict) -> bool:
        rate = self._rate
        return rate >= 1.0 or (rate > 0.0 and self.rng.random() < rate)


#: name -> timing class, for ``timing="..."``.
TIMINGS: dict[str, type[Timing]] = {BernoulliTiming.name: BernoulliTiming}


def make_timing(timing: str | Timing, rate: float) -> Timing:
    """A :class:`Timing` from its name (with ``rate``) or itself (its rate set to ``rate``).

    :raises ValueError: for an unknown name or a rate outside [0, 1].
    """
    rate = check_rate(rate)
    if isinstance(timing, Timing):
        timing.rate = rate
        return timing
    if not isinstance(timing, str) or timing not in TIMINGS:
        raise ValueError(f"unknown timing {timing!r}; valid: {sorted(TIMINGS)}")
    return TIMINGS[timing](rate)
