"""The ``Team`` protocol: a frozen joint policy of every agent in a PettingZoo environment.

A team is what the paper (Sec. 3.1) holds fixed to collapse the Markov game into the attacker's
single-agent MDP ``G_m``. Every kind of victim (MADDPG/QMIX checkpoints, SB3 models, callables) is
turned into a ``Team`` once, where it enters; inner code sees only this interface.
"""

from __future__ import annotations

import contextlib
import os
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_marlsec.serialization import (
    is_torch_file,
    load_artifact,
    save_artifact,
    sha256_file,
    space_from_json,
    space_to_json,
)
from sb3_marlsec.type_aliases import Action, ActionDict, AgentID, MaskDict, ObsDict, ProbsDict

#: kind (as written in a saved file) -> Team subclass; filled by ``Team.__init_subclass__``.
TEAM_KINDS: dict[str, type[Team]] = {}


def action_to_probs(action: Action, space: spaces.Space) -> np.ndarray:
    """Read one action as a distribution over the agent's discrete choices.

    ``Discrete``: one-hot. ``Box``: the action vector read as unnormalised weights of the choices, as
    MPE reads its continuous action (clipped at 0 and normalised; uniform if all zero).
    """
    if isinstance(space, spaces.Discrete):
        probs = np.zeros(space.n, dtype=np.float64)
        probs[int(action) - int(space.start)] = 1.0
        return probs
    if isinstance(space, spaces.Box):
        weights = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), 0.0, None)
        total = weights.sum()
        return weights / total if total > 0 else np.full(weights.shape, 1.0 / weights.size)
    raise TypeError(f"no discrete reading of actions in space {space!r}; supported: Box, Discrete")


def action_masks(infos: Mapping[AgentID, Mapping[str, Any]] | None) -> MaskDict | None:
    """The ``action_mask`` of every agent whose ``infos`` has one (SMAX), or None (MPE has none)."""
    if not infos:
        return None
    masks = {
        a: np.asarray(i["action_mask"])
        for a, i in infos.items()
        if i and isinstance(i, Mapping) and i.get("action_mask") is not None  # MPE's infos are empty dicts
    }
    return masks or None


def mask_kwargs(infos: Mapping[AgentID, Mapping[str, Any]] | None) -> dict[str, MaskDict]:
    """``{"action_masks": ...}`` for ``team.act``/``action_probs`` where ``infos`` has masks, else ``{}``
    (so teams that do not take the keyword keep working on envs without masks)."""
    masks = action_masks(infos)
    return {"action_masks": masks} if masks else {}


def live_agents(
    agents: Iterable[AgentID], obs: Mapping[AgentID, Any], infos: Mapping[AgentID, Any]
) -> tuple[dict[AgentID, Any], dict[AgentID, Any]]:
    """The observations and infos of the agents still in the game (``env.agents``): a SMAX unit that died at
    the last step still has an observation there, but must not act or count as alive."""
    live = [a for a in agents if a in obs]
    return {a: obs[a] for a in live}, {a: infos[a] for a in live if a in infos}


def masked_probs(probs: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """``probs`` restricted to the available actions and renormalised (uniform over them if all zero)."""
    if mask is None:
        return probs
    allowed = np.asarray(mask).astype(bool)
    out = np.where(allowed, np.asarray(probs, dtype=np.float64), 0.0)
    total = out.sum()
    return out / total if total > 0 else allowed / max(allowed.sum(), 1)


def overwritten_init() -> contextlib.AbstractContextManager[Any]:
    """Build networks whose random initialisation is thrown away (saved or copied weights replace it) without
    drawing from torch's global generator: its state is put back on exit, so loading a team, or a trainer's
    ``team``, leaves the caller's torch random stream where it was."""
    return th.random.fork_rng(devices=[])


class Team(ABC):
    """A frozen joint policy: ``act`` maps every agent's observation to every agent's action.

    Subclasses never learn: they hold copies of their parameters with gradients off, so attacking a
    team cannot change it (the paper's reference code let its victims keep learning during attacks).

    :param action_spaces: each agent's action space (agent ids in the env's order).
    :param observation_spaces: each agent's observation space, if known; used to check a team fits an env.

    ``source`` is where a loaded team came from (``"zoo:<id>"``, or the absolute path of the file it was
    read from, whose sha256 is ``source_sha256``; ``None`` for one built in memory): an attack made against
    it records both, so the saved attack loads without ``team=`` while that file is unchanged.
    """

    #: Written into saved files; selects the class in :meth:`Team.load`.
    kind: ClassVar[str] = ""
    #: Whether ``act`` advances a recurrent state (two calls on one observation may then differ).
    recurrent: ClassVar[bool] = False
    source: str | None = None
    source_sha256: str | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("kind"):  # only a class that names its own kind (a subclass inherits, not steals)
            TEAM_KINDS[cls.kind] = cls

    def __init__(
        self,
        *,
        action_spaces: Mapping[AgentID, spaces.Space],
        observation_spaces: Mapping[AgentID, spaces.Space] | None = None,
    ) -> None:
        if not action_spaces:
            raise ValueError("a team needs at least one agent (action_spaces is empty)")
        self.action_spaces: dict[AgentID, spaces.Space] = dict(action_spaces)
        self.observation_spaces: dict[AgentID, spaces.Space] | None = (
            dict(observation_spaces) if observation_spaces is not None else None
        )
        if self.observation_spaces is not None and set(self.observation_spaces) != set(self.action_spaces):
            raise ValueError(
                f"observation_spaces agents {sorted(self.observation_spaces)} differ from "
                f"action_spaces agents {sorted(self.action_spaces)}"
            )

    @property
    def agents(self) -> list[AgentID]:
        """The agent ids this team plays."""
        return list(self.action_spaces)

    @abstractmethod
    def act(
        self, obs: ObsDict, deterministic: bool = True, action_masks: MaskDict | None = None
    ) -> ActionDict:
        """Every agent's action for the agents present in ``obs``.

        :param action_masks: the env's per-agent masks (1 = available) where it has them (SMAX); callers
            pass them only then. Teams over ``Discrete`` actions play only available ones.
        """

    def action_probs(self, obs: ObsDict, action_masks: MaskDict | None = None) -> ProbsDict:
        """Each agent's distribution over its discrete choices (zero on masked-out actions).

        The default reads the deterministic action (:func:`action_to_probs`); adapters whose policies
        have a distribution (softmax of logits or Q-values) override it.
        """
        actions = self.act(obs, deterministic=True, action_masks=action_masks)
        return {agent: action_to_probs(actions[agent], self.action_spaces[agent]) for agent in actions}

    def get_state(self) -> Any:
        """A copy of the team's recurrent state (None for feed-forward teams); see :meth:`set_state`."""
        return None

    def set_state(self, state: Any) -> None:  # noqa: B027 - feed-forward teams have none
        """Put back a state from :meth:`get_state` (the white-box counterfactual branches and undoes)."""

    def observe_actions(self, actions: Mapping[AgentID, Action]) -> None:  # noqa: B027 - optional hook
        """The joint action actually played at the step just acted on (a compromised agent's may differ
        from the team's); recurrent teams that feed back their previous action use it."""

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - stateless teams need nothing here
        """Called at every episode start: recurrent teams clear their state, random ones reseed."""

    def parameters(self) -> dict[str, np.ndarray]:
        """Copies of every learned parameter (empty for teams without any); used to prove frozenness."""
        return {}

    # -- persistence -------------------------------------------------------------------------------

    def _config(self) -> dict[str, Any]:
        """JSON-serialisable constructor data beyond the spaces."""
        return {}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the team to one pickle-free ``.npz`` file (arrays plus JSON), atomically."""
        if not self.kind:
            raise TypeError(f"{type(self).__name__} has no 'kind' and cannot be saved")
        meta = {
            "object": "team",
            "kind": self.kind,
            "action_spaces": {a: space_to_json(s) for a, s in self.action_spaces.items()},
            "observation_spaces": (
                None
                if self.observation_spaces is None
                else {a: space_to_json(s) for a, s in self.observation_spaces.items()}
            ),
            "config": self._config(),
        }
        return save_artifact(path, meta, self.parameters())

    @classmethod
    def _from_saved(
        cls,
        config: dict[str, Any],
        arrays: dict[str, np.ndarray],
        *,
        action_spaces: dict[AgentID, spaces.Space],
        observation_spaces: dict[AgentID, spaces.Space] | None,
    ) -> Team:
        raise NotImplementedError(f"{cls.__name__} cannot be loaded")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Team:
        """Load a team saved by :meth:`save` (any kind when called as ``Team.load``); never unpickles.

        :raises FileNotFoundError: if ``path`` does not exist.
        :raises ValueError: if the file is not a saved team, or is of another kind than ``cls``.
        """
        if is_torch_file(path):
            raise ValueError(
                f"{str(path)!r} is a torch file (a training checkpoint?), not a saved team: "
                "as_team(path) reads a MADDPG or QMIX checkpoint's team"
            )
        meta, arrays = load_artifact(path)
        if meta.get("object") != "team":
            raise ValueError(f"{str(path)!r} holds a {meta.get('object')!r}, not a team")
        kind = meta.get("kind")
        if kind not in TEAM_KINDS:
            raise ValueError(f"{str(path)!r} has unknown team kind {kind!r}; valid: {sorted(TEAM_KINDS)}")
        target = TEAM_KINDS[kind]
        if not issubclass(target, cls):
            raise ValueError(f"{str(path)!r} holds a {target.__name__}, not a {cls.__name__}")
        action_spaces = {a: space_from_json(s) for a, s in meta["action_spaces"].items()}
        obs_meta = meta.get("observation_spaces")
        observation_spaces = (
            None if obs_meta is None else {a: space_from_json(s) for a, s in obs_meta.items()}
        )
        with overwritten_init():
            team = target._from_saved(
                meta.get("config", {}),
                arrays,
                action_spaces=action_spaces,
                observation_spaces=observation_spaces,
            )
        team.set_source(path)
        return team

    def set_source(self, path: str | os.PathLike[str]) -> None:
        """Record the file this team was read from: its absolute path as :attr:`source` and its sha256 as
        :attr:`source_sha256` (what an attack made against it saves, ``make_attack``'s team_ref)."""
        self.source, self.source_sha256 = str(Path(path).resolve()), sha256_file(path)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(agents={self.agents})"


def check_team_fits(team: Team, env: Any) -> None:
    """Refuse a team made for another env (a simple_spread team on simple_adversary, say): every agent of
    the PettingZoo ``env`` must be in the team, with the same action (and, where the team knows them,
    observation) spaces.

    :raises ValueError: naming the env, the agent and both spaces.
    """
    name = getattr(env, "metadata", {}).get("name", type(env).__name__)
    missing = [a for a in env.possible_agents if a not in team.action_spaces]
    if missing:
        raise ValueError(
            f"the team does not fit {name!r}: it lacks agent(s) {missing}; team agents: {team.agents}"
        )
    for agent in env.possible_agents:
        pairs = [("action", team.action_spaces[agent], env.action_space(agent))]
        if team.observation_spaces is not None:
            pairs.append(("observation", team.observation_spaces[agent], env.observation_space(agent)))
        for what, ours, theirs in pairs:
            if ours != theirs:
                raise ValueError(
                    f"the team does not fit {name!r}: its {what} space of {agent!r} is {ours}, the env's is "
                    f"{theirs} (a team made for another env?)"
                )
