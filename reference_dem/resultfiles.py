"""Reading the common result files strictly, and the manifest of a complete run.

``read_table`` is the one reader of the result CSVs (``load_run`` and ``completion.verify`` use it): the
header must be the format's, the file must end with an end of line, every line must have the header's
number of fields and every numeric column must parse; anything else is a ResultError naming the file and
the line (never a pandas traceback). ``manifest`` gives {name: {bytes, sha256}} of a run's files at its
end (``meta['files']``); ``check_manifest`` refuses a directory truncated or changed since.
"""
from __future__ import annotations

import csv
import gzip
import hashlib
import io
import zlib
from pathlib import Path

import numpy as np

from .errors import ResultError

TEXT_COLUMNS = {"series": ("stage",), "snapshots": ("stage", "label")}
NA = ("", "nan", "NaN", "-nan")


# ----------------------------------------------------------------------------- reading
def read_bytes(path: Path) -> bytes:
    """The file's bytes, gunzipped for NAME.gz; ResultError for a missing or broken file."""
    try:
        raw = path.read_bytes()
        return gzip.decompress(raw) if path.suffix == ".gz" else raw
    except FileNotFoundError:
        raise ResultError(f"{path.name}: missing") from None
    except (OSError, EOFError, zlib.error) as e:
        raise ResultError(f"{path.name}: unreadable ({type(e).__name__}: {e})") from None


def read_table(path, columns, text=(), label: str | None = None):
    """A result CSV as a DataFrame, strictly: the header must be ``columns``, the file must end with an end of
    line, every line must have as many fields as the header, every column not in ``text`` must be numeric
    ('', 'nan' read as NaN). Anything else raises ResultError naming the file and the line."""
    import pandas as pd
    path = Path(path)
    name = label or path.name
    raw = read_bytes(path)
    if not raw:
        raise ResultError(f"{name}: empty (no header)")
    if not raw.endswith(b"\n"):
        n = raw.count(b"\n") + 1
        raise ResultError(f"{name}: line {n} is cut (the file ends without an end of line): truncated")
    try:
        data = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ResultError(f"{name}: line {line} is not UTF-8 text") from None
    first = data.split("\n", 1)[0].rstrip("\r")
    if first.split(",") != list(columns):
        raise ResultError(f"{name}: header is '{first[:200]}', expected '{','.join(columns)}'")
    want = len(columns)
    lines = data.split("\n")[:-1]
    if '"' in data:
        counts = [len(r) for r in csv.reader(io.StringIO(data))]
    else:
        counts = [ln.count(",") + 1 if ln.rstrip("\r") else 0 for ln in lines]
    for k, c in enumerate(counts):
        if c != want:
            raise ResultError(f"{name}: line {k + 1} has {c} fields, expected {want} (a cut, merged or empty row)")
    numeric = [c for c in columns if c not in text]
    try:
        df = pd.read_csv(io.StringIO(data), dtype={c: str for c in text}, keep_default_na=False,
                         na_values={c: list(NA) for c in numeric})
    except (ValueError, pd.errors.ParserError) as e:
        raise ResultError(f"{name}: unreadable: {' '.join(str(e).split())}") from None
    for c in numeric:
        if not pd.api.types.is_numeric_dtype(df[c]):
            col = df[c].astype(str)
            num = pd.to_numeric(col, errors="coerce")
            bad = (num.isna() & ~col.isin(NA)).to_numpy()
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise ResultError(f"{name}: line {k + 2}, column '{c}' = {col.iloc[k][:40]!r}: not a number")
            df[c] = num.astype(float) if len(df) == 0 else num       # (a table without rows)
    return df


def header_walls(run_dir, suffix: str = "_x") -> list[str]:
    """The wall names of a series.csv's header (for a meta.json without 'walls'; ``suffix = "_angle"``: the
    rotating ones)."""
    from .results import result_path
    path = result_path(run_dir, "series.csv")
    try:
        with (gzip.open(path, "rt") if path.suffix == ".gz" else open(path)) as f:
            head = f.readline().rstrip("\r\n").split(",")
    except (OSError, EOFError, zlib.error, UnicodeDecodeError):
        return []
    return [c[len("wall_"):-len(suffix)] for c in head if c.startswith("wall_") and c.endswith(suffix)]


def tables(meta: dict, run_dir=None) -> dict:
    """name -> (file name, columns, text columns) of the common result files of a run with ``meta`` (the walls
    of meta['walls'], else those of ``run_dir``'s series header)."""
    from .results import CONTACT_COLUMNS, PARTICLE_COLUMNS, SNAPSHOT_COLUMNS, series_columns
    walls = ([w["name"] for w in meta["walls"] or []] if "walls" in meta else
             header_walls(run_dir) if run_dir is not None else [])
    rotating = ([w["name"] for w in meta["walls"] or [] if w.get("rotates")] if "walls" in meta else
                header_walls(run_dir, "_angle") if run_dir is not None else [])
    return {"series": ("series.csv", series_columns(walls, rotating), TEXT_COLUMNS["series"]),
            "snapshots": ("snapshots.csv", SNAPSHOT_COLUMNS, TEXT_COLUMNS["snapshots"]),
            "particles": ("particles.csv", PARTICLE_COLUMNS, ()),
            "contacts": ("contacts.csv", CONTACT_COLUMNS, ())}


def read_frames(run_dir, meta: dict) -> dict:
    """The four result tables of a run directory (strict ``read_table``); ResultError on the first fault."""
    from .results import result_path
    return {k: read_table(result_path(run_dir, f), cols, text, label=result_path(run_dir, f).name)
            for k, (f, cols, text) in tables(meta, run_dir).items()}


# ----------------------------------------------------------------------------- manifest
def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def manifest(run_dir, names) -> dict:
    """{name: {bytes, sha256}} of each named file that exists in ``run_dir``."""
    d = Path(run_dir)
    return {n: {"bytes": (d / n).stat().st_size, "sha256": sha256(d / n)} for n in names if (d / n).is_file()}


def check_manifest(run_dir, files: dict) -> None:
    """ResultError naming the first file of the manifest that is missing, of another size or another sha256."""
    d = Path(run_dir)
    for name, want in files.items():
        p = d / name
        if not p.is_file():
            raise ResultError(f"{d}: {name} is missing (listed in meta.json's manifest): changed after the run")
        size = p.stat().st_size
        if size != want["bytes"]:
            raise ResultError(f"{d}: {name} has {size} bytes, the run wrote {want['bytes']}: truncated or changed "
                              "after the run")
    for name, want in files.items():
        if sha256(d / name) != want["sha256"]:
            raise ResultError(f"{d}: {name} differs from what the run wrote (sha256): changed after the run")
