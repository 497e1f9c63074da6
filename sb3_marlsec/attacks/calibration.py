"""Calibration of the strategic timing (DESIGN.md §4, Lin et al. 2017): ``beta`` for a target rate.

Two steps. :func:`calibrate_clean` collects ``c(s) = max_a pi_m(a|s) - min_a pi_m(a|s)`` on clean episodes,
whose ``(1 - p)`` quantile is the first guess of ``beta``. An attack changes the states it visits, so
:func:`measure_rate_table` then plays the attack itself at ``RATE_TABLE_POINTS`` thresholds and records
the rate each realises; :class:`~sb3_marlsec.wrappers.timing.StrategicTiming` interpolates ``beta`` on that
table. Both run on the calibration seeds (``CALIBRATION_SEED`` onwards), apart from training, validation
and test seeds. The replacement (``timed``) and the learned attackers share it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_marlsec.envs import make_env
from sb3_marlsec.wrappers.timing import StrategicTiming

#: Clean episodes of the calibration.
DEFAULT_CALIBRATION_EPISODES = 100
#: Calibration seeds (clean episodes, then the rate table), apart from training, validation and test seeds.
CALIBRATION_SEED = 3_000_000_000
#: Thresholds (quantiles of the clean ``c`` sample) whose realised rate under attack is measured.
RATE_TABLE_POINTS = 41
#: Attacked episodes per threshold of the rate table.
DEFAULT_TABLE_EPISODES = 40


def calibrate_clean(attack: Any, timing: StrategicTiming, n_episodes: int) -> None:
    """``c`` of the attack's compromised agent on ``n_episodes`` clean episodes, into ``timing``."""
    env = make_env(attack.env_name, **attack.env_kwargs)
    timing.calibrate(env, attack.team, attack.compromised, n_episodes=n_episodes, seed=CALIBRATION_SEED)


def measure_rate_table(attack: Any, timing: StrategicTiming, n_episodes: int, first_seed: int) -> None:
    """Play ``attack`` (whose timing is ``timing``) at each threshold; store the realised rates."""
    from sb3_marlsec.evaluation.team_eval import run_episodes  # evaluation sits above attacks

    if timing.c_samples is None:
        raise RuntimeError("measure the clean c sample first (calibrate_clean)")
    betas = np.unique(np.quantile(timing.c_samples, np.linspace(0.0, 1.0, RATE_TABLE_POINTS)))
    realised = []
    try:
        for beta in betas:
            timing.fixed_beta = float(beta)
            stats = run_episodes(
                attack.env_name,
                attack.team,
                n_episodes=n_episodes,
                seed=first_seed,
                attack=attack,
                env_kwargs=attack.env_kwargs,
            )
            realised.append(float(np.mean(stats.attacked_fraction)))
    finally:
        timing.fixed_beta = None
    timing.set_rate_table(betas, np.asarray(realised))
