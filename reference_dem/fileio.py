"""Writing files so that a reader never sees half of one: write beside, then rename.

``atomic_text(path, text)`` and ``atomic_json(path, data)`` write ``path.tmp<pid>`` in the same
directory and ``os.replace`` it onto ``path`` (atomic on POSIX); a write that fails (a full disk) removes its temporary
file and raises. ``jsonable`` turns numpy values,
mappings and tuples into what ``json`` writes. Every module that writes a result file uses these.
"""
from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np


def jsonable(o):
    """``json.dumps(default=...)`` hook: numpy arrays and scalars, read-only mappings, tuples."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if hasattr(o, "items"):
        return dict(o.items())
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def temp_path(path: Path) -> Path:
    """The name a file is written under before it is renamed onto ``path`` (ignored by git: *.tmp*)."""
    path = Path(path)
    return path.with_name(f"{path.name}.tmp{os.getpid()}")


def atomic_text(path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:                      # a failed write (a full disk) leaves no temporary file and raises its error
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def atomic_json(path, data, indent: int = 2) -> None:
    atomic_text(path, json.dumps(data, indent=indent, default=jsonable))


def read_json(path):
    """The parsed file, or None where it is missing or not JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
