"""The black-box attacker's knowledge of the victims, all learned from reconnaissance (the paper's Sec. 3.2).

:func:`build_surrogate` collects clean episodes, clones ``pi_m`` and the teammates ``rho_j(a_j | o_j, a_m)``
(Eq. 7) with imitation's BC, fits ``T_Phi`` (Eq. 6) and, on request, recovers the team's reward with AIRL
(:mod:`.reward`). The result, a :class:`Surrogate`, is what the
black-box attacks read where the white-box ones read the team: :class:`SurrogateTeam` stands in for
``pi_m`` (timing and least-likely replacement), and the counterfactual objective rolls ``T_Phi`` forward
with the clones (:class:`ModelCounterfactualKL`). The victims themselves are only ever *played*
(``team.act`` while collecting), never read.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.blackbox.clones import Clone, clone_agent, evaluate_clone
from sb3_marlsec.blackbox.recon import Reconnaissance, collect
from sb3_marlsec.blackbox.reward import (
    RecoveredReward,
    RecoveredZeroSum,
    evaluate_recovered_reward,
    fit_recovered_reward,
    joint_vector,
)
from sb3_marlsec.blackbox.transition import TransitionModel, evaluate_transition_model, fit_transition_model
from sb3_marlsec.envs import default_team_agents, resolve_env
from sb3_marlsec.seeds import RECON_SEED
from sb3_marlsec.serialization import load_artifact, save_artifact
from sb3_marlsec.teams.base import Team, masked_probs
from sb3_marlsec.type_aliases import ActionDict, AgentID, MaskDict, ObsDict, ProbsDict, Transition
from sb3_marlsec.wrappers.objectives import Objective, check_recovered_reward, kl_divergence
from sb3_marlsec.wrappers.timing import c_value

if TYPE_CHECKING:
    from sb3_marlsec.wrappers.compromised import CompromisedAgentEnv

#: Clean reconnaissance episodes whose ``c`` values calibrate a black-box strategic timing.
C_SAMPLE_EPISODES = 100
#: Optional parts of a saved surrogate: the clones besides ``pi_m``'s, ``T_Phi``, the AIRL reward.
SURROGATE_PARTS: tuple[str, ...] = ("clones", "transition", "reward")


@dataclass
class Surrogate:
    """Clones, transition model and diagnostics of one (env, team, compromised agent).

    :param clones: every agent's: ``pi_m`` and the opponents' unconditional, each teammate's ``rho_j``
        conditional on ``m``'s action (only ``pi_m``'s in a surrogate saved without ``"clones"``).
    :param transition: ``T_Phi``, or None in a surrogate saved without it.
    :param c_samples: ``c(s)`` of the ``pi_m`` clone on clean reconnaissance observations.
    :param report: held-out diagnostics (clone accuracy/KL, transition RMSE) and the budget.
    :param reward: the AIRL reward ``g`` (the black-box zero-sum attack needs it), or None.
    """

    env_name: str
    compromised: AgentID
    teammates: tuple[AgentID, ...]
    clones: dict[AgentID, Clone]
    transition: TransitionModel | None
    c_samples: np.ndarray
    report: dict[str, Any] = field(default_factory=dict)
    reward: RecoveredReward | None = None

    @property
    def discrete(self) -> bool:
        """Discrete actions (SMAX): the clones are categorical, actions enter the models one-hot."""
        return self.clones[self.compromised].discrete

    def action_vector(self, agent: AgentID, action: Any) -> np.ndarray:
        """``agent``'s env action as the models read it: one-hot if discrete, zeros if None (not acting)."""
        self.require("transition", "counterfactual")
        size = self.transition.act_dims[self.transition.agents.index(agent)]
        if action is None:
            return np.zeros(size, dtype=np.float32)
        if self.discrete:
            row = np.zeros(size, dtype=np.float32)
            row[int(np.asarray(action).reshape(()))] = 1.0
            return row
        return np.asarray(action, dtype=np.float32).reshape(-1)

    def model_start(self, obs: ObsDict) -> dict[AgentID, np.ndarray]:
        """Every agent's observation as ``T_Phi`` reads it, ``[d_a]`` each: agents out of the game (dead SMAX
        units) are zeros, as reconnaissance recorded them."""
        self.require("transition", "counterfactual")
        dims = dict(zip(self.transition.agents, self.transition.obs_dims, strict=True))
        return {
            a: np.asarray(obs[a], dtype=np.float32) if a in obs else np.zeros(d, np.float32)
            for a, d in dims.items()
        }

    def played(self, probs: np.ndarray) -> np.ndarray:
        """The action rows a clone's ``[N, k]`` probabilities stand for in a rollout: the probabilities (an
        MPE action is one), or the most likely action one-hot (a greedy discrete team)."""
        if not self.discrete:
            return probs
        return np.eye(probs.shape[1], dtype=np.float32)[probs.argmax(axis=1)]

    def own_probs(self, obs_m: np.ndarray) -> np.ndarray:
        """``pi_m(.|o_m)`` estimated, ``[N, d] -> [N, k]``."""
        return self.clones[self.compromised].probs(np.atleast_2d(obs_m))

    def teammate_probs(self, agent: AgentID, obs: np.ndarray, m_action: np.ndarray) -> np.ndarray:
        """``rho_j(.|o_j, a_m)``, ``[N, d], [N, k_m] -> [N, k_j]``."""
        inputs = np.concatenate([np.atleast_2d(obs), np.atleast_2d(m_action)], axis=1)
        return self.clones[agent].probs(inputs)

    def probs(self, agent: AgentID, obs: np.ndarray, m_action: np.ndarray) -> np.ndarray:
        """Any agent's clone: conditional for teammates, unconditional for ``m`` and the opponents."""
        if agent in self.teammates:
            return self.teammate_probs(agent, obs, m_action)
        return self.clones[agent].probs(np.atleast_2d(obs))

    def to_artifact(self, parts: Iterable[str] | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON meta and arrays (:func:`~sb3_marlsec.serialization.save_artifact`'s halves).

        :param parts: which of :data:`SURROGATE_PARTS` to keep besides the ``pi_m`` clone, its ``c`` sample
            and the report (None: all). An attack embeds only the models it reads.
        """
        keep = set(SURROGATE_PARTS if parts is None else parts)
        unknown = sorted(keep - set(SURROGATE_PARTS))
        if unknown:
            raise ValueError(f"unknown surrogate parts {unknown}; valid: {list(SURROGATE_PARTS)}")
        transition = self.transition if "transition" in keep else None
        reward = self.reward if "reward" in keep else None
        clones = {a: c for a, c in self.clones.items() if a == self.compromised or "clones" in keep}
        meta = {
            "object": "surrogate",
            "env_name": self.env_name,
            "compromised": self.compromised,
            "teammates": list(self.teammates),
            "clones": {a: c.spec() for a, c in clones.items()},
            "transition": None,
            "report": self.report,
            "reward": None,
        }
        arrays = {"c_samples": self.c_samples}
        if transition is not None:
            meta["transition"] = {k: getattr(transition, k) for k in ("obs_dims", "act_dims", "net_arch")}
            meta["transition"]["agents"] = list(transition.agents)
            arrays.update({f"transition/{k}": v.numpy() for k, v in transition.state_dict().items()})
        if reward is not None:
            meta["reward"], reward_arrays = reward.to_artifact()
            arrays.update({f"reward/{k}": v for k, v in reward_arrays.items()})
        for agent, clone in clones.items():
            arrays.update({f"clone/{agent}/{k}": v for k, v in clone.arrays().items()})
        return meta, arrays

    def require(self, part: str, attack: str) -> None:
        """Raise a clear error if ``part`` (of :data:`SURROGATE_PARTS`) was not saved with this surrogate."""
        present = {
            "clones": all(a in self.clones for a in self.teammates),
            "transition": self.transition is not None,
            "reward": self.reward is not None,
        }
        if not present[part]:
            raise ValueError(
                f"the black-box {attack} attack needs the surrogate's {part}, which this copy lacks (an "
                "attack's file keeps only the models it reads): pass the full surrogate of `marlsec recon`"
            )

    @classmethod
    def from_artifact(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Surrogate:
        import torch as th

        if meta.get("object") != "surrogate":
            raise ValueError("not a saved black-box surrogate")
        clones = {}
        for agent, spec in meta["clones"].items():
            prefix = f"clone/{agent}/"
            weights = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            clones[agent] = Clone.from_saved(spec, weights)
        transition = None
        if meta.get("transition") is not None:
            t = meta["transition"]
            transition = TransitionModel(t["agents"], t["obs_dims"], t["act_dims"], t["net_arch"])
            prefix = "transition/"
            transition.load_state_dict(
                {k[len(prefix) :]: th.as_tensor(v) for k, v in arrays.items() if k.startswith(prefix)}
            )
            transition.eval()
            for param in transition.parameters():
                param.requires_grad_(False)
        reward = None
        if meta.get("reward") is not None:
            prefix = "reward/"
            reward = RecoveredReward.from_artifact(
                meta["reward"], {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            )
        return cls(
            meta["env_name"],
            meta["compromised"],
            tuple(meta["teammates"]),
            clones,
            transition,
            arrays["c_samples"],
            meta["report"],
            reward,
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        return save_artifact(path, *self.to_artifact())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Surrogate:
        meta, arrays = load_artifact(path)
        if meta.get("object") != "surrogate":
            raise ValueError(f"{str(path)!r} is not a saved black-box surrogate")
        return cls.from_artifact(meta, arrays)

    @classmethod
    def of_agent(
        cls, surrogate: Surrogate | str | os.PathLike[str], env_name: str, compromised: str
    ) -> Surrogate:
        """``surrogate`` (loaded if it is a path), checked to model ``compromised`` on ``env_name``.

        :raises ValueError: for a surrogate of another agent or env.
        """
        model = surrogate if isinstance(surrogate, Surrogate) else cls.load(surrogate)
        if model.env_name != env_name or model.compromised != compromised:
            raise ValueError(
                f"the surrogate models {model.compromised!r} on {model.env_name!r}, "
                f"not {compromised!r} on {env_name!r}"
            )
        return model


def build_surrogate(
    env_name: str | ParallelEnv,
    team: Team,
    compromised: AgentID,
    *,
    n_episodes: int = 1000,
    heldout_episodes: int = 100,
    seed: int = RECON_SEED,
    bc_epochs: int = 10,
    transition_epochs: int = 30,
    transition_arch: tuple[int, ...] = (128, 128),
    env_kwargs: dict[str, Any] | None = None,
    airl_timesteps: int = 0,
    airl_config: dict[str, Any] | None = None,
    reward_eval_episodes: int = 100,
) -> Surrogate:
    """Reconnaissance (``n_episodes`` for fitting, ``heldout_episodes`` more for the diagnostics), clones,
    ``T_Phi`` and, if ``airl_timesteps > 0``, the AIRL reward (its generator plays ``m`` against the team
    for that many steps; ``reward_eval_episodes`` diagnose it). ``team`` is only played (``team.act``),
    never read. ``env_name``: an env name or an env made by :func:`~sb3_marlsec.envs.make_env`."""
    env_name, env_kwargs = resolve_env(env_name, env_kwargs)
    recon = collect(
        env_name, team, n_episodes=n_episodes + heldout_episodes, seed=seed, env_kwargs=env_kwargs
    )
    surrogate = fit_surrogate(
        recon,
        compromised,
        n_train=n_episodes,
        bc_epochs=bc_epochs,
        transition_epochs=transition_epochs,
        transition_arch=transition_arch,
    )
    if airl_timesteps > 0:
        train, _ = recon.split(n_episodes)
        reward = fit_recovered_reward(train, compromised, team, timesteps=airl_timesteps, config=airl_config)
        if reward_eval_episodes > 0:
            reward.report["correlation"] = evaluate_recovered_reward(
                reward, env_name, team, n_episodes=reward_eval_episodes, env_kwargs=env_kwargs
            )
        surrogate.reward = reward
        surrogate.report["reward"] = reward.report
    return surrogate


def fit_surrogate(
    recon: Reconnaissance,
    compromised: AgentID,
    *,
    n_train: int,
    bc_epochs: int = 10,
    transition_epochs: int = 30,
    transition_arch: tuple[int, ...] = (128, 128),
) -> Surrogate:
    """Clones and ``T_Phi`` from ``recon``'s first ``n_train`` episodes, diagnosed on the rest."""
    if compromised not in recon.agents:
        raise ValueError(f"unknown compromised agent {compromised!r}; valid: {list(recon.agents)}")
    train, heldout = recon.split(n_train)
    teammates = tuple(a for a in default_team_agents(list(recon.agents), compromised) if a != compromised)
    clones = {}
    for agent in recon.agents:  # opponents too: T_Phi needs every agent's action
        condition = compromised if agent in teammates else None
        clones[agent] = clone_agent(train, agent, condition_on=condition, n_epochs=bc_epochs)
    transition = fit_transition_model(train, n_epochs=transition_epochs, net_arch=transition_arch)
    first = np.arange(train.n_episodes)[:, None] < C_SAMPLE_EPISODES
    acted = train.acted(compromised) & first
    probs = clones[compromised].probs(train.obs[compromised][:, :-1][acted])
    if train.masks is None:
        c_samples = np.sort(np.array([c_value(p) for p in probs]))
    else:  # c over the available actions, as the timing computes it at attack time
        masks = train.masks[compromised][acted].astype(bool)
        c_samples = np.sort(
            np.array([c_value(masked_probs(p, k)[k]) for p, k in zip(probs, masks, strict=True)])
        )
    t_report = evaluate_transition_model(transition, heldout)
    report = {
        "recon_episodes": n_train,
        "heldout_episodes": heldout.n_episodes,
        "recon_seed": recon.seed,
        "clones": {
            a: {"accuracy": r.accuracy, "kl": r.kl, "samples": r.samples}
            for a, r in ((a, evaluate_clone(c, heldout)) for a, c in clones.items())
        },
        "transition_rmse": {str(k): v for k, v in t_report.rmse.items()},
        "transition_baseline_rmse": {str(k): v for k, v in t_report.baseline_rmse.items()},
    }
    return Surrogate(recon.env_name, compromised, teammates, clones, transition, c_samples, report)


class SurrogateTeam(Team):
    """The attacker's stand-in for ``pi_m``: the BC clone (its ``action_probs`` over the available actions,
    and actions = those probabilities, as an MPE action is, or the most likely available one for a discrete
    action). Knows only ``m``."""

    def __init__(self, surrogate: Surrogate, action_space: Any) -> None:
        super().__init__(action_spaces={surrogate.compromised: action_space})
        self.surrogate = surrogate

    def action_probs(self, obs: ObsDict, action_masks: MaskDict | None = None) -> ProbsDict:
        m = self.surrogate.compromised
        if m not in obs:
            return {}
        return {m: masked_probs(self.surrogate.own_probs(obs[m])[0], (action_masks or {}).get(m))}

    def act(
        self, obs: ObsDict, deterministic: bool = True, action_masks: MaskDict | None = None
    ) -> ActionDict:
        probs = self.action_probs(obs, action_masks)
        if self.surrogate.discrete:
            return {a: int(np.argmax(p)) for a, p in probs.items()}
        return {a: p.astype(np.float32) for a, p in probs.items()}


class ModelCounterfactualKL(Objective):
    """Counterfactual-KL (the paper's Eq. 14), black box: the branches of
    :class:`~sb3_marlsec.wrappers.objectives.CounterfactualKL` are rolled in ``T_Phi`` instead of the real
    environment, with the teammates' clones ``rho_j(.|o_j, a_m)`` for their policies and the ``pi_m`` clone
    for ``m``'s later actions.

    :param surrogate: the learned models.
    :param horizon: ``l`` (default 2, as in the white box: in MPE ``l = 1`` is blind).
    :param gamma: the discount over the horizon.
    """

    name = "counterfactual"
    boxes: ClassVar[tuple[str, ...]] = ("black",)
    needs_counterfactual = True

    def __init__(self, surrogate: Surrogate, horizon: int = 2, gamma: float = 0.95) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        for part in ("clones", "transition"):
            surrogate.require(part, "counterfactual")
        self.surrogate, self.horizon, self.gamma = surrogate, int(horizon), float(gamma)
        self._pending = 0.0

    def before_step(self, env: CompromisedAgentEnv, team_actions: ActionDict, actions: ActionDict) -> None:
        s, m = self.surrogate, self.surrogate.compromised
        obs = env.joint_obs
        agents = s.transition.agents
        if obs is None or m not in obs:
            self._pending = 0.0
            return
        start = s.model_start(obs)
        live = [j for j in s.teammates if j in obs]
        branches = []
        for first in (team_actions, actions):
            o = {a: start[a][None] for a in agents}
            acts = {a: s.action_vector(a, first.get(a))[None] for a in agents}
            probs = []
            for k in range(self.horizon):
                o = s.transition.predict(o, acts)
                a_m = s.played(s.own_probs(o[m]))
                probs.append({j: s.teammate_probs(j, o[j], a_m)[0] for j in live})
                if k + 1 < self.horizon:
                    acts = {j: s.played(s.probs(j, o[j], a_m)) * (j in obs) for j in agents}
            branches.append(probs)
        self._pending = sum(
            self.gamma**k * sum(kl_divergence(p[j], q[j]) for j in p)
            for k, (p, q) in enumerate(zip(*branches, strict=True))
        )

    def reward(self, transition: Transition) -> float:
        if not transition.attacked:
            return 0.0
        value, self._pending = self._pending, 0.0
        return value


class DebiasedRecoveredZeroSum(Objective):
    """Black-box zero-sum on minus the AIRL reward with the models' immediate deviation bonus taken out (an
    option beyond the design, ``recovered_reward="debiased"``).

    AIRL's ``g(s')`` pays at once for a next state unlike the expert's (``experiments/smax_airl_return.py
    --immediate``), so a learner on ``-g`` is paid for deviating as such, whatever follows. At an attacked
    step this objective scores ``-g(s') + g(T_Phi(s, a*)) - g(T_Phi(s, a))``: the real next state, less what
    ``T_Phi`` predicts the replacement ``a*`` gains over ``m``'s own action ``a`` in that one step. The
    consequences of the attack in the steps after it are scored by ``-g`` as before.
    """

    name = "zero_sum"
    boxes: ClassVar[tuple[str, ...]] = ("black",)
    needs_counterfactual = True

    def __init__(self, surrogate: Surrogate) -> None:
        for part in ("transition", "reward"):
            surrogate.require(part, "zero_sum (debiased)")
        self.surrogate = surrogate
        self.recovered = surrogate.reward
        self._pending = 0.0

    def reset(self) -> None:
        self._pending = 0.0

    def before_step(self, env: CompromisedAgentEnv, team_actions: ActionDict, actions: ActionDict) -> None:
        s, m, reward = self.surrogate, self.surrogate.compromised, self.recovered
        obs = env.joint_obs
        if obs is None or m not in obs:
            self._pending = 0.0
            return
        agents, dims = s.transition.agents, reward.spec.get("obs_dims")
        start = {a: v[None] for a, v in s.model_start(obs).items()}
        state = joint_vector(obs, reward.agents, dims)
        values = []
        for first in (actions, team_actions):
            acts = {a: s.action_vector(a, first.get(a))[None] for a in agents}
            predicted = s.transition.predict(start, acts)
            after = joint_vector({a: predicted[a][0] for a in obs}, reward.agents, dims)
            values.append(reward.predict(state[None], acts[m], after[None])[0])
        self._pending = float(values[0] - values[1])

    def reward(self, transition: Transition) -> float:
        value = -self.recovered.transition_reward(transition)
        if transition.attacked:
            value, self._pending = value + self._pending, 0.0
        return value


def surrogate_objective(objective: str, surrogate: Surrogate, recovered_reward: str = "base") -> Objective:
    """The black-box version of a learned attack's objective (the design's), on the surrogate's models.

    ``"counterfactual"``: KL through ``T_Phi`` and the BC clones (:class:`ModelCounterfactualKL`);
    ``"zero_sum"``: minus the AIRL reward, ``recovered_reward`` ``"base"`` (``g``), ``"shaped"`` (AIRL's
    potential-shaped reward) or ``"debiased"`` (:class:`DebiasedRecoveredZeroSum`).

    :raises ValueError: for another objective, or a zero-sum objective on a surrogate without a reward.
    """
    if objective not in ("counterfactual", "zero_sum"):
        raise ValueError(f"no black-box objective {objective!r}; valid: ['counterfactual', 'zero_sum']")
    check_recovered_reward(recovered_reward, "black", objective)
    if objective == "counterfactual":
        return ModelCounterfactualKL(surrogate)
    if surrogate.reward is None:
        raise ValueError(
            f"the black-box {objective} attack needs a reward recovered by AIRL and this surrogate "
            "has none: rebuild it with `marlsec recon --airl-timesteps N` "
            "(build_surrogate(..., airl_timesteps=N))"
        )
    if recovered_reward == "debiased":
        return DebiasedRecoveredZeroSum(surrogate)
    return RecoveredZeroSum(surrogate.reward, shaped=recovered_reward == "shaped")
