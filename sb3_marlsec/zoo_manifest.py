"""The zoo's manifest: its entries, their ids, and their files checked against their sha256.

The top-level ``zoo/`` folder holds the artefacts beside ``zoo/manifest.json``, which lists each entry's id,
kind, env, file, sha256 and model card. This module reads and writes the manifest and hands out verified
paths; it loads nothing (the teams and attacks do, and :mod:`sb3_marlsec.zoo` is the facade users call).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sb3_marlsec._paths import data_dir
from sb3_marlsec.serialization import atomic_write_bytes, sha256_file

MANIFEST = "manifest.json"
ENTRY_KINDS = ("team", "attack")
#: Environment variable naming another zoo folder (one with its own manifest.json).
ZOO_ENV_VAR = "MARLSEC_ZOO"
#: A team or attack named ``"zoo:<id>"`` is the zoo's entry ``<id>``.
ZOO_PREFIX = "zoo:"


class ZooError(LookupError):
    """A zoo entry is unknown, or its file is missing or does not match the manifest's sha256."""


@dataclass(frozen=True)
class ZooEntry:
    """One zoo artefact.

    :param id: ``"<algo>/<env>"`` for teams, ``"<attack>-<box>/<env>"`` for attacks
        (``"<attack>-<box>-learned/<env>"`` for a learned attacker with ``timing="learned"``).
    :param kind: ``"team"`` or ``"attack"``.
    :param algo: the team's algorithm, or the attack's name.
    :param env: the environment name.
    :param box: ``"white"``/``"black"`` for attacks, None for teams.
    :param file: the artefact's path relative to the zoo folder.
    :param sha256: the artefact's expected sha256.
    :param card: the model card's path relative to the zoo folder.
    :param root: the zoo folder.
    """

    id: str
    kind: str
    algo: str
    env: str
    box: str | None
    file: str
    sha256: str
    card: str
    root: str

    @property
    def path(self) -> Path:
        """Absolute path of the artefact.

        :raises ZooError: if the manifest puts it outside the zoo folder.
        """
        return self._inside("file", self.file)

    @property
    def card_path(self) -> Path:
        """Absolute path of the model card.

        :raises ZooError: if the manifest puts it outside the zoo folder.
        """
        return self._inside("card", self.card)

    def _inside(self, what: str, rel: str) -> Path:
        root = Path(self.root).resolve()
        path = (root / rel).resolve()
        if Path(rel).is_absolute() or not path.is_relative_to(root):
            raise ZooError(
                f"zoo entry {self.id!r}: its {what} {rel!r} lies outside the zoo folder {str(root)!r}; "
                "refusing to read it"
            )
        return path


def zoo_root() -> Path:
    """The zoo folder: ``$MARLSEC_ZOO`` if set, else the ``zoo/`` folder of this source tree or wheel."""
    return data_dir("zoo", ZOO_ENV_VAR)


def list_entries(root: str | os.PathLike[str] | None = None) -> list[ZooEntry]:
    """Every entry of the manifest, in manifest order."""
    root = Path(root) if root is not None else zoo_root()
    manifest = root / MANIFEST
    if not manifest.is_file():
        raise ZooError(f"no zoo manifest at {str(manifest)!r} (set ${ZOO_ENV_VAR} to a zoo folder)")
    try:
        data = json.loads(manifest.read_text())
        entries = data["entries"]
        return [ZooEntry(root=str(root), **entry) for entry in entries]
    except (ValueError, TypeError, KeyError, AttributeError) as err:  # bad JSON, fields or shape
        fields = [f for f in ZooEntry.__dataclass_fields__ if f != "root"]
        raise ZooError(
            f"zoo manifest {str(manifest)!r} is not readable ({type(err).__name__}: {err}); expected "
            f'{{"entries": [{{...}}, ...]}} with the fields {fields}'
        ) from err


def get_entry(
    entry_id: str, *, kind: str | None = None, root: str | os.PathLike[str] | None = None
) -> ZooEntry:
    """The entry ``entry_id`` (of ``kind``, if given).

    :raises ZooError: for an unknown entry, listing the known ones.
    """
    entries = list_entries(root)
    for entry in entries:
        if entry.id == entry_id and (kind is None or entry.kind == kind):
            return entry
    known = [e.id for e in entries if kind is None or e.kind == kind]
    raise ZooError(f"unknown zoo {kind or 'entry'} {entry_id!r}; known: {known}")


def verified_path(entry: ZooEntry) -> Path:
    """The entry's file, after checking it exists and matches the manifest's sha256.

    :raises ZooError: naming the entry and the file.
    """
    path = entry.path
    if not path.is_file():
        raise ZooError(f"zoo entry {entry.id!r}: file {str(path)!r} is missing")
    actual = sha256_file(path)
    if actual != entry.sha256:
        raise ZooError(
            f"zoo entry {entry.id!r}: file {str(path)!r} has sha256 {actual}, "
            f"the manifest says {entry.sha256}; refusing to load it"
        )
    return path


#: Zoo attacker variants by timing: None is each attack's own (the design's), "learned" the budgeted gate.
ATTACK_TIMINGS: tuple[str | None, ...] = (None, "learned")


def attack_id(attack: str, env: str, box: str, timing: str | None = None) -> str:
    """The zoo id of an attacker: ``"<attack>-<box>/<env>"``, or ``"<attack>-<box>-learned/<env>"``.

    :raises ValueError: for a timing not in :data:`ATTACK_TIMINGS`.
    """
    if timing not in ATTACK_TIMINGS:
        raise ValueError(f"unknown zoo attacker timing {timing!r}; valid: {list(ATTACK_TIMINGS)}")
    return f"{attack}-{box}{'' if timing is None else '-' + timing}/{env}"


def default_team(env_name: str, *, root: str | os.PathLike[str] | None = None) -> str:
    """The zoo's best victim for ``env_name`` as a ``"zoo:<id>"``: its QMIX or MADDPG team if it has one,
    else its random one.

    :raises ZooError: if the zoo has no team for ``env_name``, naming the envs it has teams for.
    """
    entries = list_entries(root)
    ids = {entry.id for entry in entries}
    for algo in ("qmix", "maddpg", "random"):
        if f"{algo}/{env_name}" in ids:
            return f"{ZOO_PREFIX}{algo}/{env_name}"
    covered = sorted({entry.env for entry in entries if entry.kind == "team"})
    raise ZooError(f"the zoo has no team for {env_name!r} (it has teams for {covered}); pass one (--team)")


def add_entry(
    *,
    kind: str,
    algo: str,
    env: str,
    file: str | os.PathLike[str],
    card: str | os.PathLike[str],
    box: str | None = None,
    timing: str | None = None,
    root: str | os.PathLike[str] | None = None,
) -> ZooEntry:
    """Add (or replace) an entry in the manifest, hashing its file; the manifest is written atomically.

    ``file`` and ``card`` must lie inside the zoo folder; ``timing`` names an attacker variant (see
    :func:`attack_id`).
    """
    if kind not in ENTRY_KINDS:
        raise ValueError(f"unknown zoo entry kind {kind!r}; valid: {list(ENTRY_KINDS)}")
    root = Path(root) if root is not None else zoo_root()
    rel = {}
    for name, value in (("file", file), ("card", card)):
        path = Path(value).resolve()
        try:
            rel[name] = path.relative_to(root.resolve()).as_posix()
        except ValueError as err:
            raise ValueError(f"{name} {str(path)!r} is outside the zoo folder {str(root)!r}") from err
        if not path.is_file():
            raise FileNotFoundError(f"{name} {str(path)!r} does not exist")
    entry_id = f"{algo}/{env}" if kind == "team" else attack_id(algo, env, str(box), timing)
    entry = ZooEntry(
        id=entry_id,
        kind=kind,
        algo=algo,
        env=env,
        box=box,
        file=rel["file"],
        sha256=sha256_file(root / rel["file"]),
        card=rel["card"],
        root=str(root),
    )
    manifest = root / MANIFEST
    record = asdict(entry)
    del record["root"]
    with _manifest_lock(root):  # read-modify-write: two processes adding at once must not drop an entry
        data: dict[str, Any] = json.loads(manifest.read_text()) if manifest.is_file() else {"entries": []}
        records = [e for e in data["entries"] if not (e["id"] == entry_id and e["kind"] == kind)]
        records.append(record)
        data["entries"] = sorted(records, key=lambda e: (e["kind"], e["id"]))
        atomic_write_bytes(manifest, (json.dumps(data, indent=2) + "\n").encode())
    return entry


@contextlib.contextmanager
def _manifest_lock(root: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``root/.manifest.lock`` (POSIX ``flock``; a no-op where missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    with open(root / ".manifest.lock", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
