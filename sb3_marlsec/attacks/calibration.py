"""Calibration of the strategic timing (Lin et al. 2017): ``beta`` for a target rate.

Three steps. :func:`calibrate_clean` collects ``c(s) = max_a pi_m(a|s) - min_a pi_m(a|s)`` on clean episodes,
whose ``(1 - p)`` quantile is the first guess of ``beta``. An attack changes the states it visits, so
:func:`measure_rate_table` then plays the attack itself at ``RATE_TABLE_POINTS`` thresholds and records
the rate each realises; :class:`~sb3_marlsec.wrappers.timing.StrategicTiming` interpolates ``beta`` on that
table. :func:`refine_anchors` finally corrects ``beta`` at the reported rates (0.25, 0.5, 0.75) on a
larger sample, so that each realises its nominal rate. All run on the calibration seeds
(``CALIBRATION_SEED`` onwards), apart from training, validation and test seeds. The replacement
(``timed``) and the learned attackers share it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_marlsec.envs import make_env
from sb3_marlsec.evaluation.team_eval import run_episodes
from sb3_marlsec.seeds import CALIBRATION_SEED
from sb3_marlsec.wrappers.timing import StrategicTiming

#: Clean episodes of the calibration.
DEFAULT_CALIBRATION_EPISODES = 100
#: Thresholds (quantiles of the clean ``c`` sample) whose realised rate under attack is measured.
RATE_TABLE_POINTS = 41
#: Attacked episodes per threshold of the rate table.
DEFAULT_TABLE_EPISODES = 40
#: Rates whose threshold is refined after the table (the columns of the paper's Table 2 between 0 and 1).
ANCHOR_RATES = (0.25, 0.5, 0.75)
#: Episodes per refinement measurement, refinement rounds, and the tolerance that stops them.
ANCHOR_EPISODES, ANCHOR_ROUNDS, ANCHOR_TOLERANCE = 2000, 3, 0.005


#: Keys of a strategic timing's arrays in a saved attack.
TIMING_ARRAYS = ("c_samples", "rate_table", "anchors")


def calibrate_clean(attack: Any, timing: StrategicTiming, n_episodes: int) -> None:
    """``c`` of the attack's compromised agent on ``n_episodes`` clean episodes, into ``timing``; a
    black-box attack takes its surrogate's ``c`` sample (the ``pi_m`` clone on reconnaissance) instead."""
    if attack.surrogate is not None:
        timing.set_c_samples(attack.surrogate.c_samples)
        return
    env = make_env(attack.env_name, **attack.env_kwargs)
    timing.calibrate(env, attack.team, attack.compromised, n_episodes=n_episodes, seed=CALIBRATION_SEED)


def calibrate_under_attack(attack: Any, timing: StrategicTiming) -> None:
    """The rate table, then the anchors, with the attack's ``table_episodes``/``anchor_episodes`` on the
    calibration seeds after its clean ones."""
    first = CALIBRATION_SEED + attack.calibration_episodes
    measure_rate_table(attack, timing, attack.table_episodes, first)
    if attack.anchor_episodes > 0:
        refine_anchors(attack, timing, first + attack.table_episodes, n_episodes=attack.anchor_episodes)


def timing_arrays(timing: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """A strategic timing's calibration as saved arrays (nothing for a Bernoulli timing)."""
    values = {key: getattr(timing, key, None) for key in TIMING_ARRAYS}
    return {prefix + key: value for key, value in values.items() if value is not None}


def restore_timing(timing: Any, arrays: dict[str, np.ndarray], prefix: str = "") -> None:
    """Put :func:`timing_arrays`' arrays back into a strategic ``timing`` (no-op for a Bernoulli one)."""
    if not isinstance(timing, StrategicTiming) or prefix + "c_samples" not in arrays:
        return
    timing.set_c_samples(arrays[prefix + "c_samples"])
    if prefix + "rate_table" in arrays:
        timing.set_rate_table(*arrays[prefix + "rate_table"])
    if prefix + "anchors" in arrays:
        timing.anchors = np.asarray(arrays[prefix + "anchors"], dtype=np.float64)


def measure_rate_table(attack: Any, timing: StrategicTiming, n_episodes: int, first_seed: int) -> None:
    """Play ``attack`` (whose timing is ``timing``) at each threshold; store the realised rates."""
    if timing.c_samples is None:
        raise RuntimeError("measure the clean c sample first (calibrate_clean)")
    betas = np.unique(np.quantile(timing.c_samples, np.linspace(0.0, 1.0, RATE_TABLE_POINTS)))
    realised = [_realised(attack, timing, float(beta), n_episodes, first_seed) for beta in betas]
    timing.set_rate_table(betas, np.asarray(realised))


def _realised(attack: Any, timing: StrategicTiming, beta: float, n_episodes: int, first_seed: int) -> float:
    timing.fixed_beta = beta
    try:
        stats = run_episodes(
            attack.env_name,
            attack.team,
            n_episodes=n_episodes,
            seed=first_seed,
            attack=attack,
            env_kwargs=attack.env_kwargs,
        )
    finally:
        timing.fixed_beta = None
    return float(np.mean(stats.attacked_fraction))


def refine_anchors(
    attack: Any,
    timing: StrategicTiming,
    first_seed: int,
    *,
    rates: tuple[float, ...] = ANCHOR_RATES,
    n_episodes: int = ANCHOR_EPISODES,
    rounds: int = ANCHOR_ROUNDS,
    tolerance: float = ANCHOR_TOLERANCE,
) -> dict[float, tuple[float, float]]:
    """For each rate ``p``: the table's threshold for ``p``, then secant steps on the measured
    (threshold, realised rate) points (the first step moves the table query by the error), each measured
    on the same ``n_episodes`` episodes; the threshold whose measured rate is closest to ``p`` is ``p``'s
    anchor.

    :returns: ``{p: (beta, realised)}`` as measured on episodes ``first_seed..``.
    """
    if timing.rate_table is None:
        raise RuntimeError("measure the rate table first (measure_rate_table)")
    betas, realised = timing.rate_table

    def from_table(q: float) -> float:
        return float(np.interp(np.clip(q, 0.0, 1.0), realised[::-1], betas[::-1]))

    out = {}
    for rate in rates:
        points: list[tuple[float, float]] = []
        beta = from_table(rate)
        for _ in range(rounds):
            points.append((beta, _realised(attack, timing, beta, n_episodes, first_seed)))
            if abs(points[-1][1] - rate) <= tolerance:
                break
            if len(points) == 1:
                beta = from_table(rate + (rate - points[0][1]))
            else:  # secant through the two measured points closest to the target rate
                (b1, r1), (b2, r2) = sorted(points, key=lambda pt: abs(pt[1] - rate))[:2]
                beta = b1 + (rate - r1) * (b2 - b1) / (r2 - r1) if r2 != r1 else from_table(rate)
                lo, hi = float(betas.min()), float(betas.max())
                beta = float(np.clip(beta, lo, hi))
        out[rate] = min(points, key=lambda pt: abs(pt[1] - rate))
    for rate, (beta, _) in out.items():
        timing.set_anchor(rate, beta)
    return out
