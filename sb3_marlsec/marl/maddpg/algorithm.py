"""MADDPG (Lowe et al. 2017, "Multi-Agent Actor-Critic for Mixed Cooperative-Competitive Environments"),
batched over agents.

Centralised critics ``Q_i(x, a_1..a_N)`` with ``x = (o_1..o_N)`` and decentralised actors ``mu_i(o_i)``
(Lowe et al., Eq. 5-6): each critic regresses on ``y = r_i + gamma * Q'_i(x', a'_1..a'_N)`` with target
actors' actions ``a'_j = mu'_j(o'_j)``; each actor ascends ``Q_i(x, a_1..mu_i(o_i)..a_N)`` with the other
agents' actions from the replay buffer. Discrete movement is played through a Gumbel-softmax over the
actor's logits; its softmax vector is the MPE continuous action. All agents' actors and critics are
:class:`~sb3_marlsec.nn.batched.BatchedMLP`: one grouped matmul per layer for all agents.

Seeds: training episodes use env seeds ``TRAIN_SEED_BASE * (seed + 1) + episode``, apart from every
evaluation block (:mod:`sb3_marlsec.seeds`).
"""

from __future__ import annotations

import functools
import io
import operator
import os
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.envs import make_env, resolve_env
from sb3_marlsec.envs.state import world_state, world_state_dim
from sb3_marlsec.marl.buffer import JointBatch, JointReplayBuffer
from sb3_marlsec.marl.maddpg import checkpoint
from sb3_marlsec.marl.maddpg.config import MADDPGConfig, bf16_products_available, matmul_precision
from sb3_marlsec.marl.optim import FusedAdam
from sb3_marlsec.nn.batched import BatchedMLP, make_mlp
from sb3_marlsec.nn.layout import (
    AgentLayout,
    agent_kind,
    gumbel_perturbed,
    gumbel_softmax,
    kind_groups,
    softmax_with_grad,
)
from sb3_marlsec.seeds import TRAIN_SEED_BASE, check_training_seed
from sb3_marlsec.serialization import atomic_write_bytes
from sb3_marlsec.teams.base import overwritten_init
from sb3_marlsec.teams.maddpg import MADDPGTeam


class MADDPG:
    """MADDPG victim trainer, batched over agents.

    :param env: an env name for :func:`~sb3_marlsec.envs.make_env` (continuous actions), or an env it made.
    :param seed: seed of network initialisation, exploration noise, replay sampling and env episodes.
    :param env_kwargs: passed to ``make_env``.
    :param hyperparams: :class:`MADDPGConfig` fields.
    """

    def __init__(
        self,
        env: str | ParallelEnv,
        seed: int = 0,
        *,
        env_kwargs: Mapping[str, Any] | None = None,
        **hyperparams: Any,
    ) -> None:
        self.env_name, self.env_kwargs = resolve_env(env, env_kwargs)
        self.seed = check_training_seed(seed)
        self.config = MADDPGConfig.from_dict(hyperparams)
        if self.config.matmul_precision == "medium" and not bf16_products_available():
            warnings.warn(
                "matmul_precision='medium': this CPU has no bfloat16 matrix units that oneDNN uses "
                "(AVX512-BF16 or AMX), so the update's products stay float32, as with 'highest'",
                stacklevel=2,
            )
        n_envs = self.config.n_envs
        self.envs: list[ParallelEnv] = [make_env(self.env_name, **self.env_kwargs) for _ in range(n_envs)]
        probe = self.envs[0]
        agents = list(probe.possible_agents)
        self.action_spaces = {a: probe.action_space(a) for a in agents}
        self.observation_spaces = {a: probe.observation_space(a) for a in agents}
        self.layout = AgentLayout.from_spaces(self.observation_spaces, self.action_spaces)
        lay, hidden = self.layout, self.config.net_arch
        critic_hidden = hidden if self.config.critic_net_arch is None else self.config.critic_net_arch

        self.model_of = self._sharing_groups()  # each agent's network (0..A-1 without sharing)
        self.state_dim = self._world_state_dim(probe)
        critic_in = lay.critic_dim + self.state_dim  # (o_1..o_N, a_1..a_N[, world state])

        def net(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> BatchedMLP:
            return make_mlp(self.model_of, self.config.share_parameters, in_dim, hidden, out_dim)

        th.manual_seed(self.seed)
        self.actor = net(lay.max_obs, hidden, lay.max_act)
        self.critic = net(critic_in, critic_hidden, 1)
        self.actor_target = net(lay.max_obs, hidden, lay.max_act)
        self.critic_target = net(critic_in, critic_hidden, 1)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        # (critic, its target) pairs: one, or two with ``twin_critics`` (the actor reads the first)
        self.critics = [(self.critic, self.critic_target)]
        if self.config.twin_critics:
            self.critic2 = net(critic_in, critic_hidden, 1)
            self.critic2_target = net(critic_in, critic_hidden, 1)
            self.critic2_target.load_state_dict(self.critic2.state_dict())
            self.critics.append((self.critic2, self.critic2_target))
        self._restrict_local_critics()
        for _, target in [(self.actor, self.actor_target), *self.critics]:
            target.requires_grad_(False)
        critic_params = [p for critic, _ in self.critics for p in critic.parameters()]
        # fused: one kernel per step for all parameters (3x faster than the default on this CPU)
        self.actor_opt = FusedAdam(self.actor.parameters(), lr=self.config.learning_rate)
        self.critic_opt = FusedAdam(critic_params, lr=self.config.learning_rate)

        self.buffer = JointReplayBuffer(
            self.config.buffer_size, lay.n_agents, lay.max_obs, lay.max_act, state_dim=self.state_dim
        )
        self.rng = np.random.default_rng(self.seed)
        self.generator = th.Generator().manual_seed(self.seed)
        self.masks = lay.segment_masks()
        self.obs_index = lay.index(lay.obs_dims, lay.max_obs)
        self.act_index = lay.index(lay.act_dims, lay.max_act)
        self.act_mask = th.zeros(lay.n_agents, 1, lay.max_act, dtype=th.bool)
        for a, d in enumerate(lay.act_dims):
            self.act_mask[a, 0, :d] = True
        self._act_counts = self.act_mask.sum(-1)  # [A, 1]: each agent's real action entries
        self._act_padded = not bool(self.act_mask.all())
        # one action segment and no padding: the actor's gradient without autograd (_direct_actor_grad)
        self._plain_actions = self.masks.shape[0] == 1 and not self._act_padded
        # Row of the critic's first weight matrix that multiplies entry k of agent i's own action (padded
        # entries point at row 0; they always meet a zero action difference).
        # With shared parameters every agent's critic input starts with its own observation and action.
        own_rows = th.zeros(lay.n_agents, lay.max_act, dtype=th.long)
        start = sum(lay.obs_dims)
        for a, d in enumerate(lay.act_dims):
            own_rows[a, :d] = th.arange(start, start + d)
            start += 0 if self.config.share_parameters else d
        self.own_rows = own_rows
        self.agent_rows = th.tensor(self.model_of).unsqueeze(1)  # each agent's critic (its group's)
        # each agent's loss weight: 1 / the agents sharing its networks (None: all 1, no multiply)
        sizes = np.bincount(self.model_of)[self.model_of]
        self.agent_weights = th.tensor(1.0 / sizes).float() if self.config.share_parameters else None
        # the same as the gradients' coefficients (all 1 without sharing)
        self._loss_weights = th.ones(lay.n_agents) if self.agent_weights is None else self.agent_weights
        self.shared_index = self._agent_first_index() if self.config.share_parameters else None

        self.num_timesteps = 0
        self.num_episodes = 0
        self.num_updates = 0
        self.episode_returns: list[list[float]] = []  # per finished episode: each agent's return
        self.last_losses: dict[str, float] = {}
        self.wall_time = 0.0

    def _sharing_groups(self) -> list[int]:
        """Each agent's network index: its own without ``share_parameters``, else one per kind of agent
        (:func:`agent_kind`), whose agents must have equal observation and action sizes."""
        lay, cfg = self.layout, self.config
        if not cfg.share_parameters:
            return list(range(lay.n_agents))
        if cfg.local_critic:
            raise ValueError(
                "share_parameters=true shares critics, which a local_critic cannot; got "
                f"local_critic={list(cfg.local_critic)}: set share_parameters=false or local_critic=[]"
            )
        groups = kind_groups(lay.agents)
        for g in set(groups):
            members = [a for a, k in enumerate(groups) if k == g]
            kind = agent_kind(lay.agents[members[0]])
            if len({(lay.obs_dims[a], lay.act_dims[a]) for a in members}) > 1:
                found = {lay.agents[a]: (lay.obs_dims[a], lay.act_dims[a]) for a in members}
                raise ValueError(
                    f"share_parameters=true shares one network among the {kind!r} "
                    f"agents of {self.env_name}, but their (observation, action) sizes differ: {found}; set "
                    "share_parameters=false"
                )
            # a shared critic's input slots must mean the same for all agents of a kind
            others = {
                lay.agents[a]: [agent_kind(lay.agents[j]) for j in range(lay.n_agents) if j != a]
                for a in members
            }
            if len({tuple(o) for o in others.values()}) > 1:
                raise ValueError(
                    "share_parameters=true needs each kind's agents to see the other agents' kinds in the "
                    f"same order, but in {self.env_name} {others} differ (agents: {list(lay.agents)}); set "
                    "share_parameters=false"
                )
        return groups

    def _world_state_dim(self, probe: ParallelEnv) -> int:
        """The size of the world state the critics read (0 without ``critic_state``)."""
        if not self.config.critic_state:
            return 0
        if self.config.share_parameters:
            raise ValueError(
                "critic_state=true is not supported with share_parameters=true (a shared critic reorders "
                "its input per agent); set one of them to false"
            )
        try:
            return world_state_dim(probe)
        except ValueError as err:
            raise ValueError(
                f"critic_state=true needs an MPE env's world state; {self.env_name}: {err}"
            ) from err

    def _agent_first_index(self) -> th.Tensor:
        """``[A, critic_dim]`` columns of ``_critic_input``'s flat input that put agent ``i`` first: its own
        observation, then the others' in the env's order, then its own action and the others'."""
        lay = self.layout
        obs_start = np.cumsum((0, *lay.obs_dims[:-1]))
        act_start = sum(lay.obs_dims) + np.cumsum((0, *lay.act_dims[:-1]))
        rows = []
        for i in range(lay.n_agents):
            order = [i, *(j for j in range(lay.n_agents) if j != i)]
            obs = [np.arange(obs_start[j], obs_start[j] + lay.obs_dims[j]) for j in order]
            act = [np.arange(act_start[j], act_start[j] + lay.act_dims[j]) for j in order]
            rows.append(np.concatenate(obs + act))
        return th.from_numpy(np.stack(rows)).long()

    def _restrict_local_critics(self) -> None:
        """Zero the first-layer critic weights that a ``local_critic`` agent must not read, and keep them
        zero: their gradient is masked, so Adam never moves them (and the target copy stays zero). The
        update computes the critics' gradients without autograd and masks them itself
        (:meth:`_train_step`); the hook does it for a ``backward`` through a critic."""
        lay, agents = self.layout, list(self.layout.agents)
        unknown = sorted(set(self.config.local_critic) - set(agents))
        if unknown:
            raise ValueError(
                f"local_critic names unknown agent(s) {unknown} of {self.env_name}; valid: {agents}"
            )
        self.critic_input_mask: th.Tensor | None = None
        if not self.config.local_critic:
            return
        # the critic input is every agent's observation, then every agent's action (``_critic_input``)
        obs_start = np.cumsum((0, *lay.obs_dims[:-1]))
        act_start = sum(lay.obs_dims) + np.cumsum((0, *lay.act_dims[:-1]))
        mask = th.ones(lay.n_agents, lay.critic_dim + self.state_dim, 1)  # a local critic: no world state
        for a, name in enumerate(agents):
            if name in self.config.local_critic:
                mask[a] = 0.0
                mask[a, obs_start[a] : obs_start[a] + lay.obs_dims[a]] = 1.0
                mask[a, act_start[a] : act_start[a] + lay.act_dims[a]] = 1.0
        self.critic_input_mask = mask
        for critic, target in self.critics:
            with th.no_grad():
                critic.weights[0].mul_(mask)
                target.weights[0].mul_(mask)
            critic.weights[0].register_hook(lambda grad: grad * mask)

    # -- acting -----------------------------------------------------------------------------------

    @property
    def team(self) -> MADDPGTeam:
        """The current actors (or with ``team_from_target`` the target actors) as a frozen
        :class:`~sb3_marlsec.teams.maddpg.MADDPGTeam` (a copy)."""
        actor = self.actor_target if self.config.team_from_target else self.actor
        with overwritten_init():  # GroupedMLP.unshared builds a BatchedMLP
            unshared = actor.unshared()
        return MADDPGTeam(
            unshared,
            self.layout,
            action_spaces=self.action_spaces,
            observation_spaces=self.observation_spaces,
            hidden=self.config.net_arch,
        )

    def _explore(self, obs: np.ndarray) -> np.ndarray:
        """Gumbel-softmax actions ``[E, A, max_act]`` for padded observations ``[E, A, max_obs]``."""
        with th.no_grad():
            logits = self.actor(th.from_numpy(obs).transpose(0, 1))
            return gumbel_softmax(logits, self.masks, self.generator).transpose(0, 1).numpy()

    # -- learning ---------------------------------------------------------------------------------

    def learn(
        self,
        total_timesteps: int,
        *,
        progress_bar: bool = False,
        callback: Callable[[MADDPG], bool | None] | None = None,
    ) -> MADDPG:
        """Train until ``num_timesteps`` (env steps over all parallel envs) reaches ``total_timesteps``.

        Episodes run in lockstep across the parallel envs; ``callback(self)`` is called after each round of
        episodes and stops training by returning ``False``. Calling ``learn`` again continues.
        """
        lay, cfg = self.layout, self.config
        n_envs = cfg.n_envs
        obs = np.zeros((n_envs, lay.n_agents, lay.max_obs), dtype=np.float32)
        next_obs = np.zeros_like(obs)
        rewards = np.zeros((n_envs, lay.n_agents), dtype=np.float32)
        dones = np.zeros(n_envs, dtype=np.float32)
        state = np.zeros((n_envs, self.state_dim), dtype=np.float32) if self.state_dim else None
        next_state = np.zeros_like(state) if state is not None else None
        slots = [(i, a, d) for i, (a, d) in enumerate(zip(lay.agents, lay.act_dims, strict=True))]
        bar = None
        if progress_bar:
            from tqdm.auto import tqdm

            bar = tqdm(total=total_timesteps, initial=min(self.num_timesteps, total_timesteps), unit="step")
        start = time.perf_counter()
        next_update = (self.num_timesteps // cfg.train_freq + 1) * cfg.train_freq
        try:
            while self.num_timesteps < total_timesteps:
                returns = np.zeros((n_envs, lay.n_agents))
                for e, env in enumerate(self.envs):
                    o, _ = env.reset(seed=TRAIN_SEED_BASE * (self.seed + 1) + self.num_episodes + e)
                    obs[e] = 0.0
                    lay.pad_obs(o, obs[e])
                    if state is not None:
                        world_state(env, state[e])
                done = False
                while not done:
                    actions = self._explore(obs)
                    next_obs[:] = 0.0
                    for e, env in enumerate(self.envs):
                        joint = {a: actions[e, i, :d] for i, a, d in slots}
                        o, r, term, _, _ = env.step(joint)
                        lay.pad_obs(o, next_obs[e])
                        if next_state is not None:
                            world_state(env, next_state[e])
                        rewards[e] = [r[a] for a in lay.agents]
                        dones[e] = float(any(term[a] for a in lay.agents))
                        done = done or not env.agents
                    if done and any(env.agents for env in self.envs):
                        raise RuntimeError("MADDPG needs episodes of equal length in every parallel env")
                    self.buffer.add(obs, actions, rewards, next_obs, dones, state, next_state)
                    returns += rewards
                    obs, next_obs = next_obs, obs
                    state, next_state = next_state, state
                    self.num_timesteps += n_envs
                    if bar is not None:
                        bar.update(n_envs)
                    while self.num_timesteps >= next_update:
                        next_update += cfg.train_freq
                        if self.num_timesteps >= cfg.learning_starts and self.buffer.size >= cfg.batch_size:
                            for _ in range(cfg.gradient_steps):
                                self.train_step(self.buffer.sample(cfg.batch_size, self.rng))
                self.num_episodes += n_envs
                self.episode_returns.extend(returns.tolist())
                now = time.perf_counter()  # keep wall_time current for checkpoints the callback writes
                self.wall_time, start = self.wall_time + now - start, now
                if callback is not None and callback(self) is False:
                    break
        finally:
            self.wall_time += time.perf_counter() - start
            if bar is not None:
                bar.close()
        return self

    def _critic_input(self, obs: th.Tensor, actions: th.Tensor, state: th.Tensor | None = None) -> th.Tensor:
        """The critics' input ``(o_1..o_N, a_1..a_N)``, then the world ``state`` (``[B, S]``) with
        ``critic_state``."""
        if (state is None) != (self.state_dim == 0):
            raise ValueError(
                f"the critics read {'a' if self.state_dim else 'no'} world state (critic_state="
                f"{self.config.critic_state}); got state={'None' if state is None else tuple(state.shape)}"
            )
        batch = obs.shape[0]
        obs_flat, act_flat = obs.reshape(batch, -1), actions.reshape(batch, -1)
        if obs_flat.shape[1] != self.obs_index.numel():  # padded agents: their real entries only
            obs_flat = obs_flat.index_select(1, self.obs_index)
        if act_flat.shape[1] != self.act_index.numel():
            act_flat = act_flat.index_select(1, self.act_index)
        parts = [obs_flat, act_flat] if state is None else [obs_flat, act_flat, state]
        joint = th.cat(parts, dim=1)  # [B, critic_dim (+ S)], shared by every agent's critic
        if self.shared_index is None:
            return joint
        # one shared critic: agent i's input puts agent i first ([A, B, critic_dim])
        return (
            joint.index_select(1, self.shared_index.reshape(-1))
            .view(batch, *self.shared_index.shape)
            .transpose(0, 1)
        )

    def _over_agents(self, per_agent: th.Tensor) -> th.Tensor:
        """The sum of ``[A]`` per-agent losses; shared networks: each weighted by 1 / its kind's agents."""
        return per_agent.sum() if self.agent_weights is None else (per_agent * self.agent_weights).sum()

    def train_step(self, batch: JointBatch) -> dict[str, float]:
        """One batched update (:meth:`_train_step`) with the products at ``matmul_precision``."""
        with matmul_precision(self.config.matmul_precision):
            return self._train_step(batch)

    def _train_step(self, batch: JointBatch) -> dict[str, float]:
        """One batched update of every agent's critic(s), then actor, then the targets; with ``policy_delay``
        N the actor and targets only on every N-th call (``num_updates`` counts critic updates). Returns
        this update's losses (``critic_loss`` sums both critics' with ``twin_critics``)."""
        cfg = self.config
        obs_t = batch.obs.transpose(0, 1)  # [A, B, max_obs]
        with th.no_grad():
            next_logits = self.actor_target(batch.next_obs.transpose(0, 1))
            next_actions = gumbel_softmax(next_logits, self.masks, self.generator, fast=True).transpose(0, 1)
            next_in = self._critic_input(batch.next_obs, next_actions, batch.next_state)
            q_next = self.critic_target(next_in).squeeze(-1)  # [A, B]
            for _, target_net in self.critics[1:]:  # twin critics: the smaller estimate (MATD3)
                q_next = th.minimum(q_next, target_net(next_in).squeeze(-1))
            target = batch.rewards.T + cfg.gamma * (1.0 - batch.dones).unsqueeze(0) * q_next

        critic_in = self._critic_input(
            batch.obs, batch.actions, batch.state
        )  # [B, critic_dim] (shared: [A, B, ...])
        # agents (and twin critics) are independent: a sum of MSEs, its gradient computed without a graph
        # (BatchedMLP.squared_error_grad_: autograd's numbers, bit for bit)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss = functools.reduce(
            operator.add,
            (
                self._over_agents(critic.squared_error_grad_(critic_in, target, self.agent_weights))
                for critic, _ in self.critics
            ),
        )
        for critic, _ in self.critics:
            first_grad = critic.weights[0].grad
            if self.critic_input_mask is not None and first_grad is not None:  # local critics (the hook's
                first_grad.mul_(self.critic_input_mask)  # job under autograd)
            critic.per_model_grad_norm_clip_(cfg.max_grad_norm)
        self.critic_opt.step()
        self.num_updates += 1
        if self.num_updates % cfg.policy_delay:  # TD3's delayed update: the actor and targets wait
            losses = {"critic_loss": critic_loss.item()}
            self.last_losses = {**self.last_losses, **losses}  # logs keep the last actor loss
            return losses

        # Actor loss: critic i on the buffer's joint action with agent i's own action from its actor. The
        # critic's first layer is linear, so its pre-activation is the buffer one (no gradient) plus
        # (a_i - a_i^buffer) times the rows of agent i's action: only those rows meet the actor's gradient.
        # Its gradient is computed without autograd's graph (one action segment, no padded actions) or with
        # it only from the own action back (the critic part is direct: BatchedMLP.tail_delta_grad).
        self.actor_opt.zero_grad(set_to_none=True)
        step = self._direct_actor_grad if self._plain_actions else self._actor_grad
        actor_loss = step(obs_t, critic_in, batch.actions.transpose(0, 1))
        self.actor.per_model_grad_norm_clip_(cfg.max_grad_norm)
        self.actor_opt.step()

        with th.no_grad():
            for net, tgt in [(self.actor, self.actor_target), *self.critics]:  # Polyak: one call per pair
                th._foreach_lerp_(tgt._params, net._params, cfg.tau)
        self.last_losses = {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item()}
        return self.last_losses

    def _q_pi_grad(
        self, critic_in: th.Tensor, own: th.Tensor, buffer_actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """Each agent's ``Q_i`` (``[A, B]``) with its own action ``own``, and the gradient of the actor loss's
        ``-sum_i w_i mean_b Q_i`` with respect to ``own`` (autograd's numbers: ``-w_i / B`` into the critic's
        tail, :meth:`BatchedMLP.tail_delta_grad`)."""
        with th.no_grad():
            base = self.critic.first(critic_in)  # [A, B, hidden], the just-updated critic
            own_weights = self.critic.weights[0][self.agent_rows, self.own_rows]  # [A, max_act, hidden]
            delta = own - buffer_actions
            grad_q = (
                (-self._loss_weights.unsqueeze(1) / delta.shape[1]).expand(-1, delta.shape[1]).unsqueeze(-1)
            )
            q_pi, grad_own = self.critic.tail_delta_grad(base, delta, own_weights, grad_q)  # base overwritten
        return q_pi.squeeze(-1), grad_own

    def _actor_loss(self, q_pi: th.Tensor, reg: th.Tensor) -> th.Tensor:
        """``sum_i w_i (-mean_b Q_i + actor_reg * mean_b reg_i)``, the actor loss's value."""
        return self._over_agents(-q_pi.mean(dim=1) + self.config.actor_reg * reg.mean(dim=1))

    def _actor_grad(self, obs_t: th.Tensor, critic_in: th.Tensor, buffer_actions: th.Tensor) -> th.Tensor:
        """The actors' gradients with autograd from the own action back (any action segments, padding);
        returns the actor loss."""
        logits = self.actor(obs_t)  # [A, B, max_act]
        own = gumbel_softmax(logits, self.masks, self.generator, fast=True)  # [A, B, max_act]
        real = th.where(self.act_mask, logits, 0.0) if self._act_padded else logits  # padded logits: 0
        reg = real.pow(2).sum(-1) / self._act_counts
        reg_loss = self._over_agents(self.config.actor_reg * reg.mean(dim=1))
        q_pi, grad_own = self._q_pi_grad(critic_in, own.detach(), buffer_actions)
        th.autograd.backward((own, reg_loss), (grad_own, None))
        return self._actor_loss(q_pi, reg.detach())

    @th.no_grad()
    def _direct_actor_grad(
        self, obs_t: th.Tensor, critic_in: th.Tensor, buffer_actions: th.Tensor
    ) -> th.Tensor:
        """:meth:`_actor_grad` without a graph, for one action segment and no padded actions: the same
        forward, Gumbel draws and softmax, then autograd's formulas backward (the softmax's from
        :func:`~sb3_marlsec.nn.layout.softmax_with_grad`; the regulariser's ``mul``, ``mean``, ``div``,
        ``sum`` and ``pow``), bit for bit (``tests/test_maddpg.py``); returns the actor loss."""
        logits, tape = self.actor.forward_with_tape(obs_t)
        own, softmax_grad = softmax_with_grad(gumbel_perturbed(logits, self.generator))
        reg = logits.pow(2).sum(-1) / self._act_counts
        q_pi, grad_own = self._q_pi_grad(critic_in, own, buffer_actions)
        batch = logits.shape[1]
        grad_reg = (self._loss_weights * self.config.actor_reg).unsqueeze(1).expand(
            -1, batch
        ) / batch  # mul, mean
        grad_reg = (grad_reg / self._act_counts).unsqueeze(-1).expand_as(logits)  # div, sum
        grad_reg = grad_reg * (2.0 * logits)  # pow
        self.actor.backward_grad_(tape, grad_reg.add_(softmax_grad(grad_own)))  # both reach the logits
        return self._actor_loss(q_pi, reg)

    # -- checkpoints ------------------------------------------------------------------------------

    def state_dict(self, *, include_buffer: bool = True) -> dict[str, Any]:
        """Everything needed to resume training exactly where it stopped."""
        state: dict[str, Any] = {
            "format": checkpoint.CHECKPOINT_FORMAT,
            "env_name": self.env_name,
            "env_kwargs": self.env_kwargs,
            "seed": self.seed,
            "config": {
                **asdict(self.config),
                "net_arch": list(self.config.net_arch),
                "critic_net_arch": None
                if self.config.critic_net_arch is None
                else list(self.config.critic_net_arch),
                "local_critic": list(self.config.local_critic),
            },
            **{name: getattr(self, name).state_dict() for name in checkpoint.module_names(self.config)},
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
            "counters": {
                "num_timesteps": self.num_timesteps,
                "num_episodes": self.num_episodes,
                "num_updates": self.num_updates,
                "wall_time": self.wall_time,
            },
            "episode_returns": th.tensor(self.episode_returns, dtype=th.float64),
        }
        if include_buffer:
            state["buffer"] = self.buffer.state_dict()
        return state

    def save(self, path: str | os.PathLike[str], *, include_buffer: bool = True) -> Path:
        """Write a training checkpoint atomically (torch format, loaded with ``weights_only=True``)."""
        buffer = io.BytesIO()
        th.save(self.state_dict(include_buffer=include_buffer), buffer)
        return atomic_write_bytes(path, buffer.getvalue())

    @staticmethod
    def team_from_checkpoint(
        path: str | os.PathLike[str], state: Mapping[str, Any] | None = None
    ) -> MADDPGTeam:
        """The :attr:`team` of a :meth:`save` checkpoint, without rebuilding the trainer or its buffer
        (``state``: the checkpoint already loaded from ``path``)."""
        return checkpoint.team_from_checkpoint(path, state)

    @classmethod
    def load(cls, path: str | os.PathLike[str], **overrides: Any) -> MADDPG:
        """Rebuild a trainer from :meth:`save`'s checkpoint (``overrides`` replace hyperparameters)."""
        state = checkpoint.read_trainer_state(path, overrides)
        config = {**state["config"], **overrides}
        algo = cls(state["env_name"], state["seed"], env_kwargs=state["env_kwargs"], **config)
        for name in checkpoint.module_names(algo.config):
            getattr(algo, name).load_state_dict(state[name])
        for opt in (algo.actor_opt, algo.critic_opt):  # a loaded optimiser state carries the saved lr
            for group in opt.param_groups:
                group["lr"] = algo.config.learning_rate
        algo.rng.bit_generator.state = state["rng"]
        algo.generator.set_state(state["generator"])
        counters = state["counters"]
        algo.num_timesteps = int(counters["num_timesteps"])
        algo.num_episodes = int(counters["num_episodes"])
        algo.num_updates = int(counters["num_updates"])
        algo.wall_time = float(counters["wall_time"])
        algo.episode_returns = state["episode_returns"].tolist()
        if "buffer" in state:
            algo.buffer.load_state_dict(state["buffer"])
        return algo
