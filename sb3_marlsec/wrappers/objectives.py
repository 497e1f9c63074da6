"""Attacker objectives: how ``G_m`` turns one step of the Markov game into the attacker's reward.

An objective sees each :class:`~sb3_marlsec.type_aliases.Transition` of the underlying game (also the
steps the attacker does not control, so a semi-MDP step sums them) and returns a float. ``zero_sum`` is
the seed's zero-sum attack (Sec. 3.3, Eq. 15): the attacker's reward is minus the team reward.
Later attacks (counterfactual-KL, AIRL rewards) plug in here with the same interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

from sb3_marlsec.type_aliases import Transition

if TYPE_CHECKING:
    from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv


class Objective(ABC):
    """The attacker's reward of one game step. Subclasses set ``name`` and implement :meth:`reward`."""

    name: ClassVar[str] = ""
    #: Boxes (DESIGN.md §4) whose information this objective may use.
    boxes: ClassVar[tuple[str, ...]] = ("white",)

    def bind(self, env: CompromisedAgentEnv) -> None:  # noqa: B027 - optional hook
        """Called once by the env that uses this objective (objectives needing the env keep it)."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Called at every episode start of the underlying game."""

    @abstractmethod
    def reward(self, transition: Transition) -> float:
        """The attacker's reward for ``transition``."""


class ZeroSum(Objective):
    """Zero-sum attack (seed Eq. 15, white box): ``r_t = -(sum of the cooperating agents' env rewards)``."""

    name = "zero_sum"

    def reward(self, transition: Transition) -> float:
        return -transition.team_reward


#: name -> objective class, for ``objective="..."``.
OBJECTIVES: dict[str, type[Objective]] = {ZeroSum.name: ZeroSum}


def make_objective(objective: str | Objective) -> Objective:
    """An :class:`Objective` from its name or itself.

    :raises ValueError: for an unknown name, listing the valid ones.
    """
    if isinstance(objective, Objective):
        return objective
    if not isinstance(objective, str) or objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; valid: {sorted(OBJECTIVES)}")
    return OBJECTIVES[objective]()
