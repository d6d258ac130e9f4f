"""The study directory on disk. Every write is atomic (temporary file + rename), so a study
killed at any moment leaves only whole files and resumes where it stopped. Every writer holds the
directory's exclusive advisory lock (see :meth:`StudyStore.lock`), so two processes never write one
study. The task files are the record; results.parquet is derived from them and verified against
them (by its manifest) before it is believed.

Layout of ``outputs/<name>/``::

    study.lock                  who holds the lock now (pid, host, command); empty when free
    runs.jsonl                  one line per run; a damaged one is set aside as runs.jsonl.damaged-<n>
    study.json                  resolved configuration, its hash and the samples' SHA-256
    samples.parquet             LHS samples: unit-cube coordinates, weights on the shared ranges
    tasks/<task_id>.parquet     one result row per finished task (present and intact = done)
    tune/<task_id>.parquet      the same for the searches in tune.json (acstudy tune; tune/<search>.consolidated)
    tune.json                   the searches run in this folder (study.batch.tune)
    timeseries/preset=<p>/scenario=<s>/<task_id>.parquet   per-second trajectory (hive-partitioned)
    results.parquet             all task rows, consolidated after each run (derived: rebuilt when stale)
    results.manifest.json       SHA-256 of results.parquet and of the task files it was consolidated from
    report.html, table*.csv     written by ``acstudy report``
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from study.batch.files import (ROW_DIGEST_KEY, TASK_COLUMNS, EncodedTask, InvalidTaskFile, StudyError,
                               atomic_write_parquet, parquet_bytes, table_sha256, write_file)
from study.batch.lock import StudyLock
from study.batch.run_log import RunLog
from study.config import ResolvedConfig
from study.settings import PAPER_WEIGHTS


@dataclass
class TaskScan:
    rows: dict[str, pd.DataFrame]   # task id -> its intact one-row frame
    invalid: dict[str, str]         # task id (file name) -> why it cannot be trusted


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


class StudyStore:
    """Read and write one study directory."""

    def __init__(self, root: Path, tasks_folder: str = "tasks"):
        """``tasks_folder``: the task rows' folder; a search's (``tune``) stay apart from the study's."""
        self.root = Path(root)
        self.tasks_folder = tasks_folder
        self.lock_path, self.manifest = self.root / "study.lock", self.root / "study.json"
        self.samples_path, self.tasks_dir = self.root / "samples.parquet", self.root / tasks_folder
        self.timeseries_dir = self.root / "timeseries"
        self.results_path, self.results_manifest_path = self.root / "results.parquet", self.root / "results.manifest.json"
        self._lock = StudyLock(self.root)
        self.run_log = RunLog(self.root / "runs.jsonl", self.lock)

    # paths
    def task_path(self, task_id: str) -> Path:
        return self.tasks_dir / f"{task_id}.parquet"

    def timeseries_path(self, preset: str, scenario: str, task_id: str) -> Path:
        return self.timeseries_dir / f"preset={preset}" / f"scenario={scenario}" / f"{task_id}.parquet"

    # the writer's lock
    def lock(self, command: str = "write", *, create: bool = False):
        """The study's exclusive lock while writing (re-entrant here; study.batch.lock.StudyLock.hold)."""
        return self._lock.hold(command, create=create)

    def require_study(self) -> None:
        """Refuse, in one line, a folder that holds no study (a mistyped --out)."""
        marks = (self.manifest, self.samples_path, self.tasks_dir, self.results_path)
        if not any(p.exists() for p in marks):
            raise StudyError(f"{self.root}: holds no study (no study.json, samples.parquet, tasks/ or "
                             "results.parquet); check --out, or run 'acstudy study' first")

    # manifest and configuration guard
    def ensure_writable(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / ".write-probe"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise StudyError(f"{self.root}: output directory is not writable ({exc.strerror})") from exc

    def check_identity(self, config: ResolvedConfig, *, samples_sha256: str | None = None) -> None:
        """Refuse a configuration (or samples) other than the one this directory's results belong to:
        study.json's configuration hash and samples digest, without study.json the configuration
        hash the intact task rows carry. Reads only, so a refusal changes nothing."""
        digest = config.hash()
        if self.manifest.exists():
            stored = self.read_manifest()
            if stored.get("config_hash") != digest:
                raise StudyError(
                    f"{self.root}: holds results of configuration {stored.get('config_hash')}, "
                    f"but the current configuration is {digest}; refusing to mix them. Use another "
                    "study name (study.toml 'name' or --out) or remove the directory.")
            recorded = stored.get("samples_sha256")
            if samples_sha256 and recorded and recorded != samples_sha256:
                raise StudyError(
                    f"{self.manifest}: records samples {recorded[:12]}, but the samples are "
                    f"{samples_sha256[:12]}; refusing to mix them. Restore samples.parquet and study.json, "
                    "or use another study directory.")
            return
        foreign = sorted({str(frame["config_hash"].iloc[0]) for frame in self.scan_tasks().rows.values()} - {digest})
        if foreign:
            raise StudyError(
                f"{self.tasks_dir}: holds results of configuration {', '.join(foreign)} (and there is no "
                f"study.json), but the current configuration is {digest}; refusing to mix them. Use another "
                "study name (study.toml 'name' or --out) or remove the directory.")

    def bind(self, config: ResolvedConfig, *, samples_sha256: str | None = None) -> None:
        """Record the configuration (and the samples' digest), or refuse if the directory holds
        another one's results; then remove the temporary files of dead writers."""
        with self.lock(create=True):
            self.ensure_writable()
            self.check_identity(config, samples_sha256=samples_sha256)
            stored = self.read_manifest() if self.manifest.exists() else {
                "config_hash": config.hash(), "config": config.as_dict()}
            if samples_sha256 and not stored.get("samples_sha256"):
                stored["samples_sha256"] = samples_sha256
            body = json.dumps(stored, indent=2).encode()
            if not self.manifest.exists() or self.manifest.read_bytes() != body:
                write_file(self.manifest, body)
            # Under the lock no other writer is active: every temporary file is a dead writer's.
            for stale in self.root.rglob(".*.tmp"):
                stale.unlink(missing_ok=True)

    def read_manifest(self) -> dict:
        try:
            stored = json.loads(self.manifest.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StudyError(f"{self.manifest}: unreadable study manifest ({exc})") from exc
        if not isinstance(stored, dict):
            kind = {list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(type(stored), "a number")
            raise StudyError(f"{self.manifest}: holds {kind}, expected the JSON object acstudy writes (config_hash, "
                             "config, samples_sha256); restore it, or remove it (the task rows then name the configuration)")
        return stored

    # samples
    def write_samples(self, samples: pd.DataFrame) -> None:
        with self.lock(create=True):
            atomic_write_parquet(self.samples_path, samples)

    def read_samples(self, weights: tuple[str, ...] = PAPER_WEIGHTS) -> pd.DataFrame:
        if not self.samples_path.exists():   # ``weights``: the study's sampled ones, each a column
            raise StudyError(f"{self.samples_path}: no samples file; run 'acstudy sample' first")
        try:
            frame = pd.read_parquet(self.samples_path)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise StudyError(f"{self.samples_path}: corrupt samples file ({exc})") from exc
        if missing := {"sample_id", *weights} - set(frame.columns):
            raise StudyError(f"{self.samples_path}: missing columns {sorted(missing)} that this configuration samples; remove it and run 'acstudy sample' to draw them")
        return frame

    def verify_samples(self, drawn: pd.DataFrame, seed: int) -> pd.DataFrame:
        """The stored samples, if they equal ``drawn`` (a fresh draw from the configuration's seed
        and ranges) value for value; otherwise a one-line error naming the first difference."""
        stored = self.read_samples()
        advice = "restore it, or remove it and run 'acstudy sample' to draw it again"
        if list(stored.columns) != list(drawn.columns) or len(stored) != len(drawn):
            raise StudyError(f"{self.samples_path}: holds {len(stored)} samples with columns "
                             f"{list(stored.columns)}, but seed {seed} and the configured ranges give "
                             f"{len(drawn)} with {list(drawn.columns)}; {advice}")
        for column in drawn.columns:
            differs = (stored[column].to_numpy() != drawn[column].to_numpy()).nonzero()[0]
            if len(differs):
                i = differs[0]
                raise StudyError(f"{self.samples_path}: sample {i} has {column} = {stored[column].iloc[i]!r}, "
                                 f"but seed {seed} and the configured ranges give {drawn[column].iloc[i]!r}; "
                                 f"{advice}")
        return stored

    # tasks
    def write_encoded(self, task: EncodedTask) -> pd.DataFrame:
        """Trajectory first, then the row naming the trajectory's SHA-256: a row on disk means the
        task is complete. Returns the row as written."""
        row = task.row
        with self.lock():
            series = self.timeseries_path(row["preset"], row["scenario"], row["task_id"])
            if task.trajectory_bytes is not None:
                write_file(series, task.trajectory_bytes)
            else:  # a failed task has no trajectory; drop one left by an earlier attempt
                series.unlink(missing_ok=True)
            write_file(self.task_path(row["task_id"]), task.row_bytes)
            return pd.DataFrame([row])

    def read_task_file(self, path: Path) -> pd.DataFrame:
        """One task's row, checked: readable, the bytes read are the bytes written (a SHA-256 of
        its contents in the file's metadata), the columns the store relies on, the task id of its
        file name, and its trajectory file's SHA-256. Raises InvalidTaskFile saying what is wrong."""
        try:   # a ParquetFile over the bytes: a third of read_table's time (its dataset machinery)
            table = pq.ParquetFile(pa.BufferReader(path.read_bytes())).read(use_threads=False)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise InvalidTaskFile(f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0]})") from exc
        recorded = (table.schema.metadata or {}).get(ROW_DIGEST_KEY, b"").decode(errors="replace")
        if recorded != table_sha256(table):
            raise InvalidTaskFile("its contents differ from what was written (SHA-256 mismatch)"
                                  if recorded else "it carries no content digest")
        names = set(table.column_names)
        missing = [c for c in TASK_COLUMNS if c not in names]
        if missing or table.num_rows != 1:
            raise InvalidTaskFile(f"expected one row with columns {list(TASK_COLUMNS)}; "
                                  f"found {table.num_rows} row(s), missing {missing}")
        row = {name: table.column(name)[0].as_py() for name in ("task_id", "preset", "scenario", "timeseries_sha256")}
        if row["task_id"] != path.stem:
            raise InvalidTaskFile(f"holds task {row['task_id']!r}, not {path.stem!r}")
        if row["timeseries_sha256"]:
            self.trajectory_bytes(row, InvalidTaskFile)
        # The digest covers names and values; pandas' own notes in the metadata are not needed.
        return table.replace_schema_metadata(None).to_pandas()

    def trajectory_bytes(self, row, error=StudyError) -> bytes:
        """A row's trajectory file, checked against its recorded SHA-256 (else ``error`` names it)."""
        path = self.timeseries_path(row["preset"], row["scenario"], row["task_id"])
        lead = f"its trajectory {path} is" if error is InvalidTaskFile else f"{path}: trajectory"
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise error(f"{lead} unreadable ({exc.strerror})") from exc
        if hashlib.sha256(data).hexdigest() != row["timeseries_sha256"]:
            raise error(f"{lead.removesuffix(' is')} differs from what was written (SHA-256 mismatch)")
        return data

    def scan_tasks(self, config_hash: str | None = None, task_ids: list[str] | None = None,
                   from_results: bool = True) -> TaskScan:
        """Check the task files (``task_ids``, or every file): intact rows, and why the others are
        not; with ``config_hash``, a row of another configuration is not intact either. For
        ``task_ids`` (a resumed run) and ``from_results``, while results.parquet is the consolidation
        of the task files on disk (:meth:`results_problem`: their bytes' SHA-256) and readable, a
        row comes from it, its trajectory hashed."""
        if task_ids is None:
            paths = sorted(self.tasks_dir.glob("*.parquet")) if self.tasks_dir.exists() else []
        else:
            paths = [p for p in map(self.task_path, task_ids) if p.exists()]
        consolidated = {}
        if task_ids is not None and paths and from_results and self.results_problem() is None:
            try:   # pyarrow raises several types for a damaged file: then the task files are read
                consolidated = {t: row.reset_index(drop=True)
                                for t, row in pd.read_parquet(self.results_path).groupby("task_id", sort=False)}
            except Exception:
                pass
        scan = TaskScan({}, {})
        for path in paths:
            try:
                frame = consolidated.get(path.stem)
                if frame is None:
                    frame = self.read_task_file(path)
                elif frame["timeseries_sha256"].iloc[0]:
                    self.trajectory_bytes(frame.iloc[0], InvalidTaskFile)
                stored = str(frame["config_hash"].iloc[0])
                if config_hash is not None and stored != config_hash:
                    raise InvalidTaskFile(f"holds a result of configuration {stored}, not this study's {config_hash}")
            except InvalidTaskFile as exc:
                scan.invalid[path.stem] = str(exc)
                continue
            scan.rows[path.stem] = frame
        return scan

    def read_task_rows(self) -> pd.DataFrame:
        return pd.concat(rows, ignore_index=True) if (rows := list(self.scan_tasks().rows.values())) else pd.DataFrame()

    def task_files_sha256(self) -> tuple[str, int]:
        """SHA-256 over the name and bytes of every file in tasks/ (damaged ones too), and their
        count: what results.parquet was consolidated from. Reading ~1000 small files and hashing
        them costs tens of milliseconds, so every report can afford it."""
        digest, count = hashlib.sha256(), 0
        names = sorted(e.name for e in os.scandir(self.tasks_dir) if e.name.endswith(".parquet")) \
            if self.tasks_dir.is_dir() else []
        for name in names:
            try:
                content = hashlib.sha256((self.tasks_dir / name).read_bytes()).hexdigest()
            except OSError as exc:
                content = f"unreadable: {exc.strerror}"
            digest.update(f"{name}\0{content}\n".encode())
            count += 1
        return digest.hexdigest(), count

    def consolidate(self, rows: list[pd.DataFrame] | None = None) -> pd.DataFrame:
        """Write results.parquet from ``rows`` (frames of task rows; default: every intact task file),
        then results.manifest.json: the SHA-256 of results.parquet and of the task files. A
        process stopped between the two leaves a manifest that no longer matches, so the next
        reader rebuilds results.parquet instead of trusting it."""
        if rows is None:
            frame = self.read_task_rows()
        else:
            frame = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
        if not frame.empty:
            with self.lock():
                data = parquet_bytes(frame)
                write_file(self.results_path, data)
                tasks_sha256, count = self.task_files_sha256()
                manifest = {"results_sha256": hashlib.sha256(data).hexdigest(), "rows": len(frame),
                            "task_files_sha256": tasks_sha256, "task_files": count}
                write_file(self.results_manifest_path, json.dumps(manifest, indent=2).encode())
        return frame

    def results_problem(self) -> str | None:
        """Why results.parquet is not the consolidation of the task files now in tasks/ (None if
        it is): absent, no manifest, its bytes not those written (truncated, edited, another
        study's), or consolidated from other task files (stale: a run stopped before
        consolidating; or another study's with its manifest)."""
        if not self.results_path.exists():
            return "absent"
        try:
            manifest = json.loads(self.results_manifest_path.read_bytes())
            recorded, rows = manifest["results_sha256"], manifest["rows"]
            tasks_recorded, files = manifest["task_files_sha256"], manifest["task_files"]
        except FileNotFoundError:
            return f"has no manifest ({self.results_manifest_path.name}) to verify it by"
        except (OSError, ValueError, TypeError, KeyError) as exc:
            return f"its manifest {self.results_manifest_path.name} is unreadable ({type(exc).__name__})"
        try:
            data = self.results_path.read_bytes()
        except OSError as exc:
            return f"unreadable ({exc.strerror})"
        if hashlib.sha256(data).hexdigest() != recorded:
            return ("differs from what acstudy wrote (SHA-256 mismatch: damaged, edited, or another "
                    "study's)")
        tasks_now, files_now = self.task_files_sha256()
        if tasks_now != tasks_recorded:
            return (f"holds {rows} rows consolidated from {files} task file(s) other than the {files_now} "
                    "in tasks/ now (stale, or another study's)")
        return None

    def verified_results(self, config_hash: str, task_ids: list[str], warn=None) -> pd.DataFrame:
        """The rows of results.parquet if it is the consolidation of the task files now on disk and
        of configuration ``config_hash`` (never trusted by itself); otherwise rebuilt from the intact
        task files of ``task_ids`` (in that order, as a run writes it), one line to ``warn`` saying
        why. Raises StudyError if there is nothing to rebuild it from."""
        warn = warn or _warn
        with self.lock():
            problem = self.results_problem()
            if problem is None:
                try:
                    frame = pd.read_parquet(self.results_path)
                except Exception as exc:  # pyarrow raises several types for a damaged file
                    problem = f"unreadable ({type(exc).__name__})"
                else:
                    if "config_hash" in frame and set(frame["config_hash"].astype(str)) == {config_hash}:
                        return frame
                    problem = f"holds rows of another configuration than {config_hash}"
            scan = self.scan_tasks(config_hash, task_ids, from_results=False)   # its problem is known
            rows = [scan.rows[t] for t in task_ids if t in scan.rows]
            if not rows:
                if problem == "absent":
                    raise StudyError(f"{self.root}: no results; run 'acstudy run' first")
                raise StudyError(f"{self.results_path}: {problem}, and no intact task file of this study "
                                 f"is left in {self.tasks_dir} to rebuild it from; run 'acstudy run'")
            frame = self.consolidate(rows)
            damaged = f"; {len(scan.invalid)} damaged task file(s) left out, 'acstudy run' runs them again" \
                if scan.invalid else ""
            warn(f"warning: {self.results_path}: {problem}; rebuilt it from the {len(rows)} intact task "
                 f"file(s){damaged}")
            return frame

    def read_trajectory(self, row) -> pd.DataFrame:
        """A result row's trajectory, checked (:meth:`trajectory_bytes`): that one file, not the whole
        dataset, so a damaged trajectory elsewhere does not matter."""
        data = self.trajectory_bytes(row)
        path = self.timeseries_path(row["preset"], row["scenario"], row["task_id"])
        try:
            return pq.read_table(pa.BufferReader(data)).to_pandas()
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise StudyError(f"{path}: trajectory unreadable ({type(exc).__name__})") from exc
