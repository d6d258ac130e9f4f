"""Typed, frozen, validated configuration loaded from TOML.

Every parameter is a dataclass field declared with :func:`param`, which records its unit, its
allowed range (or choices) and a one-line source or reason. :func:`from_mapping` builds a frozen
dataclass from a parsed TOML table and refuses unknown keys, wrong types and out-of-range values
with a :class:`ConfigError` naming the file, the dotted key and what is allowed.

The defaults written in the dataclasses *are* the embedded default configuration; the files in
``configs/`` restate them for reading and editing (a test keeps the two equal).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import numbers
import tomllib
import typing
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration file or value is not acceptable; the message names file, key and range."""


def plain(value: Any) -> str:
    """``value`` for a message: its repr, with a numpy scalar shown as the Python value it holds
    (``52.83``, not ``np.float64(52.83)``)."""
    if type(value).__module__ == "numpy" and hasattr(value, "item"):
        value = value.item()
    return repr(value)


def param(default: Any, unit: str, *, lo: float | None = None, hi: float | None = None,
          choices: tuple | None = None, source: str = "", lo_open: bool = False) -> Any:
    """Declare a configuration field with unit, allowed range and source.

    ``lo``/``hi`` are inclusive bounds (``lo_open`` makes the lower bound exclusive);
    ``choices`` restricts a string to a fixed set.
    """
    meta = {"unit": unit, "lo": lo, "hi": hi, "choices": choices, "source": source,
            "lo_open": lo_open}
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def configuration(cls: type) -> type:
    """``@dataclass(frozen=True)`` for a configuration table whose instances check every declared
    field (type, range, choices; each element of a list) at construction, whatever path builds
    them: TOML (:func:`from_mapping`), a constructor call or ``dataclasses.replace``. The table's
    own ``__post_init__`` (cross-field checks) runs after. A failure is a :class:`ConfigError`
    naming the key."""
    own = cls.__dict__.get("__post_init__")

    def __post_init__(self):
        check_declared(self)
        if own is not None:
            own(self)

    cls.__post_init__ = __post_init__
    return dataclasses.dataclass(frozen=True)(cls)


@functools.cache
def _declared_fields(cls: type) -> tuple:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("section") or "unit" not in f.metadata:
            continue
        kind = hints[f.name]
        inner = typing.get_args(kind)[0] if typing.get_origin(kind) is tuple else None
        out.append((f.name, kind, inner, f.metadata))
    return tuple(out)


@functools.cache
def _table_fields(cls: type) -> tuple:
    """(name, table class) of each :func:`tables` field of ``cls``."""
    return tuple((f.name, f.metadata["tables"]) for f in dataclasses.fields(cls) if f.metadata.get("tables"))


def check_declared(obj: Any) -> None:
    """Every declared field of configuration ``obj`` against its declaration (see
    :func:`configuration`)."""
    for name, cls in _table_fields(type(obj)):
        value = getattr(obj, name)
        if not (isinstance(value, tuple) and all(isinstance(t, cls) for t in value)):
            raise ConfigError(f"key '{name}': expected a list of {cls.__name__} tables, got {plain(value)}")
    for name, kind, inner, meta in _declared_fields(type(obj)):
        value = getattr(obj, name)
        if inner is not None:
            if not isinstance(value, tuple):
                raise ConfigError(f"key '{name}': expected {_list_text(name, inner, meta)}, got {plain(value)}")
            for i, item in enumerate(value):
                _check_scalar(item, inner, meta, f"key '{name}[{i}]'")
        else:
            _check_scalar(value, kind, meta, f"key '{name}'")


def section(cls: type) -> Any:
    """Declare a nested configuration table whose defaults come from ``cls``."""
    return dataclasses.field(default_factory=cls, metadata={"section": True})


def tables(cls: type, default: tuple = (), source: str = "") -> Any:
    """Declare a list of configuration tables of ``cls`` (TOML's array of tables,
    ``[[section.name]]``); each table names every key of ``cls`` and is checked as ``cls``
    checks itself."""
    return dataclasses.field(default_factory=lambda: tuple(default), metadata={"tables": cls, "source": source})


def _allowed_text(meta: dict) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"a value in {left}{lo_s}, {hi_s}] {meta.get('unit', '')}".rstrip()


def _check_scalar(value: Any, kind: type, meta: dict, where: str) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {plain(value)}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string ({_allowed_text(meta)}), got {plain(value)}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{where}: {plain(value)} is not allowed; expected {_allowed_text(meta)}")
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):   # numpy's numbers too
        raise ConfigError(f"{where}: expected a number ({_allowed_text(meta)}), got {plain(value)}")
    if kind is int and not isinstance(value, numbers.Integral):
        raise ConfigError(f"{where}: expected an integer ({_allowed_text(meta)}), got {plain(value)}")
    value = kind(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ConfigError(f"{where}: {plain(value)} is not finite; expected {_allowed_text(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        raise ConfigError(f"{where}: {plain(value)} is out of range; expected {_allowed_text(meta)}")
    if hi is not None and value > hi:
        raise ConfigError(f"{where}: {plain(value)} is out of range; expected {_allowed_text(meta)}")
    return value


def _list_text(name: str, inner: type, meta: dict) -> str:
    """What a list-valued key takes: 'a list of numbers', or of names (e.g. 'scenario names')."""
    if inner is not str:
        return "a list of numbers"
    what = name[:-1].replace("_", " ") + " names" if name.endswith("s") else "names"
    return f"a list of {what}" + (f", each {_allowed_text(meta)}" if meta.get("choices") else "")


def from_mapping(cls: type, mapping: dict, *, file: str = "<defaults>", prefix: str = "",
                 base: Any = None) -> Any:
    """Build a frozen ``cls`` from a TOML table, validating every key against its declaration.

    Keys the table omits keep the values of ``base`` (by default ``cls()``), so a nested table
    overrides only what it names.
    """
    base = cls() if base is None else base
    if not isinstance(mapping, dict):
        raise ConfigError(f"{file}: key '{prefix.rstrip('.') or '<root>'}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ConfigError(
            f"{file}: unknown key '{prefix}{unknown[0]}'; allowed keys here: {', '.join(sorted(fields))}")
    values = {}
    for name, value in mapping.items():
        f = fields[name]
        where = f"{file}: key '{prefix}{name}'"
        kind = hints[name]
        if f.metadata.get("section"):
            values[name] = from_mapping(kind, value, file=file, prefix=f"{prefix}{name}.",
                                        base=getattr(base, name))
            continue
        origin = typing.get_origin(kind)
        if origin is tuple and dataclasses.is_dataclass(typing.get_args(kind)[0]):   # an array of tables
            inner = typing.get_args(kind)[0]
            if not isinstance(value, list):
                raise ConfigError(f"{where}: expected a list of tables ([[{prefix}{name}]]), got {plain(value)}")
            for i, item in enumerate(value):   # an entry has no defaults to fall back on
                missing = [f.name for f in dataclasses.fields(inner) if isinstance(item, dict) and f.name not in item]
                if missing:
                    raise ConfigError(f"{file}: key '{prefix}{name}[{i}]': missing {', '.join(missing)}; "
                                      "each table of this list names every key")
            values[name] = tuple(from_mapping(inner, item, file=file, prefix=f"{prefix}{name}[{i}].")
                                 for i, item in enumerate(value))
            continue
        if origin is tuple:
            inner = typing.get_args(kind)[0]
            if not isinstance(value, list):
                raise ConfigError(f"{where}: expected {_list_text(name, inner, f.metadata)}, got {plain(value)}"
                                  + (f" (write {name} = [{json.dumps(value)}])" if isinstance(value, str) else ""))
            values[name] = tuple(_check_scalar(v, inner, f.metadata, f"{file}: key '{prefix}{name}[{i}]'")
                                 for i, v in enumerate(value))
        else:
            values[name] = _check_scalar(value, kind, f.metadata, where)
    try:
        obj = dataclasses.replace(base, **values)
    except ConfigError as exc:  # this table's own checks: name the file
        if str(exc).startswith(f"{file}: "):
            raise
        raise ConfigError(f"{file}: {exc}") from None
    except (TypeError, ValueError) as exc:  # cross-field checks in __post_init__: name the table
        table = f"key '{prefix.rstrip('.')}': " if prefix and "key '" not in str(exc) else ""
        raise ConfigError(f"{file}: {table}{exc}") from exc
    return obj


def load_toml(path: Path) -> dict:
    """Parse a TOML file, turning syntax, encoding and read errors into :class:`ConfigError`."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read configuration file: {exc.strerror}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:  # TOML is UTF-8 by definition (toml.io, v1.0.0 "Spec")
        line = data[:exc.start].count(b"\n") + 1
        raise ConfigError(f"{path}: line {line}: byte 0x{data[exc.start]:02x} is not UTF-8; TOML files "
                          "must be UTF-8 text (save the file as UTF-8)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from exc


def load_section_file(cls: type, path: Path) -> Any:
    """Load one configuration file into ``cls``; keys it omits keep their defaults."""
    return from_mapping(cls, load_toml(path), file=str(path))


def to_dict(obj: Any) -> dict:
    """Plain nested dict of a configuration (tuples become lists), suitable for JSON/TOML."""
    def convert(v):
        if dataclasses.is_dataclass(v):
            return {f.name: convert(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [convert(x) for x in v]
        return v
    return convert(obj)


def config_hash(obj: Any) -> str:
    """Short stable hash (sha256, 16 hex digits) of a resolved configuration."""
    text = json.dumps(to_dict(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def describe(obj: Any, prefix: str = "") -> list[dict]:
    """Rows of (key, default, unit, allowed, source) of a configuration, for documentation."""
    rows = []
    for f in dataclasses.fields(obj):
        if f.metadata.get("section"):
            rows += describe(getattr(obj, f.name), prefix=f"{prefix}{f.name}.")
        elif f.metadata.get("tables"):
            rows.append({"key": prefix + f.name, "default": getattr(obj, f.name), "unit": "",
                         "allowed": f"a list of [[{prefix}{f.name}]] tables", "source": f.metadata.get("source", "")})
        else:
            rows.append({"key": prefix + f.name, "default": getattr(obj, f.name),
                         "unit": f.metadata.get("unit", ""), "allowed": _allowed_text(f.metadata),
                         "source": f.metadata.get("source", "")})
    return rows


def to_toml(obj: Any) -> str:
    """Render a configuration as TOML with each value's unit and source as a comment."""
    lines: list[str] = []

    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, tuple):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return repr(v)

    def emit(o, table: str):
        scalars, subs, arrays = [], [], []
        for f in dataclasses.fields(o):
            (subs if f.metadata.get("section") else arrays if f.metadata.get("tables") else scalars).append(f)
        if table and scalars:
            lines.append(f"\n[{table}]")
        for f in scalars:
            m = f.metadata
            value = getattr(o, f.name)
            if isinstance(value, bool):
                allowed = "true or false"
            elif isinstance(value, str) and not m.get("choices"):
                allowed = "a string"
            elif isinstance(value, tuple) and value and all(isinstance(v, str) for v in value) and not m.get("choices"):
                allowed = "a list of names"
            else:
                allowed = _allowed_text(m)
            comment = f"{m.get('unit', '')}; {allowed}; {m.get('source', '')}".strip("; ")
            lines.append(f"{f.name} = {fmt(getattr(o, f.name))}  # {comment}")
        for f in subs:
            emit(getattr(o, f.name), f"{table}.{f.name}" if table else f.name)
        for f in arrays:
            for item in getattr(o, f.name):
                lines.append(f"\n[[{table}.{f.name}]]" if table else f"\n[[{f.name}]]")
                lines.extend(f"{g.name} = {fmt(getattr(item, g.name))}" for g in dataclasses.fields(item))

    emit(obj, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def did_you_mean(value: str, allowed) -> str:
    """'; did you mean 'x'?' for the closest of ``allowed`` to a misspelled ``value``, or ''."""
    import difflib
    close = difflib.get_close_matches(str(value).lower(), [str(a) for a in allowed], n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""
