"""Where the package's data folders (``zoo/``, ``hyperparams/``) are: the source tree, or the wheel copy."""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def data_dir(name: str, env_var: str) -> Path:
    """``$env_var`` if set; else ``<source tree>/<name>`` if present; else the copy shipped in the wheel."""
    override = os.environ.get(env_var)
    if override:
        return Path(override)
    source = _PACKAGE.parent / name
    if source.is_dir():
        return source
    return _PACKAGE / "_data" / name
