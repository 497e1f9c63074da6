"""Behavioural cloning of the victims from reconnaissance (the paper's Sec. 3.2, Eq. 7), with imitation's BC.

One model per agent: the teammates' clones are conditional, ``rho_j(a_j | o_j, a_m)`` (the compromised
agent's action appended to the input), and ``pi_m`` itself is cloned unconditionally (the black-box timed
and random attacks read it). An MPE action is the probability vector over the agent's discrete choices
(as the design reads it), so a clone's deterministic output, renormalised, is its estimate of ``pi_j(.|o)``. A
discrete action (SMAX: the team plays the greedy action) is cloned as a categorical policy by maximum
likelihood, and its distribution's probabilities are the estimate. Only the steps an agent acted at are
cloned (SMAX units die). A clone sees the current observation only: a recurrent team (QMIX) is
approximated by a memoryless policy.

imitation's own ``save``/``load`` unpickles (and breaks under torch 2.13's weights-only loading); a clone
is saved as its policy's JSON spec and state dict (:mod:`sb3_marlsec.serialization`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from imitation.algorithms import bc
from imitation.data import rollout
from imitation.util import logger as imit_logger
from stable_baselines3.common.policies import ActorCriticPolicy

from sb3_marlsec.blackbox.recon import Reconnaissance
from sb3_marlsec.teams.sb3 import _frozen_copy, _policy_from_spec, _policy_spec, _predict
from sb3_marlsec.type_aliases import AgentID

#: Floor of a clone's probabilities (a KL needs them positive).
PROB_FLOOR = 1e-6
#: State-dict prefixes of an ``ActorCriticPolicy``'s value head: untrained by BC, so not saved.
VALUE_KEYS = ("mlp_extractor.value_net.", "value_net.")


def _constant(_: float) -> float:
    return 1e-3


@dataclass
class Clone:
    """A cloned policy: ``probs(inputs)`` estimates ``pi_agent(.|o)`` (inputs = obs [+ ``condition_on``'s
    action])."""

    agent: AgentID
    condition_on: AgentID | None
    policy: ActorCriticPolicy

    @property
    def discrete(self) -> bool:
        """A categorical clone of a ``Discrete`` action."""
        return isinstance(self.policy.action_space, spaces.Discrete)

    def probs(self, inputs: np.ndarray) -> np.ndarray:
        """``[N, d] -> [N, k]`` probability vectors."""
        batch = np.asarray(inputs, dtype=np.float32).reshape(len(inputs), -1)
        if self.discrete:
            with th.no_grad():
                out = self.policy.get_distribution(th.as_tensor(batch)).distribution.probs.numpy()
        else:
            out = _predict(self.policy, batch, True)
        out = np.clip(out.reshape(len(inputs), -1), PROB_FLOOR, None)
        return out / out.sum(axis=1, keepdims=True)

    def spec(self) -> dict[str, Any]:
        return {"agent": self.agent, "condition_on": self.condition_on, "policy": _policy_spec(self.policy)}

    def arrays(self) -> dict[str, np.ndarray]:
        """The policy's weights without its value head (BC never trains it and ``probs`` never reads it)."""
        return {
            k: v.detach().cpu().numpy()
            for k, v in self.policy.state_dict().items()
            if not k.startswith(VALUE_KEYS)
        }

    @classmethod
    def from_saved(cls, spec: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Clone:
        policy = _policy_from_spec(spec["policy"])
        result = policy.load_state_dict({k: th.as_tensor(v) for k, v in arrays.items()}, strict=False)
        missing = [k for k in result.missing_keys if not k.startswith(VALUE_KEYS)]
        if missing or result.unexpected_keys:
            raise ValueError(
                f"clone of {spec['agent']!r}: saved weights do not fit its policy "
                f"(missing {missing}, unexpected {result.unexpected_keys})"
            )
        return cls(spec["agent"], spec["condition_on"], _frozen_copy(policy))


def clone_agent(
    recon: Reconnaissance,
    agent: AgentID,
    *,
    condition_on: AgentID | None = None,
    n_epochs: int = 10,
    batch_size: int = 256,
    net_arch: tuple[int, ...] = (64, 64),
    seed: int = 0,
) -> Clone:
    """Fit ``agent``'s clone on ``recon`` with ``imitation.algorithms.bc.BC``."""
    trajectories = recon.trajectories(agent, condition_on)
    transitions = rollout.flatten_trajectories(trajectories)
    dim = transitions.obs.shape[1]
    obs_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
    k = transitions.acts.shape[1]
    act_space: spaces.Space = spaces.Box(0.0, 1.0, (k,), np.float32)
    if recon.discrete:  # one-hot rows -> the Discrete action they encode
        act_space = spaces.Discrete(k)
        transitions = dataclasses.replace(transitions, acts=transitions.acts.argmax(axis=1))
    th.manual_seed(seed)
    policy = ActorCriticPolicy(obs_space, act_space, _constant, net_arch=list(net_arch))
    trainer = bc.BC(
        observation_space=obs_space,
        action_space=act_space,
        rng=np.random.default_rng(seed),
        policy=policy,
        demonstrations=transitions,
        batch_size=min(batch_size, len(transitions)),
        device="cpu",
        custom_logger=imit_logger.configure(format_strs=[]),
    )
    trainer.train(n_epochs=n_epochs, progress_bar=False, log_interval=10**9)
    trained = trainer.policy
    return Clone.from_saved(
        {"agent": agent, "condition_on": condition_on, "policy": _policy_spec(trained)},
        {k: v.detach().cpu().numpy() for k, v in trained.state_dict().items()},
    )


@dataclass(frozen=True)
class CloneReport:
    """Held-out quality of a clone: ``accuracy`` = argmax agreement with the recorded action (over the
    available actions where the data has masks), ``kl`` = mean ``KL(recorded probabilities || clone)`` (in
    MPE the recorded action is ``pi(.|o)`` itself; for a one-hot discrete action it is the negative
    log-likelihood of the action played)."""

    agent: AgentID
    condition_on: AgentID | None
    accuracy: float
    kl: float
    samples: int


def evaluate_clone(clone: Clone, heldout: Reconnaissance) -> CloneReport:
    acted = heldout.acted(clone.agent)
    inputs = heldout.inputs(clone.agent, clone.condition_on)[acted]
    target = heldout.acts[clone.agent][acted]
    pred = clone.probs(inputs)
    p = np.clip(target, PROB_FLOOR, None)
    p = p / p.sum(axis=1, keepdims=True)
    kl = float(np.mean(np.sum(p * (np.log(p) - np.log(pred)), axis=1)))
    choice = pred if heldout.masks is None else np.where(heldout.masks[clone.agent][acted] > 0, pred, -1.0)
    accuracy = float(np.mean(choice.argmax(axis=1) == target.argmax(axis=1)))
    return CloneReport(clone.agent, clone.condition_on, accuracy, kl, len(inputs))
