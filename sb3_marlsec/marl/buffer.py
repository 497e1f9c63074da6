"""A replay buffer of joint transitions, all agents in padded arrays (for batched updates)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th


@dataclass(frozen=True)
class JointBatch:
    """A sampled batch: ``obs``/``next_obs`` ``[B, A, max_obs]``, ``actions`` ``[B, A, max_act]``,
    ``rewards`` ``[B, A]``, ``dones`` ``[B]`` (true terminations only; time-limit truncation bootstraps)."""

    obs: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    next_obs: th.Tensor
    dones: th.Tensor

    def __post_init__(self) -> None:
        batch = self.obs.shape[0]
        for name in ("actions", "rewards", "next_obs", "dones"):
            if getattr(self, name).shape[0] != batch:
                raise ValueError(f"{name} has batch size {getattr(self, name).shape[0]}, obs has {batch}")


class JointReplayBuffer:
    """Ring buffer of joint transitions.

    :param capacity: maximum number of transitions kept.
    :param n_agents: number of agents ``A``.
    :param obs_dim: padded observation size.
    :param act_dim: padded action size.
    """

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, n_agents, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, n_agents, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, n_agents, act_dim), dtype=np.float32)
        self.rewards = np.zeros((capacity, n_agents), dtype=np.float32)
        self.dones = np.zeros((capacity,), dtype=np.float32)
        self.pos = 0
        self.size = 0

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """Add a batch of transitions (leading dimension: parallel envs)."""
        n = obs.shape[0]
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.actions[idx], self.rewards[idx] = obs, actions, rewards
        self.next_obs[idx], self.dones[idx] = next_obs, dones
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> JointBatch:
        idx = rng.integers(0, self.size, size=batch_size)
        return JointBatch(
            obs=th.from_numpy(self.obs[idx]),
            actions=th.from_numpy(self.actions[idx]),
            rewards=th.from_numpy(self.rewards[idx]),
            next_obs=th.from_numpy(self.next_obs[idx]),
            dones=th.from_numpy(self.dones[idx]),
        )

    def state_dict(self) -> dict[str, th.Tensor | int]:
        """The filled part of the buffer, for training checkpoints."""
        n = self.size
        return {
            "obs": th.from_numpy(self.obs[:n].copy()),
            "next_obs": th.from_numpy(self.next_obs[:n].copy()),
            "actions": th.from_numpy(self.actions[:n].copy()),
            "rewards": th.from_numpy(self.rewards[:n].copy()),
            "dones": th.from_numpy(self.dones[:n].copy()),
            "pos": self.pos,
            "size": self.size,
        }

    def load_state_dict(self, state: dict[str, th.Tensor | int]) -> None:
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(f"checkpoint buffer holds {n} transitions, capacity is {self.capacity}")
        for name in ("obs", "next_obs", "actions", "rewards", "dones"):
            getattr(self, name)[:n] = state[name].numpy()
        self.pos, self.size = int(state["pos"]), n
