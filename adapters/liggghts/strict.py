"""Strict reading of LIGGGHTS' raw output: every file whole, every row parsed, every stage, series row and
snapshot where the schedule (``reference_dem.stages.plan_stages``) puts it, and the done marker holding what
the deck wrote at its end. Anything else is a ResultError("<file>: <what is missing or wrong>"), so that a
truncated or garbled run (a full disk, a killed engine, an edited file) is never read as complete."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from reference_dem.errors import ResultError

DONE_TAG = "crossdem-done"      # lig_done.txt: "crossdem-done STEP T ATOMS STAGE" (run step, time, atoms, stage)


def _text(path: Path) -> str:
    """The whole text of a raw file, which must end with a line end (a file cut mid-line does not)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ResultError(f"{path}: missing (LIGGGHTS did not write it)") from None
    except OSError as e:
        raise ResultError(f"{path}: unreadable: {e}") from None
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError as e:
        raise ResultError(f"{path}: not text (byte {e.start} is {data[e.start]:#04x})") from None
    if not text:
        raise ResultError(f"{path}: empty")
    if not text.endswith("\n"):
        last = text.rsplit("\n", 1)[-1]
        raise ResultError(f"{path}: the last line is cut (no line end): {last[:60]!r}")
    return text


def _number(path: Path, where: str, field: str) -> float:
    try:
        v = float(field)
    except ValueError:
        raise ResultError(f"{path}: {where}: not a number: {field[:40]!r}") from None
    if not math.isfinite(v):
        raise ResultError(f"{path}: {where}: non-finite value {field!r}")
    return v


def read_csv(path: Path, header: list[str] | None = None) -> tuple[list[str], np.ndarray]:
    """(column names, rows as floats) of a CSV the deck printed: the header (``header`` if given), then rows
    with exactly as many fields as the header, each a finite number."""
    lines = _text(path)[:-1].split("\n")
    cols = lines[0].split(",")
    if header is not None and cols != list(header):
        raise ResultError(f"{path}: header {lines[0][:80]!r}, expected {','.join(header)[:80]!r}")
    rows = np.empty((len(lines) - 1, len(cols)))
    for i, line in enumerate(lines[1:]):
        fields = line.split(",")
        if len(fields) != len(cols):
            raise ResultError(f"{path}: row {i + 1} has {len(fields)} of {len(cols)} fields: {line[:60]!r}")
        for c, f in enumerate(fields):
            rows[i, c] = _number(path, f"row {i + 1}, column {cols[c]}", f)
    return cols, rows


def read_dump(path: Path, columns: list[str] | None = None):
    """Frames of a LAMMPS text dump (custom or local), strictly: [(step, column names, 2D float array)]. Each
    frame's header whole, its columns ``columns`` (when given), exactly its NUMBER OF ATOMS/ENTRIES rows, each
    with one finite number per column."""
    lines = _text(path)[:-1].split("\n")
    out, i, n = [], 0, len(lines)

    def expect(k: int, start: str) -> str:
        if k >= n:
            raise ResultError(f"{path}: frame {len(out)} ends at line {n}, before its '{start}'")
        if not lines[k].startswith(start):
            raise ResultError(f"{path}: line {k + 1}: {lines[k][:50]!r} where '{start}' belongs")
        return lines[k]

    while i < n:
        expect(i, "ITEM: TIMESTEP")
        step = int(_number(path, f"line {i + 2} (timestep)", lines[i + 1] if i + 1 < n else ""))
        kind = expect(i + 2, "ITEM: NUMBER OF ")
        count = int(_number(path, f"line {i + 4} (count)", lines[i + 3] if i + 3 < n else ""))
        expect(i + 4, "ITEM: BOX BOUNDS")
        j = i + 8
        head = expect(j, "ITEM: ATOMS" if kind.endswith("ATOMS") else "ITEM: ENTRIES")
        cols = head.split()[2:]
        if columns is not None and cols != list(columns):
            raise ResultError(f"{path}: frame at step {step} has columns {' '.join(cols)[:80]!r}, expected "
                              f"{' '.join(columns)[:80]!r}")
        rows = lines[j + 1:j + 1 + count]
        if len(rows) < count or any(r.startswith("ITEM:") for r in rows):
            got = next((k for k, r in enumerate(rows) if r.startswith("ITEM:")), len(rows))
            raise ResultError(f"{path}: frame at step {step} has {got} of its {count} rows")
        split = [r.split() for r in rows]
        try:                                    # fast path; the slow one names what is wrong
            arr = np.array(split, dtype=float).reshape(count, len(cols))
            ok = all(len(f) == len(cols) for f in split) and bool(np.isfinite(arr).all())
        except ValueError:
            ok = False
        if not ok:
            arr = np.empty((count, len(cols)))
            for k, fields in enumerate(split):
                if len(fields) != len(cols):
                    raise ResultError(f"{path}: frame at step {step}, row {k + 1} has {len(fields)} of {len(cols)} "
                                      f"fields: {rows[k][:60]!r}")
                for c, f in enumerate(fields):
                    arr[k, c] = _number(path, f"frame at step {step}, row {k + 1}, column {cols[c]}", f)
        out.append((step, cols, arr))
        i = j + 1 + count
    return out


def check_atoms(path: Path, frames, n: int) -> None:
    """Every particle frame holds every disc once (ids 1..n)."""
    for step, cols, arr in frames:
        ids = np.sort(arr[:, cols.index("id")].astype(int)) if "id" in cols else np.array([], int)
        if len(ids) != n or not np.array_equal(ids, np.arange(1, n + 1)):
            missing = sorted(set(range(1, n + 1)) - set(ids.tolist()))
            raise ResultError(f"{path}: frame at step {step} holds {len(ids)} of {n} discs"
                              + (f" (missing ids {missing[:10]})" if missing else " (ids repeated or unknown)"))


def integers(path: Path, values: np.ndarray, what: str) -> np.ndarray:
    """``values`` (a column of step numbers, stage indices, codes) as integers; a fraction is a ResultError."""
    bad = np.flatnonzero(values != np.round(values))
    if len(bad):
        row = int(bad[0]) // (values.shape[1] if values.ndim == 2 else 1)
        raise ResultError(f"{path}: row {row + 1}: {what} {values.reshape(-1)[bad[0]]!r} is not a whole number")
    return values.astype(np.int64)


# ----------------------------------------------------------------------------- the schedule
def stage_ends(path: Path, rows: np.ndarray, plans) -> list[tuple[int, bool]]:
    """(run step at its end, criteria met) of each stage in lig_stages.csv, checked against the plans: stage k
    logged k-th, a stage that ran to its duration has exactly its steps, one that met its criteria ended on
    a check point within them."""
    ends, start = [], 0
    integers(path, rows, "a value")
    if len(rows) > len(plans):
        raise ResultError(f"{path}: {len(rows)} stage ends logged, the case has {len(plans)} stages")
    for k, (row, plan) in enumerate(zip(rows, plans)):
        idx, end, reason = int(row[0]), int(row[1]), int(row[2])
        ran = end - start
        if idx != k or reason not in (0, 1):
            raise ResultError(f"{path}: row {k + 1} is {row.tolist()}, expected stage {k} with reason 0 or 1")
        if reason == 0 and ran != plan.steps:
            raise ResultError(f"{path}: stage '{plan.name}' ended after {ran} steps without its criteria; its "
                              f"duration is {plan.steps} steps")
        if reason == 1 and not (0 < ran <= plan.steps and ran % plan.check_every == 0 and plan.checks):
            raise ResultError(f"{path}: stage '{plan.name}' ended on its criteria after {ran} steps, not on a check "
                              f"point within its {plan.steps} steps")
        ends.append((end, reason == 1))
        start = end
    return ends


def series_steps(ends: list[int], every: int) -> np.ndarray:
    """The run steps of the series rows: 0, every multiple of ``every`` in each stage, each stage's end."""
    out, start = [0], 0
    for end in ends:
        first = (start // every + 1) * every
        out += list(range(first, end + 1, every))
        if out[-1] != end:
            out.append(end)
        start = end
    return np.array(out, dtype=np.int64)


def snapshot_rows(ends: list[int], every: int, at) -> list[tuple[int, int, int]]:
    """(run step, stage, code) of the snapshots the deck writes: the initial one (code 0), the periodic ones
    (code 1: multiples of ``every``, or the steps ``at`` of [output] snapshot_times) in (start, end] of each
    stage, each stage's end (code 2)."""
    out, start = [(0, 0, 0)], 0
    for k, end in enumerate(ends):
        if every:
            steps = range((start // every + 1) * every, end + 1, every)
        else:
            steps = [s for s in at if start < s <= end]
        out += [(s, k, 1) for s in steps] + [(end, k, 2)]
        start = end
    return out


def check_series(path: Path, steps: np.ndarray, expected: np.ndarray) -> None:
    if len(steps) != len(expected) or not np.array_equal(steps, expected):
        k = next((i for i, (a, b) in enumerate(zip(steps, expected)) if a != b), min(len(steps), len(expected)))
        got = f"step {int(steps[k])}" if k < len(steps) else "no row"
        want = f"step {int(expected[k])}" if k < len(expected) else "no row"
        raise ResultError(f"{path}: {len(steps)} rows, the schedule has {len(expected)} (last step "
                          f"{int(steps[-1]) if len(steps) else 'none'} of {int(expected[-1])}): row {k + 1} is "
                          f"{got}, expected {want}")


def check_snapshots(path: Path, rows: np.ndarray, expected) -> None:
    got = [tuple(int(v) for v in r) for r in integers(path, rows[:, :3], "step, stage or code")]
    if got != expected:
        k = next((i for i, (a, b) in enumerate(zip(got, expected)) if a != b), min(len(got), len(expected)))
        raise ResultError(f"{path}: {len(got)} snapshots, the schedule has {len(expected)}: row {k + 1} is "
                          f"{got[k] if k < len(got) else 'missing'}, expected (step, stage, code) "
                          f"{expected[k] if k < len(expected) else 'none'}")


def check_frames(path: Path, frames, steps, what: str = "snapshots listed") -> None:
    """The frames of a dump are at the given run steps (LIGGGHTS' step is the run step + 1)."""
    got = [f[0] - 1 for f in frames]
    want = [int(s) for s in steps]
    if got != want:
        k = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), min(len(got), len(want)))
        raise ResultError(f"{path}: inconsistent output: {len(got)} frames, {len(want)} {what}: frame {k + 1} is "
                          f"{'step ' + str(got[k]) if k < len(got) else 'missing'}, expected "
                          f"{'step ' + str(want[k]) if k < len(want) else 'none'}")


def check_done(path: Path, step: int, n: int, last_stage: int, dt: float) -> None:
    """lig_done.txt holds what the deck knew at its end: its tag, the run step, the time, the atom count and the
    last stage; all must agree with the logged stages and the case (an empty or cut marker does not)."""
    text = _text(path)
    parts = text.split()
    if len(parts) != 5 or parts[0] != DONE_TAG:
        raise ResultError(f"{path}: {text.strip()[:60]!r} is not '{DONE_TAG} STEP T ATOMS STAGE'")
    s, t, atoms, stage = (_number(path, name, f) for name, f in zip(("step", "time", "atoms", "stage"), parts[1:]))
    if int(s) != step or int(stage) != last_stage:
        raise ResultError(f"{path}: the deck ended at step {int(s)} in stage {int(stage)}, but the stage log ends at "
                          f"step {step} in stage {last_stage}")
    if int(atoms) != n:
        raise ResultError(f"{path}: {int(atoms)} atoms at the end, the case has {n} discs")
    if abs(t - step * dt) > 1e-9 * max(abs(step * dt), dt):
        raise ResultError(f"{path}: time {t!r} at step {step}, expected {step * dt!r}")
