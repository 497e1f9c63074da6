"""The adversary zoo: pretrained victim teams and attackers, loaded safely in one call.

Artefacts live in the top-level ``zoo/`` folder beside ``zoo/manifest.json``, which lists each entry's id,
kind, env, file, sha256 and model card (:mod:`sb3_marlsec.zoo_manifest` reads it). Loading never unpickles
(files are ``.npz`` read with ``allow_pickle=False``) and checks every file's sha256 against the manifest
first.

>>> from sb3_marlsec import zoo
>>> team = zoo.load_team("maddpg", "simple_spread_v3")
"""

from __future__ import annotations

import os
from typing import Any

from sb3_marlsec.attacks import Attack
from sb3_marlsec.attacks import load_attack as load_attack_file
from sb3_marlsec.teams import Team
from sb3_marlsec.teams import load_zoo_team as load_team_id
from sb3_marlsec.zoo_manifest import (
    ATTACK_TIMINGS,
    ENTRY_KINDS,
    MANIFEST,
    ZOO_ENV_VAR,
    ZOO_PREFIX,
    ZooEntry,
    ZooError,
    add_entry,
    attack_id,
    default_team,
    get_entry,
    list_entries,
    verified_path,
    zoo_root,
)

__all__ = [
    "ATTACK_TIMINGS",
    "ENTRY_KINDS",
    "MANIFEST",
    "ZOO_ENV_VAR",
    "ZOO_PREFIX",
    "ZooEntry",
    "ZooError",
    "add_entry",
    "attack_id",
    "default_team",
    "get_entry",
    "list",
    "list_entries",
    "load_attack",
    "load_team",
    "load_team_id",
    "verified_path",
    "zoo_root",
]


def load_team(algo: str, env: str, *, root: str | os.PathLike[str] | None = None) -> Team:
    """Load the zoo's ``algo`` team for ``env``, e.g. ``load_team("maddpg", "simple_spread_v3")``."""
    return load_team_id(f"{algo}/{env}", root=root)


def load_attack(
    attack: str,
    env: str,
    *,
    box: str = "white",
    timing: str | None = None,
    team: Any = None,
    root: str | os.PathLike[str] | None = None,
) -> Attack:
    """Load the zoo's ``attack`` attacker for ``env`` in ``box``, sha256-checked, never unpickled.

    :param timing: None for the attack's own timing; ``"learned"`` for the variant that chooses its own
        steps within the attack budget (where the zoo has one).
    :param team: the victims; default: the zoo team the attacker was trained against.
    """
    entry = get_entry(attack_id(attack, env, box, timing), kind="attack", root=root)
    return load_attack_file(verified_path(entry), team=team)


#: ``zoo.list()``: every entry of the manifest, in manifest order.
list = list_entries
