"""The study folder's exclusive lock: two ``fcntl.flock`` locks, on the folder itself and on
``study.lock``, held by one writer at a time and released by the kernel however it exits."""

from __future__ import annotations

import fcntl
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from study.batch.files import StudyError


class StudyLock:
    """The lock of the study folder ``root`` (re-entrant: a holder may take it again)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.lock_path = self.root / "study.lock"
        self._lock_fd: int | None = None

    @contextmanager
    def hold(self, command: str = "write", *, create: bool = False):
        """Hold the study's exclusive lock while writing (re-entrant within this store).

        Two ``fcntl.flock`` locks, both released by the kernel when the holder exits, however it
        dies, so a stale lock never blocks a resume: first on the study directory itself, which
        no deleted or replaced ``study.lock`` can release; then on ``study.lock``, which on NFS is
        also seen by other hosts (a directory's flock is local to one host there). The holder
        writes who it is into ``study.lock``, so a refused writer can name it; it is emptied when
        the lock is free. Only the holder removes stale temporary files.

        The directory must exist unless ``create`` (``sample`` starts a study; ``run`` and
        ``report`` of a folder that is not there create nothing). A command that fails while
        holding the lock removes the ``study.lock`` it created, so a refused command leaves no
        trace in a folder that had none.
        """
        if self._lock_fd is not None:
            yield
            return
        if not self.root.is_dir():
            if not create:
                kind = "is not a folder" if self.root.exists() else "no such folder"
                raise StudyError(f"{self.root}: no study here ({kind}); check --out, or run "
                                 "'acstudy sample' first")
            try:
                self.root.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StudyError(f"{self.root}: output directory is not writable ({exc.strerror})") from exc
        folder = self._lock_folder()
        try:
            fd, created = self._lock_file()
        except BaseException:
            os.close(folder)
            raise
        holder = (f"acstudy {command} (pid {os.getpid()} on {socket.gethostname()}, "
                  f"since {time.strftime('%Y-%m-%dT%H:%M:%S')})")
        os.ftruncate(fd, 0)
        os.pwrite(fd, holder.encode(), 0)
        self._lock_fd = fd
        failed = True
        try:
            yield
            failed = False
        finally:
            self._lock_fd = None
            try:
                if failed and created:
                    self.lock_path.unlink(missing_ok=True)   # still ours: we hold the folder's lock
                else:
                    os.ftruncate(fd, 0)  # free again: the file names no holder
            except OSError:
                pass
            os.close(fd)       # closing the descriptors releases the locks
            os.close(folder)

    def _refused(self) -> StudyError:
        try:
            holder = self.lock_path.read_bytes().decode(errors="replace").strip()
        except OSError:
            holder = ""
        return StudyError(f"{self.root}: in use by {holder or 'another process'}; wait for it to finish or "
                          "stop it, then run again")

    def _flock_or_refuse(self, fd: int) -> None:
        """Take ``fd``'s exclusive flock without waiting; if another writer holds it, close ``fd``
        and refuse, naming that writer."""
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise self._refused() from None

    def _lock_folder(self) -> int:
        """The study directory's descriptor, flocked; the lock a deleted study.lock cannot release."""
        try:
            fd = os.open(self.root, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as exc:
            raise StudyError(f"{self.root}: cannot open the study directory ({exc.strerror})") from exc
        try:
            self._flock_or_refuse(fd)
        except StudyError:
            raise
        except OSError:
            pass  # a filesystem without flock on directories: study.lock's lock alone guards it
        return fd

    def _lock_file(self) -> tuple[int, bool]:
        """study.lock's descriptor, flocked, and whether this call created the file. If the path
        was removed or replaced between opening and locking, the lock guards nothing: again."""
        while True:
            try:  # 0666 less the umask, like every output
                fd, created = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666), True
            except FileExistsError:
                try:
                    fd, created = os.open(self.lock_path, os.O_RDWR), False
                except FileNotFoundError:
                    continue  # removed between the two opens
                except OSError as exc:
                    raise StudyError(f"{self.lock_path}: cannot open the lock file ({exc.strerror})") from exc
            except OSError as exc:
                raise StudyError(f"{self.root}: output directory is not writable ({exc.strerror})") from exc
            self._flock_or_refuse(fd)
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.lock_path))
            except FileNotFoundError:
                same = False
            if same:
                return fd, created
            os.close(fd)
