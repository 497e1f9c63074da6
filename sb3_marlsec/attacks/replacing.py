"""Randomly- and strategically-timed attacks (the paper's Sec. 3.3): ``m`` plays its least-likely action.

- ``random``: each step attacked with probability ``p`` (``BernoulliTiming``).
- ``timed``: attacked when ``c(s) = max_a pi_m(a|s) - min_a pi_m(a|s) > beta``, ``beta`` calibrated per
  team as the ``(1 - p)`` quantile of ``c`` on clean episodes (``StrategicTiming``); ``learn`` runs the
  calibration and the sample is stored with the attack.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.attacks.base import Attack
from sb3_marlsec.attacks.calibration import (
    ANCHOR_EPISODES,
    DEFAULT_CALIBRATION_EPISODES,
    DEFAULT_TABLE_EPISODES,
    calibrate_clean,
    calibrate_under_attack,
    restore_timing,
    timing_arrays,
)
from sb3_marlsec.attacks.replacement import REPLACEMENTS, least_likely, uniform
from sb3_marlsec.seeds import CALIBRATION_SEED
from sb3_marlsec.serialization import save_artifact
from sb3_marlsec.teams.base import Team
from sb3_marlsec.type_aliases import Action, AgentID, ObsDict
from sb3_marlsec.wrappers.timing import StrategicTiming, Timing, make_timing


class ReplacingAttack(Attack):
    """Replace ``m``'s action at the steps its timing picks.

    :param replacement: ``"least_likely"`` (``argmin_a pi_m(a|s)``, default) or ``"uniform"``.
    :param calibration_episodes: clean episodes used by :meth:`learn` to calibrate a strategic timing.
    """

    kind = "replacing"

    def __init__(
        self,
        *,
        team: Team,
        env_name: str,
        compromised: AgentID,
        timing: Timing,
        replacement: str = "least_likely",
        calibration_episodes: int = DEFAULT_CALIBRATION_EPISODES,
        table_episodes: int = DEFAULT_TABLE_EPISODES,
        anchor_episodes: int = ANCHOR_EPISODES,
        box: str = "white",
        env_kwargs: Mapping[str, Any] | None = None,
        team_ref: str | None = None,
        surrogate: Any = None,
        env: ParallelEnv | None = None,
    ) -> None:
        if replacement not in REPLACEMENTS:
            raise ValueError(f"unknown replacement {replacement!r}; valid: {list(REPLACEMENTS)}")
        if calibration_episodes < 1 or table_episodes < 1:
            raise ValueError(
                f"calibration and table episodes must be >= 1, got {calibration_episodes}, {table_episodes}"
            )
        super().__init__(
            team=team,
            env_name=env_name,
            compromised=compromised,
            timing=timing,
            box=box,
            env_kwargs=env_kwargs,
            team_ref=team_ref,
            surrogate=surrogate,
            env=env,
        )
        self.replacement = replacement
        self.calibration_episodes = calibration_episodes
        self.table_episodes = table_episodes
        self.anchor_episodes = int(anchor_episodes)

    @property
    def name(self) -> str:
        """``"timed"`` or ``"random"``, after the timing."""
        return "timed" if isinstance(self.timing, StrategicTiming) else "random"

    def _attack_action(self, obs: ObsDict, mask: np.ndarray | None = None) -> Action:
        m = self.compromised
        if self.replacement == "uniform":
            return uniform(self.action_space, self.rng, mask)
        masks = {} if mask is None else {"action_masks": {m: mask}}
        return least_likely(self.model.action_probs({m: obs[m]}, **masks)[m], self.action_space, mask)

    def learn(self, total_timesteps: int = 0) -> ReplacingAttack:
        """Calibrate a strategic timing (a Bernoulli timing needs nothing): ``c`` on clean episodes (black
        box: of the clone on reconnaissance), the rate table (the rate each of ``RATE_TABLE_POINTS``
        thresholds realises under this attack), and the anchors at the reported rates."""
        if not isinstance(self.timing, StrategicTiming):
            return self
        calibrate_clean(self, self.timing, self.calibration_episodes)
        calibrate_under_attack(self, self.timing)
        return self

    def save(self, path: str | os.PathLike[str]) -> Path:
        samples = getattr(self.timing, "c_samples", None)
        meta = {
            **self._meta(),
            "timing": self.timing.name,
            "beta": None if samples is None or not 0 < self.rate < 1 else self.timing.beta,
            "replacement": self.replacement,
            "calibration_episodes": self.calibration_episodes,
            "table_episodes": self.table_episodes,
            "anchor_episodes": self.anchor_episodes,
            "calibration_seed": CALIBRATION_SEED,
        }
        meta["surrogate"], arrays = self._surrogate_arrays()
        arrays.update(timing_arrays(self.timing))
        return save_artifact(path, meta, arrays)

    @classmethod
    def _from_saved(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray], team: Team, env: ParallelEnv | None = None
    ) -> ReplacingAttack:
        timing: Timing = make_timing(meta["timing"], meta["rate"])
        restore_timing(timing, arrays)
        return cls(
            **cls._saved_kwargs(meta, team, arrays, env),
            timing=timing,
            replacement=meta["replacement"],
            calibration_episodes=meta["calibration_episodes"],
            table_episodes=meta["table_episodes"],
            anchor_episodes=meta.get("anchor_episodes", 0),
        )
