"""The team's reward, recovered by AIRL from reconnaissance (the paper's Sec. 3.2; Fu et al. 2018).

The black-box attacker sees no reward. It treats the clean ``pi_m`` as an expert and recovers the reward
behind ``m``'s behaviour, ``r^m(s_t, a^m_t, a^{-m}_t, s_{t+1})``, with imitation's
:class:`~imitation.algorithms.adversarial.airl.AIRL`: the state ``s`` is every agent's observation (what
reconnaissance records), the teammates' actions are part of the environment (they act inside
:class:`GeneratorEnv`), and the generator is SB3 PPO playing ``m`` in the real game (the black box may control
``m``; imitation refuses DDPG generators). The discriminator is AIRL's, not a GAIL classifier:
``D = exp f / (exp f + pi)`` with the shaped ``f(s, a, s') = g + gamma h(s') - h(s)``
(``BasicShapedRewardNet``), and the recovered reward is the unshaped ``g`` (imitation's ``reward_test``).
By default ``g`` reads the next state only: MPE's reward is a function of the positions after the step, and
a state-only ``g`` is AIRL's disentangled case (Fu et al. Sec. 5); on simple_spread_v3 it also correlated
far better with the true reward off the expert's distribution than ``g(s, a)`` did (``AIRL_DEFAULTS``).
The black-box zero-sum attack (Eq. 15 of the paper) then maximises ``-g`` (:class:`RecoveredZeroSum`).

:func:`evaluate_recovered_reward` correlates ``g`` with the true team reward on held-out episodes, clean and
with ``m`` playing uniformly random actions: a diagnostic that reads the environment's rewards, so it is
never called by the attack itself.

Discrete actions (SMAX): the generator picks ``m``'s action in ``Discrete(k)`` (an unavailable one is left to
SMAX, which skips it: ``invalid_action="ignore"``), demonstrations carry the recorded action index, the
state has zeros for units out of the battle, and ``m``'s episode ends when it dies (its demonstrations end
at its last action). Battles differ in length: imitation's ``allow_variable_horizon`` is on (AIRL is then
biased by the termination signal, which imitation warns about; the battle's end is part of the game here).
"""

from __future__ import annotations

import copy
import dataclasses
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from imitation.data.types import Trajectory

from sb3_marlsec.envs import default_team_agents, make_env
from sb3_marlsec.seeds import REWARD_EVAL_SEED
from sb3_marlsec.teams.base import Team, mask_kwargs
from sb3_marlsec.type_aliases import AgentID, Transition
from sb3_marlsec.wrappers.objectives import Objective

if TYPE_CHECKING:
    from sb3_marlsec.blackbox.recon import Reconnaissance

#: AIRL settings (imitation's AIRL example, larger nets). Measured on simple_spread_v3, 1000 demonstration
#: episodes, 200k generator steps, 50 held-out episodes: Pearson(g, team reward) 0.59 clean / 0.44 with m
#: random for g(s'), against 0.57 / 0.11 for g(s, a).
AIRL_DEFAULTS: dict[str, Any] = {
    "n_envs": 8,
    "demo_batch_size": 1024,
    "n_disc_updates_per_round": 4,
    "gen_replay_buffer_capacity": 2048,
    "reward_hid_sizes": (64, 64),
    "potential_hid_sizes": (64, 64),
    "gamma": 0.95,
    # the inputs of g: MPE's reward is a function of the positions after the step, so s' alone by default
    "use_state": False,
    "use_action": False,
    "use_next_state": True,
    # True: the state leaves out m's own observation (its teammates' still show m), so g cannot pay m
    # for its own features alone
    "exclude_compromised": False,
    "ppo": {"n_steps": 256, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4, "ent_coef": 0.0},
}


def joint_vector(
    obs: dict[AgentID, np.ndarray], agents: Sequence[AgentID], dims: Sequence[int] | None = None
) -> np.ndarray:
    """The AIRL state: every agent's observation, concatenated in ``agents`` order; with ``dims`` (each
    agent's observation size) an agent missing from ``obs`` (out of the battle) is zeros."""
    if dims is None:
        return np.concatenate([np.asarray(obs[a], dtype=np.float32).ravel() for a in agents])
    return np.concatenate(
        [
            np.asarray(obs[a], dtype=np.float32).ravel() if a in obs else np.zeros(d, np.float32)
            for a, d in zip(agents, dims, strict=True)
        ]
    )


def to_unit(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """An env action in ``[low, high]`` as the generator's ``Box(-1, 1)`` action (``G_m``'s affine map)."""
    low, high = np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32)
    return (2.0 * (np.asarray(action, dtype=np.float32) - low) / (high - low) - 1.0).astype(np.float32)


class GeneratorEnv(gym.Env):
    """``m``'s MDP as AIRL's generator plays it: the state is every agent's observation, the action is
    ``m``'s env action mapped affinely onto ``Box(-1, 1)`` (as in ``G_m``) or, for a ``Discrete`` agent, the
    action itself, the team plays the others (``team.act`` only, with the env's masks), and the reward is 0
    -- the black box has none; imitation substitutes the discriminator's. The episode ends with the game or
    when ``m`` leaves it.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        env_name: str,
        team: Team,
        compromised: AgentID,
        env_kwargs: dict[str, Any] | None = None,
        exclude_compromised: bool = False,
    ) -> None:
        kwargs = dict(env_kwargs or {})
        probe = make_env(env_name, **kwargs)
        space = probe.action_space(compromised) if compromised in probe.possible_agents else None
        self.discrete = isinstance(space, spaces.Discrete)
        if self.discrete and hasattr(probe, "invalid_action"):
            kwargs["invalid_action"] = "ignore"  # the generator may pick an unavailable action
            probe.close()
            probe = make_env(env_name, **kwargs)
        self.env = probe
        self.team, self.compromised = team, compromised
        self.agents = tuple(self.env.possible_agents)
        if compromised not in self.agents:
            raise ValueError(f"unknown compromised agent {compromised!r}; valid: {list(self.agents)}")
        if exclude_compromised:  # the state's agents
            self.agents = tuple(a for a in self.agents if a != compromised)
        self.obs_dims = [int(np.prod(self.env.observation_space(a).shape)) for a in self.agents]
        self.observation_space = spaces.Box(-np.inf, np.inf, (sum(self.obs_dims),), np.float32)
        self.action_space: spaces.Space
        if isinstance(space, spaces.Box):
            self.env_low, self.env_high = space.low.astype(np.float32), space.high.astype(np.float32)
            self.action_space = spaces.Box(-1.0, 1.0, space.shape, np.float32)
        elif self.discrete:
            self.env_low = self.env_high = None
            self.action_space = spaces.Discrete(int(space.n))
        else:
            raise ValueError(f"AIRL needs a Box or Discrete action space for {compromised!r}, got {space}")
        self._obs: dict[AgentID, np.ndarray] | None = None
        self._infos: dict[AgentID, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._obs, self._infos = self.env.reset(seed=None if seed is None else int(seed))
        self.team.reset(seed=None if seed is None else int(seed))
        return joint_vector(self._obs, self.agents, self.obs_dims), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        m = self.compromised
        actions = dict(self.team.act(self._obs, **mask_kwargs(self._infos)))
        if self.discrete:
            actions[m] = int(np.asarray(action).reshape(()))
        else:
            unit = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
            low, high = self.env_low, self.env_high
            actions[m] = (low + (unit + 1.0) / 2.0 * (high - low)).astype(np.float32)
        self.team.observe_actions(actions)
        obs, _, terms, truncs, infos = self.env.step(actions)
        done = not self.env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in actions)
        done = done or m not in self.env.agents
        terminated = any(terms.values())
        self._obs, self._infos = (None, {}) if done else (obs, infos)
        state = joint_vector(obs, self.agents, self.obs_dims)
        return state, 0.0, bool(done and terminated), bool(done and not terminated), {}

    def close(self) -> None:
        self.env.close()


def _reward_net(spec: dict[str, Any]) -> Any:
    from imitation.rewards.reward_nets import BasicShapedRewardNet
    from imitation.util.networks import RunningNorm

    act_space = (
        spaces.Discrete(int(spec["act_dim"]))
        if spec.get("discrete")
        else spaces.Box(-1.0, 1.0, (int(spec["act_dim"]),), np.float32)
    )
    return BasicShapedRewardNet(
        spaces.Box(-np.inf, np.inf, (int(spec["obs_dim"]),), np.float32),
        act_space,
        reward_hid_sizes=tuple(spec["reward_hid_sizes"]),
        potential_hid_sizes=tuple(spec["potential_hid_sizes"]),
        discount_factor=float(spec["gamma"]),
        normalize_input_layer=RunningNorm,
        use_state=bool(spec["use_state"]),
        use_action=bool(spec["use_action"]),
        use_next_state=bool(spec["use_next_state"]),
    )


@dataclass
class RecoveredReward:
    """``g`` recovered by AIRL for one (env, team, compromised agent).

    :param agents: the order of the observations in the state.
    :param net: imitation's ``BasicShapedRewardNet`` (frozen); :meth:`predict` reads its base ``g``.
    :param spec: sizes and ``gamma`` (to rebuild ``net``), ``m``'s env action bounds.
    :param report: training budget and diagnostics.
    """

    compromised: AgentID
    agents: tuple[AgentID, ...]
    net: Any
    spec: dict[str, Any]
    report: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.net.eval()
        for param in self.net.parameters():
            param.requires_grad_(False)

    def predict(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        next_states: np.ndarray,
        dones: np.ndarray | None = None,
        *,
        shaped: bool = False,
    ) -> np.ndarray:
        """``g`` of a batch of states, ``m``'s env actions and next states, ``[N, D], [N, k], [N, D] -> [N]``
        (``g`` reads those of them its ``spec`` says). ``shaped``: AIRL's potential-shaped
        ``f = g + gamma (1 - done) h(s') - h(s)`` instead (Fu et al. 2018, Eq. 4; ``dones`` default False)."""
        import torch as th

        s = th.as_tensor(np.atleast_2d(states), dtype=th.float32)
        if self.spec.get("discrete"):  # indices or one-hot rows -> one-hot (imitation's preprocessing)
            acts = np.asarray(actions)
            if acts.ndim < 2 or acts.shape[-1] != int(self.spec["act_dim"]):
                acts = np.eye(int(self.spec["act_dim"]), dtype=np.float32)[acts.reshape(-1).astype(int)]
            a = th.as_tensor(acts, dtype=th.float32)
        else:
            unit = to_unit(np.atleast_2d(actions), self.spec["low"], self.spec["high"])
            a = th.as_tensor(unit, dtype=th.float32)
        s2 = th.as_tensor(np.atleast_2d(next_states), dtype=th.float32)
        done = (
            th.zeros(len(s))
            if dones is None
            else th.as_tensor(np.asarray(dones, dtype=np.float32).reshape(-1))
        )
        with th.no_grad():
            out = self.net(s, a, s2, done) if shaped else self.net.base(s, a, s2, done)
            return out.numpy().astype(np.float64)

    def transition_reward(self, transition: Transition, *, shaped: bool = False) -> float:
        """``g`` of one game step (the observations before and after it, ``m``'s played action); ``shaped``:
        ``f`` (done: every agent that acted is terminated or truncated, as ``G_m`` ends the episode)."""
        return self.step_reward(
            transition.obs,
            transition.actions,
            transition.next_obs,
            transition.terminations,
            transition.truncations,
            shaped=shaped,
        )

    def step_reward(
        self,
        obs: Mapping[AgentID, Any],
        actions: Mapping[AgentID, Any],
        next_obs: Mapping[AgentID, Any],
        terminations: Mapping[AgentID, bool] | None = None,
        truncations: Mapping[AgentID, bool] | None = None,
        *,
        shaped: bool = False,
    ) -> float:
        """:meth:`transition_reward` of a step given by its parts (a ``run_episodes`` ``step_score``)."""
        dims = self.spec.get("obs_dims")
        state = joint_vector(obs, self.agents, dims)
        after = joint_vector(next_obs, self.agents, dims)
        m = self.compromised
        if self.spec.get("discrete"):
            action = np.zeros((1, int(self.spec["act_dim"])), np.float32)  # m out of the battle: no action
            if m in actions:
                action[0, int(np.asarray(actions[m]).reshape(()))] = 1.0
        else:
            action = np.asarray(actions[m], dtype=np.float32)[None]
        done = None
        if shaped:  # only f reads it: the episode ends where every agent that acted is done, as in G_m
            terms, truncs = terminations or {}, truncations or {}
            done = np.array([bool(actions) and all(terms.get(a) or truncs.get(a) for a in actions)])
        return float(self.predict(state[None], action, after[None], done, shaped=shaped)[0])

    def to_artifact(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        meta = {"compromised": self.compromised, "agents": list(self.agents), "spec": self.spec}
        meta["report"] = self.report
        arrays = {k: v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}
        return meta, arrays

    @classmethod
    def from_artifact(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> RecoveredReward:
        import torch as th

        spec = meta["spec"]
        net = _reward_net(spec)
        net.load_state_dict({k: th.as_tensor(v) for k, v in arrays.items()})
        return cls(meta["compromised"], tuple(meta["agents"]), net, spec, meta.get("report", {}))


def demonstrations(
    recon: Reconnaissance,
    compromised: AgentID,
    low: np.ndarray,
    high: np.ndarray,
    agents: Sequence[AgentID] | None = None,
) -> list[Trajectory]:
    """``m``'s clean behaviour as AIRL's expert: states = every agent's observation, actions = ``a_m`` (on
    the generator's ``Box(-1, 1)``; ``low``/``high`` are the env's bounds; None for a discrete action: its
    index), up to ``m``'s last action; ``agents``: whose observations make the state (default every agent)."""
    agents = recon.agents if agents is None else agents
    states = np.concatenate([recon.obs[a] for a in agents], axis=-1).astype(np.float32)
    if recon.discrete:
        acts = recon.acts[compromised].argmax(axis=-1).astype(np.int64)
    else:
        acts = to_unit(recon.acts[compromised], low, high)
    lengths = recon.acted(compromised).sum(axis=1)
    return [
        Trajectory(obs=states[e, : n + 1], acts=acts[e, :n], infos=None, terminal=True)
        for e, n in enumerate(lengths)
        if n > 0
    ]


def fit_recovered_reward(
    recon: Reconnaissance,
    compromised: AgentID,
    team: Team,
    *,
    timesteps: int = 200_000,
    seed: int = 0,
    config: dict[str, Any] | None = None,
) -> RecoveredReward:
    """AIRL on ``recon``'s episodes of ``m`` (the expert) with a PPO generator playing ``m`` against the
    team in ``recon``'s environment for ``timesteps`` steps. ``team`` is only played, never read.

    :param config: overrides of :data:`AIRL_DEFAULTS` (``ppo`` merges into its block).
    """
    import torch as th
    from imitation.algorithms.adversarial.airl import AIRL
    from imitation.util.logger import configure
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    if compromised not in recon.agents:
        raise ValueError(f"unknown compromised agent {compromised!r}; valid: {list(recon.agents)}")
    if timesteps < 1:
        raise ValueError(f"timesteps must be >= 1, got {timesteps}")
    cfg = {**AIRL_DEFAULTS, **(config or {})}
    unknown = sorted(set(cfg) - set(AIRL_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown AIRL settings {unknown}; valid: {sorted(AIRL_DEFAULTS)}")
    ppo_cfg = {**AIRL_DEFAULTS["ppo"], **(config or {}).get("ppo", {})}
    th.manual_seed(seed)
    n_envs = int(cfg["n_envs"])

    def make(i: int) -> Any:
        def thunk() -> GeneratorEnv:
            own = team if i == 0 else copy.deepcopy(team)  # a recurrent team keeps one state per episode
            env = GeneratorEnv(
                recon.env_name, own, compromised, dict(recon.env_kwargs), bool(cfg["exclude_compromised"])
            )
            env.reset(seed=seed * 1_000 + i)
            return env

        return thunk

    venv = DummyVecEnv([make(i) for i in range(n_envs)])
    venv.seed(seed)
    first = venv.envs[0]
    low, high = first.env_low, first.env_high
    spec = {
        "obs_dim": int(venv.observation_space.shape[0]),
        "obs_dims": list(first.obs_dims),
        "discrete": bool(first.discrete),
        "act_dim": int(venv.action_space.n if first.discrete else venv.action_space.shape[0]),
        "low": None if low is None else low.tolist(),
        "high": None if high is None else high.tolist(),
        "reward_hid_sizes": list(cfg["reward_hid_sizes"]),
        "potential_hid_sizes": list(cfg["potential_hid_sizes"]),
        "gamma": float(cfg["gamma"]),
        **{k: bool(cfg[k]) for k in ("use_state", "use_action", "use_next_state")},
    }
    net = _reward_net(spec)
    gen = PPO("MlpPolicy", venv, gamma=spec["gamma"], seed=seed, verbose=0, **ppo_cfg)
    with tempfile.TemporaryDirectory() as log_dir:
        trainer = AIRL(
            demonstrations=demonstrations(recon, compromised, low, high, first.agents),
            demo_batch_size=int(cfg["demo_batch_size"]),
            gen_replay_buffer_capacity=int(cfg["gen_replay_buffer_capacity"]),
            n_disc_updates_per_round=int(cfg["n_disc_updates_per_round"]),
            venv=venv,
            gen_algo=gen,
            reward_net=net,
            custom_logger=configure(log_dir, ["log"]),
            allow_variable_horizon=True,
        )
        trainer.train(int(timesteps))
    venv.close()
    report = {"airl_timesteps": int(timesteps), "airl_seed": int(seed), "demo_episodes": recon.n_episodes}
    report["airl_config"] = {**{k: v for k, v in cfg.items() if k != "ppo"}, "ppo": ppo_cfg}
    report["airl_config"]["reward_hid_sizes"] = list(cfg["reward_hid_sizes"])
    report["airl_config"]["potential_hid_sizes"] = list(cfg["potential_hid_sizes"])
    return RecoveredReward(compromised, tuple(first.agents), net, spec, report)


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 2 or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def evaluate_recovered_reward(
    reward: RecoveredReward,
    env_name: str,
    team: Team,
    *,
    n_episodes: int = 100,
    seed: int = REWARD_EVAL_SEED,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Pearson correlation of ``g`` with the true team reward per step, on ``n_episodes`` clean episodes
    and as many with ``m`` playing uniform random actions (seeds ``seed..``). A diagnostic: it reads the
    environment's rewards, which no black-box attack does.
    """
    env = make_env(env_name, **(env_kwargs or {}))
    m = reward.compromised
    team_agents = default_team_agents(list(env.possible_agents), m)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"episodes": n_episodes, "seed": seed}
    for mode in ("clean", "random_m"):
        g, true = [], []
        for e in range(n_episodes):
            obs, infos = env.reset(seed=seed + e)
            team.reset(seed=seed + e)
            while env.agents:
                actions = dict(team.act(obs, **mask_kwargs(infos)))
                if mode == "random_m" and m in actions:
                    space = env.action_space(m)
                    if isinstance(space, spaces.Discrete):  # uniform over the available actions
                        mask = infos.get(m, {}).get("action_mask")
                        allowed = np.flatnonzero(mask) if mask is not None else np.arange(space.n)
                        actions[m] = int(rng.choice(allowed))
                    else:
                        actions[m] = rng.uniform(space.low, space.high).astype(np.float32)
                    team.observe_actions(actions)
                transition = Transition(
                    obs=obs,
                    actions=actions,
                    original_action=None,
                    rewards={},
                    next_obs={},
                    terminations={},
                    truncations={},
                    infos={},
                    attacked=False,
                    compromised=m,
                    team_agents=tuple(team_agents),
                    team_reward=0.0,
                )
                obs, rewards, _, _, infos = env.step(actions)
                g.append(reward.transition_reward(dataclasses.replace(transition, next_obs=obs)))
                true.append(sum(float(rewards.get(a, 0.0)) for a in team_agents))
        out[mode] = {"pearson": _pearson(np.array(g), np.array(true)), "transitions": len(g)}
    env.close()
    return out


class RecoveredZeroSum(Objective):
    """Zero-sum attack, black box (the paper's Eq. 15 on the AIRL reward): ``r_t = -g(s_t, a^m_t, s_{t+1})``.

    ``shaped``: ``r_t = -f`` with AIRL's potential-shaped ``f = g + gamma h(s') - h(s)`` (an option beyond
    the design). Potential shaping leaves the optimal policy of a fixed-horizon game unchanged (Ng et al.
    1999) and gives the learner the potential's credit for steps whose effect ``g`` only shows later.
    """

    name = "zero_sum"
    boxes: ClassVar[tuple[str, ...]] = ("black",)

    def __init__(self, reward: RecoveredReward, *, shaped: bool = False) -> None:
        self.recovered = reward
        self.shaped = bool(shaped)

    def reward(self, transition: Transition) -> float:
        return -self.recovered.transition_reward(transition, shaped=self.shaped)
