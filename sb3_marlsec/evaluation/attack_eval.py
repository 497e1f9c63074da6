"""``evaluate_attack``: a team under an attack at several attack rates (the rows of the paper's Table 2)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs import resolve_env
from sb3_marlsec.evaluation.stats import MeanCI, mean_ci
from sb3_marlsec.evaluation.team_eval import run_episodes
from sb3_marlsec.seeds import DEFAULT_RATES
from sb3_marlsec.teams.base import Team
from sb3_marlsec.wrappers.timing import check_rate


@dataclass(frozen=True)
class RateResult:
    """One attack rate: per-episode means with 95% CIs over ``episodes`` episodes.

    :param rate: the nominal attack rate.
    :param realised_rate: the fraction of steps actually attacked.
    :param team_reward: the cooperating agents' summed return.
    :param metrics: the env metrics (the design's).
    :param drop: ``(R_clean - R_attack) / |R_clean|`` against the rate-0 row (None without one).
    :param drop_half_width: its 95% CI half-width (the rows share their episodes: the delta method on the
        paired per-episode returns; None without a rate-0 row, NaN for one episode).
    """

    rate: float
    realised_rate: MeanCI
    team_reward: MeanCI
    metrics: dict[str, MeanCI]
    drop: float | None
    episodes: int
    seed: int
    drop_half_width: float | None = None


def drop_ci(clean: Sequence[float], attacked: Sequence[float], confidence: float = 0.95) -> MeanCI:
    """``(mean(clean) - mean(attacked)) / |mean(clean)|`` over paired episodes, with a Student-t half-width
    from the ratio's linearisation (delta method): the per-episode influence
    ``((c_i - a_i) - D) / |C| - D * sign(C) * (c_i - C) / C^2`` for the means ``C`` (clean) and ``D``
    (difference); every reported number carries a CI."""
    c, a = np.asarray(clean, dtype=np.float64), np.asarray(attacked, dtype=np.float64)
    if c.shape != a.shape:
        raise ValueError(f"paired episodes needed: {c.size} clean, {a.size} attacked")
    big_c, d = float(c.mean()), c - a
    big_d = big_c - float(a.mean())  # the drop as defined (the design's), to the last bit
    influence = (d - big_d) / abs(big_c) - big_d * np.sign(big_c) * (c - big_c) / big_c**2
    spread = mean_ci(influence, confidence)
    return MeanCI(big_d / abs(big_c), spread.half_width, spread.n)


def evaluate_attack(
    env_name: str | ParallelEnv,
    team: Team,
    attack: Any,
    *,
    rates: Sequence[float] = DEFAULT_RATES,
    n_episodes: int = 200,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    on_rate: Callable[[float], None] | None = None,
) -> list[RateResult]:
    """Measure ``team`` under ``attack`` at each rate, on episodes ``seed..seed+n_episodes-1`` (the same
    episodes at every rate). The attack's rate is restored afterwards.

    :param env_name: an env name, or an env made by :func:`~sb3_marlsec.envs.make_env` (its episodes are
        played on fresh envs built the same way).
    :param on_rate: called with each rate once its episodes are played (progress).

    :raises ValueError: for no rates, a rate outside [0, 1] or ``n_episodes`` < 1, before any episode.
    """
    env_name, env_kwargs = resolve_env(env_name, env_kwargs)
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
            if on_rate is not None:
                on_rate(rate)
    finally:
        attack.rate = original
    clean_returns = next((s.team_reward for r, s in rows if r == 0.0), None)
    clean = None if clean_returns is None else float(np.mean(clean_returns))
    results = []
    for rate, stats in rows:
        drop = half = None
        if clean:
            estimate = drop_ci(clean_returns, stats.team_reward)
            drop, half = estimate.mean, estimate.half_width
        results.append(
            RateResult(
                rate=rate,
                realised_rate=mean_ci(stats.attacked_fraction),
                team_reward=mean_ci(stats.team_reward),
                metrics={k: mean_ci(v) for k, v in stats.metrics.items()},
                drop=drop,
                episodes=n_episodes,
                seed=seed,
                drop_half_width=half,
            )
        )
    return results
