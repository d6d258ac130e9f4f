"""The study folder's file formats and writes: task-row and trajectory tables with their content
digests, Parquet bytes, and atomic writes whose failures name the file and what to do."""

from __future__ import annotations

import errno
import hashlib
import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from plant.files import atomic_write_all, atomic_write_bytes


class StudyError(ValueError):
    """A study directory is unusable: missing or corrupt files, a configuration mismatch."""


class InvalidTaskFile(ValueError):
    """A task file that cannot be trusted (damaged, foreign or incomplete); its task runs again."""


#: Columns of a task row the store relies on (the rest are the task's own results).
TASK_COLUMNS = ("task_id", "preset", "scenario", "status", "error", "config_hash", "timeseries_sha256")
#: Parquet key-value metadata holding the SHA-256 of a task file's names and values.
ROW_DIGEST_KEY = b"acstudy.content_sha256"


def table_sha256(table: pa.Table) -> str:
    """SHA-256 of a table's column names and values (not its metadata): what a reader gets back."""
    content = [table.column_names] + [table.column(i).to_pylist() for i in range(table.num_columns)]
    return hashlib.sha256(json.dumps(content, default=str).encode()).hexdigest()


def samples_sha256(samples: pd.DataFrame) -> str:
    """The samples' digest recorded in study.json."""
    return table_sha256(pa.Table.from_pandas(samples, preserve_index=False))


#: The Arrow string type pandas writes (string or large_string, by pandas version). Tables built
#: straight from values (:func:`trajectory_table`, task rows) use it, with NaN as null as pandas
#: converts it, so a study's files agree in types and digests whichever way they were written.
PANDAS_STRING = pa.Table.from_pandas(pd.DataFrame({"s": ["x"]}), preserve_index=False).schema.field("s").type


def arrow_array(values) -> pa.Array:
    """A column as pandas would give it to Arrow: NaN is null, strings are :data:`PANDAS_STRING`."""
    column = pa.array(values, from_pandas=True)
    return column.cast(PANDAS_STRING) if column.type in (pa.string(), pa.large_string()) else column


def trajectory_table(task_id: str, trajectory) -> pa.Table:
    """A run's trajectory (:class:`study.loop.closed_loop.Trajectory`) as the study stores it: a
    ``task_id`` column, then its signals, straight from the arrays (through a pandas frame it
    cost 2.5 ms a task, in the parent)."""
    signals = trajectory.signals
    n = len(signals["time_s"])
    columns = {"task_id": arrow_array([task_id] * n)}
    for name, values in signals.items():
        columns[name] = arrow_array(values.astype(str) if name == "solver_status" else values)
    return pa.table(columns)


#: Parquet options for a task's two files, its row and its trajectory (:func:`encode_task`, in
#: the worker that ran it during a study): no dictionary pages and no column statistics halve the
#: trajectory's encoding time (2.1 ms with them, 1.0 ms without, for SC03's 596 rows here; the
#: row's 1.75 and 1.35 ms) and the files come out smaller (127 and 111 kB; 19.4 and 12.6 kB).
TASK_FILE_WRITE_OPTIONS = {"use_dictionary": False, "write_statistics": False}


def parquet_bytes(frame: pd.DataFrame | pa.Table, *, with_digest: bool = False, **write_options) -> bytes:
    """A frame (or an Arrow table) as Parquet (``write_options``: pyarrow.parquet.write_table's);
    ``with_digest`` stores table_sha256 in the file so a reader can tell that what it read is what
    was written (a damaged data page or footer changes the digest)."""
    table = frame if isinstance(frame, pa.Table) else pa.Table.from_pandas(frame, preserve_index=False)
    if with_digest:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               ROW_DIGEST_KEY: table_sha256(table).encode()})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, **write_options)
    return sink.getvalue().to_pybytes()


class EncodedTask(NamedTuple):
    """A finished task as its two files' bytes (:func:`encode_task`): encoded where it ran, so
    the study's parent, which writes every task on a machine the workers keep busy, only writes."""
    row: dict                        # the row, with the trajectory's SHA-256
    trajectory_bytes: bytes | None   # the trajectory's Parquet file; None for a failed task
    row_bytes: bytes                 # the row's Parquet file, its content digest inside


def encode_task(row: dict, trajectory: pd.DataFrame | pa.Table | None) -> EncodedTask:
    """A task's row and trajectory as the files the store writes: the trajectory's Parquet bytes,
    then the row naming their SHA-256 ("" for none), as one Arrow row straight from its values
    as pandas would convert them (NaN a null float; a tenth of a DataFrame's time)."""
    data = None if trajectory is None else parquet_bytes(trajectory, **TASK_FILE_WRITE_OPTIONS)
    row = {**row, "timeseries_sha256": "" if data is None else hashlib.sha256(data).hexdigest()}
    table = pa.table({name: pa.array(np.asarray([value]), from_pandas=True)
                      if isinstance(value, (float, np.floating)) else arrow_array([value])
                      for name, value in row.items()})
    return EncodedTask(row, data, parquet_bytes(table, with_digest=True, **TASK_FILE_WRITE_OPTIONS))


#: What to do about a failed write, by its cause.
WRITE_ADVICE = {
    errno.ENOSPC: "free disk space, or write elsewhere (--out)",
    errno.EDQUOT: "free disk space, or write elsewhere (--out)",
    errno.EROFS: "make the folder writable, or write elsewhere (--out)",
    errno.EACCES: "make the folder writable, or write elsewhere (--out)",
    errno.EPERM: "make the folder writable, or write elsewhere (--out)",
    errno.ENOENT: "its folder or temporary file was removed while it was being written: another process "
                  "is changing this folder; stop it, then run again",
}


def write_file(path: Path, data: bytes) -> None:
    """Write ``path`` atomically; a failure (read-only folder, full disk, a folder removed
    under it) is a StudyError naming the file, the cause and what to do."""
    try:
        atomic_write_bytes(path, data)
    except OSError as exc:
        raise cannot_write(path, exc) from exc


def cannot_write(path: Path | str, exc: OSError) -> StudyError:
    advice = WRITE_ADVICE.get(exc.errno, "make the folder writable, free disk space, or write elsewhere (--out)")
    return StudyError(f"{path}: cannot write ({exc.strerror or exc}); {advice}")


def write_files(files: dict[Path, bytes]) -> None:
    """Write every file of ``files`` or none (e.g. one run's outputs); a failure is a StudyError
    naming the file that could not be written, and no file of ``files`` is left changed."""
    try:
        atomic_write_all(files)
    except OSError as exc:
        raise cannot_write(exc.filename, exc) from exc


def atomic_write_parquet(path: Path, frame: pd.DataFrame) -> None:
    write_file(path, parquet_bytes(frame))
