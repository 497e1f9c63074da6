"""Hyperparameters as data: one plain YAML per algorithm under ``hyperparams/``, keyed by env name with
a ``default`` block (as rl-baselines3-zoo's ``hyperparams/td3.yml``). Read with ``yaml.safe_load``,
never ``eval()``'d.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_marlsec._paths import data_dir

#: Environment variable naming another hyperparameter folder.
HYPERPARAMS_ENV_VAR = "MARLSEC_HYPERPARAMS"
NOISE_TYPES = ("normal", "ornstein-uhlenbeck", "none")
#: Run keys (``marlsec train`` / ``train-team``) that count steps or episodes.
COUNT_KEYS = ("n_timesteps", "eval_freq", "eval_episodes", "checkpoint_freq")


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


def check_value_types(values: Mapping[str, Any], defaults: Mapping[str, Any], what: str) -> None:
    """Refuse a value whose type cannot be meant for its key: anything but a number where the default is a
    number (an ``int`` default takes only integers), anything but a bool where it is a bool.

    ``--hp`` values are read as YAML, so ``batch_size=abc`` arrives as the string ``"abc"``; without this the
    mistake surfaces deep inside training (or not at all). Keys without a default (``None``) or with a
    default of another type are not checked.

    :param what: names the owner in the message, e.g. ``"DDPG hyperparameter"``.
    :raises ValueError: naming the key, the value and the expected type.
    """
    for key, value in values.items():
        if key not in defaults:
            continue
        default = defaults[key]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{what} {key!r} must be true or false, got {value!r}")
        elif isinstance(default, int | float):
            if isinstance(default, float) and callable(value):  # an SB3 schedule (learning_rate, clip_range)
                continue
            number = isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
            if not number:
                hint = _yaml_hint(value, default)
                raise ValueError(f"{what} {key!r} must be a number, got {value!r}{hint}")
            if isinstance(default, int) and not isinstance(value, numbers.Integral):
                raise ValueError(f"{what} {key!r} must be an integer, got {value!r}")


def check_positive_ints(values: Mapping[str, Any], keys: tuple[str, ...]) -> None:
    """Refuse any of ``keys`` in ``values`` that is not an integer >= 1 (``--hp eval_freq=abc``, ``=0``).

    :raises ValueError: naming the key and the value.
    """
    for key in keys:
        value = values.get(key)
        integral = isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)
        if key in values and (not integral or value < 1):
            raise ValueError(f"{key} must be an integer >= 1, got {value!r}")


def _yaml_hint(value: Any, default: int | float) -> str:
    """For ``--hp lr=1e-3``: YAML 1.1 reads a number without a dot in its mantissa (``1e-3``) as text."""
    try:
        number = float(value) if isinstance(value, str) else None
    except ValueError:
        return ""
    if number is None:
        return ""
    spelled = repr(int(number)) if isinstance(default, int) and number.is_integer() else repr(number)
    return f" (YAML reads {value} as text: write {spelled})"


def resume_changes(
    saved: Mapping[str, Any], given: Mapping[str, Any], changeable: Sequence[str], unknown: str
) -> dict[str, Any]:
    """What a ``--resume`` may change of a run's saved hyperparameters: the ``given`` values that differ
    from ``saved``, all of them in ``changeable``; any other ``--hp`` must repeat the saved value, so a
    resumed run never silently trains something else.

    :param unknown: the message for a key ``saved`` lacks, with ``{key}`` and ``{valid}`` to fill in.
    :raises ValueError: for an unknown key, or a changed value outside ``changeable``.
    """
    changed: dict[str, Any] = {}
    for key, value in given.items():
        if key not in saved:
            raise ValueError(unknown.format(key=repr(key), valid=sorted(saved)))
        if value == saved[key]:  # both read as YAML: lists compare equal to lists
            continue
        if key not in changeable:
            raise ValueError(
                f"--resume cannot change {key!r} (saved {saved[key]!r}, given {value!r}); "
                f"changeable on resume: {list(changeable)}"
            )
        changed[key] = value
    return changed


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``["batch_size=512", "net_arch=[128,128]"]`` -> a dict, values read as YAML (never ``eval``'d)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"hyperparameter override {pair!r} is not KEY=VALUE")
        out[key.strip()] = yaml.safe_load(value)
    return out
