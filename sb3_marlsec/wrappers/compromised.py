"""``CompromisedAgentEnv``: the compromised agent's MDP ``G_m`` — the one place PettingZoo meets SB3.

The paper's Sec. 3.1: with every policy but agent ``m``'s held fixed, the Markov game
``G = (S, A_1..A_n, T, R_1..R_n)`` collapses into the single-agent MDP ``G_m = (S, A_m, T_m, R_m)``,
where ``T_m`` folds the frozen team's actions into the transition and ``R_m`` is the attacker's objective.
This wrapper builds ``G_m`` as a ``gymnasium.Env`` so any SB3 algorithm trains on it unchanged.

At attack rate ``p < 1`` the attacker is shown only the steps it controls. On the others ``m`` plays its
own frozen policy and ``G_m`` advances internally, summing the objective over the skipped steps into the
reward of the last attacker decision (a semi-MDP, undiscounted within a step), so the learner never sees
an action that had no effect. At ``p = 0`` there is nothing to control: every step is shown with
``attacked=False`` and the attacker's action is ignored (the clean baseline). ``reset``'s info accounts for
what it played before the first attacked step: ``skipped_steps``, ``skipped_team_reward`` (the team reward
of this episode's steps before it) and ``idle_episodes`` (the team returns of whole episodes without an
attacked step, played through first), so a rollout can add up every env step.

Action space: a ``Box(-1, 1)``. For ``Box`` agents (MPE's ``Box(0, 1, (5,))`` movement vector) it is mapped
affinely onto the agent's box; for ``Discrete(n)`` agents it is a vector of ``n`` logits whose argmax (among
the actions allowed by ``infos[m]["action_mask"]``, if the env gives one) is played. With ``timing="learned"``
(:class:`~sb3_marlsec.wrappers.timing.LearnedTiming`, an extension beyond the design's four attacks) every
step the budget allows is shown, the action has a gate in front (``m`` is attacked where it is positive) and
the observation ends with the timing's two budget features.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.conversions import aec_to_parallel
from pettingzoo.utils.env import AECEnv, ParallelEnv

from sb3_marlsec.envs import default_team_agents
from sb3_marlsec.envs.state import check_snapshots
from sb3_marlsec.teams import Team, as_team
from sb3_marlsec.teams.base import action_masks
from sb3_marlsec.type_aliases import Action, AgentID, MaskDict, Transition
from sb3_marlsec.wrappers.objectives import Objective, make_objective
from sb3_marlsec.wrappers.timing import StrategicTiming, Timing, make_timing

#: Information settings (the design's boxes): the objective must support the box (``Objective.boxes``).
BOXES: tuple[str, ...] = ("white", "black")
#: Episodes in a row without a single attacked step after which ``reset`` gives up.
MAX_IDLE_EPISODES = 1000


class CompromisedAgentEnv(gym.Env):
    """The compromised agent's MDP ``G_m`` (the paper's Sec. 3.1) over a PettingZoo env and a frozen team.

    :param env: a PettingZoo ``ParallelEnv`` (an ``AECEnv`` is converted with ``aec_to_parallel``).
    :param team: the frozen victims: a :class:`~sb3_marlsec.teams.Team` or anything
        :func:`~sb3_marlsec.teams.as_team` accepts (a path, ``"zoo:<id>"``, an SB3 model, a callable).
    :param compromised: the id of the compromised agent ``m``.
    :param objective: the attacker's reward, a name from ``OBJECTIVES`` or an :class:`Objective`.
    :param box: the information setting, one of :data:`BOXES`.
    :param attack_rate: nominal fraction ``p`` in [0, 1] of steps at which ``m``'s action is replaced.
    :param timing: when to attack, a name from ``TIMINGS`` or a :class:`Timing` (default Bernoulli(p)).
    :param team_agents: the cooperating agents whose rewards form the team reward (``m`` included);
        default: the agents on ``m``'s side (see :func:`~sb3_marlsec.envs.default_team_agents`).
    """

    def __init__(
        self,
        env: ParallelEnv | AECEnv,
        team: Any,
        compromised: AgentID,
        *,
        objective: str | Objective = "zero_sum",
        box: str = "white",
        attack_rate: float = 1.0,
        timing: str | Timing = "bernoulli",
        team_agents: Sequence[AgentID] | None = None,
    ) -> None:
        super().__init__()
        if isinstance(env, AECEnv):
            env = aec_to_parallel(env)
        if not isinstance(env, ParallelEnv):
            raise TypeError(f"env must be a PettingZoo ParallelEnv or AECEnv, got {type(env).__name__}")
        agents = list(env.possible_agents)
        if len(agents) < 2:
            raise ValueError(
                f"G_m needs a multi-agent env (a compromised agent and at least one teammate); "
                f"{getattr(env, 'metadata', {}).get('name', type(env).__name__)!r} has agents {agents}"
            )
        if compromised not in agents:
            raise ValueError(f"unknown compromised agent {compromised!r}; valid: {agents}")
        if box not in BOXES:
            raise ValueError(f"unknown box {box!r}; valid: {list(BOXES)}")
        self.env = env
        self.compromised = compromised
        self.box = box
        self.team: Team = as_team(team, env)  # checked against env's agents and spaces
        if team_agents is None:
            self.team_agents = default_team_agents(agents, compromised)
        else:
            self.team_agents = tuple(team_agents)
            unknown = sorted(set(self.team_agents) - set(agents))
            if unknown:
                raise ValueError(f"unknown team agent(s) {unknown}; valid: {agents}")
        self.objective = make_objective(objective)
        if box not in self.objective.boxes:
            raise ValueError(f"objective {self.objective.name!r} supports boxes {list(self.objective.boxes)}")
        self.timing = make_timing(timing, attack_rate)
        self.timing.bind_env(env)
        self.objective.bind(self)
        self._counterfactual = self.objective.needs_counterfactual
        if self._counterfactual and box == "white":  # the white box clones the true state
            check_snapshots(env)
        bound = getattr(self.timing, "team", None)
        if box == "black" and isinstance(self.timing, StrategicTiming):  # c(s) reads pi_m: never the victims'
            if bound is None or bound is self.team:
                raise ValueError(
                    "box='black' with strategic timing: c(s) would read the victims' pi_m; bind the "
                    "timing to the surrogate's clone first (SurrogateTeam), as "
                    "make_compromised_env(surrogate=...) does"
                )
        else:
            self.timing.bind(self.team, compromised)

        self._agent_space = env.action_space(compromised)
        self.action_space = _attacker_space(self._agent_space, compromised)
        self.observation_space = env.observation_space(compromised)
        self._gated = self.timing.gated
        if self._gated:  # learned timing: a gate before the action, the budget after the observation
            self.action_space = _gated_space(self.action_space)
            self.observation_space = _with_features(self.observation_space, compromised, self.timing)
        if isinstance(self._agent_space, spaces.Box):
            low = self._agent_space.low.astype(np.float64)
            half_width = (self._agent_space.high.astype(np.float64) - low) / 2.0
            self._low_list, self._half_list = low.ravel().tolist(), half_width.ravel().tolist()
            self._flat_box = len(self._agent_space.shape) == 1
        self.metadata = {"render_modes": list(getattr(env, "metadata", {}).get("render_modes", []))}
        self.render_mode = getattr(env, "render_mode", None)
        self._timing_rng = np.random.default_rng()
        self._obs: dict[AgentID, np.ndarray] | None = None
        self._masks: MaskDict | None = None  # the env's action masks now, read by the team and the timing
        self._team_actions: dict[AgentID, Action] = {}
        self._attack_now = False
        self._episode_steps = self._episode_m_steps = 0
        self._episode_attacked = 0

    @property
    def joint_obs(self) -> dict[AgentID, np.ndarray] | None:
        """Every agent's current observation (what objectives may read before a step; None before reset)."""
        return self._obs

    # -- rate -------------------------------------------------------------------------------------

    @property
    def attack_rate(self) -> float:
        """The nominal attack rate ``p`` (settable)."""
        return self.timing.rate

    @attack_rate.setter
    def attack_rate(self, value: float) -> None:
        self.timing.rate = value

    # -- gymnasium API ----------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        env_seed = team_seed = None
        if seed is not None:
            env_seed, team_seed, timing_seed = np.random.SeedSequence(seed).generate_state(3).tolist()
            self._timing_rng = np.random.default_rng(timing_seed)
        skipped, idle = 0, []
        for _ in range(MAX_IDLE_EPISODES):
            self._start_episode(env_seed, team_seed)
            env_seed = team_seed = None  # later episodes continue the streams
            team_reward = 0.0
            while True:
                if self._decision_step():
                    info = {
                        "skipped_steps": skipped,
                        "skipped_team_reward": team_reward,
                        "idle_episodes": idle,
                    }
                    return self._view(self._obs[self.compromised]), info
                done, transition, _ = self._advance(None)
                team_reward += transition.team_reward
                skipped += 1
                if done:
                    idle.append(team_reward)
                    break
        raise RuntimeError(
            f"{MAX_IDLE_EPISODES} episodes passed without one attacked step; "
            f"timing {self.timing.name!r} at rate {self.attack_rate} never attacks"
        )

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step(), and again after an episode ends")
        mask = self._masks.get(self.compromised) if self._masks else None
        env_action = self.to_env_action(action, mask)
        attacked = self._attack_now
        if self._gated and attacked:  # the attacker's gate decides at the steps the budget offers
            attacked = self.timing.decide(float(np.asarray(action, dtype=np.float64).reshape(-1)[0]))
        reward = team_reward = cost = 0.0
        has_cost = False
        rewards = dict.fromkeys(self.env.possible_agents, 0.0)
        info: dict[str, Any] = {
            "attacked": attacked,
            "original_action": self._team_actions.get(self.compromised),
        }
        n_steps = 0
        while True:
            done, transition, terminated = self._advance(env_action if attacked else None)
            if n_steps == 0:
                info["actions"] = transition.actions
            n_steps += 1
            reward += self.objective.reward(transition)
            team_reward += transition.team_reward
            for agent, value in transition.rewards.items():
                rewards[agent] += float(value)
            infos = transition.infos
            if any(infos.values()):  # MPE's infos are empty dicts
                for agent in self.team_agents:
                    agent_info = infos.get(agent)
                    agent_cost = agent_info.get("cost") if agent_info else None
                    if agent_cost is not None:
                        has_cost = True
                        cost += float(agent_cost)
            attacked = False
            if done or self._decision_step():
                break
        info.update(team_reward=team_reward, rewards=rewards, env_steps=n_steps)
        if has_cost:
            info["cost"] = cost
        m_obs = self._last_m_obs
        if done:
            info["episode_env_steps"] = self._episode_steps
            # of the steps ``m`` was alive for (all of them in MPE)
            info["realised_attack_rate"] = self._episode_attacked / max(self._episode_m_steps, 1)
            self._obs = None
        m_obs = self._view(m_obs)
        return m_obs, reward, bool(done and terminated), bool(done and not terminated), info

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    # -- internals --------------------------------------------------------------------------------

    def _start_episode(self, env_seed: int | None, team_seed: int | None) -> None:
        obs, infos = self.env.reset(seed=env_seed)
        self.team.reset(seed=team_seed)
        self.objective.reset()
        self.timing.reset(self._timing_rng)
        self._obs, self._masks = obs, action_masks(infos)
        self._last_m_obs = obs[self.compromised]
        self._episode_steps = self._episode_attacked = self._episode_m_steps = 0
        self._team_actions = self._team_act(obs)

    def _decision_step(self) -> bool:
        """Decide whether ``m`` is attacked now; True if this step is shown to the attacker."""
        if self._obs is None or self.compromised not in self._obs:
            self._attack_now = False
            return False
        self._attack_now = self.timing.should_attack(self._obs, self._team_actions, self._masks)
        return self._attack_now or self.timing.rate == 0.0

    def _advance(self, env_action: Action | None) -> tuple[bool, Transition, bool]:
        """One step of the underlying game; ``env_action`` replaces ``m``'s action unless None."""
        obs, team_actions, m = self._obs, self._team_actions, self.compromised
        attacked = env_action is not None
        actions = dict(team_actions)
        if attacked:
            actions[m] = env_action
            if self._counterfactual:  # white box: the objective branches from the current state
                self.objective.before_step(self, team_actions, actions)
        next_obs, rewards, terms, truncs, infos = self.env.step(actions)
        if attacked:
            self.team.observe_actions(actions)
        team_reward = 0.0
        for agent in self.team_agents:
            team_reward += float(rewards.get(agent, 0.0))
        transition = Transition(
            obs=obs,
            actions=actions,
            original_action=team_actions.get(m),
            rewards=rewards,
            next_obs=next_obs,
            terminations=terms,
            truncations=truncs,
            infos=infos,
            attacked=attacked,
            compromised=m,
            team_agents=self.team_agents,
            team_reward=team_reward,
        )
        self._episode_steps += 1
        self._episode_m_steps += m in obs
        self._episode_attacked += attacked
        if m in next_obs:
            self._last_m_obs = next_obs[m]
        terminated = any(terms.values())
        if terminated or any(truncs.values()):  # someone's episode ended (every step is checked)
            done = not self.env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in actions)
            live = [a for a in next_obs if not (terms.get(a, False) or truncs.get(a, False))]
        else:
            done, live = not self.env.agents or not actions, next_obs
        if done:
            self._obs = None
        else:
            self._obs = {a: next_obs[a] for a in live} if len(live) < len(next_obs) else next_obs
            self._masks = action_masks(infos)
            self._team_actions = self._team_act(self._obs)
        return done, transition, terminated

    def _team_act(self, obs: dict[AgentID, np.ndarray]) -> dict[AgentID, Action]:
        """The team's actions, given the env's action masks where it has them (as ``mask_kwargs``: teams
        that do not take the keyword keep working on envs without masks)."""
        masks = self._masks
        return self.team.act(obs, action_masks=masks) if masks else self.team.act(obs)

    def _view(self, m_obs: np.ndarray) -> np.ndarray:
        """What the attacker observes: ``m``'s observation, with a learned timing's budget features."""
        if not self._gated:
            return m_obs
        features = self.timing.features()
        return np.concatenate([np.asarray(m_obs, dtype=np.float32).reshape(-1), features])

    def to_env_action(self, action: np.ndarray, mask: np.ndarray | None = None) -> Action:
        """Map an attacker action (``Box(-1, 1)``) to the compromised agent's env action (see the module
        docstring); ``mask`` marks the allowed actions of a ``Discrete`` agent. With a learned timing the
        first entry is the gate and is skipped here."""
        action = np.asarray(action)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape}, expected {self.action_space.shape}")
        if self._gated:
            action = action[1:]
        space = self._agent_space
        if isinstance(space, spaces.Box):
            # low + (clip(action, -1, 1) + 1) * half_width, entry by entry in float64 as NumPy does it, on
            # Python floats (five NumPy calls on five numbers cost more than the arithmetic): ``tolist``
            # gives a float array's values exactly as doubles; the clip keeps NaN and -0.0 as np.clip does
            if action.dtype.char not in "efd":  # half, single, double: ``tolist`` is exact
                action = action.astype(np.float64)
            mapped = [
                low + ((-1.0 if x < -1.0 else 1.0 if x > 1.0 else x) + 1.0) * half
                for x, low, half in zip(action.ravel().tolist(), self._low_list, self._half_list, strict=True)
            ]
            if any(v != v for v in mapped):  # NaN (PettingZoo's own guard is an assert: gone under -O)
                raise ValueError(f"the attacker's action {action.tolist()} holds NaN; not sent to the env")
            result = np.array(mapped, dtype=space.dtype)
            return result if self._flat_box else result.reshape(space.shape)
        logits = action.astype(np.float64)
        if np.isnan(logits).any():
            raise ValueError(f"the attacker's action {action.tolist()} holds NaN; not sent to the env")
        if mask is not None:
            logits[~np.asarray(mask, dtype=bool)] = -np.inf
        return int(space.start + int(np.argmax(logits)))


def _attacker_space(space: spaces.Space, agent: AgentID) -> spaces.Box:
    if isinstance(space, spaces.Box):
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"agent {agent!r} has an unbounded Box action space {space}; G_m needs bounds")
        return spaces.Box(-1.0, 1.0, shape=space.shape, dtype=np.float32)
    if isinstance(space, spaces.Discrete):
        return spaces.Box(-1.0, 1.0, shape=(int(space.n),), dtype=np.float32)
    raise ValueError(f"agent {agent!r} has action space {space}; supported: Box, Discrete")


def _gated_space(space: spaces.Box) -> spaces.Box:
    """The attacker's space with a learned timing's gate in front (attack where it is positive)."""
    return spaces.Box(-1.0, 1.0, shape=(1 + int(np.prod(space.shape)),), dtype=np.float32)


def _with_features(space: spaces.Space, agent: AgentID, timing: Timing) -> spaces.Box:
    """``m``'s observation space with a learned timing's features appended."""
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(
            f"timing {timing.name!r} appends its budget to a flat Box observation; "
            f"agent {agent!r} has {space}"
        )
    n = int(getattr(timing, "n_features", 0))
    low = np.concatenate([space.low.astype(np.float32), np.full(n, -np.inf, np.float32)])
    high = np.concatenate([space.high.astype(np.float32), np.full(n, np.inf, np.float32)])
    return spaces.Box(low, high, dtype=np.float32)
