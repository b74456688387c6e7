"""ParaView output (``crossdem.paraview``): every file of ``crossdem run``'s vtk/ and run.pvd read back
with the vtk package and with meshio and held to particles.csv, contacts.csv and series.csv; the disc
loads checked against the motion they cause; ``crossdem vtk`` and the pvpython script.

Runs: a small box on the reference (a disc sliding on a frictional floor, a stack of two at rest:
disc-disc and disc-wall contacts, sliding and sticking), the same box on LIGGGHTS, and biaxial46 with
0.05 s compressions (a case with branches: three run directories).
"""
import ast
import json
import os
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from crossdem import paraview
from crossdem.cli import main
from reference_dem.results import load_run
from tests.helpers import require

BIAXIAL = Path(__file__).resolve().parent.parent / "cases" / "biaxial46.toml"
SHORT = ["--set", "branches.phi30.stages.compression.duration=0.05",
         "--set", "branches.phi15.stages.compression.duration=0.05"]
R, RHO, T, G, KN = 0.010, 2650.0, 0.01, 9.81, 1.0e4
MASS = RHO * np.pi * R ** 2 * T
DELTA = MASS * G / KN                      # static overlap of one disc on the floor
BOX = f"""
[case]
name = "paraview_box"
[geometry]
thickness = {T!r}
[material]
density = {RHO!r}
[particles]
overlap_tolerance = 2.0e-3
list = [
  {{ x = 0.0, y = {R - DELTA!r}, r = {R!r}, vx = 0.5 }},
  {{ x = 0.06, y = {R - 2 * DELTA!r}, r = {R!r} }},
  {{ x = 0.06, y = {3 * R - 3 * DELTA!r}, r = {R!r} }},
]
[[walls]]
name = "bottom"
point = [0.0, 0.0]
normal = [0.0, 1.0]
[[walls]]
name = "left"
point = [-0.03, 0.0]
normal = [1.0, 0.0]
[[walls]]
name = "right"
point = [0.1, 0.0]
normal = [-1.0, 0.0]
[effects.gravity]
g = {G!r}
[effects.normal_spring]
kn = {KN!r}
[effects.tangential_spring]
kt = 5.0e3
lever = "contact_point"
[effects.dashpots]
beta = 5.0e-4
[effects.coulomb]
phi_deg = 30.0
wall_phi_deg = 30.0
[time]
dt = 1.0e-5
[output]
series_every = 100
snapshot_every = 500
[[stages]]
name = "slide"
duration = 0.05
"""
# While the disc slides its friction force is constant (it rests at its static overlap), so the
# finite differences of v and omega match F/m and M/I: measured 2.6e-13; the lever R instead of
# R - overlap/2 would be off by 4.1e-4.
RTOL_SLIDING_LOAD = 1e-9


# ----------------------------------------------------------------------------- reading back
def read_pvd(run_dir: Path) -> list[dict]:
    root = ET.parse(run_dir / paraview.PVD_NAME).getroot()
    assert root.get("type") == "Collection"
    return [ds.attrib for ds in root.iter("DataSet")]


def read_vtk(path: Path) -> dict:
    """Points, cell types, connectivity and the point, cell and field arrays, with the vtk package."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader
    r = vtkXMLUnstructuredGridReader()
    r.SetFileName(str(path))
    r.Update()
    assert r.GetErrorCode() == 0, path
    g = r.GetOutput()

    def arrays(data):
        return {data.GetArrayName(k): vtk_to_numpy(data.GetArray(k)) for k in range(data.GetNumberOfArrays())}
    pts = vtk_to_numpy(g.GetPoints().GetData()) if g.GetNumberOfPoints() else np.zeros((0, 3))
    return {"points": pts, "types": [g.GetCellType(c) for c in range(g.GetNumberOfCells())],
            "conn": vtk_to_numpy(g.GetCells().GetConnectivityArray()), "point": arrays(g.GetPointData()),
            "cell": arrays(g.GetCellData()), "field": arrays(g.GetFieldData())}


def check_meshio(path: Path, got: dict) -> None:
    """meshio reads the same points, cells and arrays (it cannot read a grid without cells: vtk only)."""
    import meshio
    if not got["types"]:
        return
    m = meshio.read(path)
    assert np.array_equal(m.points, got["points"])
    kind = {paraview.VTK_VERTEX: "vertex", paraview.VTK_LINE: "line"}[got["types"][0]]
    assert [(c.type, len(c.data)) for c in m.cells] == [(kind, len(got["types"]))]
    assert np.array_equal(m.cells[0].data.ravel(), got["conn"])
    for name, a in got["point"].items():
        assert np.array_equal(m.point_data[name], a, equal_nan=True), name
    for name, a in got["cell"].items():
        assert np.array_equal(m.cell_data[name][0], a, equal_nan=True), name
    for name, a in got["field"].items():
        assert np.array_equal(m.field_data[name], a), name


def written(run) -> pd.DataFrame:
    """The snapshots that have files: a time snapshotted twice (periodic and stage end) once, the later."""
    return run.snapshots.drop_duplicates("t", keep="last")


def check_run(run_dir: Path) -> dict:
    """Every file of the run against its CSVs; returns {snapshot: {part: arrays}}."""
    run = load_run(run_dir)
    entries = read_pvd(run_dir)
    times = list(dict.fromkeys(float(t) for t in run.snapshots.t))
    assert len(entries) == 3 * len(times)
    assert [float(e["timestep"]) for e in entries] == [t for t in times for _ in paraview.PARTS]
    assert [e["name"] for e in entries] == list(paraview.PARTS) * len(times)
    assert [int(e["part"]) for e in entries] == [0, 1, 2] * len(times)
    assert sorted(p.name for p in (run_dir / "vtk").iterdir()) == sorted(Path(e["file"]).name for e in entries)
    names = [w["name"] for w in run.meta["walls"]]
    out = {}
    for snap in written(run).itertuples(index=False):
        k = int(snap.snapshot)
        parts, cons = run.snapshot(k)
        got = {part: read_vtk(run_dir / "vtk" / f"{part}_{k:04d}.vtu") for part in paraview.PARTS}
        for part, g in got.items():
            check_meshio(run_dir / "vtk" / f"{part}_{k:04d}.vtu", g)
            assert g["field"]["TimeValue"].tolist() == [snap.t] and g["field"]["step"].tolist() == [snap.step]
        d, c, w = got["discs"], got["contacts"], got["walls"]
        # discs: one vertex per row of particles.csv, the CSV's values exactly
        assert d["types"] == [paraview.VTK_VERTEX] * len(parts) and d["conn"].tolist() == list(range(len(parts)))
        assert np.array_equal(d["points"], np.column_stack([parts.x, parts.y, np.zeros(len(parts))]))
        for name, col in (("id", "id"), ("radius", "r"), ("spin", "omega"), ("theta", "theta")):
            assert np.array_equal(d["point"][name], parts[col].to_numpy(), equal_nan=True), name
        assert np.array_equal(d["point"]["velocity"][:, :2], parts[["vx", "vy"]].to_numpy())
        assert not d["point"]["velocity"][:, 2].any() and not d["point"]["force"][:, 2].any()
        # contacts: one line per row of contacts.csv (zero-force and disc-wall rows too), own points
        assert c["types"] == [paraview.VTK_LINE] * len(cons) and c["conn"].tolist() == list(range(2 * len(cons)))
        for name in ("i", "j", "fn", "ft", "overlap"):
            assert np.array_equal(c["cell"][name], cons[name].to_numpy()), name
        assert np.array_equal(c["cell"]["normal"][:, :2], cons[["nx", "ny"]].to_numpy())
        xy = parts.set_index("id")[["x", "y"]]
        ends = c["points"].reshape(-1, 2, 3)
        assert np.array_equal(ends[:, 0, :2], xy.loc[cons.i].to_numpy())
        pair = cons.j.to_numpy() >= 0
        assert np.array_equal(ends[pair, 1, :2], xy.loc[cons.j[pair]].to_numpy())
        srow = run.series[run.series.step == snap.step].iloc[0]
        drawn = w["points"].reshape(-1, 2, 3)[:, :, :2]
        for m in np.flatnonzero(~pair):                          # a wall line ends on the wall
            k_w = -int(cons.j[m]) - 1
            wall = run.meta["walls"][k_w]
            p = np.array([srow[f"wall_{wall['name']}_x"], srow[f"wall_{wall['name']}_y"]])
            if wall.get("shape", "plane") == "segment":          # on the segment drawn (interior or end point)
                assert distance_to_segment(ends[m, 1, :2], *drawn[k_w]) < 1e-12 * R
            else:
                assert abs((ends[m, 1, :2] - p) @ np.asarray(wall["normal"])) < 1e-12 * R
        # walls: one line per wall of meta.walls, on the wall line (a segment: from its point, as long as it is),
        # the series' force
        assert w["types"] == [paraview.VTK_LINE] * len(names)
        assert w["cell"]["name_index"].tolist() == list(range(len(names)))
        for k_w, (name, wall) in enumerate(zip(names, run.meta["walls"])):
            p = np.array([srow[f"wall_{name}_x"], srow[f"wall_{name}_y"]])
            assert w["cell"]["force"][k_w].tolist() == [srow[f"wall_{name}_fx"], srow[f"wall_{name}_fy"], 0.0]
            seg = drawn[k_w]
            if wall.get("shape", "plane") == "segment":
                length = np.linalg.norm(np.subtract(wall["end"], wall["point"]))
                assert seg[0].tolist() == p.tolist() and abs(np.linalg.norm(seg[1] - seg[0]) - length) < 1e-15
            else:
                assert np.allclose((seg - p) @ np.asarray(wall["normal"]), 0.0, atol=1e-15)
            assert np.linalg.norm(seg[1] - seg[0]) > 0
        out[k] = got
    return out


def distance_to_segment(q, a, b) -> float:
    t = np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(q - (a + t * (b - a))))


# ----------------------------------------------------------------------------- the runs
@pytest.fixture(scope="module")
def box_case(tmp_path_factory):
    path = tmp_path_factory.mktemp("case") / "paraview_box.toml"
    path.write_text(BOX)
    return path


@pytest.fixture(scope="module")
def box(box_case, tmp_path_factory):
    out = tmp_path_factory.mktemp("box")
    assert main(["run", str(box_case), "--out", str(out), "--quiet"]) == 0
    return out


def test_every_file_of_a_reference_run_reads_back_as_its_csvs(box):
    got = check_run(box)
    run = load_run(box)
    walls = run.contacts[run.contacts.j < 0]
    assert len(walls) and len(run.contacts[run.contacts.j >= 0]), "the box has disc-wall and disc-disc contacts"
    flags = np.concatenate([g["contacts"]["cell"]["sliding"] for g in got.values()])
    assert flags.any() and not flags.all(), "the box has sliding and sticking contacts"


def test_disc_loads_are_the_contact_forces_and_obey_newtons_third_law(box):
    run = load_run(box)
    for snap in written(run).itertuples(index=False):
        k = int(snap.snapshot)
        parts, cons = run.snapshot(k)
        d = read_vtk(box / "vtk" / f"discs_{k:04d}.vtu")["point"]
        srow = run.series[run.series.step == snap.step].iloc[0]
        on_walls = sum(np.array([srow[f"wall_{name}_fx"], srow[f"wall_{name}_fy"]])
                       for name in (w["name"] for w in run.meta["walls"]))
        assert np.allclose(d["force"][:, :2].sum(axis=0), -on_walls, rtol=0, atol=1e-12)
        n_w = np.bincount(cons.i, minlength=len(parts)) + np.bincount(cons.j[cons.j >= 0], minlength=len(parts))
        assert d["n_contacts"].tolist() == n_w.tolist()
    d = read_vtk(box / "vtk" / f"discs_{len(run.snapshots) - 1:04d}.vtu")["point"]
    assert d["coordination"].tolist() == [1, 2, 1]          # at the end: floor; floor + disc above; disc below
    for disc in (1, 2):                                      # the stack at rest carries its weight
        assert d["force"][disc, :2] == pytest.approx([0.0, MASS * G], rel=1e-6, abs=1e-9)


def test_force_and_torque_of_the_sliding_disc_give_its_change_of_velocity_and_spin(box):
    """While it slides the disc's friction is constant: dv = F dt / m and domega = M dt / I between two
    snapshots, with M = -(R - overlap/2) ft (lever contact_point) < 0: it spins up clockwise."""
    run = load_run(box)
    inertia = MASS * R ** 2 / 2
    rows = []
    for k in written(run).snapshot:
        d = read_vtk(box / "vtk" / f"discs_{k:04d}.vtu")
        c = read_vtk(box / "vtk" / f"contacts_{k:04d}.vtu")["cell"]
        mine = c["i"] == 0
        rows.append((float(run.snapshots.t[k]), d["point"]["velocity"][0, 0], d["point"]["spin"][0],
                     d["point"]["force"][0, 0], d["point"]["torque"][0], bool(c["sliding"][mine].all())))
    rows = pd.DataFrame(rows, columns=["t", "vx", "omega", "fx", "torque", "sliding"])
    slide = rows[rows.sliding]
    assert len(slide) >= 4 and not rows.sliding.iloc[-1]          # slip ends at ~0.029 s, then it rolls
    assert (slide.torque < 0).all() and (slide.fx < 0).all()
    for a, b in zip(slide.index[1:-1], slide.index[2:]):          # the first interval holds the onset
        dt = rows.t[b] - rows.t[a]
        assert rows.vx[b] - rows.vx[a] == pytest.approx(rows.fx[a] * dt / MASS, rel=RTOL_SLIDING_LOAD)
        assert rows.omega[b] - rows.omega[a] == pytest.approx(rows.torque[a] * dt / inertia, rel=RTOL_SLIDING_LOAD)


def test_sliding_flags_follow_the_cases_coulomb_law():
    cons = pd.DataFrame({"i": [0, 0, 0, 0], "j": [1, 1, -1, 1], "nx": [1.0] * 4, "ny": [0.0] * 4,
                         "fn": [1.0, 1.0, 1.0, 0.0], "ft": [0.5, 0.5 * (1 - 1e-12), 0.2, 0.0], "overlap": [0.0] * 4})
    law = {"coulomb": {"phi_deg": float(np.degrees(np.arctan(0.5))), "cohesion": 0.0,
                       "wall_phi_deg": float(np.degrees(np.arctan(0.3))), "wall_cohesion": 0.0}}
    assert paraview.sliding_flags(cons, law).tolist() == [1, 1, 0, 0]      # no force: never sliding
    law["coulomb"]["wall_phi_deg"] = float(np.degrees(np.arctan(0.2)))      # the wall contact at its cap
    assert paraview.sliding_flags(cons, law).tolist() == [1, 1, 1, 0]
    law["coulomb"]["cohesion"] = 0.1                                         # pairs' cap 0.5 + 0.1
    assert paraview.sliding_flags(cons, law).tolist() == [0, 0, 1, 0]
    assert paraview.sliding_flags(cons, {"normal_spring": {"kn": 1.0}}).tolist() == [0, 0, 0, 0]


def test_crossdem_vtk_rewrites_the_same_bytes_and_removes_stale_files(box, tmp_path, capsys):
    copy = tmp_path / "box"
    shutil.copytree(box, copy)
    before = {p.name: p.read_bytes() for p in (copy / "vtk").iterdir()}
    (copy / "vtk" / "discs_9999.vtu").write_text("stale")
    (copy / "vtk" / "particles_0000.vtk").write_text("# vtk DataFile Version 3.0")   # the legacy writer's
    (copy / "run.pvd").unlink()
    assert main(["vtk", str(copy)]) == 0
    assert "run.pvd" in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in (copy / "vtk").iterdir()} == before
    assert (copy / "run.pvd").read_text() == (box / "run.pvd").read_text()
    assert main(["vtk", str(tmp_path / "nothing")]) == 2
    assert main(["vtk"]) == 2
    meta = (copy / "meta.json").read_text()
    (copy / "meta.json").write_text(meta.replace('"status": "complete"', '"status": "failed"'))
    assert main(["vtk", str(copy)]) == 2                           # a failed run only when asked for
    assert main(["vtk", str(copy), "--incomplete"]) == 0


def test_the_pvpython_script_is_written_and_is_python(tmp_path):
    script = tmp_path / "fig4.py"
    assert main(["vtk", "--pvpython-script", str(script)]) == 0
    from crossdem import paraview_state
    text = script.read_text()
    ast.parse(text)
    assert "def main" in text and "paraview" in text
    args = paraview_state.parse(["run.pvd", "--png", "x.png", "--time", "0.1"])
    assert (args.pvd, args.png, args.time) == ("run.pvd", "x.png", "0.1")


def test_pvpython_renders_fig4_from_the_pvd(box, tmp_path):
    """ParaView itself opens the run's .pvd and draws Fig. 4 (Debian's paraview and python3-paraview, which
    setup.sh installs; skipped on a developer machine without them, a failure under CI=true)."""
    pvpython = require("pvpython", "python3-paraview")
    script, png = tmp_path / "fig4.py", tmp_path / "fig4.png"
    assert main(["vtk", "--pvpython-script", str(script)]) == 0
    # Debian's build renders through X even off screen: without a display, under xvfb-run; its search for a
    # free display starts at a number of this process's own (-n), so that two test processes at once do not
    # both take :99 (xvfb-run -a's default) before either has locked it
    xvfb = ([] if os.environ.get("DISPLAY")
            else [require("xvfb-run", "xvfb"), "-a", "-n", str(100 + os.getpid() % 800)])
    p = subprocess.run([*xvfb, pvpython, "--force-offscreen-rendering", str(script), str(box / "run.pvd"),
                        "--png", str(png), "--time", "0.01"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    from matplotlib.image import imread
    img = imread(png)[..., :3]
    dark = (img.max(axis=2) < 0.2).mean()               # the force chains' tubes (black)
    coloured = (img.std(axis=2) > 0.15).mean()          # the discs, coloured by speed
    assert 0.001 < dark < 0.2 and coloured > 0.02, (dark, coloured)


def test_a_case_with_branches_gets_the_files_in_every_run_directory(tmp_path):
    out = tmp_path / "biaxial"
    assert main(["run", str(BIAXIAL), "--out", str(out), "--quiet", *SHORT]) == 0
    for name in ("prepare", "phi30", "phi15"):
        check_run(out / name)
    assert not list(out.glob("**/*.vtk")), "the legacy VTK files are gone"
    assert (out / "fig4_force_chains_phi30.png").exists() and (out / "summary.json").exists()
    assert paraview.run_directories(out) == [out / "phi15", out / "phi30", out / "prepare"]


def test_a_liggghts_run_gets_its_files_too(box_case, tmp_path):
    require("liggghts")
    out = tmp_path / "lig"
    assert main(["run", str(box_case), "--engine", "liggghts", "--out", str(out), "--quiet"]) == 0
    got = check_run(out)
    assert load_run(out).meta["engine"]["name"] == "liggghts"
    assert any((g["contacts"]["cell"]["j"] < 0).any() for g in got.values())


def test_segment_walls_are_drawn_between_their_end_points_where_the_run_has_them(tmp_path):
    """A paddle turning, then moving, a slider moving, then turning (tests/test_engine_state_walls.py's case):
    at each stage's end the wall cells run from the point to the end of the reference's own state file (which
    turns the segment step by step; the drawing turns it once by the series' angle: 1.1e-15 m measured)."""
    from adapters import run_into
    from reference_dem.case import load_case
    from tests.test_engine_state_walls import CASE
    path = tmp_path / "state_walls.toml"
    path.write_text(CASE)
    out = tmp_path / "run"
    run_into("reference", load_case(path), out)
    for name, stages in (("prepare", ("turn", "swap")), ("on", ("on",))):
        paraview.write_run(out / name)
        got = check_run(out / name)
        run = load_run(out / name)
        assert any((g["contacts"]["cell"]["j"] == -2).any() for g in got.values())    # a disc on the paddle
        for stage in stages:
            k = int(run.snapshots[run.snapshots.label == f"end of {stage}"].snapshot.iloc[-1])
            walls = json.loads((out / name / f"state_{stage}.json").read_text())["walls"]
            seg = got[k]["walls"]["points"].reshape(-1, 2, 3)[:, :, :2]
            for k_w, wall in enumerate(walls):
                if wall["shape"] == "segment":
                    assert np.abs(seg[k_w] - [wall["point"], wall["end"]]).max() < 1e-14, (stage, wall["name"])


# ----------------------------------------------------------------------------- two cores
def test_a_write_shared_by_two_processes_gives_the_bytes_of_one(box, tmp_path, monkeypatch):
    """From SPLIT_AT snapshots on, write_run shares a run's snapshots between two processes
    (figures.on_two_cores); every file is the one a single process writes (CROSSDEM_THREADS = 1)."""
    one, two = tmp_path / "one", tmp_path / "two"
    shutil.copytree(box, one)
    shutil.copytree(box, two)
    monkeypatch.setattr(paraview, "SPLIT_AT", 2)
    assert len(load_run(box).snapshots) >= 2
    monkeypatch.setenv("CROSSDEM_THREADS", "1")
    paraview.write_run(one)
    monkeypatch.setenv("CROSSDEM_THREADS", "2")
    paraview.write_run(two)
    files = sorted(p.name for p in (one / "vtk").iterdir())
    assert files == sorted(p.name for p in (two / "vtk").iterdir()) and len(files) >= 6
    for name in files:
        assert (one / "vtk" / name).read_bytes() == (two / "vtk" / name).read_bytes(), name
    assert (one / "run.pvd").read_bytes() == (two / "run.pvd").read_bytes()


def test_a_job_failing_on_the_other_core_raises_here_after_this_cores_jobs(tmp_path, monkeypatch):
    from crossdem.figures import on_two_cores
    monkeypatch.setenv("CROSSDEM_THREADS", "2")

    def boom():
        raise ValueError("boom in job 1")
    with pytest.raises((RuntimeError, ValueError), match="boom in job 1"):   # RuntimeError: it failed in the child
        on_two_cores([lambda: (tmp_path / "job0").write_text("0"), boom, lambda: (tmp_path / "job2").write_text("2")])
    assert (tmp_path / "job0").read_text() == "0"                       # this process's jobs ran
    on_two_cores([lambda k=k: (tmp_path / f"job{k}").write_text("ok") for k in range(3)])
    assert all((tmp_path / f"job{k}").read_text() == "ok" for k in range(3))
