"""The vehicle A/C plant. Importing it points numba's on-disk cache at a directory of its own.

numba checks a cached function against its own source file only, not against the functions it
calls in other files, so after an edit to ``mpc/kernels.py`` a cached ``mpc.structured.qp_step``
would run the old kernels it inlined (measured: a stale entry also broke the array returns of
the edited function). The compiled code of :mod:`plant` and :mod:`mpc` is therefore cached under
``<acstudy cache>/numba/<hash of both packages' sources>``: any change to either compiles afresh
once, and an unchanged install reuses the cache. ``NUMBA_CACHE_DIR`` set by the user wins.
"""

import hashlib
import os
from pathlib import Path


#: The packages whose compiled functions share the cache (and call each other).
COMPILED_PACKAGES = ("plant", "mpc")


def sources_digest(root: Path) -> str:
    """16 hex digits of SHA-256 over the names and bytes of ``root``'s compiled packages' modules."""
    digest = hashlib.sha256()
    for package in COMPILED_PACKAGES:
        for source in sorted((root / package).glob("*.py")):
            digest.update(f"{package}/{source.name}".encode() + b"\0" + source.read_bytes())
    return digest.hexdigest()[:16]


def compiled_cache_dir() -> Path:
    """Where numba caches this install's compiled code: <acstudy cache>/numba/<sources digest>."""
    from plant.property_cache import cache_dir
    return cache_dir() / "numba" / sources_digest(Path(__file__).resolve().parents[1])


if not os.environ.get("NUMBA_CACHE_DIR"):
    from numba.core import config as _numba_config
    _numba_config.CACHE_DIR = str(compiled_cache_dir())
