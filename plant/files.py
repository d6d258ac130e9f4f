"""Atomic file writes (temporary file in the same folder, then rename): a reader, or a process
killed mid-write, never sees a half-written file. Used by the property cache and the study store."""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def _staged(path: Path, data: bytes) -> str:
    """``data`` written and synced to a new temporary file beside ``path``; its name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:  # O_EXCL: never a file another writer made; the kernel applies the umask to 0o666
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, with the mode ``open(path, "w")`` would give (0666 less
    the umask, e.g. 0644) so outputs can be shared; ``tempfile.mkstemp`` would make them 0600."""
    path = Path(path)
    tmp = _staged(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_all(files: dict[Path, bytes]) -> None:
    """Write every file of ``files`` or none: each is staged to a temporary file first, and only
    when all are on disk are they renamed into place (a rename in one folder needs no space). A
    failure to stage (full disk, read-only folder) leaves every target as it was and raises the
    OSError with ``filename`` the target that failed."""
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            path = Path(path)
            try:
                staged.append((_staged(path, data), path))
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, str(path)) from exc
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise
