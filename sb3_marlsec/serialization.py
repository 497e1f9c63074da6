"""Pickle-free artefact files: arrays plus JSON metadata in one ``.npz``, written atomically.

Every checkpoint this package writes (teams, attackers, zoo entries) goes through here, so that loading
one never unpickles (``numpy.load(..., allow_pickle=False)``) and an interrupted save never leaves a
half-written file in place of a good one.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

META_KEY = "__meta__"
FORMAT = "sb3_marlsec"
FORMAT_VERSION = 1


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_writable_file(path: str | os.PathLike[str]) -> Path:
    """Refuse an output path that is a folder, before any work goes into what would be written there.

    :raises IsADirectoryError: naming the path.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{str(path)!r} is a folder; give a file name")
    return path


def check_destination(path: str | os.PathLike[str], *, folder: bool = False) -> Path:
    """Check, before any work goes into it, that ``path`` (a file, or with ``folder`` a folder) can be
    written: its nearest existing folder takes a new file (a probe file, removed at once), so a read-only or
    full destination fails here in one sentence instead of after the work.

    :raises IsADirectoryError: for a file destination that is a folder.
    :raises NotADirectoryError: for a folder destination that is a file, or a path below a file.
    :raises OSError: if nothing can be written there, naming the path and why.
    """
    path = Path(path)
    if not folder:
        check_writable_file(path)
    elif path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{str(path)!r} is a file, not a folder")
    existing = path if folder and path.is_dir() else path.parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise NotADirectoryError(f"cannot write {str(path)!r}: {str(existing)!r} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing, prefix=".marlsec-probe-"):
            pass
    except OSError as err:
        raise OSError(f"cannot write {str(path)!r}: {err.strerror or err} (in {str(existing)!r})") from err
    return path


def json_safe(data: Any) -> Any:
    """``data`` with NumPy scalars and arrays made Python numbers and lists, every NaN or infinity ``None``.

    ``json.dumps`` writes a NaN (the CI of a single episode) as ``NaN``, which is not JSON (RFC 8259) and
    which ``jq`` and most other readers refuse; ``null`` is.
    """
    if isinstance(data, Mapping):
        return {key: json_safe(value) for key, value in data.items()}
    if isinstance(data, list | tuple | np.ndarray):
        return [json_safe(value) for value in data]
    if isinstance(data, np.generic):
        data = data.item()
    if isinstance(data, float) and not np.isfinite(data):
        return None
    return data


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    :raises IsADirectoryError: if ``path`` is a folder.
    """
    path = check_writable_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_folder(path.parent)  # the rename itself survives a power cut
    return path


def _fsync_folder(folder: Path) -> None:
    if not hasattr(os, "O_DIRECTORY"):  # Windows: no folder handles to sync
        return
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # a file system that cannot sync folders
        pass
    finally:
        os.close(fd)


def save_artifact(
    path: str | os.PathLike[str], meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray] | None = None
) -> Path:
    """Save ``arrays`` and JSON-serialisable ``meta`` to one ``.npz`` file, atomically.

    :raises TypeError: if ``meta`` is not JSON-serialisable or an array has ``dtype=object``.
    """
    arrays = dict(arrays or {})
    if META_KEY in arrays:
        raise ValueError(f"array name {META_KEY!r} is reserved")
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"array {key!r} has dtype=object, which cannot be saved without pickling")
    try:
        encoded = json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION, **meta}, sort_keys=True)
    except TypeError as err:
        raise TypeError(f"metadata is not JSON-serialisable: {err}") from err
    buffer = io.BytesIO()
    np.savez(buffer, **{META_KEY: np.frombuffer(encoded.encode(), dtype=np.uint8)}, **arrays)
    return atomic_write_bytes(path, buffer.getvalue())


def load_artifact(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Load a file written by :func:`save_artifact`; never unpickles.

    :raises FileNotFoundError: if ``path`` does not exist.
    :raises ValueError: if it is not such a file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such artefact file: {str(path)!r}")
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):  # a bare .npy under another name
            raise ValueError("a single .npy array, not an .npz archive")
        with data:
            arrays = {key: data[key] for key in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:  # truncated, corrupted
        # numpy's own text for random bytes invites unpickling them ("if you trust the file..."): not here
        why = "" if "pickle" in str(err) else f": {err}"
        raise ValueError(
            f"{str(path)!r} is not an sb3_marlsec artefact (an .npz archive of arrays and JSON){why}"
        ) from err
    raw = arrays.pop(META_KEY, None)
    if raw is None:
        raise ValueError(f"{str(path)!r} has no {META_KEY!r} record: not an sb3_marlsec artefact")
    try:
        if not isinstance(raw, np.ndarray):  # a member without the .npy header comes back as bytes
            raise ValueError(f"not an array but {type(raw).__name__}")
        meta = json.loads(raw.tobytes().decode())
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise ValueError(f"{str(path)!r} has an unreadable {META_KEY!r} record: {err}") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{str(path)!r} has format {found!r}, expected {FORMAT!r}")
    return meta, arrays


def is_torch_file(path: str | os.PathLike[str]) -> bool:
    """A ``torch.save`` file (a zip archive holding ``<name>/data.pkl``), as training checkpoints are."""
    try:
        with zipfile.ZipFile(path) as archive:
            return any(name.endswith("/data.pkl") for name in archive.namelist())
    except (OSError, ValueError, NotImplementedError, EOFError, zipfile.BadZipFile):  # not a readable zip
        return False


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """Describe a ``Box``, ``Discrete`` or ``MultiDiscrete`` space as plain JSON data."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "low": space.low.tolist(),
            "high": space.high.tolist(),
            "shape": list(space.shape),
            "dtype": str(space.dtype),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": space.nvec.tolist()}
    raise TypeError(f"cannot serialise space {space!r}; supported: Box, Discrete, MultiDiscrete")


def space_from_json(data: Mapping[str, Any]) -> spaces.Space:
    """Inverse of :func:`space_to_json`."""
    kind = data.get("type")
    if kind == "Box":
        dtype = np.dtype(data["dtype"])
        low = np.asarray(data["low"], dtype=dtype).reshape(data["shape"])
        high = np.asarray(data["high"], dtype=dtype).reshape(data["shape"])
        return spaces.Box(low=low, high=high, shape=tuple(data["shape"]), dtype=dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]), start=int(data.get("start", 0)))
    if kind == "MultiDiscrete":
        return spaces.MultiDiscrete(np.asarray(data["nvec"], dtype=np.int64))
    raise ValueError(f"unknown space type {kind!r}; valid: ['Box', 'Discrete', 'MultiDiscrete']")
