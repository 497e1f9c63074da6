"""When the attacker acts: the *when* half of an attack (as the design splits it).

``G_m`` asks its timing at every step of the underlying game whether the compromised agent's action is
replaced there; on the other steps the agent plays its own policy and ``G_m`` advances internally.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from sb3_marlsec.teams.base import action_masks, live_agents
from sb3_marlsec.type_aliases import ActionDict, AgentID, MaskDict, ObsDict

#: Fraction of clean ``c`` samples tied at the threshold above which calibration warns (the report's rate
#: tolerance: realised rates within 0.05 of nominal).
TIE_TOLERANCE = 0.05

if TYPE_CHECKING:
    from sb3_marlsec.teams.base import Team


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
    #: True if the attacker itself decides, at the steps offered, whether to attack (:class:`LearnedTiming`).
    gated: ClassVar[bool] = False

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

    def bind(self, team: Team, compromised: AgentID) -> None:  # noqa: B027 - optional hook
        """Called once by whoever uses this timing (``G_m`` or an attack) with the victims and ``m``."""

    def spawn(self) -> Timing:
        """A new timing with this one's settings and none of its episode state, unbound: what an attack
        hands the ``G_m`` it trains on, so that the attack stays the one owner of its timing."""
        return type(self)(self.rate)

    def bind_env(self, env: Any) -> None:  # noqa: B027 - optional hook
        """Called once with the PettingZoo env the timing runs on (before any episode)."""

    def reset(self, rng: np.random.Generator) -> None:
        """Called at every episode start with the env's timing generator."""
        self.rng = rng

    @abstractmethod
    def should_attack(
        self, obs: ObsDict, team_actions: ActionDict, action_masks: MaskDict | None = None
    ) -> bool:
        """Whether to replace the compromised agent's action at this step (``action_masks``: the env's,
        where it has them)."""


class BernoulliTiming(Timing):
    """Randomly-timed (the paper's Sec. 3.3): each step is attacked independently with probability ``p``."""

    name = "bernoulli"

    def should_attack(
        self, obs: ObsDict, team_actions: ActionDict, action_masks: MaskDict | None = None
    ) -> bool:
        rate = self._rate
        return rate >= 1.0 or (rate > 0.0 and self.rng.random() < rate)


def _masks_of(masks: MaskDict | None, agent: AgentID) -> dict:
    """``action_masks=`` for one agent's call, only where the env has masks (MPE teams never see it)."""
    return {"action_masks": {agent: masks[agent]}} if masks and agent in masks else {}


def _available(probs: np.ndarray, masks: MaskDict | None, agent: AgentID) -> np.ndarray:
    """The probabilities of the available actions only: ``c`` compares choices ``m`` actually has."""
    if not masks or agent not in masks:
        return probs
    return np.asarray(probs)[np.asarray(masks[agent]).astype(bool)]


def c_value(probs: np.ndarray) -> float:
    """Lin et al. (2017)'s c-function: ``max_a pi(a|s) - min_a pi(a|s)`` (the paper's Sec. 3.3)."""
    return float(np.max(probs) - np.min(probs))


class StrategicTiming(Timing):
    """Strategically-timed (Lin et al. 2017; the paper's Sec. 3.3): attack when ``c(s) > beta``.

    ``beta`` is calibrated per team as the ``(1 - p)`` quantile of ``c`` over clean episodes
    (:meth:`calibrate`). Attacking moves the team off its clean state distribution, where ``c`` is
    distributed differently, so the realised rate under attack can differ a lot from ``p`` (measured: 0.58
    at p = 0.25 against a MADDPG simple_spread team). A rate table of measured (``beta``, realised rate
    under attack) pairs (:meth:`set_rate_table`) corrects this: ``beta`` is then read off the table so the
    realised rate matches ``p``. Both are kept with the attack, so setting a new rate needs no new
    episodes. ``p = 1`` attacks every step, ``p = 0`` none.

    :param rate: the nominal attack rate ``p``.
    :param c_samples: ``c`` values of the compromised agent on clean episodes (from :meth:`calibrate`).
    :param rate_table: ``[2, K]``: thresholds and the rates they realised under attack.
    """

    name = "timed"

    def __init__(
        self,
        rate: float = 1.0,
        c_samples: np.ndarray | None = None,
        rate_table: np.ndarray | None = None,
        anchors: np.ndarray | None = None,
    ) -> None:
        super().__init__(rate)
        self.c_samples = None if c_samples is None else np.sort(np.asarray(c_samples, dtype=np.float64))
        self.rate_table: np.ndarray | None = None
        if rate_table is not None:
            self.set_rate_table(rate_table[0], rate_table[1])
        #: ``[2, K]``: rates and the thresholds refined for exactly those rates (they take precedence).
        self.anchors: np.ndarray | None = None if anchors is None else np.asarray(anchors, dtype=np.float64)
        #: A threshold that overrides the rate (used while measuring the rate table).
        self.fixed_beta: float | None = None
        self._beta_for = (math.nan, math.nan)
        self.team: Team | None = None
        self.compromised: AgentID | None = None

    def bind(self, team: Team, compromised: AgentID) -> None:
        self.team, self.compromised = team, compromised

    def spawn(self) -> StrategicTiming:
        """The clean calibration (``c`` sample and rate table) at this rate; the anchors, refined under the
        trained attacker, stay with the attack."""
        return StrategicTiming(self.rate, self.c_samples, self.rate_table)

    @property
    def beta(self) -> float:
        """The threshold for the current rate (``-inf`` at ``p = 1``, ``+inf`` at ``p = 0``)."""
        if self._rate >= 1.0:
            return -math.inf
        if self._rate <= 0.0:
            return math.inf
        if self.c_samples is None or self.c_samples.size == 0:
            raise RuntimeError("the strategic timing is not calibrated: call calibrate() first")
        if self._beta_for[0] != self._rate:  # cached: should_attack reads it every step
            hit = None if self.anchors is None else np.flatnonzero(np.isclose(self.anchors[0], self._rate))
            if hit is not None and hit.size:
                beta = float(self.anchors[1, hit[0]])
            elif self.rate_table is not None:  # realised rate falls as beta grows: interpolate on it
                betas, realised = self.rate_table
                beta = float(np.interp(self._rate, realised[::-1], betas[::-1]))
            else:
                beta = float(np.quantile(self.c_samples, 1.0 - self._rate))
            self._beta_for = (self._rate, beta)
        return self._beta_for[1]

    def set_c_samples(self, samples: np.ndarray) -> None:
        """Use ``samples`` of ``c`` as the clean sample (a black-box attack computes them on its clone)."""
        self.c_samples = np.sort(np.asarray(samples, dtype=np.float64))
        self.rate_table, self.anchors = None, None
        self._beta_for = (math.nan, math.nan)
        self._warn_if_tied()

    def set_rate_table(self, betas: np.ndarray, realised: np.ndarray) -> None:
        """Use measured (threshold, realised rate under attack) pairs to pick ``beta`` for a rate."""
        betas, realised = np.asarray(betas, dtype=np.float64), np.asarray(realised, dtype=np.float64)
        order = np.argsort(betas, kind="stable")
        # noise must not make the map non-invertible: the least-squares non-increasing fit (a running
        # minimum would be biased low, and so realise rates above the nominal ones)
        monotone = _isotonic_decreasing(realised[order])
        self.rate_table = np.stack([betas[order], monotone])
        self.anchors = None
        self._beta_for = (math.nan, math.nan)

    def set_anchor(self, rate: float, beta: float) -> None:
        """Use ``beta`` whenever the rate is ``rate`` (a threshold refined for exactly that rate)."""
        rates, betas = ([], []) if self.anchors is None else (list(self.anchors[0]), list(self.anchors[1]))
        keep = [i for i, r in enumerate(rates) if not np.isclose(r, rate)]
        rates, betas = [rates[i] for i in keep] + [float(rate)], [betas[i] for i in keep] + [float(beta)]
        self.anchors = np.array([rates, betas], dtype=np.float64)
        self._beta_for = (math.nan, math.nan)

    def calibrate(self, env, team: Team, compromised: AgentID, *, n_episodes: int, seed: int) -> float:
        """Collect ``c`` of ``compromised`` on ``n_episodes`` clean episodes of the PettingZoo ``env``
        (episode ``i`` reset with ``seed + i``); returns ``beta`` for the current rate."""
        samples = []
        for episode in range(n_episodes):
            obs, infos = env.reset(seed=seed + episode)  # smax_3m: the first step's masks are in these infos
            team.reset(seed=seed + episode)
            while env.agents:
                obs, live_infos = live_agents(env.agents, obs, infos)  # a unit that just died is not sampled
                masks = action_masks(live_infos)
                actions = team.act(obs, action_masks=masks) if masks else team.act(obs)
                if compromised in obs:  # after act, as should_attack reads c (a recurrent team's state)
                    probs = team.action_probs(
                        {compromised: obs[compromised]}, **_masks_of(masks, compromised)
                    )
                    samples.append(c_value(_available(probs[compromised], masks, compromised)))
                obs, _, _, _, infos = env.step(actions)
        self.c_samples = np.sort(np.asarray(samples, dtype=np.float64))
        self._beta_for = (math.nan, math.nan)
        self.bind(team, compromised)
        self._warn_if_tied()
        return self.beta

    def _warn_if_tied(self) -> None:
        """Warn when many clean ``c`` values equal the threshold: ``c > beta`` cannot then realise the rate
        (a team whose ``pi_m`` is uniform has ``c = 0`` everywhere, and attacks nowhere)."""
        if self.c_samples is None or self.c_samples.size == 0 or not 0.0 < self._rate < 1.0:
            return  # nothing sampled: beta says so when it is read
        beta = float(np.quantile(self.c_samples, 1.0 - self._rate))
        tied = float(np.mean(self.c_samples == beta))
        if tied > TIE_TOLERANCE:
            clean = float(np.mean(self.c_samples > beta))
            warnings.warn(
                f"strategic timing at rate {self._rate}: {tied:.0%} of the clean c samples equal the "
                f"threshold {beta:.6g}, so the clean attack rate is {clean:.3f}, not {self._rate} (c ties: "
                "this pi_m barely varies its confidence; a randomly-timed attack realises the rate)",
                stacklevel=3,
            )

    def should_attack(
        self, obs: ObsDict, team_actions: ActionDict, action_masks: MaskDict | None = None
    ) -> bool:
        if self.fixed_beta is None:
            if self._rate >= 1.0:
                return True
            if self._rate <= 0.0:
                return False
        if self.team is None or self.compromised is None:
            raise RuntimeError("the strategic timing is not bound to a team: call bind() or calibrate()")
        m = self.compromised
        probs = self.team.action_probs({m: obs[m]}, **_masks_of(action_masks, m))[m]
        return c_value(_available(probs, action_masks, m)) > (
            self.beta if self.fixed_beta is None else self.fixed_beta
        )


def _isotonic_decreasing(values: np.ndarray) -> np.ndarray:
    """The non-increasing sequence closest to ``values`` in least squares (pool adjacent violators)."""
    blocks: list[list[float]] = []  # [mean, weight]
    for v in values.astype(np.float64):
        blocks.append([float(v), 1.0])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            mean, weight = blocks.pop()
            prev = blocks[-1]
            prev[0] = (prev[0] * prev[1] + mean * weight) / (prev[1] + weight)
            prev[1] += weight
    return np.concatenate([np.full(int(w), m) for m, w in blocks])


#: How :class:`LearnedTiming` makes a fixed-length episode's budget ``p * horizon`` a whole number of steps.
BUDGET_ROUNDINGS = ("expected", "round")


class LearnedTiming(Timing):
    """A learned *when* under an attack budget: the attacker itself gates each step it is offered.

    An extension beyond the design's two timings (Bernoulli and Lin et al.'s c-threshold), for learned
    attackers only (``timing="learned"``): their policy outputs a gate before its action, and ``m`` is
    attacked where the gate is positive *and* the budget allows (Lin et al. 2017 time their attack by ``c``;
    here the attacker learns when, as the paper's Sec. 3.3 asks of *strategic* timing). The budget fixes
    (MPE) or bounds (SMAX) the realised rate:

    - fixed-length episodes (MPE: ``max_cycles`` steps, read from the env by :meth:`bind_env`, or
      ``horizon=``): a budget of exactly ``B`` attacked steps per episode, anywhere in it (once the steps
      left are no more than the budget left, every step is attacked whatever the gate says). With
      ``rounding="expected"`` (the default) ``B`` is ``floor(p * horizon)`` plus one with probability
      ``frac(p * horizon)``, drawn at each reset from the timing's generator, so the expected realised rate
      is ``p`` itself, as a Bernoulli timing's (25% of 25 steps: 6 or 7 attacked steps, 6.25 on average);
      with ``"round"`` ``B = round(p * horizon)`` in every episode (6 of 25 steps: a realised 0.24; the
      rule of attackers saved without a ``budget_rounding`` entry, which keep it when loaded);
    - otherwise (SMAX battles end when a side is dead): a running budget, an attack at ``m``'s ``t``-th step
      (from 0) only if ``attacked + 1 <= p * (t + 1) + slack`` (``slack`` 0 by default: the realised rate
      never exceeds ``p``; a slack lets early steps be attacked at the cost of up to ``slack / T`` more).

    The attacker sees two features after ``m``'s observation (:meth:`features`): the step ``t / horizon``
    (``t / 100`` without a horizon) and the budget left (a fraction of the episode's budget, or with a
    running budget whether the next step may be attacked).

    :param rate: the nominal attack rate ``p``.
    :param horizon: the episode length, if episodes have a fixed one.
    :param slack: the running budget's slack (attacks beyond ``p * t``), without a horizon.
    :param rounding: how a fixed-length episode's budget is made whole, one of :data:`BUDGET_ROUNDINGS`.
    """

    name = "learned"
    gated = True
    #: number of features :meth:`features` appends to ``m``'s observation.
    n_features = 2

    def __init__(
        self, rate: float = 1.0, horizon: int | None = None, slack: float = 0.0, rounding: str = "expected"
    ) -> None:
        super().__init__(rate)
        if rounding not in BUDGET_ROUNDINGS:
            raise ValueError(f"unknown budget rounding {rounding!r}; valid: {list(BUDGET_ROUNDINGS)}")
        if horizon is not None and (isinstance(horizon, bool) or int(horizon) < 1):
            raise ValueError(f"horizon must be a positive number of steps or None, got {horizon!r}")
        if not math.isfinite(float(slack)) or float(slack) < 0:
            raise ValueError(f"slack must be a finite number >= 0, got {slack!r}")
        self.horizon = None if horizon is None else int(horizon)
        self.slack = float(slack)
        self.rounding = rounding
        self.steps = self.attacked = 0
        self._extra = 0  # this episode's extra budget step ("expected" rounding)
        #: whether the step just offered must be attacked (the rest of the episode is the budget left)
        self.forced = False

    def spawn(self) -> LearnedTiming:
        return LearnedTiming(self.rate, self.horizon, self.slack, self.rounding)

    def bind_env(self, env: Any) -> None:
        if self.horizon is None:
            cycles = getattr(getattr(env, "unwrapped", env), "max_cycles", None)
            self.horizon = int(cycles) if cycles else None

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.steps = self.attacked = 0
        self.forced = False
        self._extra = 0
        if self.horizon is not None and self.rounding == "expected":
            frac = self._rate * self.horizon - math.floor(self._rate * self.horizon)
            self._extra = int(frac > 0.0 and rng.random() < frac)  # no draw when p * horizon is whole

    @property
    def budget(self) -> int | None:
        """Attacks allowed in this episode (fixed-length episodes), else None."""
        if self.horizon is None:
            return None
        if self.rounding == "round":
            return round(self._rate * self.horizon)
        return math.floor(self._rate * self.horizon) + self._extra

    def allowed(self) -> bool:
        """Whether an attack at ``m``'s next step stays within the budget."""
        if self.horizon is not None:
            return self.attacked < self.budget
        return self.attacked + 1 <= self._rate * (self.steps + 1) + self.slack

    def should_attack(
        self, obs: ObsDict, team_actions: ActionDict, action_masks: MaskDict | None = None
    ) -> bool:
        """Whether this step (one of ``m``'s) is offered to the attacker's gate; it is counted either way."""
        offered = self._rate > 0.0 and self.allowed()
        self.forced = (
            offered
            and self.horizon is not None
            and self.horizon - self.steps <= ((self.budget or 0) - self.attacked)
        )
        self.steps += 1
        return offered

    def decide(self, gate: float) -> bool:
        """At an offered step: attack if the gate is positive or the budget must be spent now; recorded."""
        attacked = bool(gate > 0.0) or self.forced
        self.attacked += attacked
        return attacked

    def features(self) -> np.ndarray:
        """``[t / horizon, budget left]`` for the step just offered (see the class docstring)."""
        t = self.steps - 1
        if self.horizon is not None:
            budget = self.budget or 0
            left = (budget - self.attacked) / budget if budget else 0.0
            return np.array([t / self.horizon, left], dtype=np.float32)
        return np.array([t / 100.0, float(self.allowed())], dtype=np.float32)

    def params(self) -> dict[str, Any]:
        """What a saved attack keeps to rebuild this timing."""
        return {"horizon": self.horizon, "slack": self.slack, "rounding": self.rounding}


#: name -> timing class, for ``timing="..."``.
TIMINGS: dict[str, type[Timing]] = {
    BernoulliTiming.name: BernoulliTiming,
    StrategicTiming.name: StrategicTiming,
    LearnedTiming.name: LearnedTiming,
}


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
