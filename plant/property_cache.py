"""On-disk cache of CoolProp-derived arrays, so a process need not import CoolProp (~2.3 s)
nor call it once the tables exist.

An entry is keyed by everything that defines it plus the installed CoolProp version, stored as
``<name>-<key hash>.npz`` in ``$ACSTUDY_CACHE_DIR`` (default ``$XDG_CACHE_HOME/acstudy`` or
``~/.cache/acstudy``), written atomically; an unreadable entry is rebuilt, and an unwritable
cache folder only costs the rebuild.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Callable

import numpy as np

from plant.files import atomic_write_bytes

CACHE_FORMAT = 1


def cache_dir() -> Path:
    if os.environ.get("ACSTUDY_CACHE_DIR"):
        return Path(os.environ["ACSTUDY_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "acstudy"


def _coolprop_version() -> str:
    try:
        return version("CoolProp")
    except PackageNotFoundError:  # pragma: no cover - CoolProp is a core dependency
        return "unknown"


def entry_path(name: str, key: dict) -> Path:
    text = json.dumps({"key": key, "coolprop": _coolprop_version(), "format": CACHE_FORMAT},
                      sort_keys=True, default=float)
    return cache_dir() / f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:20]}.npz"


def cached_arrays(name: str, key: dict, build: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays of ``build()``, from the cache when an entry for ``key`` exists."""
    path = entry_path(name, key)
    try:
        with np.load(path) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        pass
    arrays = build()
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    try:
        atomic_write_bytes(path, buffer.getvalue())
    except OSError:
        pass
    return arrays
