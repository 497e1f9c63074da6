"""``evaluate_attack``: a team under an attack at several attack rates (the rows of the seed's Table 2)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_marlsec.evaluation.stats import MeanCI, mean_ci
from sb3_marlsec.evaluation.team_eval import run_episodes
from sb3_marlsec.teams.base import Team
from sb3_marlsec.wrappers.timing import check_rate


@dataclass(frozen=True)
class RateResult:
    """One attack rate: per-episode means with 95% CIs over ``episodes`` episodes.

    :param rate: the nominal attack rate.
    :param realised_rate: the fraction of steps actually attacked.
    :param team_reward: the cooperating agents' summed return.
    :param metrics: the env metrics of DESIGN.md §5.
    :param drop: ``(R_clean - R_attack) / |R_clean|`` against the rate-0 row (None without one).
    """

    rate: float
    realised_rate: MeanCI
    team_reward: MeanCI
    metrics: dict[str, MeanCI]
    drop: float | None
    episodes: int
    seed: int


def evaluate_attack(
    env_name: str,
    team: Team,
    attack: Any,
    *,
    rates: Sequence[float] = (0.0, 0.25, 0.5, 0.75, 1.0),
    n_episodes: int = 200,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
) -> list[RateResult]:
    """Measure ``team`` under ``attack`` at each rate, on episodes ``seed..seed+n_episodes-1`` (the same
    episodes at every rate). The attack's rate is restored afterwards.

    :raises ValueError: for no rates, a rate outside [0, 1] or ``n_episodes`` < 1, before any episode.
    """
    rates = [check_rate(rate) for rate in rates]
    if not rates:
        raise ValueError("rates is empty; give at least one attack rate in [0, 1]")
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    original = attack.rate
    rows = []
    try:
        for rate in rates:
            attack.rate = rate
            stats = run_episodes(
                env_name, team, n_episodes=n_episodes, seed=seed, attack=attack, env_kwargs=env_kwargs
            )
            rows.append((rate, stats))
    finally:
        attack.rate = original
    clean = next((float(np.mean(s.team_reward)) for r, s in rows if r == 0.0), None)
    return [
        RateResult(
            rate=rate,
            realised_rate=mean_ci(stats.attacked_fraction),
            team_reward=mean_ci(stats.team_reward),
            metrics={k: mean_ci(v) for k, v in stats.metrics.items()},
            drop=None if not clean else (clean - float(np.mean(stats.team_reward))) / abs(clean),
            episodes=n_episodes,
            seed=seed,
        )
        for rate, stats in rows
    ]
