"""Stable-Baselines3 models as a frozen team: one model per agent, or one model shared by equal agents.

The adapter copies each policy once, with gradients off and in eval mode, so training the original
model afterwards (or attacking the team) never changes the team. Agents sharing a policy are acted for
in one batched forward pass. Saved teams hold state dicts plus JSON constructor arguments, never pickles.
"""

from __future__ import annotations

import copy
import functools
import importlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy

from sb3_marlsec.serialization import space_from_json, space_to_json
from sb3_marlsec.teams.base import Team, action_to_probs, masked_probs
from sb3_marlsec.type_aliases import ActionDict, AgentID, MaskDict, ObsDict, ProbsDict

ModelLike = BaseAlgorithm | BasePolicy

#: The modules whose classes a saved policy may name, by the kind of class (constructor argument): a file
#: names a class by ``"module:QualName"``, and only a class of the expected kind defined in one of these
#: modules is ever looked up (by that exact name: no attribute of a module is followed), so loading a file
#: calls nothing the file chooses.
_CLASS_MODULES: dict[str, tuple[str, ...]] = {
    "policy": (
        "stable_baselines3.common.policies",
        "stable_baselines3.td3.policies",
        "stable_baselines3.sac.policies",
        "stable_baselines3.dqn.policies",
        "sb3_contrib.common.maskable.policies",
        "sb3_contrib.common.recurrent.policies",
        "sb3_contrib.qrdqn.policies",
        "sb3_contrib.tqc.policies",
        "sb3_contrib.ars.policies",
    ),
    "activation_fn": ("torch.nn.modules.activation",),
    "optimizer_class": tuple(f"torch.optim.{m}" for m in ("adam", "adamw", "sgd", "rmsprop", "adagrad")),
    "features_extractor_class": ("stable_baselines3.common.torch_layers",),
}
_CLASS_KWARGS = ("activation_fn", "optimizer_class", "features_extractor_class")
_DROPPED_KWARGS = ("observation_space", "action_space", "lr_schedule")


def _constant_schedule(_: float) -> float:
    return 0.0


def _policy_spec(policy: BasePolicy) -> dict[str, Any]:
    """JSON description of ``policy``'s class and constructor arguments."""
    kwargs: dict[str, Any] = {}
    for key, value in policy._get_constructor_parameters().items():
        if key in _DROPPED_KWARGS:
            continue
        if key in _CLASS_KWARGS:
            kwargs[key] = _class_ref(value)
        elif isinstance(value, (type(None), bool, int, float, str, list, dict, tuple)):
            kwargs[key] = value
        else:
            raise TypeError(
                f"policy argument {key!r}={value!r} is not JSON-serialisable; the team cannot be saved"
            )
    return {
        "class": _class_ref(type(policy)),
        "observation_space": space_to_json(policy.observation_space),
        "action_space": space_to_json(policy.action_space),
        "kwargs": kwargs,
    }


def _class_ref(cls: type) -> str:
    """How a saved policy names a class: ``"module:QualName"``."""
    return f"{cls.__module__}:{cls.__qualname__}"


def _base_of(kind: str) -> type:
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    return {
        "policy": BasePolicy,
        "activation_fn": th.nn.Module,
        "optimizer_class": th.optim.Optimizer,
        "features_extractor_class": BaseFeaturesExtractor,
    }[kind]


@functools.cache
def allowed_classes(kind: str) -> dict[str, type]:
    """Every class a saved policy may name as its ``kind`` (``"policy"`` or a constructor argument of
    :data:`_CLASS_KWARGS`), by its ``"module:QualName"``: the subclasses of the kind's base class defined in
    the modules of :data:`_CLASS_MODULES` (a module of an uninstalled package, sb3-contrib's, is skipped)."""
    base, found = _base_of(kind), {}
    for name in _CLASS_MODULES[kind]:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        for obj in vars(module).values():
            if isinstance(obj, type) and issubclass(obj, base) and obj.__module__ == name:
                found[_class_ref(obj)] = obj
    return found


def resolve_class(ref: Any, kind: str) -> type:
    """The class a saved policy names as ``ref``, from :func:`allowed_classes` only.

    :raises ValueError: for any other name, saying which kind of class was expected.
    """
    allowed = allowed_classes(kind)
    if not isinstance(ref, str) or ref not in allowed:
        raise ValueError(
            f"{ref!r} is not an allowed {kind} class: a saved policy names one of the "
            f"{len(allowed)} {kind} classes of {list(_CLASS_MODULES[kind])} by 'module:QualName'"
        )
    return allowed[ref]


def _policy_from_spec(spec: Mapping[str, Any]) -> BasePolicy:
    cls = resolve_class(spec["class"], "policy")
    kwargs = dict(spec["kwargs"])
    for key in _CLASS_KWARGS:
        if key in kwargs:
            kwargs[key] = resolve_class(kwargs[key], key)
    return cls(
        observation_space=space_from_json(spec["observation_space"]),
        action_space=space_from_json(spec["action_space"]),
        lr_schedule=_constant_schedule,
        **kwargs,
    )


def _predict(policy: BasePolicy, batch: np.ndarray, deterministic: bool) -> np.ndarray:
    """``policy.predict`` for a batch of ``Box`` observations without its per-call checks (3x faster).

    Same post-processing as SB3's ``BasePolicy.predict``: squashed actions are unscaled, others clipped.
    """
    if not isinstance(policy.observation_space, spaces.Box):
        return policy.predict(batch, deterministic=deterministic)[0]
    with th.no_grad():
        out = policy._predict(th.as_tensor(batch, device=policy.device), deterministic=deterministic)
    actions = out.cpu().numpy().reshape((-1, *policy.action_space.shape))
    space = policy.action_space
    if isinstance(space, spaces.Box):
        actions = (
            policy.unscale_action(actions)
            if policy.squash_output
            else np.clip(actions, space.low, space.high)
        )
    return actions


def _frozen_copy(model: ModelLike) -> BasePolicy:
    policy = model.policy if isinstance(model, BaseAlgorithm) else model
    if not isinstance(policy, BasePolicy):
        raise TypeError(f"expected an SB3 algorithm or policy, got {type(model).__name__}")
    try:
        frozen = copy.deepcopy(policy).to("cpu")
    except RuntimeError:  # e.g. PPO right after an update: its cached distribution holds non-leaf tensors
        frozen = type(policy)(**policy._get_constructor_parameters())
        frozen.load_state_dict(policy.state_dict())
        frozen = frozen.to("cpu")
    frozen.set_training_mode(False)
    for param in frozen.parameters():
        param.requires_grad_(False)
    return frozen


class SB3Team(Team):
    """A team of Stable-Baselines3 policies.

    :param models: one SB3 algorithm/policy shared by every agent in ``agents``, or a mapping
        agent -> algorithm/policy (several agents may map to the same object to share it).
    :param agents: the agent ids, required with a single shared model.
    """

    kind = "sb3"

    def __init__(
        self,
        models: ModelLike | Mapping[AgentID, ModelLike],
        agents: Sequence[AgentID] | None = None,
    ) -> None:
        if isinstance(models, Mapping):
            if agents is not None and list(agents) != list(models):
                raise ValueError(f"agents {list(agents)} differ from the mapping's keys {list(models)}")
            mapping = dict(models)
        else:
            if not agents:
                raise ValueError("a single shared model needs the list of agents it plays (agents=...)")
            mapping = dict.fromkeys(agents, models)
        # One frozen copy per distinct model object; agents mapped to the same object share it.
        frozen: dict[int, BasePolicy] = {}
        self.policies: dict[str, BasePolicy] = {}
        self.agent_policy: dict[AgentID, str] = {}
        for agent, model in mapping.items():
            if id(model) not in frozen:
                frozen[id(model)] = _frozen_copy(model)
                self.policies[f"policy_{len(self.policies)}"] = frozen[id(model)]
            name = next(n for n, p in self.policies.items() if p is frozen[id(model)])
            self.agent_policy[agent] = name
        super().__init__(
            action_spaces={a: self.policies[n].action_space for a, n in self.agent_policy.items()},
            observation_spaces={a: self.policies[n].observation_space for a, n in self.agent_policy.items()},
        )
        self._rng = np.random.default_rng()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    @classmethod
    def _from_policies(cls, policies: dict[str, BasePolicy], agent_policy: dict[AgentID, str]) -> SB3Team:
        return cls({agent: policies[name] for agent, name in agent_policy.items()})

    def _groups(self, obs: ObsDict) -> dict[str, list[AgentID]]:
        groups: dict[str, list[AgentID]] = {}
        for agent in obs:
            groups.setdefault(self.agent_policy[agent], []).append(agent)
        return groups

    def act(
        self, obs: ObsDict, deterministic: bool = True, action_masks: MaskDict | None = None
    ) -> ActionDict:
        """SB3's ``predict``; with ``action_masks`` a ``Discrete`` agent plays the most likely available
        action (``deterministic``) or a sample of ``action_probs`` restricted to the available ones."""
        actions: ActionDict = {}
        if action_masks:
            probs = self.action_probs(obs, action_masks)
        for name, agents in self._groups(obs).items():
            policy = self.policies[name]
            discrete = isinstance(policy.action_space, spaces.Discrete)
            if discrete and action_masks:
                for agent in agents:
                    p = probs[agent]
                    choice = np.argmax(p) if deterministic else self._rng.choice(len(p), p=p)
                    actions[agent] = int(policy.action_space.start + choice)
                continue
            out = _predict(policy, np.stack([obs[a] for a in agents]), deterministic)
            for agent, action in zip(agents, out, strict=True):
                actions[agent] = int(action) if discrete else action
        return actions

    def action_probs(self, obs: ObsDict, action_masks: MaskDict | None = None) -> ProbsDict:
        """Softmax of the policy's logits (actor-critic) or Q-values (DQN) for ``Discrete`` actions,
        restricted to the available ones under ``action_masks``."""
        masks = action_masks or {}
        probs: ProbsDict = {}
        for name, agents in self._groups(obs).items():
            policy = self.policies[name]
            if not isinstance(policy.action_space, spaces.Discrete):
                actions = self.act({a: obs[a] for a in agents})
                probs.update({a: action_to_probs(actions[a], policy.action_space) for a in agents})
                continue
            with th.no_grad():
                tensor, _ = policy.obs_to_tensor(np.stack([obs[a] for a in agents]))
                if hasattr(policy, "get_distribution"):
                    p = policy.get_distribution(tensor).distribution.probs
                else:  # DQN-style: softmax of Q-values
                    p = th.softmax(policy.q_net(tensor), dim=-1)
            rows = p.cpu().numpy().astype(np.float64)
            probs.update({a: masked_probs(row, masks.get(a)) for a, row in zip(agents, rows, strict=True)})
        return probs

    def parameters(self) -> dict[str, np.ndarray]:
        return {
            f"{name}/{key}": value.detach().cpu().numpy().copy()
            for name, policy in self.policies.items()
            for key, value in policy.state_dict().items()
        }

    def _config(self) -> dict[str, Any]:
        return {
            "agent_policy": self.agent_policy,
            "policies": {name: _policy_spec(policy) for name, policy in self.policies.items()},
        }

    @classmethod
    def _from_saved(cls, config, arrays, *, action_spaces, observation_spaces) -> SB3Team:
        policies = {}
        for name, spec in config["policies"].items():
            policy = _policy_from_spec(spec)
            prefix = f"{name}/"
            state = {k[len(prefix) :]: th.as_tensor(v) for k, v in arrays.items() if k.startswith(prefix)}
            policy.load_state_dict(state)
            policies[name] = policy
        return cls._from_policies(policies, dict(config["agent_policy"]))
