"""Every seed block of the project, and the default grid of attack rates, in one place.

Training and evaluation never share an env seed. Training episodes of a run with seed ``s`` use env seeds
``TRAIN_SEED_BASE * (s + 1) + episode`` (from 1e7 on); every block of evaluation episodes starts at a
multiple of 1e9 (:data:`EVALUATION_SEED_BLOCKS`), and the training seeds whose block would reach one of them
(99, 199, ..., 699) are refused by :func:`check_training_seed`.

======================  =============  ===========================================================
block                   first seed     used by
======================  =============  ===========================================================
training                1e7 * (s + 1)  ``marlsec train-team`` episodes of seed ``s``
validation              1e9            a team's (and an attacker's) validation during training
test                    2e9            a trained team's final measurement
calibration             3e9            the strategically-timed threshold (clean sample, rate table)
report                  4e9            ``marlsec report`` / ``evaluate`` / ``enjoy`` test episodes
reconnaissance          5e9            the black box's clean episodes
reward diagnostics      6e9            the recovered (AIRL) reward's held-out episodes
======================  =============  ===========================================================
"""

from __future__ import annotations

#: Training episodes of seed ``s`` start at env seed ``TRAIN_SEED_BASE * (s + 1)``.
TRAIN_SEED_BASE = 10_000_000
#: Where the blocks of evaluation episodes start (validation 1e9, test 2e9, ... diagnostics 7e9).
EVALUATION_SEED_BLOCKS = tuple(range(1_000_000_000, 8_000_000_000, 1_000_000_000))
#: First validation episode of a team or attacker in training (MADDPG, QMIX, ``marlsec train``).
VALIDATION_SEED = 1_000_000_000
#: First test episode of a trained team.
TEST_SEED = 2_000_000_000
#: Calibration episodes of a strategically-timed attack (clean sample, then the rate table).
CALIBRATION_SEED = 3_000_000_000
#: First test episode of the report (and of ``marlsec evaluate`` and ``enjoy`` by default).
REPORT_SEED = 4_000_000_000
#: First reconnaissance episode of the black box.
RECON_SEED = 5_000_000_000
#: First episode that diagnoses a recovered (AIRL) reward.
REWARD_EVAL_SEED = 6_000_000_000
#: QMIX's training battles of seed ``s`` start at env seed ``QMIX_TRAIN_SEED_BASE * s`` (its seeds are
#: therefore below ``VALIDATION_SEED // QMIX_TRAIN_SEED_BASE``: :func:`check_qmix_seed`).
QMIX_TRAIN_SEED_BASE = 1_000_000
#: ``marlsec demo``'s evaluation seeds start here plus its training seed, far from its training episodes.
EVAL_SEED_OFFSET = 1_000_000

#: The attack rates a sweep, the report and ``marlsec evaluate`` measure by default (the paper's Table 2).
DEFAULT_RATES: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)


def check_training_seed(seed: int) -> int:
    """``seed`` if its training episodes (env seeds ``TRAIN_SEED_BASE * (seed + 1) + i``) stay clear of the
    evaluation seeds; else ``ValueError``."""
    seed = int(seed)
    first = TRAIN_SEED_BASE * (seed + 1)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    hit = [b for b in EVALUATION_SEED_BLOCKS if first <= b < first + TRAIN_SEED_BASE]
    if hit:
        raise ValueError(
            f"seed {seed}: its training episodes (env seeds {first}..) would be the evaluation episodes "
            f"from {hit[0]}; choose another (the seeds 99, 199, ..., 699 are refused)"
        )
    return seed


def check_qmix_seed(seed: int) -> int:
    """``seed`` if QMIX's training battles (env seeds ``QMIX_TRAIN_SEED_BASE * seed + episode``) stay below
    the validation block; else ``ValueError``."""
    seed = int(seed)
    limit = VALIDATION_SEED // QMIX_TRAIN_SEED_BASE
    if not 0 <= seed < limit:
        raise ValueError(
            f"QMIX seed {seed}: its training battles (env seeds {QMIX_TRAIN_SEED_BASE * seed}..) would reach "
            f"the validation battles from {VALIDATION_SEED}; choose a seed in 0..{limit - 1}"
        )
    return seed
