"""A replay buffer of joint transitions, all agents in padded arrays (for batched updates)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th


@dataclass(frozen=True)
class JointBatch:
    """A sampled batch: ``obs``/``next_obs`` ``[B, A, max_obs]``, ``actions`` ``[B, A, max_act]``,
    ``rewards`` ``[B, A]``, ``dones`` ``[B]`` (true terminations only; time-limit truncation bootstraps);
    ``state``/``next_state`` ``[B, S]``, the world's state for a critic given it (``None`` otherwise)."""

    obs: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    next_obs: th.Tensor
    dones: th.Tensor
    state: th.Tensor | None = None
    next_state: th.Tensor | None = None

    def __post_init__(self) -> None:
        batch = self.obs.shape[0]
        if (self.state is None) != (self.next_state is None):
            raise ValueError("JointBatch: give state and next_state together, or neither")
        names = ("actions", "rewards", "next_obs", "dones") + (
            () if self.state is None else ("state", "next_state")
        )
        for name in names:
            if getattr(self, name).shape[0] != batch:
                raise ValueError(f"{name} has batch size {getattr(self, name).shape[0]}, obs has {batch}")


class JointReplayBuffer:
    """Ring buffer of joint transitions.

    :param capacity: maximum number of transitions kept.
    :param n_agents: number of agents ``A``.
    :param obs_dim: padded observation size.
    :param act_dim: padded action size.
    :param state_dim: size of the world state stored beside each transition (0: none).
    """

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, act_dim: int, state_dim: int = 0) -> None:
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        if state_dim < 0:
            raise ValueError(f"state_dim must be >= 0, got {state_dim}")
        self.capacity = capacity
        self.state_dim = state_dim
        self.state = np.zeros((capacity, state_dim), dtype=np.float32) if state_dim else None
        self.next_state = np.zeros((capacity, state_dim), dtype=np.float32) if state_dim else None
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
        state: np.ndarray | None = None,
        next_state: np.ndarray | None = None,
    ) -> None:
        """Add a batch of transitions (leading dimension: parallel envs); ``state``/``next_state`` exactly
        when the buffer stores them."""
        given = (state is not None, next_state is not None)
        if given != (self.state is not None,) * 2:
            raise ValueError(
                f"this buffer stores {'a' if self.state_dim else 'no'} world state (state_dim="
                f"{self.state_dim}); pass state and next_state {'both' if self.state_dim else 'neither'}, "
                f"got state={'an array' if given[0] else 'None'}, "
                f"next_state={'an array' if given[1] else 'None'}"
            )
        n = obs.shape[0]
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.actions[idx], self.rewards[idx] = obs, actions, rewards
        self.next_obs[idx], self.dones[idx] = next_obs, dones
        if self.state is not None and self.next_state is not None:
            self.state[idx], self.next_state[idx] = state, next_state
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
            state=None if self.state is None else th.from_numpy(self.state[idx]),
            next_state=None if self.next_state is None else th.from_numpy(self.next_state[idx]),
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
        } | self._state_arrays(n)

    def _state_arrays(self, n: int) -> dict[str, th.Tensor]:
        if self.state is None or self.next_state is None:
            return {}
        return {
            "state": th.from_numpy(self.state[:n].copy()),
            "next_state": th.from_numpy(self.next_state[:n].copy()),
        }

    def load_state_dict(self, state: dict[str, th.Tensor | int]) -> None:
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(f"checkpoint buffer holds {n} transitions, capacity is {self.capacity}")
        if ("state" in state) != (self.state is not None):
            raise ValueError(
                f"checkpoint buffer {'holds' if 'state' in state else 'lacks'} world states, this buffer "
                f"{'stores' if self.state is not None else 'does not store'} them (critic_state)"
            )
        names = ("obs", "next_obs", "actions", "rewards", "dones") + (
            ("state", "next_state") if "state" in state else ()
        )
        for name in names:
            getattr(self, name)[:n] = state[name].numpy()
        self.pos, self.size = int(state["pos"]), n
