"""An SB3 learner's training checkpoint without pickles: what ``marlsec train --resume`` continues from.

SB3's own ``BaseAlgorithm.save`` and ``save_replay_buffer`` pickle the learner's attributes (its schedules
among them) and the buffer, so loading a planted file would run its code. Here a learner is saved as data
only and rebuilt from the run's saved configuration:

- ``learner.pt``: the state dicts of the policy and the optimisers (SB3's ``_get_torch_save_params``), its
  other tensors (SAC's ``log_ent_coef``) and its counters, read back with ``torch.load(weights_only=True)``;
- ``replay_buffer.npz`` (off-policy learners): the buffer's arrays and position, read with
  ``allow_pickle=False``.

Resuming is not bit for bit an uninterrupted run (neither is SB3's own): the episode in progress restarts,
and the random streams go on from where the resumed process puts them.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.utils import get_device

from sb3_marlsec.serialization import atomic_write_bytes, load_artifact, save_artifact

LEARNER_FILE = "learner.pt"
BUFFER_FILE = "replay_buffer.npz"
#: The ``format`` field of ``learner.pt``.
LEARNER_FORMAT = "sb3_marlsec.sb3_learner/1"
#: What SB3's own checkpoints were called: a run folder that has them comes from an earlier version.
SB3_PICKLES = ("checkpoint.zip", "replay_buffer.pkl")
_COUNTERS = ("num_timesteps", "_n_updates", "_episode_num")
_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _attr(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def save_learner(learner: BaseAlgorithm, folder: str | os.PathLike[str]) -> None:
    """Write ``learner``'s checkpoint into ``folder`` (each file atomically): ``learner.pt`` and, for an
    off-policy learner, ``replay_buffer.npz``."""
    folder = Path(folder)
    state_dicts, tensors = learner._get_torch_save_params()
    state = {
        "format": LEARNER_FORMAT,
        "algo": type(learner).__name__,
        "state_dicts": {name: _attr(learner, name).state_dict() for name in state_dicts},
        "tensors": {name: _attr(learner, name).detach().clone() for name in tensors},
        "counters": {name: int(getattr(learner, name)) for name in _COUNTERS},
    }
    handle = io.BytesIO()
    th.save(state, handle)
    if isinstance(learner, OffPolicyAlgorithm):  # the buffer first: learner.pt is what a resume looks for
        save_artifact(folder / BUFFER_FILE, *_buffer_record(learner.replay_buffer))
    atomic_write_bytes(folder / LEARNER_FILE, handle.getvalue())


def _buffer_record(buffer: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not isinstance(buffer, ReplayBuffer):
        raise TypeError(f"cannot checkpoint a {type(buffer).__name__}: only SB3's ReplayBuffer")
    arrays = {
        name: getattr(buffer, name) for name in _BUFFER_ARRAYS if getattr(buffer, name, None) is not None
    }
    meta = {"object": "replay_buffer", "pos": int(buffer.pos), "full": bool(buffer.full)}
    return meta, arrays


def load_learner(learner: BaseAlgorithm, folder: str | os.PathLike[str]) -> BaseAlgorithm:
    """Put the checkpoint in ``folder`` into ``learner``, a fresh learner built from the run's own
    configuration (same algorithm, spaces and hyperparameters); never unpickles.

    :raises ValueError: for a file that is not such a checkpoint, or one of another algorithm or shape.
    :raises FileNotFoundError: if ``folder`` holds no ``learner.pt``.
    """
    folder = Path(folder)
    path = folder / LEARNER_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no learner checkpoint at {str(path)!r}")
    try:
        state = th.load(path, weights_only=True, map_location=get_device("cpu"))
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for a bad file
        raise ValueError(f"{str(path)!r} is not a learner checkpoint: {str(err).splitlines()[0]}") from err
    if not isinstance(state, dict) or state.get("format") != LEARNER_FORMAT:
        raise ValueError(f"{str(path)!r} is not a learner checkpoint ({LEARNER_FORMAT})")
    if state["algo"] != type(learner).__name__:
        raise ValueError(f"{str(path)!r} holds a {state['algo']} learner, not a {type(learner).__name__}")
    try:
        for name, values in state["state_dicts"].items():
            _attr(learner, name).load_state_dict(values)
        for name, value in state["tensors"].items():
            with th.no_grad():
                _attr(learner, name).copy_(value)
    except (RuntimeError, AttributeError, KeyError) as err:  # another network's shapes or names
        raise ValueError(
            f"{str(path)!r} does not fit this run's learner: {str(err).splitlines()[0]}"
        ) from err
    for name, value in state["counters"].items():
        setattr(learner, name, int(value))
    learner._last_obs = None  # the episode in progress restarts (SB3's resume starts a new one too)
    if isinstance(learner, OffPolicyAlgorithm) and (folder / BUFFER_FILE).is_file():
        meta, arrays = load_artifact(folder / BUFFER_FILE)
        buffer = learner.replay_buffer
        for name, array in arrays.items():
            target = getattr(buffer, name, None)
            if name not in _BUFFER_ARRAYS or target is None or target.shape != array.shape:
                raise ValueError(
                    f"{str(folder / BUFFER_FILE)!r} does not fit this run's replay buffer ({name})"
                )
            target[...] = array
        buffer.pos, buffer.full = int(meta["pos"]), bool(meta["full"])
    return learner
