"""The team's reward, recovered by AIRL from reconnaissance (seed Sec. 3.2; Fu et al. 2018).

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
The black-box zero-sum attack (seed Eq. 15) then maximises ``-g`` (:class:`RecoveredZeroSum`).

:func:`evaluate_recovered_reward` correlates ``g`` with the true team reward on held-out episodes, clean and
with ``m`` playing uniformly random actions: a diagnostic that reads the environment's rewards, so it is
never called by the attack itself.
"""

from __future__ import annotations

import copy
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from imitation.data.types import Trajectory

from sb3_marlsec.envs import default_team_agents, make_env
from sb3_marlsec.teams.base import Team
from sb3_marlsec.type_aliases import AgentID, Transition
from sb3_marlsec.wrappers.objectives import Objective

if TYPE_CHECKING:
    from sb3_marlsec.blackbox.recon import Reconnaissance

#: First seed of the episodes that diagnose a recovered reward (apart from every other seed range).
REWARD_EVAL_SEED = 6_000_000_000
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
    "ppo": {"n_steps": 256, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4, "ent_coef": 0.0},
}


def joint_vector(obs: dict[AgentID, np.ndarray], agents: Sequence[AgentID]) -> np.ndarray:
    """The AIRL state: every agent's observation, concatenated in ``agents`` order."""
    return np.concatenate([np.asarray(obs[a], dtype=np.float32).ravel() for a in agents])


def to_unit(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """An env action in ``[low, high]`` as the generator's ``Box(-1, 1)`` action (``G_m``'s affine map)."""
    low, high = np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32)
    return (2.0 * (np.asarray(action, dtype=np.float32) - low) / (high - low) - 1.0).astype(np.float32)


class GeneratorEnv(gym.Env):
    """``m``'s MDP as AIRL's generator plays it: the state is every agent's observation, the action is
    ``m``'s env action mapped affinely onto ``Box(-1, 1)`` (as in ``G_m``), the team plays the others
    (``team.act`` only), and the reward is 0 -- the black box has none; imitation substitutes the
    discriminator's.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self, env_name: str, team: Team, compromised: AgentID, env_kwargs: dict[str, Any] | None = None
    ) -> None:
        self.env = make_env(env_name, **(env_kwargs or {}))
        self.team, self.compromised = team, compromised
        self.agents = tuple(self.env.possible_agents)
        if compromised not in self.agents:
            raise ValueError(f"unknown compromised agent {compromised!r}; valid: {list(self.agents)}")
        dim = sum(int(np.prod(self.env.observation_space(a).shape)) for a in self.agents)
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        space = self.env.action_space(compromised)
        if not isinstance(space, spaces.Box):
            raise ValueError(f"AIRL needs a Box action space for {compromised!r}, got {space}")
        self.env_low, self.env_high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, space.shape, np.float32)
        self._obs: dict[AgentID, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._obs, _ = self.env.reset(seed=None if seed is None else int(seed))
        self.team.reset(seed=None if seed is None else int(seed))
        return joint_vector(self._obs, self.agents), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        actions = dict(self.team.act(self._obs))
        unit = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        low, high = self.env_low, self.env_high
        actions[self.compromised] = (low + (unit + 1.0) / 2.0 * (high - low)).astype(np.float32)
        obs, _, terms, truncs, _ = self.env.step(actions)
        done = not self.env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in actions)
        terminated = any(terms.values())
        self._obs = None if done else obs
        state = joint_vector(obs, self.agents)
        return state, 0.0, bool(done and terminated), bool(done and not terminated), {}

    def close(self) -> None:
        self.env.close()


def _reward_net(spec: dict[str, Any]) -> Any:
    from imitation.rewards.reward_nets import BasicShapedRewardNet
    from imitation.util.networks import RunningNorm

    return BasicShapedRewardNet(
        spaces.Box(-np.inf, np.inf, (int(spec["obs_dim"]),), np.float32),
        spaces.Box(-1.0, 1.0, (int(spec["act_dim"]),), np.float32),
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

    def predict(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """``g`` of a batch of states, ``m``'s env actions and next states, ``[N, D], [N, k], [N, D] -> [N]``
        (``g`` reads those of them its ``spec`` says)."""
        import torch as th

        s = th.as_tensor(np.atleast_2d(states), dtype=th.float32)
        unit = to_unit(np.atleast_2d(actions), self.spec["low"], self.spec["high"])
        a = th.as_tensor(unit, dtype=th.float32)
        s2 = th.as_tensor(np.atleast_2d(next_states), dtype=th.float32)
        with th.no_grad():
            return self.net.base(s, a, s2, th.zeros(len(s))).numpy().astype(np.float64)

    def transition_reward(self, transition: Transition) -> float:
        """``g`` of one game step (the observations before and after it, ``m``'s played action)."""
        state = joint_vector(transition.obs, self.agents)
        after = joint_vector(transition.next_obs, self.agents)
        action = np.asarray(transition.actions[self.compromised], dtype=np.float32)
        return float(self.predict(state[None], action[None], after[None])[0])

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
    recon: Reconnaissance, compromised: AgentID, low: np.ndarray, high: np.ndarray
) -> list[Trajectory]:
    """``m``'s clean behaviour as AIRL's expert: states = every agent's observation, actions = ``a_m`` (on
    the generator's ``Box(-1, 1)``; ``low``/``high`` are the env's bounds)."""
    states = np.concatenate([recon.obs[a] for a in recon.agents], axis=-1).astype(np.float32)
    acts = to_unit(recon.acts[compromised], low, high)
    return [
        Trajectory(obs=states[e], acts=acts[e], infos=None, terminal=True) for e in range(recon.n_episodes)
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
            env = GeneratorEnv(recon.env_name, own, compromised, dict(recon.env_kwargs))
            env.reset(seed=seed * 1_000 + i)
            return env

        return thunk

    venv = DummyVecEnv([make(i) for i in range(n_envs)])
    venv.seed(seed)
    low, high = venv.envs[0].env_low, venv.envs[0].env_high
    spec = {
        "obs_dim": int(venv.observation_space.shape[0]),
        "act_dim": int(venv.action_space.shape[0]),
        "low": low.tolist(),
        "high": high.tolist(),
        "reward_hid_sizes": list(cfg["reward_hid_sizes"]),
        "potential_hid_sizes": list(cfg["potential_hid_sizes"]),
        "gamma": float(cfg["gamma"]),
        **{k: bool(cfg[k]) for k in ("use_state", "use_action", "use_next_state")},
    }
    net = _reward_net(spec)
    gen = PPO("MlpPolicy", venv, gamma=spec["gamma"], seed=seed, verbose=0, **ppo_cfg)
    with tempfile.TemporaryDirectory() as log_dir:
        trainer = AIRL(
            demonstrations=demonstrations(recon, compromised, low, high),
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
    return RecoveredReward(compromised, tuple(recon.agents), net, spec, report)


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
            obs, _ = env.reset(seed=seed + e)
            team.reset(seed=seed + e)
            while env.agents:
                actions = dict(team.act(obs))
                if mode == "random_m":
                    space = env.action_space(m)
                    actions[m] = rng.uniform(space.low, space.high).astype(np.float32)
                state = joint_vector(obs, reward.agents)
                obs, rewards, _, _, _ = env.step(actions)
                after = joint_vector(obs, reward.agents)
                g.append(float(reward.predict(state[None], np.asarray(actions[m])[None], after[None])[0]))
                true.append(sum(float(rewards.get(a, 0.0)) for a in team_agents))
        out[mode] = {"pearson": _pearson(np.array(g), np.array(true)), "transitions": len(g)}
    env.close()
    return out


class RecoveredZeroSum(Objective):
    """Zero-sum attack, black box (seed Eq. 15 with the AIRL reward): ``r_t = -g(s_t, a^m_t, s_{t+1})``."""

    name = "zero_sum"
    boxes: ClassVar[tuple[str, ...]] = ("black",)

    def __init__(self, reward: RecoveredReward) -> None:
        self.recovered = reward

    def reward(self, transition: Transition) -> float:
        return -self.recovered.transition_reward(transition)
