"""Files written safely: atomically (temporary file, then rename), JSON of dataclasses and arrays,
markdown reports, CSV rows, and the git revision a result came from. Used by every layer that writes."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import subprocess
import tempfile

import numpy as np


def git_revision() -> str | None:
    try:
        here = os.path.dirname(os.path.abspath(__file__))
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                              timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def atomic_write(path: str, write) -> None:
    """Write through a temporary file in the same folder, then rename (no half-written files)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    return obj


def write_json(path: str, obj) -> None:
    def w(tmp):
        with open(tmp, "w") as f:
            json.dump(_jsonable(obj), f, indent=1)
            f.write("\n")

    atomic_write(path, w)


def write_report(path: str, text: str, verbose: bool = True) -> str:
    """Write a markdown report atomically and, if ``verbose``, print it. Returns the text."""
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)

    atomic_write(path, write)
    if verbose:
        print(text)
    return text


def write_csv_rows(path: str, rows: list[dict]) -> None:
    """Rows as CSV, written atomically; the header is the union of the rows' keys in first-seen order
    (rows written before a run gained a column get it empty). Nothing is written for no rows."""
    def w(tmp):
        names = list(dict.fromkeys(k for r in rows for k in r))
        with open(tmp, "w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=names, restval="")
            wr.writeheader()
            wr.writerows(rows)

    if rows:
        atomic_write(path, w)


def from_jsonable(cls, data):
    """The value of type ``cls`` (a dataclass, tuple, optional, list or plain type, as annotated) that
    :func:`write_json` wrote as ``data``: the inverse of its JSON form, for loading configs back. Keys
    that ``cls`` no longer has are ignored; fields missing from ``data`` keep their defaults."""
    import types
    import typing

    origin, args = typing.get_origin(cls), typing.get_args(cls)
    if data is None:
        return None
    if dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls)
        kw = {f.name: from_jsonable(hints[f.name], data[f.name]) for f in dataclasses.fields(cls)
              if f.init and f.name in data}
        return cls(**kw)
    if origin in (typing.Union, types.UnionType):
        for a in args:
            if a is type(None):
                continue
            try:
                return from_jsonable(a, data)
            except (TypeError, ValueError, KeyError):
                continue
        raise ValueError(f"{data!r} matches none of {cls}")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(from_jsonable(args[0], v) for v in data)
        if args:
            return tuple(from_jsonable(a, v) for a, v in zip(args, data))
        return tuple(data)
    if origin is list:
        return [from_jsonable(args[0], v) for v in data] if args else list(data)
    if origin is typing.Literal:
        return data
    if cls is float and isinstance(data, (int, float)):
        return float(data)
    if isinstance(cls, type) and not isinstance(data, cls):
        raise TypeError(f"{data!r} is not a {cls.__name__}")
    return data
