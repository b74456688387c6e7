"""The common result format: one run directory, written by every engine, read with pandas.

Layout (see ARCHITECTURE.md for every column):
    meta.json       run metadata; ``status`` is 'running' until the run ends, then 'complete',
                    'failed' or 'interrupted'. Only 'complete' runs are read as results: 'complete' is
                    written only when ``completion.verify`` finds the files whole and sane, with the
                    manifest ``files`` (bytes, sha256 of each result file) that ``load_run`` checks.
    case.toml       the case as run (overrides applied)
    series.csv      time series: walls (position, force of the discs on the wall; angle and torque of a
                    rotating wall), energies
    snapshots.csv   index of snapshots (snapshot, step, t, stage, label)
    particles.csv   per snapshot: id, x, y, r, vx, vy, omega, theta
    contacts.csv    per snapshot: i, j (j < 0: wall -j-1), nx, ny, fn, ft, overlap
Large files: a particles.csv or contacts.csv over ``COMPRESS_ABOVE`` bytes at the run's end is stored
gzip-compressed as particles.csv.gz / contacts.csv.gz instead (the same CSV; ``zcat`` shows it);
``load_run`` reads either. Smaller runs keep the plain CSV.
Sign conventions: n points from body i to body j; fn (along n) and ft (along t = n rotated
+90 deg) are the force on body j, body i gets the opposite. For wall contacts i is the disc and
n points from the disc towards the wall (the contact's own normal: at a segment's end point it is not the
wall's). Velocities are whole-step values.
"""
from __future__ import annotations

import contextlib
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
from .fileio import atomic_json, atomic_text, temp_path

FORMAT_VERSION = 2         # 2: meta.files, the manifest of a complete run (completion contract)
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


def series_columns(wall_names, rotating=()) -> list[str]:
    """The series header: per wall its point (a segment's first end point A) and the force of the discs on it;
    a wall in ``rotating`` (``stages.rotating_walls``) also its angle since t = 0 and the torque of the discs'
    forces about its rotation centre, right after its four columns."""
    cols = ["step", "t", "stage"]
    for w in wall_names:
        cols += [f"wall_{w}_x", f"wall_{w}_y", f"wall_{w}_fx", f"wall_{w}_fy"]
        if w in rotating:
            cols += [f"wall_{w}_angle", f"wall_{w}_torque"]
    return cols + ["n_contacts"] + ENERGY_COLUMNS


class RunWriter:
    """Streams one run into ``out_dir``. Until ``finish('complete')`` the run reads as incomplete."""

    def __init__(self, out_dir, meta: dict, case_text: str, wall_names, rotating=()):
        # Runs go through adapters.run_into (reference_dem.rundir): a fresh staging directory, swapped in whole
        # at the end. Called directly on an old run directory, that run goes: its meta first, then its files.
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        meta_path = self.dir / "meta.json"
        if meta_path.exists():            # a previous run here: mark it gone before touching its files
            meta_path.unlink()
        for name in RESULT_FILES[1:] + tuple(n + ".gz" for n in COMPRESSED):
            (self.dir / name).unlink(missing_ok=True)
        for stale in [*self.dir.glob("state_*.json"), self.dir / "run.pvd"]:
            stale.unlink(missing_ok=True)
        if (self.dir / "vtk").is_dir():
            shutil.rmtree(self.dir / "vtk")
        self.meta = dict(meta, status="running", format_version=FORMAT_VERSION,
                         started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        atomic_json(meta_path, self.meta, indent=2)
        self._files, self._writers = {}, {}
        try:                              # (a full disk: no file left open; the caller marks the run failed)
            atomic_text(self.dir / "case.toml", case_text)
            for key, cols in (("series", series_columns(wall_names, rotating)), ("snapshots", SNAPSHOT_COLUMNS),
                              ("particles", PARTICLE_COLUMNS), ("contacts", CONTACT_COLUMNS)):
                f = open(self.dir / f"{key}.csv", "w", newline="")
                self._files[key] = f
                w = csv.writer(f)
                w.writerow(cols)
                f.flush()
                self._writers[key] = w
        except BaseException:
            for f in self._files.values():
                with contextlib.suppress(OSError):
                    f.close()
            raise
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
        """End the run with ``status``. 'complete' only after ``completion.verify`` finds no problem in the
        written files; otherwise the run is written 'failed' (``error``: the first problem, ``problems``: the
        first few) and ResultError is raised. A complete run gets its manifest ``files`` (bytes, sha256 of
        every result file), which ``load_run`` checks."""
        for f in self._files.values():
            f.close()
        self.meta.update(extra, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        if status != "complete":
            compress_large(self.dir, COMPRESSED, COMPRESS_ABOVE)
            self.meta["status"] = status
            atomic_json(self.dir / "meta.json", self.meta, indent=2)
            return
        try:
            compress_large(self.dir, COMPRESSED, COMPRESS_ABOVE)
            problems = seal(self.dir, self.meta)
        except BaseException as e:          # never leave 'running' behind (a full disk, an interrupt)
            with contextlib.suppress(OSError):
                interrupted = isinstance(e, KeyboardInterrupt)
                self.meta.update(status="interrupted" if interrupted else "failed",
                                 error="interrupted by the user" if interrupted else f"{type(e).__name__}: {e}")
                atomic_json(self.dir / "meta.json", self.meta, indent=2)
            raise
        if problems:
            raise ResultError(f"{self.dir}: not complete: {self.meta['error']}")


def result_names(directory) -> list[str]:
    """The result files of a run directory that a manifest covers: the common files (plain or .gz) and the
    saved states, as they are at the run's end."""
    d = Path(directory)
    names = [result_path(d, n).name for n in RESULT_FILES[1:]]
    return [n for n in names if (d / n).is_file()] + sorted(p.name for p in d.glob("state_*.json"))


def seal(directory, meta: dict) -> list[str]:
    """Verify a finished run directory (``completion.verify``) and write its meta.json: 'complete' with the
    manifest ``files`` when no problem is found, else 'failed' with ``error`` (the first problem, "and N
    more") and ``problems``. Returns the problems. Whoever rewrites a complete run's files (keeping fewer
    snapshots) calls it again so that the manifest matches them."""
    from . import completion, resultfiles
    report: dict = {}
    meta.pop("files", None)
    try:
        problems = completion.verify(directory, meta, report)
    except Exception as e:                # noqa: BLE001  a fault of the checker itself is no pass
        problems = [f"completion check failed: {type(e).__name__}: {e}"]
    if "energy" in report:
        meta["energy"] = dict(meta.get("energy") or {}, checked=report["energy"].get("checked", []),
                              unknown_terms=report["energy"].get("unknown_terms", []))
        meta["completion"] = report
    if problems:
        more = len(problems) - 1
        meta.update(status="failed", error=problems[0] + (f" (and {more} more)" if more else ""),
                    problems=problems[:completion.MAX_LISTED])
    else:
        meta.pop("problems", None)
        meta.update(status="complete", files=resultfiles.manifest(directory, result_names(directory)))
    atomic_json(Path(directory) / "meta.json", meta, indent=2)
    return problems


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


def load_run(out_dir, allow_incomplete: bool = False, allow_changed: bool = False) -> RunResult:
    """Read a run directory. Raises ResultError unless its status is 'complete' (or allow_incomplete) and, for a
    complete run, its files are those its manifest lists (sizes and sha256; ``allow_changed``: not checked,
    for tests that plant faults in a run's files). Every CSV is read strictly (``completion.read_table``): a
    cut row or a value that is not a number is a ResultError naming the file and the line."""
    from . import resultfiles
    d = Path(out_dir)
    meta_path = d / "meta.json"
    if not meta_path.exists():
        raise ResultError(f"{d}: no meta.json: not a run directory, or a run that never started")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ResultError(f"{d}: meta.json is unreadable ({type(e).__name__}: {e}): cut or changed") from None
    if not isinstance(meta, dict):
        raise ResultError(f"{d}: meta.json holds no object")
    if meta.get("status") != "complete" and not allow_incomplete:
        raise ResultError(f"{d}: run status is '{meta.get('status')}', not 'complete'"
                          + (f" ({meta['error']})" if meta.get("error") else ""))
    if meta.get("status") == "complete" and not allow_changed:
        if not isinstance(meta.get("files"), dict) or not meta["files"]:
            raise ResultError(f"{d}: a 'complete' run without a manifest (meta.json 'files'): written by hand or "
                              f"by a crossdem before format {FORMAT_VERSION}; run it again")
        resultfiles.check_manifest(d, meta["files"])
    try:
        frames = resultfiles.read_frames(d, meta)
    except ResultError as e:
        raise ResultError(f"{d}: {e}") from None
    return RunResult(d, meta, frames["series"], frames["snapshots"], frames["particles"], frames["contacts"])
