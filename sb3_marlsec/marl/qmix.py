"""QMIX (Rashid et al. 2018): per-agent recurrent Q-networks mixed monotonically into ``Q_tot``.

Each agent's utility ``Q_i(tau_i, a_i)`` comes from one shared GRU network whose input is the agent's
observation, its previous action (one-hot) and its id (one-hot) (Rashid et al. Sec. 4; PyMARL's ``rnn``
agent). The mixer turns the chosen utilities into ``Q_tot(tau, a, s) = w_2^T elu(W_1^T Q + b_1) + b_2``
with ``W_1, w_2 = |hyper(s)|`` (non-negative: ``dQ_tot/dQ_i >= 0``, Eq. 5) and ``b_1, b_2`` from
hypernetworks of the global state ``s``. SMAX's state is not normalised (positions up to ~30 map units,
cooldowns up to 10): the mixer reads it standardised by the mean and deviation of the states in the buffer
at the first update, then fixed (without this the hypernetworks' outputs blew ``Q_tot`` up to 45 on
episodes whose returns average 0.16). Training is on whole episodes from an episode replay buffer,
``epsilon``-greedy over the available actions (linear schedule), double-Q targets (the online network
picks the next action, the target network values it) and a periodically copied target network.

Episodes are collected from :class:`~sb3_marlsec.envs.smax_vector.SMAXVectorEnv` (``B`` battles stepped
at once, one batched forward pass of the agent network per step). A time-limit cut counts as the end of
the episode (SMAC counts a timeout as a loss); battles rarely reach it once the team fights.
"""

from __future__ import annotations

import copy
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional

from sb3_marlsec.hyperparams import check_value_types
from sb3_marlsec.nn.rnn import RNNAgent, agent_inputs
from sb3_marlsec.seeds import QMIX_TRAIN_SEED_BASE, VALIDATION_SEED, check_qmix_seed
from sb3_marlsec.serialization import atomic_write_bytes
from sb3_marlsec.teams.checkpoints import QMIX_CHECKPOINT_FORMAT
from sb3_marlsec.teams.qmix import QMIXTeam

#: The mixer's state standardisation: deviations below this floor count as it; values are clipped at +-.
STATE_STD_FLOOR, STATE_CLIP = 0.1, 5.0
#: Written into every checkpoint; :meth:`QMIX.load` refuses other files.
CHECKPOINT_FORMAT = QMIX_CHECKPOINT_FORMAT


@dataclass
class QMIXConfig:
    """QMIX hyperparameters: PyMARL's ``qmix.yaml`` for SMAC, except ``lr`` (JaxMARL's 5e-5 for SMAX: at
    PyMARL's 5e-4 ``Q_tot`` overestimated and the greedy return collapsed), epsilon over 100k steps."""

    hidden: int = 64
    mixing_embed: int = 32
    hypernet_embed: int = 64
    lr: float = 5e-5
    gamma: float = 0.99
    batch_size: int = 32
    buffer_size: int = 5000
    target_update_interval: int = 200
    epsilon_start: float = 1.0
    epsilon_finish: float = 0.05
    epsilon_anneal_steps: int = 100_000
    grad_clip: float = 10.0
    #: 0: one-step TD targets (PyMARL); > 0: TD(lambda) returns over the episode (pymarl2's QMIX uses 0.6)
    td_lambda: float = 0.0
    n_envs: int = 8
    updates_per_round: int = 1
    #: ``updates_per_round`` updates after every this many finished episodes (PyMARL's parallel runner:
    #: one update per ``batch_size_run`` episodes)
    episodes_per_update: int = 1
    learning_starts: int = 32
    max_steps: int = 100

    def __post_init__(self) -> None:
        if not 0.0 <= self.epsilon_finish <= self.epsilon_start <= 1.0:
            raise ValueError(
                "need 0 <= epsilon_finish <= epsilon_start <= 1, got "
                f"{self.epsilon_finish}, {self.epsilon_start}"
            )
        names = ("hidden", "batch_size", "buffer_size", "n_envs", "max_steps", "target_update_interval")
        for name in (*names, "episodes_per_update"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QMIXConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown QMIX hyperparameters {unknown}; valid: {sorted(known)}")
        check_value_types(data, {f.name: f.default for f in fields(cls)}, "QMIX hyperparameter")
        return cls(**dict(data))


class QMixer(nn.Module):
    """The monotonic mixing network of Rashid et al. Sec. 4.1 (two-layer hypernetworks, as PyMARL)."""

    def __init__(self, n_agents: int, state_dim: int, embed: int, hypernet_embed: int) -> None:
        super().__init__()
        self.n_agents, self.embed = n_agents, embed
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_dim, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, embed * n_agents)
        )
        self.hyper_w2 = nn.Sequential(
            nn.Linear(state_dim, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, embed)
        )
        self.hyper_b1 = nn.Linear(state_dim, embed)
        self.hyper_b2 = nn.Sequential(nn.Linear(state_dim, embed), nn.ReLU(), nn.Linear(embed, 1))

    def forward(self, qs: th.Tensor, states: th.Tensor) -> th.Tensor:
        """``qs [..., n], states [..., S] -> Q_tot [...]``."""
        lead = qs.shape[:-1]
        q = qs.reshape(-1, 1, self.n_agents)
        s = states.reshape(-1, states.shape[-1])
        w1 = th.abs(self.hyper_w1(s)).view(-1, self.n_agents, self.embed)
        b1 = self.hyper_b1(s).view(-1, 1, self.embed)
        hidden = functional.elu(th.bmm(q, w1) + b1)
        w2 = th.abs(self.hyper_w2(s)).view(-1, self.embed, 1)
        b2 = self.hyper_b2(s).view(-1, 1, 1)
        return (th.bmm(hidden, w2) + b2).view(*lead)


def lambda_returns(
    reward: th.Tensor,
    terminal: th.Tensor,
    filled: th.Tensor,
    next_value: th.Tensor,
    gamma: float,
    lam: float,
) -> th.Tensor:
    """TD(lambda) targets ``G_t = r_t + gamma (1 - d_t) [(1 - lambda) V(t + 1) + lambda G_{t + 1}]`` of
    ``[B, T]`` episodes (``filled`` marks real steps; ``next_value[:, t]`` is the target ``Q_tot`` at
    ``t + 1``). ``lam = 0`` gives the one-step targets ``r_t + gamma (1 - d_t) V(t + 1)``."""
    one_step = reward + gamma * (1.0 - terminal) * next_value
    if lam == 0.0:
        return one_step
    out = one_step.clone()
    for t in reversed(range(reward.shape[1] - 1)):
        blended = (1.0 - lam) * next_value[:, t] + lam * out[:, t + 1]
        recursive = reward[:, t] + gamma * (1.0 - terminal[:, t]) * blended
        out[:, t] = th.where(filled[:, t + 1] > 0, recursive, one_step[:, t])  # the episode's last step: r
    return out


class EpisodeBuffer:
    """Whole episodes padded to ``T = max_steps``: obs/state/avail for ``t = 0..T``, the rest ``0..T-1``."""

    def __init__(
        self, capacity: int, max_steps: int, n_agents: int, obs_dim: int, state_dim: int, n_actions: int
    ):
        t1 = max_steps + 1
        self.capacity, self.max_steps = capacity, max_steps
        self.obs = np.zeros((capacity, t1, n_agents, obs_dim), np.float32)
        self.state = np.zeros((capacity, t1, state_dim), np.float32)
        self.avail = np.zeros((capacity, t1, n_agents, n_actions), np.int8)
        self.actions = np.zeros((capacity, max_steps, n_agents), np.int64)
        self.reward = np.zeros((capacity, max_steps), np.float32)
        self.terminal = np.zeros((capacity, max_steps), np.float32)
        self.length = np.zeros(capacity, np.int64)
        self.pos = self.size = 0

    def add(self, episode: dict[str, np.ndarray], length: int) -> None:
        i = self.pos
        for key in ("obs", "state", "avail"):
            getattr(self, key)[i] = 0
            getattr(self, key)[i, : length + 1] = episode[key][: length + 1]
        for key in ("actions", "reward", "terminal"):
            getattr(self, key)[i] = 0
            getattr(self, key)[i, :length] = episode[key][:length]
        self.length[i] = length
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, th.Tensor]:
        idx = rng.integers(self.size, size=batch)
        t = int(self.length[idx].max())
        return {
            "obs": th.from_numpy(self.obs[idx, : t + 1]),
            "state": th.from_numpy(self.state[idx, : t + 1]),
            "avail": th.from_numpy(self.avail[idx, : t + 1]),
            "actions": th.from_numpy(self.actions[idx, :t]),
            "reward": th.from_numpy(self.reward[idx, :t]),
            "terminal": th.from_numpy(self.terminal[idx, :t]),
            "filled": th.from_numpy((np.arange(t)[None, :] < self.length[idx, None]).astype(np.float32)),
        }

    def state_dict(self) -> dict[str, Any]:
        """The stored episodes as torch tensors (a checkpoint loads with ``weights_only=True``)."""
        n = self.size
        keys = ("obs", "state", "avail", "actions", "reward", "terminal", "length")
        out: dict[str, Any] = {k: th.from_numpy(getattr(self, k)[:n].copy()) for k in keys}
        out["pos"] = self.pos
        return out

    def load_state_dict(self, data: Mapping[str, Any]) -> None:
        n = len(data["length"])
        for key in ("obs", "state", "avail", "actions", "reward", "terminal", "length"):
            getattr(self, key)[:n] = np.asarray(data[key])
        self.size, self.pos = n, int(data["pos"])


class QMIX:
    """QMIX on ``smax_3m`` (see the module docstring).

    >>> algo = QMIX("smax_3m", seed=0)
    >>> algo.learn(200_000)
    >>> algo.team.action_probs(obs)   # frozen QMIXTeam: softmax of Q over the available actions

    :param env_name: ``smax_3m``.
    :param seed: seeds torch, numpy and the battles (``seed * 10**6 ..``).
    :param env_kwargs: passed to the vector env (``max_steps`` comes from the config).
    :param kwargs: :class:`QMIXConfig` fields.
    """

    def __init__(
        self, env_name: str, seed: int = 0, env_kwargs: Mapping[str, Any] | None = None, **kwargs: Any
    ):
        from sb3_marlsec.envs.smax_vector import SMAXVectorEnv

        if env_name != "smax_3m":
            raise ValueError(f"QMIX trains on SMAX; unknown environment {env_name!r}; valid: ['smax_3m']")
        self.env_name, self.seed = env_name, check_qmix_seed(seed)
        self.env_kwargs = dict(env_kwargs or {})
        self.config = QMIXConfig.from_dict(kwargs)
        cfg = self.config
        th.manual_seed(self.seed)
        self.rng = np.random.default_rng(self.seed)
        self.venv = SMAXVectorEnv(cfg.n_envs, seed=self.seed, max_steps=cfg.max_steps, **self.env_kwargs)
        self.agents = list(self.venv.agents)
        self.n_agents, self.n_actions = self.venv.n_agents, self.venv.n_actions
        self.obs_dim = int(self.venv.single_observation_space.shape[0])
        self.state_dim = int(self.venv.state_space.shape[0])
        input_dim = self.obs_dim + self.n_actions + self.n_agents
        self.agent = RNNAgent(input_dim, cfg.hidden, self.n_actions)
        self.mixer = QMixer(self.n_agents, self.state_dim, cfg.mixing_embed, cfg.hypernet_embed)
        self.target_agent, self.target_mixer = copy.deepcopy(self.agent), copy.deepcopy(self.mixer)
        self.params = list(self.agent.parameters()) + list(self.mixer.parameters())
        self.optimizer = th.optim.Adam(self.params, lr=cfg.lr)
        self.buffer = EpisodeBuffer(
            cfg.buffer_size, cfg.max_steps, self.n_agents, self.obs_dim, self.state_dim, self.n_actions
        )
        #: the mixer's state standardisation, set from the buffer at the first update (then fixed)
        self.state_mean = th.zeros(self.state_dim)
        self.state_std = th.ones(self.state_dim)
        self.num_timesteps = self.num_episodes = self.num_updates = 0
        self.wall_time = 0.0
        self.episode_returns: list[float] = []
        self.episode_wins: list[bool] = []
        self.last_losses: dict[str, float] = {}
        self._episodes_at_target = 0
        self._started = False

    # -- acting ------------------------------------------------------------------------------------

    @property
    def epsilon(self) -> float:
        cfg = self.config
        frac = min(1.0, self.num_timesteps / max(cfg.epsilon_anneal_steps, 1))
        return cfg.epsilon_start + frac * (cfg.epsilon_finish - cfg.epsilon_start)

    def _select(self, q: th.Tensor, avail: np.ndarray, epsilon: float) -> np.ndarray:
        """``epsilon``-greedy over the available actions; ``q [B, n, A]``, ``avail [B, n, A]``."""
        masked = q.masked_fill(th.from_numpy(avail == 0), -float("inf"))
        greedy = masked.argmax(-1).numpy()
        random = (self.rng.random(avail.shape) * avail).argmax(-1)  # uniform over the available ones
        explore = self.rng.random(greedy.shape) < epsilon
        return np.where(explore, random, greedy)

    @property
    def team(self) -> QMIXTeam:
        """The current greedy policy as a frozen :class:`~sb3_marlsec.teams.qmix.QMIXTeam`."""
        return QMIXTeam.from_network(self.agent, self.agents, self.obs_dim, self.n_actions)

    # -- training ----------------------------------------------------------------------------------

    def learn(
        self,
        total_timesteps: int,
        callback: Callable[[QMIX], bool | None] | None = None,
        progress_bar: bool = False,
    ) -> QMIX:
        """Collect with ``n_envs`` battles at once until ``num_timesteps`` (agent-steps of the team, one per
        battle step) reaches ``total_timesteps``; one update per finished episode once ``learning_starts``
        episodes are stored. ``callback(self)`` runs after every batched step; False stops."""
        cfg, venv = self.config, self.venv
        b, n, t_max = cfg.n_envs, self.n_agents, cfg.max_steps
        bar = None
        if progress_bar:
            from tqdm import tqdm

            bar = tqdm(total=total_timesteps, initial=self.num_timesteps, unit="step")
        obs, infos = venv.reset(seed=self.seed * QMIX_TRAIN_SEED_BASE + self.num_episodes)
        stage = {
            "obs": np.zeros((b, t_max + 1, n, self.obs_dim), np.float32),
            "state": np.zeros((b, t_max + 1, self.state_dim), np.float32),
            "avail": np.zeros((b, t_max + 1, n, self.n_actions), np.int8),
            "actions": np.zeros((b, t_max, n), np.int64),
            "reward": np.zeros((b, t_max), np.float32),
            "terminal": np.zeros((b, t_max), np.float32),
        }
        t = np.zeros(b, np.int64)
        stage["obs"][:, 0], stage["state"][:, 0] = obs, infos["state"]
        stage["avail"][:, 0] = infos["action_mask"]
        hidden = th.zeros(b * n, cfg.hidden)
        last = th.full((b, n), -1, dtype=th.long)
        returns = np.zeros(b)
        start = time.perf_counter()
        try:
            while self.num_timesteps < total_timesteps:
                with th.no_grad():
                    q, hidden = self.agent(agent_inputs(obs, last, self.n_actions).view(b * n, -1), hidden)
                actions = self._select(q.view(b, n, -1), infos["action_mask"], self.epsilon)
                obs, rewards, _, _, infos = venv.step(actions)
                team_reward = rewards.max(axis=1)  # the team reward (every ally still in the battle gets it)
                rows = np.arange(b)
                stage["actions"][rows, t] = actions
                stage["reward"][rows, t] = team_reward
                returns += team_reward
                done = infos["episode_done"]
                stage["terminal"][rows, t] = done.astype(np.float32)
                t += 1
                final_obs = np.where(done[:, None, None], infos["final_observation"], obs)
                final_state = np.where(done[:, None], infos["final_state"], infos["state"])
                stage["obs"][rows, t], stage["state"][rows, t] = final_obs, final_state
                stage["avail"][rows, t] = np.where(done[:, None, None], 0, infos["action_mask"])
                last = th.as_tensor(actions)
                self.num_timesteps += b
                for env in np.flatnonzero(done):
                    self.buffer.add({k: v[env] for k, v in stage.items()}, int(t[env]))
                    self.episode_returns.append(float(returns[env]))
                    self.episode_wins.append(bool(infos["battle_won"][env]))
                    self.num_episodes += 1
                    returns[env], t[env] = 0.0, 0
                    stage["obs"][env, 0], stage["state"][env, 0] = obs[env], infos["state"][env]
                    stage["avail"][env, 0] = infos["action_mask"][env]
                    hidden.view(b, n, -1)[env] = 0.0
                    last[env] = -1
                    due = self.num_episodes % cfg.episodes_per_update == 0
                    if due and self.buffer.size >= max(cfg.learning_starts, 1):
                        for _ in range(cfg.updates_per_round):
                            self.last_losses = self.train_step(self.buffer.sample(cfg.batch_size, self.rng))
                if bar is not None:
                    bar.update(b)
                now = time.perf_counter()  # keep wall_time current for checkpoints the callback writes
                self.wall_time, start = self.wall_time + now - start, now
                if callback is not None and callback(self) is False:
                    break
        finally:
            self.wall_time += time.perf_counter() - start
            if bar is not None:
                bar.close()
        return self

    def _unroll(self, agent: RNNAgent, batch: Mapping[str, th.Tensor]) -> th.Tensor:
        """Utilities ``[B, T + 1, n, A]`` of every step of the sampled episodes."""
        obs, actions = batch["obs"], batch["actions"]
        bsz, t1, n = obs.shape[:3]
        last = th.cat([th.full((bsz, 1, n), -1, dtype=th.long), actions], dim=1)  # action before step t
        inputs = agent_inputs(obs, last, self.n_actions)  # [B, T + 1, n, D]
        seqs = inputs.permute(0, 2, 1, 3).reshape(bsz * n, t1, -1)  # one sequence per (episode, agent)
        return agent.unroll(seqs).view(bsz, n, t1, -1).permute(0, 2, 1, 3)

    def train_step(self, batch: Mapping[str, th.Tensor]) -> dict[str, float]:
        """One QMIX update (TD(0) on ``Q_tot`` with double-Q targets) on a batch of episodes."""
        cfg = self.config
        if self.num_updates == 0:
            self._fit_state_normaliser()
        states = ((batch["state"] - self.state_mean) / self.state_std).clamp(-STATE_CLIP, STATE_CLIP)
        q = self._unroll(self.agent, batch)
        chosen = q[:, :-1].gather(-1, batch["actions"].unsqueeze(-1)).squeeze(-1)  # [B, T, n]
        with th.no_grad():
            target_q = self._unroll(self.target_agent, batch)[:, 1:]
            avail_next = batch["avail"][:, 1:].bool()
            online_next = q[:, 1:].detach().masked_fill(~avail_next, -float("inf"))
            pick = online_next.argmax(-1, keepdim=True)
            target_chosen = target_q.gather(-1, pick).squeeze(-1)
            target_chosen = th.where(avail_next.any(-1), target_chosen, th.zeros_like(target_chosen))
            target_tot = self.target_mixer(target_chosen, states[:, 1:])
            y = lambda_returns(
                batch["reward"], batch["terminal"], batch["filled"], target_tot, cfg.gamma, cfg.td_lambda
            )
        q_tot = self.mixer(chosen, states[:, :-1])
        filled = batch["filled"]
        td = (q_tot - y) * filled
        loss = (td**2).sum() / filled.sum()
        self.optimizer.zero_grad()
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.params, cfg.grad_clip)
        self.optimizer.step()
        self.num_updates += 1
        if self.num_episodes - self._episodes_at_target >= cfg.target_update_interval:
            self._episodes_at_target = self.num_episodes
            self.target_agent.load_state_dict(self.agent.state_dict())
            self.target_mixer.load_state_dict(self.mixer.state_dict())
        return {"loss": loss.item(), "grad_norm": float(grad_norm), "q_tot": q_tot.mean().item()}

    def _fit_state_normaliser(self) -> None:
        b = self.buffer
        steps = np.arange(b.state.shape[1])[None, :] <= b.length[: b.size, None]
        states = b.state[: b.size][steps]
        # a floor on the deviation: a feature nearly constant in early (random) play must not blow up later
        std = np.maximum(states.std(axis=0), STATE_STD_FLOOR)
        self.state_mean = th.as_tensor(states.mean(axis=0), dtype=th.float32)
        self.state_std = th.as_tensor(std, dtype=th.float32)

    # -- persistence -------------------------------------------------------------------------------

    def state_dict(self, *, include_buffer: bool = True) -> dict[str, Any]:
        data: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT,
            "env_name": self.env_name,
            "seed": self.seed,
            "env_kwargs": self.env_kwargs,
            "config": asdict(self.config),
            "agent": self.agent.state_dict(),
            "mixer": self.mixer.state_dict(),
            "target_agent": self.target_agent.state_dict(),
            "target_mixer": self.target_mixer.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "state_mean": self.state_mean,
            "state_std": self.state_std,
            "counters": {
                "num_timesteps": self.num_timesteps,
                "num_episodes": self.num_episodes,
                "num_updates": self.num_updates,
                "episodes_at_target": self._episodes_at_target,
                "wall_time": self.wall_time,
            },
            "episode_returns": list(self.episode_returns),
            "episode_wins": list(self.episode_wins),
            "rng": self.rng.bit_generator.state,
            "torch_rng": th.get_rng_state(),
        }
        if include_buffer:
            data["buffer"] = self.buffer.state_dict()
        return data

    def save(self, path: str | os.PathLike[str], *, include_buffer: bool = True) -> Path:
        """A training checkpoint (torch format, weights-only loadable), written atomically."""
        import io

        handle = io.BytesIO()
        th.save(self.state_dict(include_buffer=include_buffer), handle)
        return atomic_write_bytes(path, handle.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike[str], **overrides: Any) -> QMIX:
        data = th.load(path, weights_only=True)
        if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{str(path)!r} is not a QMIX checkpoint ({CHECKPOINT_FORMAT})")
        algo = cls(data["env_name"], data["seed"], data["env_kwargs"], **{**data["config"], **overrides})
        for name in ("agent", "mixer", "target_agent", "target_mixer", "optimizer"):
            getattr(algo, name).load_state_dict(data[name])
        for group in algo.optimizer.param_groups:  # a loaded optimiser state carries the saved lr
            group["lr"] = algo.config.lr
        algo.state_mean, algo.state_std = data["state_mean"], data["state_std"]
        c = data["counters"]
        algo.num_timesteps, algo.num_episodes = c["num_timesteps"], c["num_episodes"]
        algo.num_updates, algo._episodes_at_target = c["num_updates"], c["episodes_at_target"]
        algo.wall_time = c["wall_time"]
        algo.episode_returns, algo.episode_wins = list(data["episode_returns"]), list(data["episode_wins"])
        algo.rng.bit_generator.state = data["rng"]
        th.set_rng_state(data["torch_rng"])
        if "buffer" in data:
            algo.buffer.load_state_dict(data["buffer"])
        return algo


def evaluate_win_rate(
    agent: RNNAgent,
    *,
    n_episodes: int = 200,
    seed: int = VALIDATION_SEED,
    n_envs: int = 50,
    max_steps: int = 100,
    env_kwargs: Mapping[str, Any] | None = None,
) -> dict[str, float]:
    """Greedy win rate of ``agent``'s team over battles ``seed .. seed + n_episodes - 1`` (each battle's
    first episode from ``PRNGKey(seed + i)``, as the single env's ``reset(seed=seed + i)``), with its 95%
    (normal) CI and mean return."""
    from sb3_marlsec.envs.smax_vector import SMAXVectorEnv

    venv = SMAXVectorEnv(n_envs, max_steps=max_steps, **dict(env_kwargs or {}))
    n, n_actions = venv.n_agents, venv.n_actions
    wins, returns = [], []
    for first in range(0, n_episodes, n_envs):
        obs, infos = venv.reset(seed=seed + first)
        hidden = th.zeros(n_envs * n, agent.hidden)
        last = th.full((n_envs, n), -1, dtype=th.long)
        running = np.ones(n_envs, bool)
        won, ret = np.zeros(n_envs, bool), np.zeros(n_envs)
        while running.any():
            with th.no_grad():
                q, hidden = agent(agent_inputs(obs, last, n_actions).view(n_envs * n, -1), hidden)
            unavailable = th.from_numpy(infos["action_mask"] == 0)
            masked = q.view(n_envs, n, -1).masked_fill(unavailable, -float("inf"))
            actions = masked.argmax(-1).numpy()
            obs, rewards, _, _, infos = venv.step(actions)
            ret += np.where(running, rewards.max(axis=1), 0.0)
            done = infos["episode_done"] & running
            won |= infos["battle_won"] & running
            running &= ~done
            last = th.as_tensor(actions)
        take = min(n_envs, n_episodes - first)
        wins.extend(won[:take].tolist())
        returns.extend(ret[:take].tolist())
    venv.close()
    rate = float(np.mean(wins))
    half = 1.96 * float(np.sqrt(max(rate * (1 - rate), 1e-12) / len(wins)))
    return {"win_rate": rate, "win_rate_ci": half, "return": float(np.mean(returns)), "episodes": len(wins)}
