"""Teams read from training checkpoints (``marlsec train-team``'s ``checkpoint.pt``), without the trainer.

A checkpoint is a torch file read with torch's weights-only unpickler (tensors and plain data); unlike zoo
files it has no manifest sha256 to check. Only the actors (MADDPG) or the agent network (QMIX) are read:
the trainers (:mod:`sb3_marlsec.marl`) write these files and resume from them, and name their format with
the constants below.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch as th

from sb3_marlsec.envs import make_env
from sb3_marlsec.nn.batched import make_mlp
from sb3_marlsec.nn.layout import AgentLayout, kind_groups
from sb3_marlsec.nn.rnn import RNNAgent
from sb3_marlsec.teams.base import Team, overwritten_init
from sb3_marlsec.teams.maddpg import MADDPGTeam
from sb3_marlsec.teams.qmix import QMIXTeam

#: The ``format`` field of a MADDPG training checkpoint (:class:`~sb3_marlsec.marl.MADDPG`).
MADDPG_CHECKPOINT_FORMAT = "sb3_marlsec.maddpg.checkpoint/1"
#: The ``format`` field of a QMIX training checkpoint (:class:`~sb3_marlsec.marl.QMIX`).
QMIX_CHECKPOINT_FORMAT = "sb3_marlsec.qmix/1"
CHECKPOINT_FORMATS = (MADDPG_CHECKPOINT_FORMAT, QMIX_CHECKPOINT_FORMAT)


def read_checkpoint(path: str | os.PathLike[str]) -> Any:
    """The checkpoint's contents, memory-mapped, read by torch's weights-only unpickler.

    :raises ValueError: for a file torch cannot read that way.
    """
    try:
        return th.load(path, weights_only=True, mmap=True)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for a bad file
        raise ValueError(
            f"{str(path)!r} is not a readable torch checkpoint ({list(CHECKPOINT_FORMATS)}): {err}"
        ) from err


def team_from_checkpoint(path: str | os.PathLike[str], state: Any = None) -> Team:
    """The frozen team of a MADDPG or QMIX training checkpoint (``state``: the file, if already read).

    :raises ValueError: for a torch file that is not a training checkpoint.
    """
    if state is None:
        state = read_checkpoint(path)
    kind = state.get("format") if isinstance(state, Mapping) else None
    if kind == MADDPG_CHECKPOINT_FORMAT:
        team = maddpg_team(state)
    elif kind == QMIX_CHECKPOINT_FORMAT:
        team = qmix_team(state)  # builds the SMAX env: needs the smax extra
    else:
        raise ValueError(
            f"{str(path)!r} is a torch file but not a training checkpoint (format {kind!r}; valid: "
            f"{list(CHECKPOINT_FORMATS)}); a team is a saved team (.npz), a training checkpoint, or "
            "'zoo:<algo>/<env>'"
        )
    team.set_source(path)
    return team


def maddpg_team(state: Mapping[str, Any]) -> MADDPGTeam:
    """The actors of a MADDPG checkpoint (the target actors where it trained with ``team_from_target``)."""
    config = state["config"]
    hidden = tuple(int(h) for h in config["net_arch"])
    probe = make_env(state["env_name"], **state["env_kwargs"])
    agents = list(probe.possible_agents)
    action_spaces = {a: probe.action_space(a) for a in agents}
    observation_spaces = {a: probe.observation_space(a) for a in agents}
    layout = AgentLayout.from_spaces(observation_spaces, action_spaces)
    with overwritten_init():
        actor = make_mlp(
            kind_groups(layout.agents),
            bool(config.get("share_parameters", False)),
            layout.max_obs,
            hidden,
            layout.max_act,
        )
        actor.load_state_dict(state["actor_target" if config.get("team_from_target") else "actor"])
        actor = actor.unshared()
    return MADDPGTeam(
        actor, layout, action_spaces=action_spaces, observation_spaces=observation_spaces, hidden=hidden
    )


def qmix_team(state: Mapping[str, Any]) -> QMIXTeam:
    """The agent network of a QMIX checkpoint, for the agents of its SMAX battle."""
    weights = state["agent"]
    hidden, input_dim = (int(n) for n in weights["fc1.weight"].shape)
    n_actions = int(weights["fc2.weight"].shape[0])
    probe = make_env(state["env_name"], **state["env_kwargs"])
    agents = list(probe.possible_agents)
    obs_dim = int(probe.observation_space(agents[0]).shape[0])
    with overwritten_init():
        agent = RNNAgent(input_dim, hidden, n_actions)
    agent.load_state_dict(weights)
    return QMIXTeam.from_network(agent, agents, obs_dim, n_actions)
