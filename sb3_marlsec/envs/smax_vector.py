"""``B`` SMAX ``3m`` battles stepped at once with ``jax.vmap``, for training (numpy ``[B, n_agents, ...]``).

SMAX is written for this (Rutherford et al. 2023): one jitted call steps every battle, so the Python
overhead of one step is paid once per batch. Importing this module imports JAX (the ``smax`` extra).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_marlsec.envs.smax import (
    DEFAULT_MAX_STEPS,
    Frame,
    Outcome,
    check_options,
    invalid_action_message,
    kernels,
    seed_to_key,
)


class SMAXVectorEnv:
    """``num_envs`` independent SMAX ``3m`` battles (heuristic enemy) as one batched env with auto-reset.

    ``reset`` returns ``obs [B, n, 75]`` float32 and ``infos``; ``step(actions [B, n])`` returns
    ``obs, rewards [B, n] float32, terminations [B, n], truncations [B, n], infos``. A battle that ends in
    a step is reset in the same call: ``obs``, ``infos["action_mask"]``, ``infos["state"]`` and
    ``infos["alive"]`` then belong to its new episode, and ``infos["final_observation"]`` /
    ``infos["final_state"]`` hold the last ones of the old (equal to ``obs``/``state`` elsewhere).

    Per step, ``infos`` also has ``episode_done [B]`` (SMAX's ``__all__``) and ``battle_won [B]`` (True only
    where a battle ended in a win: every enemy dead, an ally alive). ``terminations[b, i]`` is True while
    ally ``i`` is dead (as SMAX's per-agent dones) and for every ally when the battle was decided;
    ``truncations[b, i]`` for the live allies of a battle cut by the time limit. Dead allies must play the
    stop action 4 (their mask's only entry).

    Seeding: ``reset(seed=s)`` starts battle ``b`` from ``PRNGKey(s + b)``, so its first episode is the
    single env's ``reset(seed=s + b)`` episode for the same actions; ``reset()`` draws the keys from a
    numpy stream (seeded by ``seed`` or the last ``reset(seed=...)``); later episodes continue each
    battle's own key.

    :param num_envs: number of battles ``B``.
    :param seed: seeds the numpy stream of episode keys.
    :param max_steps: episode length limit (SMAX's default 100).
    :param enemy_shoots: whether the heuristic enemy fires.
    :param attack_mode: the heuristic enemy's targeting, ``"closest"`` or ``"random"``.
    :param invalid_action: ``"raise"`` (default) checks every action against the masks; ``"ignore"``
        passes them to SMAX unchecked (see :class:`~sb3_marlsec.envs.smax.SMAXParallelEnv`).
    """

    def __init__(
        self,
        num_envs: int,
        *,
        seed: int | None = None,
        max_steps: int = DEFAULT_MAX_STEPS,
        enemy_shoots: bool = True,
        attack_mode: str = "closest",
        invalid_action: str = "raise",
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        check_options(max_steps, attack_mode, invalid_action)
        self._k = kernels("3m", enemy_shoots, attack_mode)
        self.num_envs = int(num_envs)
        self.invalid_action = invalid_action
        self.max_steps = int(max_steps)
        self.agents = list(self._k.agents)
        self.n_agents, self.n_actions = self._k.n_agents, self._k.n_actions
        self.single_observation_space = spaces.Box(-1.0, 1.0, shape=(self._k.obs_dim,), dtype=np.float32)
        self.single_action_space = spaces.Discrete(self.n_actions)
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(self._k.state_dim,), dtype=np.float32)
        self._np_rng = np.random.default_rng(seed)
        self._keys: Any = None
        self._state: Any = None
        self._mask: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if seed is not None:
            self._np_rng = np.random.default_rng(seed)
            keys = np.stack([seed_to_key(int(seed) + b) for b in range(self.num_envs)])
        else:
            draws = self._np_rng.integers(2**63, size=self.num_envs)
            keys = np.stack([seed_to_key(int(s)) for s in draws])
        self._keys, self._state, packed = self._k.vector_reset(keys)
        (frame,) = self._k.unpack(packed, Frame)
        self._mask = frame.action_mask
        return frame.obs, {"action_mask": frame.action_mask, "state": frame.world_state, "alive": frame.alive}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.n_agents) or actions.dtype.kind not in "iu":
            raise ValueError(
                f"actions must be integers shaped {(self.num_envs, self.n_agents)}, got {actions.dtype} "
                f"{actions.shape}"
            )
        actions = actions.astype(np.int32, copy=False)
        if self.invalid_action == "raise":
            self._check(actions)
        self._keys, self._state, packed = self._k.vector_step(
            self._keys, self._state, actions, np.int32(self.max_steps)
        )
        frame, outcome, final = self._k.unpack(packed, Frame, Outcome, Frame)
        obs, state, mask, alive = frame
        rewards, done, decided, won = outcome
        final_obs, final_state, _, final_alive = final
        self._mask = mask
        terminations = ~final_alive | (done & decided)[:, None]
        truncations = (done & ~decided)[:, None] & final_alive
        infos = {
            "action_mask": mask,
            "state": state,
            "alive": alive,
            "episode_done": done,
            "battle_won": done & won,
            "final_observation": final_obs,
            "final_state": final_state,
        }
        return obs, rewards, terminations, truncations, infos

    def _check(self, actions: np.ndarray) -> None:
        in_range = (actions >= 0) & (actions < self.n_actions)
        allowed = np.zeros_like(in_range)
        clipped = np.clip(actions, 0, self.n_actions - 1)
        allowed[in_range] = np.take_along_axis(self._mask, clipped[..., None], axis=-1)[..., 0][in_range] == 1
        if not allowed.all():
            b, i = (int(x) for x in np.argwhere(~allowed)[0])
            action = int(actions[b, i])
            where = f"battle {b}, agent {self.agents[i]!r}"
            raise ValueError(invalid_action_message(where, action, self._mask[b, i]))

    def close(self) -> None:
        self._state = None
