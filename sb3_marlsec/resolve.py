"""Which attacker, and which surrogate, a command means: one resolver for the CLI, the report and the
gymnasium factory.

:func:`resolve_attack` finds an attacker (a saved file or run folder, else the zoo's, else -- for the
replacement attacks only -- a freshly calibrated one); :func:`surrogate_file` finds the black box's
surrogate (the one given, else where ``marlsec recon`` writes it).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from sb3_marlsec import zoo
from sb3_marlsec.attacks import ATTACK_NAMES, LEARNED_OBJECTIVES, Attack, load_attack, make_attack
from sb3_marlsec.blackbox import Surrogate, default_surrogate_path
from sb3_marlsec.envs import default_compromised
from sb3_marlsec.zoo_manifest import default_team


def surrogate_file(env_name: str, compromised: str, surrogate: str | os.PathLike[str] | None = None) -> Path:
    """The saved surrogate of ``compromised`` on ``env_name``: ``surrogate`` if given, else the file
    ``marlsec recon`` writes by default (:func:`~sb3_marlsec.blackbox.default_surrogate_path`).

    :raises FileNotFoundError: if there is no such file, saying how to make one.
    """
    path = Path(surrogate) if surrogate is not None else default_surrogate_path(env_name, compromised)
    if not path.is_file():
        raise FileNotFoundError(
            f"no surrogate at {str(path)!r}: run "
            f"`marlsec recon --env {env_name} --compromised {compromised}` first"
        )
    return path


def resolve_attack(
    name: str | None,
    env_name: str,
    *,
    box: str | None = None,
    team: Any = None,
    compromised: str | None = None,
    source: str | os.PathLike[str] | None = None,
    surrogate: Any = None,
    timing: str | None = None,
) -> Attack:
    """The attacker to measure.

    :param name: the attack (one of ``ATTACK_NAMES``); None: the one ``source`` holds.

    :param timing: ``"learned"``: the zoo's learned-timing variant of a learned attack (``source`` unset).

    :param surrogate: black box: the surrogate (or its path) a freshly built ``random``/``timed`` attack
        reads (given, it is used instead of the zoo's attacker; learned attackers carry the surrogate they
        were trained with); default: the zoo's attacker, else
        :func:`~sb3_marlsec.blackbox.default_surrogate_path` (written by ``marlsec recon``).

    :param source: a saved attack (``.npz``) or a ``marlsec train`` run folder (its ``best_attack.npz``);
        default: the zoo's ``<name>-<box>/<env_name>``; if the zoo has none, ``random`` and ``timed`` are
        built and calibrated here, and a learned attack is an error (train it first).
    :param team: the victims, if not the team the attacker was trained against.
    :param box: ``"white"`` (default) or ``"black"``; with ``source``, the box the saved attack must be in
        (default: whichever it is).
    :raises ValueError: for an unknown attack, or a learned attack with nowhere to load it from, or a saved
        attack of another box or env than asked for, or a surrogate given with one (it carries its own).
    """
    if name is None and source is None:
        raise ValueError(f"name an attack (one of {list(ATTACK_NAMES)}) or give a saved one to take it from")
    if name is not None and name not in ATTACK_NAMES:
        raise ValueError(f"unknown attack {name!r}; valid: {list(ATTACK_NAMES)}")
    requested_box, box = box, box or "white"
    if source is not None and surrogate is not None:
        raise ValueError(
            f"a saved attack ({str(source)!r}) carries the surrogate it was made with; a surrogate is only "
            "for a random or timed black-box attack built here (without a saved attack)"
        )
    if surrogate is not None and name in LEARNED_OBJECTIVES:
        raise ValueError(
            f"a learned {name} attacker carries the surrogate it was trained with; a surrogate is only for a "
            "random or timed black-box attack built here: drop --surrogate"
        )
    if timing is not None and source is None:
        if name not in LEARNED_OBJECTIVES:
            raise ValueError(
                f"timing {timing!r} is for learned attacks {list(LEARNED_OBJECTIVES)}, not {name!r}"
            )
        attack = zoo.load_attack(name, env_name, box=box, timing=timing, team=team)
    elif source is not None:
        path = Path(source)
        if path.is_dir():
            path = path / "best_attack.npz"
        if not path.is_file():
            raise FileNotFoundError(f"no saved attack at {str(path)!r}")
        attack = load_attack(path, team=team)
        if requested_box is not None and attack.box != requested_box:
            raise ValueError(f"{str(path)!r} holds a {attack.box}-box attack, not {requested_box}-box")
        if attack.env_name != env_name:
            raise ValueError(f"{str(path)!r} holds an attack on {attack.env_name!r}, not on {env_name!r}")
    elif surrogate is not None and box != "black":
        raise ValueError(
            f"a surrogate is for the black box; got box={box!r} (valid with a surrogate: 'black')"
        )
    elif (surrogate is None or name in LEARNED_OBJECTIVES) and f"{name}-{box}/{env_name}" in {
        e.id for e in zoo.list()
    }:  # a learned attacker carries the surrogate it was trained with
        attack = zoo.load_attack(name, env_name, box=box, team=team)
    elif name in LEARNED_OBJECTIVES:
        raise ValueError(
            f"the zoo has no {name}-{box}/{env_name} attacker: train one with `marlsec train --attack {name} "
            f"--box {box} --env {env_name}` and pass its run folder"
        )
    else:
        m = compromised or default_compromised(env_name)
        kwargs: dict[str, Any] = {}
        if box == "black":
            kwargs["surrogate"] = (
                surrogate if isinstance(surrogate, Surrogate) else surrogate_file(env_name, m, surrogate)
            )
        attack = make_attack(
            name,
            team=team if team is not None else default_team(env_name),
            env_name=env_name,
            compromised=m,
            box=box,
            **kwargs,
        ).learn()
    if name is not None and name != attack.name:
        raise ValueError(f"{str(source)!r} holds a {attack.name!r} attack, not {name!r}")
    if compromised and compromised not in attack.team.agents:
        raise ValueError(f"unknown compromised agent {compromised!r}; valid: {list(attack.team.agents)}")
    if compromised and compromised != attack.compromised:
        raise ValueError(
            f"the {name} attacker controls {attack.compromised!r}, not {compromised!r}; train one for it"
        )
    return attack


def learned_timing_variants(env_name: str, box: str) -> dict[str, Attack]:
    """The zoo's learned-timing attackers for ``env_name`` in ``box`` (``timing="learned"``), keyed
    ``"<attack> (learned timing)"``: their own rows in the report, next to the four attacks."""
    ids = {e.id for e in zoo.list()}
    return {
        f"{name} (learned timing)": zoo.load_attack(name, env_name, box=box, timing="learned")
        for name in LEARNED_OBJECTIVES
        if zoo.attack_id(name, env_name, box, "learned") in ids
    }
