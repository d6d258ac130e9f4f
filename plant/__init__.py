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


def _compiled_cache_dir() -> Path:
    from plant.property_cache import cache_dir
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for package in ("plant", "mpc"):
        for source in sorted((root / package).glob("*.py")):
            digest.update(source.name.encode() + b"\0" + source.read_bytes())
    return cache_dir() / "numba" / digest.hexdigest()[:16]


if not os.environ.get("NUMBA_CACHE_DIR"):
    from numba.core import config as _numba_config
    _numba_config.CACHE_DIR = str(_compiled_cache_dir())
