"""MADDPG training checkpoints: their format, what they hold, and the team read out of one.

A checkpoint holds plain data and tensors only (the networks' and optimisers' state dicts, the random
streams' states, the counters, and optionally the replay buffer), so it is read back with
``torch.load(weights_only=True)`` and never unpickles code. :func:`sb3_marlsec.teams.checkpoints.maddpg_team`
reads the team out of the same file without rebuilding the trainer.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch as th

from sb3_marlsec.marl.maddpg.config import MADDPGConfig
from sb3_marlsec.teams.checkpoints import MADDPG_CHECKPOINT_FORMAT as CHECKPOINT_FORMAT
from sb3_marlsec.teams.checkpoints import read_checkpoint
from sb3_marlsec.teams.checkpoints import team_from_checkpoint as read_team
from sb3_marlsec.teams.maddpg import MADDPGTeam

#: The hyperparameters that shape a checkpoint's networks (as built): they cannot change on load.
_NETWORK_SHAPES = {
    "local_critic": lambda c: c.local_critic,
    "twin_critics": lambda c: c.twin_critics,
    "share_parameters": lambda c: c.share_parameters,
    "critic_state": lambda c: c.critic_state,
    "net_arch": lambda c: c.net_arch,
    "critic_net_arch": lambda c: c.net_arch if c.critic_net_arch is None else c.critic_net_arch,
}


def module_names(config: MADDPGConfig) -> tuple[str, ...]:
    """The networks and optimisers a checkpoint carries (state dicts, by the trainer's attribute name)."""
    twin = ("critic2", "critic2_target") if config.twin_critics else ()
    return ("actor", "critic", "actor_target", "critic_target", *twin, "actor_opt", "critic_opt")


def read_trainer_state(path: str | os.PathLike[str], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A checkpoint's contents, read weights-only, after checking that ``overrides`` (hyperparameters to
    change on load) leave its networks' shapes as they are.

    :raises ValueError: for another file, or an override of a network's shape.
    """
    state = th.load(path, weights_only=True)
    check_format(path, state)
    saved = MADDPGConfig.from_dict(state["config"])
    merged = MADDPGConfig.from_dict({**state["config"], **overrides})
    for key, shape in _NETWORK_SHAPES.items():
        if key in overrides and shape(merged) != shape(saved):
            raise ValueError(
                f"{key} is part of a checkpoint's networks (saved: {shape(saved)!r}); it cannot "
                f"change on load, got {overrides[key]!r}"
            )
    return state


def check_format(path: str | os.PathLike[str], state: Any) -> None:
    if not isinstance(state, Mapping) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{str(path)!r} is not a MADDPG checkpoint ({CHECKPOINT_FORMAT})")


def team_from_checkpoint(path: str | os.PathLike[str], state: Mapping[str, Any] | None = None) -> MADDPGTeam:
    """The team of a checkpoint, without rebuilding the trainer or its buffer (``state``: the checkpoint
    already loaded from ``path``)."""
    if state is None:
        state = read_checkpoint(path)
    check_format(path, state)  # a MADDPG checkpoint, not any team checkpoint
    team = read_team(path, state)
    assert isinstance(team, MADDPGTeam)
    return team
