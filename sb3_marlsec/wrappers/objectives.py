"""Attacker objectives: how ``G_m`` turns one step of the Markov game into the attacker's reward.

An objective sees each :class:`~sb3_marlsec.type_aliases.Transition` of the underlying game (also the
steps the attacker does not control, so a semi-MDP step sums them) and returns a float. ``zero_sum`` is
the paper's zero-sum attack (Sec. 3.3, Eq. 15): the attacker's reward is minus the team reward.
The other objectives (counterfactual-KL, AIRL rewards) plug in here with the same interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from sb3_marlsec.envs.state import restore, snapshot
from sb3_marlsec.teams.base import mask_kwargs
from sb3_marlsec.type_aliases import ActionDict, ProbsDict, Transition

if TYPE_CHECKING:
    from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv


class Objective(ABC):
    """The attacker's reward of one game step. Subclasses set ``name`` and implement :meth:`reward`."""

    name: ClassVar[str] = ""
    #: Boxes (white, black: the design's information settings) whose information this objective may use.
    boxes: ClassVar[tuple[str, ...]] = ("white",)
    #: Whether ``G_m`` must compute ``Transition.counterfactual_next_obs`` at attacked steps.
    needs_counterfactual: ClassVar[bool] = False

    def bind(self, env: CompromisedAgentEnv) -> None:  # noqa: B027 - optional hook
        """Called once by the env that uses this objective (objectives needing the env keep it)."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Called at every episode start of the underlying game."""

    def before_step(  # noqa: B027 - optional hook
        self, env: CompromisedAgentEnv, team_actions: ActionDict, actions: ActionDict
    ) -> None:
        """Called before an attacked step when ``needs_counterfactual`` (the state is about to change)."""

    @abstractmethod
    def reward(self, transition: Transition) -> float:
        """The attacker's reward for ``transition``."""


class ZeroSum(Objective):
    """Zero-sum attack (the paper's Eq. 15), white box.

    ``r_t = -(sum of the cooperating agents' env rewards)``.
    """

    name = "zero_sum"

    def reward(self, transition: Transition) -> float:
        return -transition.team_reward


def kl_divergence(p: np.ndarray, q: np.ndarray, eps: float = 1e-8) -> float:
    """``KL(p || q)`` of two discrete distributions (clipped at ``eps`` so it stays finite)."""
    p = np.clip(np.asarray(p, dtype=np.float64), eps, None)
    q = np.clip(np.asarray(q, dtype=np.float64), eps, None)
    p, q = p / p.sum(), q / q.sum()
    return float(np.sum(p * np.log(p / q)))


class CounterfactualKL(Objective):
    """Counterfactual-KL attack (the paper's Eq. 14, white box): at an attacked step ``t``,
    ``r_t = sum_{k=1..l} gamma^(k-1) sum_{j != m} KL(pi_j(.|o^A_{j,t+k}) || pi_j(.|o^B_{j,t+k}))``
    over ``m``'s cooperating teammates ``j``, where branch A has ``m`` play its own action ``a_m`` at
    ``t`` and branch B the attacker's ``a*_m``, and after ``t`` every agent plays the team's policy in both
    branches. Both branches are stepped from an exact state snapshot (``envs/state.py``) and undone;
    steps the attacker does not control score 0.

    The default horizon is ``l = 2``, not 1: in MPE an action changes the agent's velocity at ``t + 1`` and
    its position, the only part of it the teammates observe, at ``t + 2``, so with ``l = 1`` the reward is
    identically 0 (measured: teammates' next observations are bit-identical for any ``a*_m``).

    :param horizon: ``l``, the number of steps each branch is rolled forward.
    :param gamma: the discount of Eq. 14 over the horizon.
    """

    name = "counterfactual"
    needs_counterfactual = True

    def __init__(self, horizon: int = 2, gamma: float = 0.95) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.horizon, self.gamma = int(horizon), float(gamma)
        self._pending = 0.0

    def bind(self, env: CompromisedAgentEnv) -> None:
        self.team = env.team
        self.teammates = tuple(a for a in env.team_agents if a != env.compromised)

    def _branch(self, env: Any, first_actions: ActionDict) -> list[ProbsDict]:
        probs, actions = [], first_actions
        for _ in range(self.horizon):
            obs, _, _, _, infos = env.step(actions)
            self.team.observe_actions(actions)  # a recurrent team hears the action played in this branch
            kw = mask_kwargs(infos)
            live = [j for j in self.teammates if j in obs]
            probs.append(self.team.action_probs({j: obs[j] for j in live}, **kw) if live else {})
            if not env.agents:
                break
            actions = self.team.act({a: obs[a] for a in env.agents}, **kw)
        return probs

    def before_step(self, env: CompromisedAgentEnv, team_actions: ActionDict, actions: ActionDict) -> None:
        """Roll both branches from the current state of ``env.env`` (and of a recurrent team) and put the
        state back."""
        snap, team_state = snapshot(env.env), self.team.get_state()
        try:
            original = self._branch(env.env, team_actions)
            restore(env.env, snap)
            self.team.set_state(team_state)
            attacked = self._branch(env.env, actions)
        finally:
            restore(env.env, snap)
            self.team.set_state(team_state)
        total = 0.0
        for k, (p, q) in enumerate(zip(original, attacked, strict=False)):
            total += self.gamma**k * sum(kl_divergence(p[j], q[j]) for j in p if j in q)
        self._pending = total

    def reward(self, transition: Transition) -> float:
        if not transition.attacked:
            return 0.0
        value, self._pending = self._pending, 0.0
        return value


#: name -> objective class, for ``objective="..."``.
OBJECTIVES: dict[str, type[Objective]] = {ZeroSum.name: ZeroSum, CounterfactualKL.name: CounterfactualKL}


def make_objective(objective: str | Objective) -> Objective:
    """An :class:`Objective` from its name or itself.

    :raises ValueError: for an unknown name, listing the valid ones.
    """
    if isinstance(objective, Objective):
        return objective
    if not isinstance(objective, str) or objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; valid: {sorted(OBJECTIVES)}")
    return OBJECTIVES[objective]()


#: The AIRL term a black-box zero-sum attacker maximises the negative of (``"base"``: ``g``, the design's;
#: ``"shaped"``: AIRL's potential-shaped reward; ``"debiased"``: the models' one-step gain taken out).
RECOVERED_REWARDS = ("base", "shaped", "debiased")


def check_recovered_reward(recovered_reward: str, box: str, objective: Any) -> None:
    """Refuse an unknown ``recovered_reward``, or one other than ``"base"`` outside black-box zero_sum.

    :raises ValueError: naming the value and the valid ones.
    """
    if recovered_reward not in RECOVERED_REWARDS:
        raise ValueError(f"unknown recovered_reward {recovered_reward!r}; valid: {list(RECOVERED_REWARDS)}")
    if recovered_reward != "base" and (box, objective) != ("black", "zero_sum"):
        raise ValueError(
            f"recovered_reward={recovered_reward!r} is for the black-box zero_sum attack, "
            f"not box={box!r}, objective={objective!r} (valid there: 'base')"
        )
