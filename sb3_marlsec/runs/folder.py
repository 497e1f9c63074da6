"""Run-folder bookkeeping shared by ``marlsec train-team`` and ``marlsec train``: the best-so-far record
beside its artefact, the JSON-lines evaluation log, and the refusal of a fresh run over an earlier one's
results. Every write is atomic or append-only, so a kill at any point leaves a folder a resume can read.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sb3_marlsec.serialization import atomic_write_bytes, json_safe, sha256_file


def write_best(
    best_json: str | os.PathLike[str], artefact: str | os.PathLike[str], best: Mapping[str, Any]
) -> None:
    """Record ``best`` (a JSON record) as the description of ``artefact``, already written: ``best_json``
    carries the artefact's sha256, so :func:`read_best` can tell a description left behind by a kill
    between the two writes."""
    record = {**best, "artefact_sha256": sha256_file(artefact)}
    atomic_write_bytes(best_json, (json.dumps(json_safe(record), indent=2) + "\n").encode())


def read_best(
    best_json: str | os.PathLike[str],
    artefact: str | os.PathLike[str],
    log: str | os.PathLike[str],
    metric: str,
    value_key: str | None = None,
) -> dict[str, Any] | None:
    """The best record of a run folder (None if there is none), reconciled with its artefact: if the
    artefact is not the one ``best_json`` describes, a kill came after the artefact was written and before
    its description; it belongs to the log's last record (appended just before both), which is returned as
    the best (``metric`` named, its ``value_key`` (default ``metric``, else ``team_reward``) as ``value``)."""
    value_key = value_key or metric
    best_json, artefact, log = Path(best_json), Path(artefact), Path(log)
    best = json.loads(best_json.read_text()) if best_json.exists() else None
    described = None if best is None else best.get("artefact_sha256")
    if not artefact.exists() or (best is not None and described is None):  # nothing to check (older runs)
        return best
    if described == sha256_file(artefact):
        return best
    last = last_jsonl_record(log)
    value = None if last is None else last.get(value_key, last.get("team_reward"))
    if value is None:
        return best
    recovered = {"metric": metric, "value": value, **last}
    write_best(best_json, artefact, recovered)  # described now: a later resume finds them agreeing
    return recovered


def append_jsonl(path: str | os.PathLike[str], record: Mapping[str, Any]) -> None:
    """Append ``record`` as one JSON line to ``path``, first ending a line torn by a kill mid-write (so the
    new record is not glued onto it; readers skip the torn one)."""
    with open(path, "ab+") as handle:
        if handle.tell() > 0:
            handle.seek(-1, os.SEEK_END)
            if handle.read(1) != b"\n":
                handle.write(b"\n")
        handle.write((json.dumps(json_safe(record)) + "\n").encode())


def last_jsonl_record(path: str | os.PathLike[str], *keys: str) -> dict[str, Any] | None:
    """The last complete record of a JSON-lines log that has every one of ``keys`` (None if none, or no
    file); a line torn by a kill mid-write is skipped."""
    path = Path(path)
    if not path.exists():
        return None
    for line in reversed(path.read_text().splitlines()):
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict) and all(key in record for key in keys):
            return record
    return None


def refuse_leftovers(out: str | os.PathLike[str], names: tuple[str, ...], missing: str) -> None:
    """Refuse a fresh run in ``out`` if it holds any of ``names`` (an earlier run's results) without the
    ``missing`` checkpoint to resume: a run killed before its first checkpoint; its results are not a new
    run's to append to or overwrite.

    :raises ValueError: naming the folder and the files.
    """
    leftovers = [name for name in names if (Path(out) / name).exists()]
    if leftovers:
        raise ValueError(
            f"{str(out)!r} holds an earlier run's files {leftovers} but no {missing} to resume: they are "
            "never replaced; choose another --out, or move them away first"
        )


def remove_partial_writes(out: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files an atomic write leaves in ``out`` when the process is killed mid-write
    (``.<name>.<random>.tmp``: never a file a reader takes for the real one); returns what was removed."""
    out = Path(out)
    removed = [p for p in out.glob(".*.tmp") if p.is_file()] if out.is_dir() else []
    for path in removed:
        path.unlink(missing_ok=True)
    return removed
