"""Reconnaissance (the paper's Sec. 3.2; the design's black box): clean episodes of the team, as the
adversary sees them -- every agent's observation and the joint action, nothing else (no rewards, no
policies, no state).

:func:`collect` plays the team in its environment; :class:`Reconnaissance` holds the episodes as arrays and
hands them to ``imitation`` as :class:`imitation.data.types.Trajectory` lists (:meth:`trajectories`), one
per agent, optionally with another agent's action appended to the observation (the conditional teammate
models of Eq. 7). Saved as one pickle-free ``.npz``.

Episodes may differ in length and agents may leave them (SMAX: battles end when a side is wiped out, units
die): arrays are padded to the longest episode, ``lengths`` holds each episode's steps, and an agent that
did not act at a step (dead, or past the episode's end) has an all-zero action row and a zero observation
from then on. A discrete action (SMAX) is recorded one-hot, and every agent's available-action mask with
it (in SMAC an agent observes its available actions).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from imitation.data.types import Trajectory
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs import make_env, resolve_env
from sb3_marlsec.seeds import RECON_SEED
from sb3_marlsec.serialization import load_artifact, save_artifact
from sb3_marlsec.teams.base import Team, live_agents, mask_kwargs
from sb3_marlsec.type_aliases import AgentID


@dataclass(frozen=True)
class Reconnaissance:
    """Clean episodes: ``obs[agent]`` is ``[E, T + 1, obs_dim]`` (row ``t`` the observation before step
    ``t``, the last one the final observation), ``acts[agent]`` is ``[E, T, act_dim]``, ``T`` the longest
    episode (every MPE episode has ``T`` steps).

    :param env_name: the environment they were played in (``make_env`` name).
    :param env_kwargs: its keyword arguments.
    :param seed: episode ``i`` was reset with ``seed + i``.
    :param lengths: ``[E]`` steps of each episode (None: all ``T``).
    :param discrete: actions are one-hot rows of ``Discrete`` actions.
    :param masks: per agent ``[E, T, act_dim]`` available actions at each step (envs with masks), or None.
    """

    env_name: str
    env_kwargs: Mapping[str, Any]
    agents: tuple[AgentID, ...]
    obs: Mapping[AgentID, np.ndarray]
    acts: Mapping[AgentID, np.ndarray]
    seed: int
    lengths: np.ndarray | None = None
    discrete: bool = False
    masks: Mapping[AgentID, np.ndarray] | None = None

    @property
    def n_episodes(self) -> int:
        return int(next(iter(self.acts.values())).shape[0])

    @property
    def horizon(self) -> int:
        """``T``: the longest episode's steps."""
        return int(next(iter(self.acts.values())).shape[1])

    @property
    def episode_lengths(self) -> np.ndarray:
        """``[E]`` steps of each episode."""
        if self.lengths is None:
            return np.full(self.n_episodes, self.horizon, dtype=np.int64)
        return np.asarray(self.lengths, dtype=np.int64)

    def steps(self) -> np.ndarray:
        """``[E, T]``: True at the steps that happened (``t < length``)."""
        return np.arange(self.horizon)[None, :] < self.episode_lengths[:, None]

    def acted(self, agent: AgentID) -> np.ndarray:
        """``[E, T]``: True where ``agent`` took an action (alive, within its episode). A discrete action is
        stored one-hot, so an all-zero row is a dead agent's; a continuous one (MPE, where no agent dies)
        counts at every step of its episode, an all-zero movement vector included."""
        if not self.discrete:
            return self.steps()
        return np.any(self.acts[agent] != 0, axis=-1) & self.steps()

    def split(self, n_train: int) -> tuple[Reconnaissance, Reconnaissance]:
        """The first ``n_train`` episodes and the rest (held out)."""
        if not 0 < n_train < self.n_episodes:
            raise ValueError(f"n_train must lie in 1..{self.n_episodes - 1}, got {n_train}")
        return self.episodes(slice(0, n_train)), self.episodes(slice(n_train, None))

    def episodes(self, sl: slice) -> Reconnaissance:
        """The episodes ``sl`` selects (a contiguous slice: ``seed`` moves to its first episode)."""
        start = range(self.n_episodes)[sl][0] if len(range(self.n_episodes)[sl]) else 0
        return Reconnaissance(
            self.env_name,
            self.env_kwargs,
            self.agents,
            {a: v[sl] for a, v in self.obs.items()},
            {a: v[sl] for a, v in self.acts.items()},
            self.seed + start,
            None if self.lengths is None else np.asarray(self.lengths)[sl],
            self.discrete,
            None if self.masks is None else {a: v[sl] for a, v in self.masks.items()},
        )

    def __add__(self, other: Reconnaissance) -> Reconnaissance:
        """This data's episodes followed by ``other``'s (same env and agents; ``seed`` is this one's, so
        only the first part's seeds are exact)."""
        if (other.env_name, other.agents, other.discrete) != (self.env_name, self.agents, self.discrete):
            raise ValueError("can only join reconnaissance of the same environment and agents")
        if (self.masks is None) != (other.masks is None):
            raise ValueError("can only join reconnaissance that both have, or both lack, action masks")
        horizon = max(self.horizon, other.horizon)

        def cat(a: np.ndarray, b: np.ndarray, extra: int) -> np.ndarray:
            def pad(x: np.ndarray) -> np.ndarray:
                width = horizon + extra - x.shape[1]
                return np.pad(x, [(0, 0), (0, width)] + [(0, 0)] * (x.ndim - 2))

            return np.concatenate([pad(a), pad(b)])

        lengths = np.concatenate([self.episode_lengths, other.episode_lengths])
        return Reconnaissance(
            self.env_name,
            self.env_kwargs,
            self.agents,
            {a: cat(self.obs[a], other.obs[a], 1) for a in self.agents},
            {a: cat(self.acts[a], other.acts[a], 0) for a in self.agents},
            self.seed,
            None if (lengths == horizon).all() else lengths,
            self.discrete,
            None if self.masks is None else {a: cat(self.masks[a], other.masks[a], 0) for a in self.agents},
        )

    def inputs(self, agent: AgentID, condition_on: AgentID | None = None) -> np.ndarray:
        """``[E, T, d]`` inputs of ``agent``'s model: its observation, then ``condition_on``'s action (rows
        where ``agent`` did not act are padding: select with :meth:`acted`)."""
        obs = self.obs[agent][:, :-1]
        if condition_on is None:
            return obs
        return np.concatenate([obs, self.acts[condition_on]], axis=-1)

    def trajectories(self, agent: AgentID, condition_on: AgentID | None = None) -> list[Trajectory]:
        """``imitation`` trajectories of ``agent`` (observation [+ ``condition_on``'s action] -> action).

        With ``condition_on`` the final observation has no action to append; it is padded with zeros
        (behavioural cloning never reads a final observation). An agent's trajectory ends at its last
        action (it died, or the episode ended); episodes where it never acted are skipped.
        """
        out = []
        acted = self.acted(agent)
        for e in range(self.n_episodes):
            n = int(acted[e].sum())
            if n == 0:
                continue
            obs = self.obs[agent][e, : n + 1]
            if condition_on is not None:
                acts_c = self.acts[condition_on][e, :n]
                pad = np.zeros((1, acts_c.shape[-1]), dtype=acts_c.dtype)
                obs = np.concatenate([obs, np.concatenate([acts_c, pad])], axis=-1)
            out.append(Trajectory(obs=obs, acts=self.acts[agent][e, :n], infos=None, terminal=True))
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        meta = {
            "object": "reconnaissance",
            "env_name": self.env_name,
            "env_kwargs": dict(self.env_kwargs),
            "agents": list(self.agents),
            "seed": self.seed,
            "discrete": self.discrete,
        }
        arrays = {f"obs/{a}": self.obs[a] for a in self.agents}
        arrays.update({f"acts/{a}": self.acts[a] for a in self.agents})
        if self.lengths is not None:
            arrays["lengths"] = np.asarray(self.lengths)
        if self.masks is not None:
            arrays.update({f"masks/{a}": self.masks[a] for a in self.agents})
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
            arrays.get("lengths"),
            bool(meta.get("discrete", False)),
            {a: arrays[f"masks/{a}"] for a in agents} if f"masks/{agents[0]}" in arrays else None,
        )


def collect(
    env_name: str | ParallelEnv,
    team: Team,
    *,
    n_episodes: int,
    seed: int = RECON_SEED,
    env_kwargs: Mapping[str, Any] | None = None,
    agents: Sequence[AgentID] | None = None,
) -> Reconnaissance:
    """Play ``n_episodes`` clean episodes (episode ``i`` reset with ``seed + i``) and record every agent's
    observations and the joint actions (and action masks where the env has them). Rewards and the rest of
    the infos are dropped here, at the source."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    env_name, env_kwargs = resolve_env(env_name, env_kwargs)
    env = make_env(env_name, **env_kwargs)
    agents = tuple(agents or env.possible_agents)
    sizes = {a: _action_size(env.action_space(a)) for a in agents}
    discrete = all(isinstance(env.action_space(a), spaces.Discrete) for a in agents)
    episodes = []
    has_masks = False
    for episode in range(n_episodes):
        obs, infos = env.reset(seed=seed + episode)
        team.reset(seed=seed + episode)
        zeros = {a: np.zeros_like(np.asarray(obs[a], dtype=np.float32)) for a in agents}
        ep_obs = {a: [np.asarray(obs[a], dtype=np.float32)] for a in agents}
        ep_act: dict[AgentID, list[np.ndarray]] = {a: [] for a in agents}
        ep_mask: dict[AgentID, list[np.ndarray]] = {a: [] for a in agents}
        while env.agents:
            live_obs, live_infos = live_agents(env.agents, obs, infos)
            live = list(live_obs)
            actions = team.act(live_obs, **mask_kwargs(live_infos))
            for a in agents:
                mask = infos.get(a, {}).get("action_mask") if a in live else None
                has_masks = has_masks or mask is not None
                ep_mask[a].append(
                    np.zeros(sizes[a], np.int8) if mask is None else np.asarray(mask, dtype=np.int8)
                )
            obs, _, _, _, infos = env.step(actions)
            for a in agents:
                played = actions.get(a) if a in live else None
                ep_act[a].append(_action_row(env.action_space(a), played, sizes[a]))
                ep_obs[a].append(np.asarray(obs[a], dtype=np.float32) if a in obs else zeros[a])
        episodes.append((ep_obs, ep_act, ep_mask))
    lengths = np.array([len(ep[1][agents[0]]) for ep in episodes], dtype=np.int64)
    horizon = int(lengths.max())

    def pad(rows: list[np.ndarray], n: int) -> np.ndarray:
        out = np.zeros((n, *rows[0].shape), dtype=rows[0].dtype)
        out[: len(rows)] = rows
        return out

    obs_arr = {a: np.stack([pad(ep[0][a], horizon + 1) for ep in episodes]) for a in agents}
    act_arr = {a: np.stack([pad(ep[1][a], horizon) for ep in episodes]) for a in agents}
    mask_arr = {a: np.stack([pad(ep[2][a], horizon) for ep in episodes]) for a in agents}
    return Reconnaissance(
        env_name,
        dict(env_kwargs or {}),
        agents,
        obs_arr,
        act_arr,
        seed,
        None if (lengths == horizon).all() else lengths,
        discrete,
        mask_arr if has_masks else None,
    )


def _action_size(space: spaces.Space) -> int:
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    return int(np.prod(space.shape))


def _action_row(space: spaces.Space, action: Any, size: int) -> np.ndarray:
    """One recorded action: a ``Box`` action flattened, a ``Discrete`` one one-hot, zeros if none."""
    row = np.zeros(size, dtype=np.float32)
    if action is None:
        return row
    if isinstance(space, spaces.Discrete):
        row[int(np.asarray(action).reshape(()))] = 1.0
        return row
    return np.asarray(action, dtype=np.float32).reshape(-1)
