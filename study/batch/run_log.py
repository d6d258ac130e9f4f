"""The study's run log, ``runs.jsonl``: one JSON line per ``acstudy run``. It is only a record
of past runs, so a damaged log is set aside with one line instead of stopping a run or report."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from study.batch.files import StudyError, write_file


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


class RunLog:
    """``path``'s entries, appended under ``lock`` (the study's lock, a context manager factory)."""

    def __init__(self, path: Path, lock):
        self.path = Path(path)
        self._lock = lock

    def append(self, entry: dict, warn=None) -> None:
        """Append one line per 'acstudy run' (wall time, tasks run, workers, backend)."""
        with self._lock():
            lines = self._text(warn)
            write_file(self.path, (lines + json.dumps(entry) + "\n").encode())

    def read(self, warn=None) -> list[dict]:
        """The run log's entries (lines that are not a JSON object are skipped)."""
        out = []
        for line in self._text(warn).splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(entry, dict):
                out.append(entry)
        return out

    def _text(self, warn=None) -> str:
        """runs.jsonl as text. A log that is not UTF-8 (damaged) is only a record of past runs:
        it is renamed to runs.jsonl.damaged-<n> with one warning line, and a new log begins."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return ""
        except OSError as exc:
            raise StudyError(f"{self.path}: unreadable run log ({exc.strerror})") from exc
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            with self._lock():
                n = 1
                while (aside := self.path.with_name(f"{self.path.name}.damaged-{n}")).exists():
                    n += 1
                try:
                    os.rename(self.path, aside)
                except OSError as err:
                    raise StudyError(f"{self.path}: damaged run log ({exc.reason} at byte {exc.start}), "
                                     f"and it cannot be set aside ({err.strerror}); remove it") from err
            (warn or _warn)(f"warning: {self.path}: damaged ({exc.reason} at byte {exc.start}); set "
                            f"aside as {aside.name}, a new log begins")
            return ""
