"""Hyperparameters as data: one plain YAML per algorithm under ``hyperparams/``, keyed by env name with
a ``default`` block (as rl-baselines3-zoo's ``hyperparams/td3.yml``). Read with ``yaml.safe_load``,
never ``eval()``'d.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_marlsec._paths import data_dir

#: Environment variable naming another hyperparameter folder.
HYPERPARAMS_ENV_VAR = "MARLSEC_HYPERPARAMS"
NOISE_TYPES = ("normal", "ornstein-uhlenbeck", "none")


def hyperparams_dir() -> Path:
    """``$MARLSEC_HYPERPARAMS`` if set, else the ``hyperparams/`` folder of this source tree."""
    return data_dir("hyperparams", HYPERPARAMS_ENV_VAR)


def load_hyperparams(algo: str, env_name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``default`` block of ``<algo>.yml`` updated by its ``env_name`` block, then by ``overrides``.

    :raises FileNotFoundError: if there is no ``<algo>.yml``.
    """
    path = hyperparams_dir() / f"{algo}.yml"
    if not path.is_file():
        known = sorted(p.stem for p in hyperparams_dir().glob("*.yml"))
        raise FileNotFoundError(f"no hyperparameters for {algo!r} at {str(path)!r}; known: {known}")
    data = yaml.safe_load(path.read_text()) or {}
    config = dict(data.get("default", {}))
    config.update(data.get(env_name) or {})
    config.update(overrides or {})
    return config


def make_action_noise(config: dict[str, Any], n_actions: int) -> ActionNoise | None:
    """Pop ``noise_type``/``noise_std`` from ``config`` and build SB3's action noise from them."""
    noise_type = config.pop("noise_type", "none")
    std = float(config.pop("noise_std", 0.1))
    if noise_type not in NOISE_TYPES:
        raise ValueError(f"unknown noise_type {noise_type!r}; valid: {list(NOISE_TYPES)}")
    if noise_type == "none":
        return None
    cls = NormalActionNoise if noise_type == "normal" else OrnsteinUhlenbeckActionNoise
    return cls(mean=np.zeros(n_actions), sigma=std * np.ones(n_actions))
