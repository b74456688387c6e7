"""ParaView output of one run directory: VTK XML files per snapshot and one ``run.pvd`` time series.

Reads only the common result format (``reference_dem.results``), so it is the same for every engine.
``write_run(run_dir)`` writes, for every row of ``snapshots.csv`` (snapshot k, 4 digits),
``vtk/discs_k.vtu``, ``vtk/contacts_k.vtu``, ``vtk/walls_k.vtu`` (VTK XML unstructured grids written
by the ``vtk`` package: binary, zlib-compressed, appended in base64 (meshio 5.3 mixes up the arrays
of some raw appended files); ``.vtu`` rather than ``.vtp`` because meshio reads only that XML kind)
and ``run.pvd`` (one DataSet per snapshot and part, at the snapshot time ``t``, part 0 discs,
1 contacts, 2 walls, named; a time snapshotted twice, periodic and stage end, is written once, as
the later snapshot). Every file also carries field data
``TimeValue`` (= t), ``step`` and ``snapshot``. Points are (x, y, 0).

discs (one VTK_VERTEX per disc), point data: ``id``, ``radius``, ``velocity`` (vx, vy, 0), ``spin``
(omega), ``theta``, ``force`` and ``torque``: the sums of the snapshot's contact forces (no gravity,
no rolling-resistance torque: neither is in contacts.csv). Contact force F = fn n + ft t, t = n rotated
+90 deg, acts on j, -F on i; torque on each body of a contact -c ft (eq. 6) with lever c = r, or
r - overlap/2 where the case's ``tangential_spring.lever`` is ``contact_point``; ``coordination``:
force-carrying (fn > 0) contacts of the disc, walls included; ``n_contacts``: every row naming it.
contacts (one VTK_LINE per row of contacts.csv, zero-force and disc-wall rows included; every line has
its own two points), cell data: ``i``, ``j`` (j < 0: wall -j-1), ``fn``, ``ft``, ``normal`` (nx, ny,
0), ``overlap``, ``sliding`` (1 where the case has coulomb and |ft| > 0 with |ft| >= (tan(phi) fn + C)
(1 - 1e-9), walls with wall_phi_deg and wall_cohesion; else 0; from the stored total ft, so a sticking
contact whose tangential dashpot pushes |ft| over the cap reads as sliding). A disc-disc line joins
the two centres; a disc-wall line runs from the centre to the contact point on the wall,
centre + (r - overlap) n (n the contact's own normal: on a segment's end point where it touches one).
walls (one VTK_LINE per wall of meta.walls), cell data ``force`` (fx, fy, 0: of the discs on the wall,
series.csv) and ``name_index`` (the order of meta.walls, named in a comment of the .pvd): for a plane
the segment of the wall line (point from series.csv, normal from meta.walls) spanning the discs'
extent projected on it; for a segment wall the segment itself, from its first end point (series.csv)
to its second, where ``adapters.external.walls_at`` puts it (turned by the row's ``wall_<w>_angle``
since the first row, carried by the point). The series row is the one at the snapshot's step, else the
nearest (field data ``series_step`` says which).

Speed: the particles and contacts are cut per snapshot once, as numpy arrays
(``reference_dem.measure.tables_by_snapshot``), and a run of ``SPLIT_AT`` snapshots or more is written by two
processes (``crossdem.figures.on_two_cores``: a forked child writes every second snapshot); the files are
the same bytes either way (tests/test_paraview.py), and vtk's own writer still takes ~1.5 ms a file.
"""
from __future__ import annotations

import functools
import importlib
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reference_dem.errors import ResultError
from reference_dem.fileio import atomic_text, temp_path
from reference_dem.measure import tables_by_snapshot
from reference_dem.results import CONTACT_COLUMNS, PARTICLE_COLUMNS, load_run

from .figures import on_two_cores

PVD_NAME = "run.pvd"
VTK_DIR = "vtk"
PARTS = ("discs", "contacts", "walls")
SLIDING_RTOL = 1e-9           # |ft| within this of the Coulomb cap counts as sliding
VTK_VERTEX, VTK_LINE = 1, 3
VTK_MODULES = ("vtkmodules.util.numpy_support", "vtkmodules.vtkCommonCore", "vtkmodules.vtkCommonDataModel",
               "vtkmodules.vtkIOXML")
SPLIT_AT = 16                 # from this many snapshots on, write_run shares them out (figures.on_two_cores)
_OURS = re.compile(r"^(discs|contacts|walls)_\d+\.vtu$|^(particles|contacts)_\d+\.vtk$")  # ours, legacy ones too


@dataclass(frozen=True)
class Written:
    """What ``write_run`` wrote: the .pvd, the number of times and the bytes of vtk/ plus the .pvd."""
    pvd: Path
    snapshots: int
    bytes: int


# ----------------------------------------------------------------------------- fields
def contact_vectors(contacts):
    """(normal n, tangent t = n rotated +90 deg, force F = fn n + ft t on j), each (m, 2)."""
    n = np.column_stack([_col(contacts, "nx"), _col(contacts, "ny")])
    t = np.column_stack([-n[:, 1], n[:, 0]])
    f = _col(contacts, "fn")[:, None] * n + _col(contacts, "ft")[:, None] * t
    return n, t, f


def _col(table, name: str, dtype=float) -> np.ndarray:
    """Column ``name`` of a DataFrame or of a dict of arrays (``write_run``'s per-snapshot tables) as an array."""
    return np.asarray(table[name], dtype=dtype)


def _len(table) -> int:
    return len(table) if not isinstance(table, dict) else len(next(iter(table.values())))


def disc_loads(particles, contacts, lever: str = "radius"):
    """Per disc (order of ``particles``): force (n, 2), torque (n,), coordination (n,), n_contacts (n,).

    Sums the contacts of one snapshot: F on j, -F on i, torque -c ft on both (c = r, or r - overlap/2
    for ``lever = "contact_point"``); coordination counts the contacts with fn > 0.
    """
    r = _col(particles, "r")
    n_d = _len(particles)
    force, torque = np.zeros((n_d, 2)), np.zeros(n_d)
    coord, count = np.zeros(n_d, dtype=np.int32), np.zeros(n_d, dtype=np.int32)
    m = _len(contacts)
    if m == 0:
        return force, torque, coord, count
    _, _, f = contact_vectors(contacts)
    ft = _col(contacts, "ft")
    half = 0.5 * _col(contacts, "overlap") if lever == "contact_point" else np.zeros(m)
    carrying = (_col(contacts, "fn") > 0.0).astype(np.int32)
    jraw = np.asarray(contacts["j"])
    disc = jraw >= 0                                   # disc-disc rows; the others are disc-wall
    i, j = _rows(particles, contacts["i"]), _rows(particles, jraw[disc])
    for idx, sel, sign in ((i, np.ones(m, dtype=bool), -1.0), (j, disc, 1.0)):
        np.add.at(force, idx, sign * f[sel])
        np.add.at(torque, idx, -(r[idx] - half[sel]) * ft[sel])
        np.add.at(coord, idx, carrying[sel])
        np.add.at(count, idx, 1)
    return force, torque, coord, count


def sliding_flags(contacts, effects: dict) -> np.ndarray:
    """1 where a contact is at its Coulomb cap (see the module docstring), 0 elsewhere or without coulomb."""
    flags = np.zeros(_len(contacts), dtype=np.uint8)
    coulomb = effects.get("coulomb")
    if coulomb is None or len(flags) == 0:
        return flags
    wall = np.asarray(contacts["j"]) < 0
    tan = np.where(wall, np.tan(np.radians(coulomb.get("wall_phi_deg", 0.0))),
                   np.tan(np.radians(coulomb["phi_deg"])))
    coh = np.where(wall, coulomb.get("wall_cohesion", 0.0), coulomb.get("cohesion", 0.0))
    cap = tan * _col(contacts, "fn") + coh
    aft = np.abs(_col(contacts, "ft"))
    flags[(aft > 0.0) & (aft >= cap * (1.0 - SLIDING_RTOL))] = 1
    return flags


def contact_segments(particles, contacts) -> np.ndarray:
    """(m, 2, 2): centre of i to centre of j, or for a wall to centre + (r - overlap) n."""
    xy = np.column_stack([_col(particles, "x"), _col(particles, "y")])
    r = _col(particles, "r")
    seg = np.zeros((_len(contacts), 2, 2))
    if len(seg) == 0:
        return seg
    n, _, _ = contact_vectors(contacts)
    i = _rows(particles, contacts["i"])
    jraw = np.asarray(contacts["j"])
    seg[:, 0] = xy[i]
    wall = jraw < 0
    seg[wall, 1] = xy[i[wall]] + (r[i[wall]] - _col(contacts, "overlap")[wall])[:, None] * n[wall]
    seg[~wall, 1] = xy[_rows(particles, jraw[~wall])]
    return seg


def _rows(particles, ids) -> np.ndarray:
    """The rows of ``particles`` holding the discs ``ids``."""
    have, want = np.asarray(particles["id"]), np.asarray(ids)
    rows = np.full(len(want), -1, dtype=np.intp)
    if len(have):                                      # searchsorted: pandas' get_indexer costs 0.2 ms a call
        order = np.argsort(have, kind="stable")
        at = order[np.minimum(np.searchsorted(have, want, sorter=order), len(have) - 1)]
        rows = np.where(have[at] == want, at, -1)
    if (rows < 0).any():
        raise ResultError(f"contacts.csv names disc(s) {sorted(set(np.asarray(ids)[rows < 0].tolist()))} "
                          f"that particles.csv lacks in the same snapshot")
    return rows


def wall_segments(particles, walls: list, points: np.ndarray, ends: dict | None = None) -> np.ndarray:
    """(w, 2, 2): each plane's line (``points[k]``, normal of ``walls[k]``) over the discs' projected extent;
    a segment (``walls[k]`` of shape 'segment') from ``points[k]`` to ``ends[k]``, its second end point."""
    xy = np.column_stack([_col(particles, "x"), _col(particles, "y")])
    r = _col(particles, "r")
    seg = np.zeros((len(walls), 2, 2))
    for k, w in enumerate(walls):
        if w.get("shape", "plane") == "segment":
            seg[k] = [points[k], ends[k]]
            continue
        d = np.array([-w["normal"][1], w["normal"][0]], dtype=float)
        s = (xy - points[k]) @ d
        lo, hi = (float(np.min(s - r)), float(np.max(s + r))) if len(s) else (0.0, 0.0)
        seg[k] = [points[k] + lo * d, points[k] + hi * d]
    return seg


# ----------------------------------------------------------------------------- VTK
def _xyz(a2: np.ndarray) -> np.ndarray:
    return np.column_stack([a2, np.zeros(len(a2))])


def _grid(points_xy: np.ndarray, cell_type: int, per_cell: int, point_data: dict, cell_data: dict,
          field_data: dict):
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkUnstructuredGrid
    grid = vtkUnstructuredGrid()
    pts = vtkPoints()
    pts.SetDataTypeToDouble()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(_xyz(points_xy)), deep=True))
    grid.SetPoints(pts)
    n_cells = len(points_xy) // per_cell
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, per_cell * n_cells + 1, per_cell, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.arange(per_cell * n_cells, dtype=np.int64), deep=True))
    grid.SetCells(cell_type, cells)
    for target, data in ((grid.GetPointData(), point_data), (grid.GetCellData(), cell_data),
                         (grid.GetFieldData(), field_data)):
        for name, values in data.items():
            v = np.asarray(values)
            arr = numpy_to_vtk(np.ascontiguousarray(_xyz(v) if v.ndim == 2 else v), deep=True)
            arr.SetName(name)
            target.AddArray(arr)
    return grid


def _write(grid, path: Path) -> None:
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter
    tmp = temp_path(path)
    w = vtkXMLUnstructuredGridWriter()
    w.SetInputData(grid)
    w.SetFileName(str(tmp))
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOn()      # base64: meshio 5.3 misreads some raw appended files
    w.SetCompressorTypeToZLib()
    w.SetIdTypeToInt32()
    try:
        if w.Write() != 1:
            raise OSError(f"vtk could not write {path}")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _segment_ends(walls: list, srow: int, series) -> dict:
    """Each segment wall's second end point at the series row number ``srow`` (``adapters.external.walls_at``:
    turned by its angle since the run's first row, carried by its point); {} for planes only."""
    if not any(w.get("shape", "plane") == "segment" for w in walls):
        return {}
    from adapters.external import walls_at
    return {k: e["end"] for k, e in enumerate(walls_at(walls, series.iloc[srow], series.iloc[0])) if "end" in e}


def write_run(run_dir, allow_incomplete: bool = False) -> Written:
    """Write ``run_dir/vtk/*.vtu`` and ``run_dir/run.pvd`` (see the module docstring); stale files of
    earlier writes (and the legacy ``particles_*.vtk``/``contacts_*.vtk``) in vtk/ are removed."""
    run_dir = Path(run_dir)
    run = load_run(run_dir, allow_incomplete=allow_incomplete)
    walls, effects = run.meta["walls"], run.meta.get("effects", {})
    lever = effects.get("tangential_spring", {}).get("lever", "radius")
    names = [w["name"] for w in walls]
    vdir = run_dir / VTK_DIR
    vdir.mkdir(parents=True, exist_ok=True)
    for f in vdir.iterdir():
        if _OURS.match(f.name):
            f.unlink()
    snap_p = tables_by_snapshot(run.particles, PARTICLE_COLUMNS[1:])     # numpy: a DataFrame per snapshot is slow
    snap_c = tables_by_snapshot(run.contacts, CONTACT_COLUMNS[1:])
    steps = run.series["step"].to_numpy()
    if len(steps) == 0:
        raise ResultError("series.csv has no rows: no wall positions to draw")
    wcols = np.column_stack([run.series[f"wall_{w}_{c}"].to_numpy(float) for w in names for c in ("x", "y", "fx", "fy")]
                            ).reshape(len(steps), len(names), 4) if names else np.zeros((len(steps), 0, 4))
    last = {float(t): int(k) for k, t in zip(run.snapshots.snapshot, run.snapshots.t)}   # t -> its last snapshot
    todo = [(int(k), int(step), float(t)) for k, step, t in
            zip(run.snapshots.snapshot.tolist(), run.snapshots.step.tolist(), run.snapshots.t.tolist())
            if last[float(t)] == int(k)]                 # a step snapshotted twice (periodic and stage end): the later

    def write(k: int, step: int, t: float) -> None:
        p, c = snap_p(k), snap_c(k)
        field = {"TimeValue": np.array([t]), "step": np.array([step], dtype=np.int64),
                 "snapshot": np.array([k], dtype=np.int64)}
        force, torque, coord, count = disc_loads(p, c, lever)
        discs = _grid(np.column_stack([_col(p, "x"), _col(p, "y")]), VTK_VERTEX, 1,
                      {"id": _col(p, "id", np.int32), "radius": _col(p, "r"),
                       "velocity": np.column_stack([_col(p, "vx"), _col(p, "vy")]), "spin": _col(p, "omega"),
                       "theta": _col(p, "theta"), "force": force, "torque": torque,
                       "coordination": coord, "n_contacts": count}, {}, field)
        n, _, _ = contact_vectors(c)
        contacts = _grid(contact_segments(p, c).reshape(-1, 2), VTK_LINE, 2, {},
                         {"i": _col(c, "i", np.int32), "j": _col(c, "j", np.int32),
                          "fn": _col(c, "fn"), "ft": _col(c, "ft"), "normal": n,
                          "overlap": _col(c, "overlap"), "sliding": sliding_flags(c, effects)}, field)
        srow = int(np.argmin(np.abs(steps - step)))      # the series row at the step, else the nearest
        points, wforce = wcols[srow, :, 0:2], wcols[srow, :, 2:4]
        ends = _segment_ends(walls, srow, run.series)
        wgrid = _grid(wall_segments(p, walls, points, ends).reshape(-1, 2), VTK_LINE, 2, {},
                      {"force": wforce, "name_index": np.arange(len(walls), dtype=np.int32)},
                      {**field, "series_step": np.array([int(steps[srow])], dtype=np.int64)})
        for part, grid in zip(PARTS, (discs, contacts, wgrid)):
            _write(grid, vdir / f"{part}_{k:04d}.vtu")

    def write_every(items) -> None:
        for item in items:
            write(*item)
    if len(todo) >= SPLIT_AT:                            # two halves, on two cores where there are two
        for module in VTK_MODULES:                       # imported once, before on_two_cores forks
            importlib.import_module(module)
        on_two_cores([functools.partial(write_every, todo[0::2]), functools.partial(write_every, todo[1::2])])
    else:
        write_every(todo)
    entries = [(t, PARTS.index(part), part, f"{VTK_DIR}/{part}_{k:04d}.vtu") for k, _, t in todo for part in PARTS]
    pvd = run_dir / PVD_NAME
    atomic_text(pvd, pvd_text(entries, names))
    size = pvd.stat().st_size + sum(f.stat().st_size for f in vdir.iterdir() if _OURS.match(f.name))
    return Written(pvd, len(last), size)


def pvd_text(entries, wall_names=()) -> str:
    """The .pvd collection of ``entries`` (t, part number, part name, file relative to the .pvd), with
    a comment naming the walls' ``name_index``."""
    root = ET.Element("VTKFile", type="Collection", version="1.0", byte_order="LittleEndian")
    root.append(ET.Comment(" crossdem: walls name_index " + ", ".join(f"{k} = {w}" for k, w in enumerate(wall_names))
                           + " (meta.json's walls) "))
    coll = ET.SubElement(root, "Collection")
    for t, part, name, file in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(t), group="", part=str(part), name=name, file=file)
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def run_directories(path) -> list[Path]:
    """``path`` if it is a run directory (has meta.json), else its subdirectories that are (a case with
    branches: prepare and one per branch), in name order."""
    path = Path(path)
    if (path / "meta.json").exists():
        return [path]
    return sorted(d for d in path.iterdir() if (d / "meta.json").exists()) if path.is_dir() else []
