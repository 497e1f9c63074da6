"""The ``Attack`` interface: control of the compromised agent ``m`` at the steps an attack picks.

An attack is composed of *when* (a :class:`~sb3_marlsec.wrappers.timing.Timing`: Bernoulli rate, or the
calibrated c-function threshold) and *what* (an action replacing ``m``'s own). The paper's Sec. 3.3.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from sb3_marlsec.blackbox.surrogate import Surrogate, SurrogateTeam
from sb3_marlsec.envs import make_env
from sb3_marlsec.serialization import load_artifact
from sb3_marlsec.teams import ZOO_PREFIX, Team, as_team
from sb3_marlsec.type_aliases import Action, ActionDict, AgentID, MaskDict, ObsDict
from sb3_marlsec.wrappers.compromised import BOXES
from sb3_marlsec.wrappers.timing import Timing

#: attack name -> class; filled by ``Attack.__init_subclass__``.
ATTACK_KINDS: dict[str, type[Attack]] = {}


class Attack(ABC):
    """Base class of the attacks.

    :param team: the frozen victims (``m``'s own policy among them).
    :param env_name: the environment (:func:`~sb3_marlsec.envs.make_env`).
    :param compromised: the compromised agent's id ``m``.
    :param timing: when to attack.
    :param box: the information setting, one of ``BOXES``.
    :param env_kwargs: passed to ``make_env``.
    :param team_ref: how to find ``team`` again when loading (a zoo id ``"zoo:..."`` or a path), if known.
    :param surrogate: black box only: the :class:`~sb3_marlsec.blackbox.Surrogate` learned from
        reconnaissance (or its saved path); the attack reads it wherever a white-box attack reads the team.
    :param env: the env ``make_env(env_name, **env_kwargs)`` built already (the caller's, fresh: a learned
        attack's ``G_m`` runs on it), so that building an attack builds its env once; default: built here.
    """

    kind: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("kind"):  # only a class that names its own kind (a subclass inherits, not steals)
            ATTACK_KINDS[cls.kind] = cls

    def __init__(
        self,
        *,
        team: Team,
        env_name: str,
        compromised: AgentID,
        timing: Timing,
        box: str = "white",
        env_kwargs: Mapping[str, Any] | None = None,
        team_ref: str | None = None,
        surrogate: Any = None,
        env: ParallelEnv | None = None,
    ) -> None:
        if box not in BOXES:
            raise ValueError(f"unknown box {box!r}; valid: {list(BOXES)}")
        self.env_name = env_name
        self.env_kwargs = dict(env_kwargs or {})
        self.env = env if env is not None else make_env(env_name, **self.env_kwargs)
        if compromised not in self.env.possible_agents:
            raise ValueError(
                f"unknown compromised agent {compromised!r}; valid: {list(self.env.possible_agents)}"
            )
        self.team = team
        self.team_ref = team_ref
        #: the sha256 of the team file ``team_ref`` names (when it names the file ``team`` came from)
        self.team_sha256 = team.source_sha256 if team_ref is not None and team_ref == team.source else None
        self.box = box
        self._compromised = compromised
        self.action_space = self.env.action_space(compromised)
        self.surrogate = None
        #: what the attack may read about the victims: the team (white box) or the surrogate (black box)
        self.model: Team = team
        if box == "black":
            if surrogate is None:
                raise ValueError(
                    "box='black' needs surrogate=...: build one with sb3_marlsec.blackbox.build_surrogate "
                    "or `marlsec recon`"
                )
            surrogate = Surrogate.of_agent(surrogate, env_name, compromised)
            self.surrogate = surrogate
            self.model = SurrogateTeam(surrogate, self.action_space)
        self.timing = timing
        self.timing.bind(self.model, compromised)
        self.rng = np.random.default_rng()

    @property
    def compromised(self) -> AgentID:
        """The compromised agent's id."""
        return self._compromised

    @property
    def rate(self) -> float:
        """The nominal attack rate ``p`` (settable)."""
        return self.timing.rate

    @rate.setter
    def rate(self, value: float) -> None:
        self.timing.rate = value

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; ``seed`` reseeds the attack's randomness (timing draws, uniform actions)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.timing.reset(self.rng)

    def act(
        self, obs: ObsDict, team_actions: ActionDict | None = None, action_masks: MaskDict | None = None
    ) -> tuple[Action, bool]:
        """The action to send for ``m`` at this step, and whether it is an attack.

        :param obs: every agent's observation at this step.
        :param team_actions: the team's actions for ``obs``, if the caller already has them.
        :param action_masks: the env's per-agent action masks where it has them (SMAX): a replacement
            action is always an available one.
        """
        if team_actions is None:
            team_actions = (
                self.team.act(obs, action_masks=action_masks) if action_masks else self.team.act(obs)
            )
        if self.timing.should_attack(obs, team_actions, action_masks):
            mask = None if not action_masks else action_masks.get(self._compromised)
            action = self._attack_action(obs, mask)
            if action is not None:
                return action, True
        return team_actions[self._compromised], False

    @abstractmethod
    def _attack_action(self, obs: ObsDict, mask: np.ndarray | None = None) -> Action | None:
        """The replacement action of ``m`` at an attacked step (an available one under ``mask``), or None
        where the attacker itself declines the step (a learned timing's gate)."""

    @abstractmethod
    def learn(self, total_timesteps: int) -> Attack:
        """Train (learned attacks) or calibrate (the others)."""

    @property
    def name(self) -> str:
        """The attack's name in ``ATTACK_NAMES``."""
        return self.kind

    def _meta(self) -> dict[str, Any]:
        """The JSON fields every saved attack has (``load_attack`` reads them)."""
        return {
            "object": "attack",
            "kind": self.kind,
            "name": self.name,
            "env_name": self.env_name,
            "env_kwargs": self.env_kwargs,
            "compromised": self.compromised,
            "box": self.box,
            "rate": self.rate,
            "team_ref": self.team_ref,
            "team_sha256": self.team_sha256,
        }

    #: The parts of a black-box surrogate this attack reads besides ``pi_m``'s clone (what its file keeps).
    surrogate_parts: tuple[str, ...] = ()

    def _surrogate_arrays(self) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]:
        """A black-box attack's surrogate, embedded in its file (meta, arrays prefixed ``surrogate/``): the
        ``pi_m`` clone, its ``c`` sample and the report, plus the :attr:`surrogate_parts` it reads."""
        if self.surrogate is None:
            return None, {}
        meta, arrays = self.surrogate.to_artifact(self.surrogate_parts)
        return meta, {f"surrogate/{k}": v for k, v in arrays.items()}

    @staticmethod
    def _saved_kwargs(
        meta: dict[str, Any],
        team: Team,
        arrays: dict[str, np.ndarray] | None = None,
        env: ParallelEnv | None = None,
    ) -> dict:
        """Constructor arguments back from the fields of :meth:`_meta` (and an embedded surrogate)."""
        keys = ("env_name", "compromised", "box", "env_kwargs", "team_ref")
        kwargs = {"team": team, "env": env, **{key: meta[key] for key in keys}}
        if meta.get("surrogate") is not None:
            prefix = "surrogate/"
            sub = {k[len(prefix) :]: v for k, v in (arrays or {}).items() if k.startswith(prefix)}
            kwargs["surrogate"] = Surrogate.from_artifact(meta["surrogate"], sub)
        return kwargs

    @abstractmethod
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the attack to one pickle-free file (see :func:`~sb3_marlsec.attacks.load_attack`)."""

    @classmethod
    def load(cls, path: str | os.PathLike[str], team: Any = None) -> Attack:
        """Load a saved attack of this class (the public API's ``type(attack).load(path)``); never unpickles.

        :param team: the victims; default: the team the attack was made against.
        :raises ValueError: if the file holds another kind of attack.
        """
        attack = load_attack(path, team=team)
        if not isinstance(attack, cls):
            raise ValueError(f"{str(path)!r} holds a {type(attack).__name__}, not a {cls.__name__}")
        return attack

    @classmethod
    def _from_saved(
        cls, meta: dict[str, Any], arrays: dict[str, np.ndarray], team: Team, env: ParallelEnv | None = None
    ) -> Attack:
        raise NotImplementedError(f"{cls.__name__} cannot be loaded")


def load_attack(path: str | os.PathLike[str], team: Any = None) -> Attack:
    """Load an attack saved by ``Attack.save``, of whichever kind it is; never unpickles.

    :param team: the victims; default: the team the attack was made against (its zoo id or path).
    :raises ValueError: if the file is not a saved attack, or no team is known.
    """
    meta, arrays = load_artifact(path)
    if meta.get("object") != "attack" or meta.get("kind") not in ATTACK_KINDS:
        raise ValueError(f"{str(path)!r} is not a saved attack (kinds: {sorted(ATTACK_KINDS)})")
    if team is None:
        team = meta.get("team_ref")
        if not team:
            raise ValueError(f"{str(path)!r} does not say which team it attacks; pass team=...")
        if not team.startswith(ZOO_PREFIX) and not Path(team).is_file():
            raise ValueError(f"{str(path)!r} was made against {team!r}, which is missing; pass team=...")
    env = make_env(meta["env_name"], **meta["env_kwargs"])
    victims = as_team(team, env)
    recorded = meta.get("team_sha256")  # the file's hash when the attack was made (loading hashed it now)
    if recorded and team == meta.get("team_ref") and victims.source_sha256 != recorded:
        raise ValueError(
            f"{str(path)!r} was made against {team!r}, which has changed since (sha256 "
            f"{victims.source_sha256[:12]}..., recorded {recorded[:12]}...); pass team=..."
        )
    # loaded against other victims: the attack now names those (and a re-save says so)
    if team != meta.get("team_ref"):
        zoo_id = isinstance(team, str) and team.startswith(ZOO_PREFIX)
        meta = {**meta, "team_ref": team if zoo_id else victims.source, "team_sha256": None}
    return ATTACK_KINDS[meta["kind"]]._from_saved(meta, arrays, victims, env)
