"""The vehicle A/C plant. Importing it points numba's on-disk cache at a directory of its own.

numba checks a cached function against its own source file only, not against the functions it
calls in other files, so after an edit to ``mpc/kernels.py`` a cached ``mpc.structured.qp_step``
would run the old kernels it inlined (measured: a stale entry also broke the array returns of
the edited function). The compiled code of :mod:`plant` and :mod:`mpc` is therefore cached under
a directory named by a digest of both packages' sources: ``<acstudy cache>/numba/<digest>``, or
``$NUMBA_CACHE_DIR/acstudy-<digest>`` when that is set. Any change to either package compiles
afresh once; an unchanged install reuses its cache, wherever it sits (a fresh clone of the same
sources compiles nothing: see :func:`_cache_by_package`). If that cannot be written, a per-user,
private folder in the system's temporary folder (still keyed by the digest) is used. This sets
numba's cache location for the whole process (numba has one).

Every edit or upgrade of either package leaves a folder behind (5-25 MB each), so the folders
of other versions beside the one in use are removed once none has used them for
:data:`PRUNE_AFTER_DAYS`, beyond the :data:`KEEP_VERSIONS` used last (:func:`prune_compiled_caches`).
"""

import hashlib
import os
import re
import shutil
import time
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
    """Where numba caches this install's compiled code: ``$NUMBA_CACHE_DIR/acstudy-<digest>`` if
    that is set, else ``<acstudy cache>/numba/<digest>``."""
    digest = sources_digest(Path(__file__).resolve().parents[1])
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / f"acstudy-{digest}"
    from plant.property_cache import cache_dir
    return cache_dir() / "numba" / digest


#: Compiled-code folders of other source versions are removed once unused this long [days] ...
PRUNE_AFTER_DAYS = 30.0
#: ... beyond this many used last (the one in use counts).
KEEP_VERSIONS = 8


def prune_compiled_caches(in_use: Path, now_s: float | None = None) -> list[Path]:
    """Mark ``in_use`` (this version's folder) as used now and remove the version folders beside
    it unused for :data:`PRUNE_AFTER_DAYS`, beyond the :data:`KEEP_VERSIONS` used last. A folder's
    last use is its modification time, set at each import that chooses it. Returns the folders
    removed; what cannot be read or removed (another process may be at it) is left."""
    now_s = time.time() if now_s is None else now_s
    # A version folder is named by the sources' digest (prefixed under a user's NUMBA_CACHE_DIR);
    # a process's own fresh temporary folder (the last fallback) is not one, nor are its neighbours.
    pattern = re.compile(r"acstudy-[0-9a-f]{16}" if in_use.name.startswith("acstudy-") else r"[0-9a-f]{16}")
    if not pattern.fullmatch(in_use.name):
        return []
    try:
        os.utime(in_use, (now_s, now_s))
        versions = [(d.stat().st_mtime, d) for d in in_use.parent.iterdir() if d.is_dir() and pattern.fullmatch(d.name)]
    except OSError:
        return []
    versions.sort(reverse=True)
    removed = []
    for used_s, folder in versions[KEEP_VERSIONS:]:
        if folder != in_use and now_s - used_s > PRUNE_AFTER_DAYS * 86400.0:
            shutil.rmtree(folder, ignore_errors=True)
            if not folder.exists():
                removed.append(folder)
    return removed


def _writable(directory: Path) -> bool:
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(directory, os.W_OK)


def _private_fallback(digest: str) -> Path | None:
    """A keyed cache in the temporary folder that only this user can write (numba's cache files
    are pickles: a folder another user could write into would let them plant code), or a fresh
    private folder for this process if that cannot be had."""
    import stat
    import tempfile
    try:
        user = getattr(os, "getuid", lambda: "user")()
        root = Path(tempfile.gettempdir()) / f"acstudy-numba-{user}"
        root.mkdir(mode=0o700, exist_ok=True)
        info = root.stat()
        if info.st_uid == user and not info.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and _writable(root / digest):
            return root / digest
        return Path(tempfile.mkdtemp(prefix=f"acstudy-numba-{digest}-"))
    except (OSError, TypeError):
        return None


def _point_numba_cache() -> None:
    from numba.core import config
    preferred = compiled_cache_dir()
    chosen = preferred if _writable(preferred) else _private_fallback(preferred.name.removeprefix("acstudy-"))
    if chosen is not None:   # else (no writable folder at all) numba keeps its own choice
        config.CACHE_DIR = str(chosen)
        _cache_by_package()
        prune_compiled_caches(chosen)


def _cache_by_package() -> None:
    """Cache :mod:`plant`'s and :mod:`mpc`'s functions under ``<cache>/<package>``, whatever
    folder the sources sit in. numba's own locator names the folder by a hash of the source
    file's absolute path, so every clone or install compiled afresh (~28-52 s) although the cache
    folder is already keyed by the sources' digest and numba checks each file's content hash
    (numba >= 0.59). Relies on numba's cache-locator classes; if they are not as expected, numba
    keeps its own locators (each clone then compiles once)."""
    try:
        from numba.core import caching, config
        impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")
        base = caching.UserProvidedCacheLocator
    except (ImportError, AttributeError):
        return
    root = Path(__file__).resolve().parents[1]

    class PackageCacheLocator(base):
        """numba's user-provided-folder locator, one sub-folder per acstudy package."""

        def __init__(self, py_func, py_file):
            super().__init__(py_func, py_file)
            self._cache_path = os.path.join(config.CACHE_DIR, Path(py_file).resolve().parent.name)

        @classmethod
        def from_function(cls, py_func, py_file):
            source = Path(py_file).resolve()
            if source.parent.name not in COMPILED_PACKAGES or source.parent.parent != root:
                return None
            return super().from_function(py_func, py_file)

    if not any(getattr(c, "__name__", "") == "PackageCacheLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, PackageCacheLocator)


_point_numba_cache()
