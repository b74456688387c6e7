"""The common result format: one run directory, written by every engine, read with pandas.

Layout (see ARCHITECTURE.md for every column):
    meta.json       run metadata; ``status`` is 'running' until the run ends, then 'complete',
                    'failed' or 'interrupted'. Only 'complete' runs are read as results.
    case.toml       the case as run (overrides applied)
    series.csv      time series: walls (position, force of the discs on the wall), energies
    snapshots.csv   index of snapshots (snapshot, step, t, stage, label)
    particles.csv   per snapshot: id, x, y, r, vx, vy, omega, theta
    contacts.csv    per snapshot: i, j (j < 0: wall -j-1), nx, ny, fn, ft, overlap
Large files: a particles.csv or contacts.csv over ``COMPRESS_ABOVE`` bytes at the run's end is stored
gzip-compressed as particles.csv.gz / contacts.csv.gz instead (the same CSV; ``zcat`` shows it);
``load_run`` reads either. Smaller runs keep the plain CSV.
Sign conventions: n points from body i to body j; fn (along n) and ft (along t = n rotated
+90 deg) are the force on body j, body i gets the opposite. For wall contacts i is the disc and
n points from the disc towards the wall. Velocities are whole-step values.
"""
from __future__ import annotations

import csv
import gzip
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ResultError
from .fileio import atomic_json, temp_path

FORMAT_VERSION = 1
PARTICLE_COLUMNS = ["snapshot", "id", "x", "y", "r", "vx", "vy", "omega", "theta"]
CONTACT_COLUMNS = ["snapshot", "i", "j", "nx", "ny", "fn", "ft", "overlap"]
SNAPSHOT_COLUMNS = ["snapshot", "step", "t", "stage", "label"]
ENERGY_COLUMNS = ["e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls",
                  "d_dashpot", "d_slip", "d_break", "e_balance_error"]
RESULT_FILES = ("meta.json", "case.toml", "series.csv", "snapshots.csv", "particles.csv", "contacts.csv")
COMPRESSED = ("particles.csv", "contacts.csv")      # stored as NAME.gz when over COMPRESS_ABOVE bytes
COMPRESS_ABOVE = 4 * 2 ** 20
GZIP_LEVEL = 3          # 3x faster than gzip's 9 on these files, 3.5 % larger


def compress_large(directory, names, above: int = COMPRESS_ABOVE) -> list[str]:
    """Replace each of ``names`` in ``directory`` larger than ``above`` bytes by NAME.gz (deterministic: no
    time stamp or file name in the gzip header); returns the names compressed."""
    done = []
    for name in names:
        path = Path(directory) / name
        if not path.is_file() or path.stat().st_size <= above:
            continue
        tmp = temp_path(path.with_name(name + ".gz"))
        with open(path, "rb") as src, open(tmp, "wb") as raw, \
                gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=GZIP_LEVEL, mtime=0) as dst:
            shutil.copyfileobj(src, dst, 2 ** 20)
        os.replace(tmp, path.with_name(name + ".gz"))
        path.unlink()
        done.append(name)
    return done


def result_path(directory, name: str) -> Path:
    """The file of result ``name`` (e.g. 'particles.csv') in a run directory: plain or NAME.gz."""
    path = Path(directory) / name
    gz = path.with_name(name + ".gz")
    return gz if not path.exists() and gz.exists() else path


def series_columns(wall_names) -> list[str]:
    cols = ["step", "t", "stage"]
    for w in wall_names:
        cols += [f"wall_{w}_x", f"wall_{w}_y", f"wall_{w}_fx", f"wall_{w}_fy"]
    return cols + ["n_contacts"] + ENERGY_COLUMNS


class RunWriter:
    """Streams one run into ``out_dir``. Until ``finish('complete')`` the run reads as incomplete."""

    def __init__(self, out_dir, meta: dict, case_text: str, wall_names):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        meta_path = self.dir / "meta.json"
        if meta_path.exists():            # a previous run here: mark it gone before touching its files
            meta_path.unlink()
        for name in RESULT_FILES[1:] + tuple(n + ".gz" for n in COMPRESSED):
            (self.dir / name).unlink(missing_ok=True)
        self.meta = dict(meta, status="running", format_version=FORMAT_VERSION,
                         started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        atomic_json(meta_path, self.meta, indent=2)
        (self.dir / "case.toml").write_text(case_text)
        self._files, self._writers = {}, {}
        for key, cols in (("series", series_columns(wall_names)), ("snapshots", SNAPSHOT_COLUMNS),
                          ("particles", PARTICLE_COLUMNS), ("contacts", CONTACT_COLUMNS)):
            f = open(self.dir / f"{key}.csv", "w", newline="")
            w = csv.writer(f)
            w.writerow(cols)
            f.flush()
            self._files[key], self._writers[key] = f, w
        self.n_snapshots = 0

    def series(self, values: list) -> None:
        self._writers["series"].writerow([_fmt(v) for v in values])

    def snapshot(self, step: int, t: float, stage: str, label: str, particles: dict, contacts: dict) -> int:
        k = self.n_snapshots
        self._writers["snapshots"].writerow([k, step, _fmt(t), stage, label])
        n = len(particles["id"])
        cols = [particles[c] for c in PARTICLE_COLUMNS[1:]]
        self._writers["particles"].writerows([k] + [_fmt(c[r]) for c in cols] for r in range(n))
        m = len(contacts["i"])
        ccols = [contacts[c] for c in CONTACT_COLUMNS[1:]]
        self._writers["contacts"].writerows([k] + [_fmt(c[r]) for c in ccols] for r in range(m))
        for f in self._files.values():
            f.flush()
        self.n_snapshots += 1
        return k

    def state(self, name: str, state: dict) -> None:
        """Write a state (packing) file atomically."""
        atomic_json(self.dir / name, state, indent=None)

    def flush(self) -> None:
        for f in self._files.values():
            f.flush()

    def finish(self, status: str, **extra) -> None:
        for f in self._files.values():
            f.close()
        compress_large(self.dir, COMPRESSED, COMPRESS_ABOVE)
        self.meta.update(extra, status=status, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        atomic_json(self.dir / "meta.json", self.meta, indent=2)


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, np.integer):
        return int(v)
    return v


@dataclass
class RunResult:
    dir: Path
    meta: dict
    series: "object"
    snapshots: "object"
    particles: "object"
    contacts: "object"

    def snapshot(self, k: int):
        """(particles, contacts) DataFrames of snapshot k."""
        return (self.particles[self.particles.snapshot == k].reset_index(drop=True),
                self.contacts[self.contacts.snapshot == k].reset_index(drop=True))


def load_run(out_dir, allow_incomplete: bool = False) -> RunResult:
    """Read a run directory. Raises ResultError unless its status is 'complete' (or allow_incomplete)."""
    import pandas as pd
    d = Path(out_dir)
    meta_path = d / "meta.json"
    if not meta_path.exists():
        raise ResultError(f"{d}: no meta.json: not a run directory, or a run that never started")
    meta = json.loads(meta_path.read_text())
    if meta.get("status") != "complete" and not allow_incomplete:
        raise ResultError(f"{d}: run status is '{meta.get('status')}', not 'complete'"
                          + (f" ({meta['error']})" if meta.get("error") else ""))
    try:
        frames = {k: pd.read_csv(result_path(d, f"{k}.csv")) for k in ("series", "snapshots", "particles", "contacts")}
    except (OSError, EOFError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise ResultError(f"{d}: unreadable result file: {e}") from None
    return RunResult(d, meta, frames["series"], frames["snapshots"], frames["particles"], frames["contacts"])
