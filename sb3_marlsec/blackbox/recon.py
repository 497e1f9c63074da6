"""Reconnaissance (seed Sec. 3.2, DESIGN.md §4 black box): clean episodes of the team, as the adversary sees
them -- every agent's observation and the joint action, nothing else (no rewards, no policies, no state).

:func:`collect` plays the team in its environment; :class:`Reconnaissance` holds the episodes as arrays and
hands them to ``imitation`` as :class:`imitation.data.types.Trajectory` lists (:meth:`trajectories`), one
per agent, optionally with another agent's action appended to the observation (the conditional teammate
models of Eq. 7). Saved as one pickle-free ``.npz``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from imitation.data.types import Trajectory

from sb3_marlsec.envs import make_env
from sb3_marlsec.serialization import load_artifact, save_artifact
from sb3_marlsec.teams.base import Team, mask_kwargs
from sb3_marlsec.type_aliases import AgentID

#: First seed of reconnaissance episodes: apart from training (1e7..), validation (1e9..), team tests (2e9..),
#: calibration (3e9..) and attack tests (4e9..).
RECON_SEED = 5_000_000_000


@dataclass(frozen=True)
class Reconnaissance:
    """Clean episodes: ``obs[agent]`` is ``[E, T + 1, obs_dim]`` (the last row is the final observation),
    ``acts[agent]`` is ``[E, T, act_dim]``; every episode has ``T`` steps (MPE episodes do).

    :param env_name: the environment they were played in (``make_env`` name).
    :param env_kwargs: its keyword arguments.
    :param seed: episode ``i`` was reset with ``seed + i``.
    """

    env_name: str
    env_kwargs: Mapping[str, Any]
    agents: tuple[AgentID, ...]
    obs: Mapping[AgentID, np.ndarray]
    acts: Mapping[AgentID, np.ndarray]
    seed: int

    @property
    def n_episodes(self) -> int:
        return int(next(iter(self.acts.values())).shape[0])

    @property
    def horizon(self) -> int:
        return int(next(iter(self.acts.values())).shape[1])

    def split(self, n_train: int) -> tuple[Reconnaissance, Reconnaissance]:
        """The first ``n_train`` episodes and the rest (held out)."""
        if not 0 < n_train < self.n_episodes:
            raise ValueError(f"n_train must lie in 1..{self.n_episodes - 1}, got {n_train}")

        def part(sl: slice, seed: int) -> Reconnaissance:
            return Reconnaissance(
                self.env_name,
                self.env_kwargs,
                self.agents,
                {a: v[sl] for a, v in self.obs.items()},
                {a: v[sl] for a, v in self.acts.items()},
                seed,
            )

        return part(slice(0, n_train), self.seed), part(slice(n_train, None), self.seed + n_train)

    def inputs(self, agent: AgentID, condition_on: AgentID | None = None) -> np.ndarray:
        """``[E, T, d]`` inputs of ``agent``'s model: its observation, then ``condition_on``'s action."""
        obs = self.obs[agent][:, :-1]
        if condition_on is None:
            return obs
        return np.concatenate([obs, self.acts[condition_on]], axis=-1)

    def trajectories(self, agent: AgentID, condition_on: AgentID | None = None) -> list[Trajectory]:
        """``imitation`` trajectories of ``agent`` (observation [+ ``condition_on``'s action] -> action).

        With ``condition_on`` the final observation has no action to append; it is padded with zeros
        (behavioural cloning never reads a final observation).
        """
        out = []
        for e in range(self.n_episodes):
            obs = self.obs[agent][e]
            if condition_on is not None:
                acts_c = self.acts[condition_on][e]
                pad = np.zeros((1, acts_c.shape[-1]), dtype=acts_c.dtype)
                obs = np.concatenate([obs, np.concatenate([acts_c, pad])], axis=-1)
            out.append(Trajectory(obs=obs, acts=self.acts[agent][e], infos=None, terminal=True))
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        meta = {
            "object": "reconnaissance",
            "env_name": self.env_name,
            "env_kwargs": dict(self.env_kwargs),
            "agents": list(self.agents),
            "seed": self.seed,
        }
        arrays = {f"obs/{a}": self.obs[a] for a in self.agents}
        arrays.update({f"acts/{a}": self.acts[a] for a in self.agents})
        return save_artifact(path, meta, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Reconnaissance:
        meta, arrays = load_artifact(path)
        if meta.get("object") != "reconnaissance":
            raise ValueError(f"{str(path)!r} is not saved reconnaissance data")
        agents = tuple(meta["agents"])
        return cls(
            meta["env_name"],
            meta["env_kwargs"],
            agents,
            {a: arrays[f"obs/{a}"] for a in agents},
            {a: arrays[f"acts/{a}"] for a in agents},
            int(meta["seed"]),
        )


def collect(
    env_name: str,
    team: Team,
    *,
    n_episodes: int,
    seed: int = RECON_SEED,
    env_kwargs: Mapping[str, Any] | None = None,
    agents: Sequence[AgentID] | None = None,
) -> Reconnaissance:
    """Play ``n_episodes`` clean episodes (episode ``i`` reset with ``seed + i``) and record every agent's
    observations and the joint actions. Rewards and infos are dropped here, at the source."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    env = make_env(env_name, **dict(env_kwargs or {}))
    agents = tuple(agents or env.possible_agents)
    obs_log: dict[AgentID, list[np.ndarray]] = {a: [] for a in agents}
    act_log: dict[AgentID, list[np.ndarray]] = {a: [] for a in agents}
    for episode in range(n_episodes):
        obs, infos = env.reset(seed=seed + episode)
        team.reset(seed=seed + episode)
        ep_obs: dict[AgentID, list[np.ndarray]] = {a: [obs[a]] for a in agents}
        ep_act: dict[AgentID, list[np.ndarray]] = {a: [] for a in agents}
        while env.agents:
            actions = team.act(obs, **mask_kwargs(infos))
            obs, _, _, _, infos = env.step(actions)
            for a in agents:
                ep_act[a].append(np.asarray(actions[a], dtype=np.float32).reshape(-1))
                ep_obs[a].append(obs.get(a, ep_obs[a][-1]))
        for a in agents:
            obs_log[a].append(np.asarray(ep_obs[a], dtype=np.float32))
            act_log[a].append(np.asarray(ep_act[a], dtype=np.float32))
    lengths = {len(x) for a in agents for x in act_log[a]}
    if len(lengths) != 1:
        raise ValueError(
            f"episodes of {env_name!r} have different lengths {sorted(lengths)}; not supported yet"
        )
    return Reconnaissance(
        env_name,
        dict(env_kwargs or {}),
        agents,
        {a: np.stack(obs_log[a]) for a in agents},
        {a: np.stack(act_log[a]) for a in agents},
        seed,
    )
