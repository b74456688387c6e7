"""LIGGGHTS-specific tests: the golden deck and meshes, the deck's effect blocks, pair values,
servo gain, mesh strips and start state; the wall motions only LIGGGHTS refuses; its MPI profile;
the reader's LIGGGHTS-only checks on the committed output; a rolling disc on a frictional floor
(only LIGGGHTS maps wall friction) and an MPI run against the serial one. Everything asked of every
engine (refusals, errors, same-start runs, readers, stages, the 46-disc compression) is in
tests/test_adapter_conformance.py."""
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from adapters.liggghts import (HUGE_TARGET, STRIP_DIAMETERS, LiggghtsAdapter, LiggghtsProfile, deck, read_liggghts,
                               start_state)
from reference_dem.case import case_from_dict, load_case
from reference_dem.engine import run_case
from reference_dem.errors import CaseError, EngineMissingError, ResultError, UnsupportedEffectError
from reference_dem.results import load_run
from tests.engine_cases import biaxial_branch, head_on, oblique, on_floor, read_committed
from tests.helpers import require

HERE = Path(__file__).parent
ROOT = HERE.parent
# Tolerances, measured with the Debian liggghts 3.8.0 (the values found are in the comments).
# A disc sliding then rolling on a frictional floor (the same lever R - overlap/2 as ours): measured
# 6e-15 of the largest value in the particles, 5e-13 of the largest fn in the contact forces. Held to 1e-10.
RTOL_ROLLING = 1e-10
RTOL_STATIC = 1e-9
# MPI (np 2) against serial, 46 discs deposited for 0.2 s: measured 0 difference (the summation
# order did not change here; it may on other machines). Held to 1e-6 m in position and 1e-3 of the
# largest kinetic energy: far below the scatter of a deposit, far above round-off.
ATOL_MPI_POSITION = 1e-6
RTOL_MPI_KE = 1e-3


def case(d):
    return case_from_dict(d)


# ----------------------------------------------------------------------------- template (no LIGGGHTS needed)
def test_golden_deck_and_meshes_for_the_disc_on_floor():
    files = deck(case(on_floor()))
    golden = HERE / "golden" / "liggghts_on_floor"
    if not golden.exists():                      # first run writes it; review and commit
        golden.mkdir(parents=True)
        for name, text in files.items():
            (golden / name).write_text(text)
    assert sorted(files) == sorted(p.name for p in golden.iterdir())
    for name, text in files.items():
        assert text == (golden / name).read_text(), name


def test_blocks_absent_when_the_case_lacks_the_effect():
    d = deck(case(head_on()))                    # no gravity, no friction, no walls, no servo
    s = d["in.deck"]
    assert "fix grav" not in s and "gravity" not in s.split("# integration")[0].split("# contact")[1]
    assert "wall/gran" not in s and "mesh" not in s and "servo" not in s and "move/mesh" not in s
    assert "# no tangential_spring: kt 0" in s and "# no tangential force at all: mu 0" in s
    assert "limitForce on" in s and sorted(d) == ["discs.data", "in.deck"]
    s2 = deck(case(oblique()))["in.deck"]
    assert "fix grav" not in s2 and "wall/gran" not in s2 and "# coulomb: mu = tan(phi)" in s2
    s3 = deck(biaxial_branch())["in.deck"]
    assert "fix grav all gravity 9.81 vector 0.0 -1.0 0.0" in s3
    assert s3.count("mesh/surface/stress/servo") == 2 and "move/mesh mesh w3 linear/variable" in s3


def test_pair_values_and_mass_follow_the_case():
    c = case(oblique())
    s = deck(c)["in.deck"]
    assert "kn peratomtypepair 2 10000.0 10000.0 10000.0 10000.0" in s
    assert "gamman_abs peratomtypepair 2 5.0 5.0 5.0 5.0" in s          # beta Kn
    assert "gammat_abs peratomtypepair 2 2.5 2.5 2.5 2.5" in s          # beta Kt
    mu = math.tan(math.radians(15.0))
    assert f"coefficientFriction peratomtypepair 2 {mu!r} 0.0 0.0 0.0" in s   # C4: frictionless walls
    data = deck(c)["discs.data"].split("Atoms")[1].split("Velocities")[0].split()
    diameter, density = float(data[2]), float(data[3])
    # LIGGGHTS' 2D mass is pi r^2 density: with density = rho t it is C1's rho pi R^2 t
    assert math.pi * (diameter / 2) ** 2 * density == pytest.approx(c.mass()[0], rel=1e-15)


def test_servo_gain_is_converted_from_c11():
    s = deck(biaxial_branch())["in.deck"]
    # C11: G = 0.01 m/(s N), F_t = 20 N, v_max = 0.1 m/s -> kp = G F_t / vel_max = 2
    assert "axis 1.0 0.0 0.0 vel_max 0.1 target_val 20.0 kp 2.0" in s
    assert "axis -1.0 -0.0 0.0 vel_max 0.1 target_val 20.0 kp 2.0" in s or \
           "axis -1.0 0.0 0.0 vel_max 0.1 target_val 20.0 kp 2.0" in s
    assert HUGE_TARGET == 2.0 ** 996


def test_meshes_are_strips_inside_the_box():
    c = biaxial_branch()
    files = deck(c)
    head = files["discs.data"].splitlines()
    box = [tuple(map(float, ln.split()[:2])) for ln in head if ln.endswith(("xlo xhi", "ylo yhi", "zlo zhi"))]
    dmax = 2 * float(c.particles.r.max())
    for name in (n for n in files if n.endswith(".stl")):
        verts = np.array([list(map(float, ln.split()[1:])) for ln in files[name].splitlines()
                          if ln.strip().startswith("vertex")]).reshape(-1, 3, 3)
        assert len(verts) >= 4, name                              # at least two strips of two triangles
        for (lo, hi), k in zip(box, range(3)):
            assert verts[:, :, k].min() > lo and verts[:, :, k].max() < hi, name
        edges = np.linalg.norm(verts[:, [1, 2, 0]] - verts, axis=2)
        along = np.max(np.ptp(verts[:, :, :2], axis=1), axis=1)   # in-plane extent of each triangle
        assert along.max() <= STRIP_DIAMETERS * dmax * (1 + 1e-12), name
        assert edges.max() < 0.5 * (box[0][1] - box[0][0]), name


def test_start_state_lands_on_the_reference_start():
    c = case(oblique())
    x, v, w, _ = start_state(c)
    # no contact at t = -dt: LIGGGHTS' first half kick is free flight, v_L = v(-dt/2) = v(0)
    assert np.allclose(x + c.dt * v, np.column_stack([c.particles.x, c.particles.y]), rtol=0, atol=1e-17)
    assert np.array_equal(v[:, 0], c.particles.vx)


def _with_top(motions, top_motion=None):
    d = on_floor()
    d["walls"].append({"name": "top", "point": [0.0, 0.05], "normal": [0.0, -1.0], **(top_motion or {})})
    d["stages"] = [{"name": f"s{k}", "duration": 0.01, "walls": {"top": m}} for k, m in enumerate(motions)]
    return d


@pytest.mark.parametrize("d, effect", [
    (_with_top([{"motion": "velocity", "velocity": [0.01, 0.0]}]), "velocity"),
    (_with_top([{"motion": "servo", "target_force": 1.0, "gain": 0.01, "v_max": 0.1,
                 "target_scale": ["bottom", "top", "bottom", "top"]}]), "target_scale"),
    (_with_top([{"motion": "servo", "target_force": 1.0, "gain": 0.01, "v_max": 0.1},
                {"motion": "servo", "target_force": 1.0, "gain": 0.01, "v_max": 0.05}]), "v_max"),
    (_with_top([{"motion": "velocity", "velocity": [0.0, -0.2]},
                {"motion": "servo", "target_force": 1.0, "gain": 0.01, "v_max": 0.1}]), "velocity"),
    (_with_top([{"motion": "velocity", "velocity": [0.0, -300.0]}]), "speed"),
])
def test_wall_motions_liggghts_cannot_hold_are_refused(d, effect):
    with pytest.raises(UnsupportedEffectError) as e:
        LiggghtsAdapter().check(case(d))
    assert "liggghts" in str(e.value) and effect in str(e.value)


def test_tension_allowed_without_a_slip_law_is_limitforce_off():
    d = head_on()
    d["effects"]["normal_spring"]["tension"] = "allow"
    s = deck(case(d))["in.deck"]
    assert "limitForce off" in s and "limitForce on" not in s


def test_frictional_walls_are_accepted():
    d = on_floor()                               # LIGGGHTS' wall lever is R - overlap/2, as ours
    d["effects"]["coulomb"]["wall_phi_deg"] = 20.0
    LiggghtsAdapter().check(case(d))
    mu = math.tan(math.radians(20.0))
    assert f"{mu!r} {mu!r} {mu!r}" in deck(case(d))["in.deck"]


def test_missing_mpirun_says_how_to_install(monkeypatch):
    require("liggghts")
    real = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None if name == "mpirun" else real(name, *a, **k))
    with pytest.raises(EngineMissingError, match="openmpi-bin"):
        LiggghtsProfile(2).which()
    LiggghtsProfile().which()                    # serial runs do not need it


def test_np_option_reaches_the_profile():
    prof = LiggghtsAdapter().profile(np="2", timeout_s=5.0)
    assert prof.prefix[0] == "mpirun" and prof.prefix[prof.prefix.index("-np") + 1] == "2"
    assert prof.env["OMPI_ALLOW_RUN_AS_ROOT"] == "1" and prof.timeout_s == 5.0
    assert "mpirun" not in LiggghtsAdapter().profile().prefix
    for bad in ("0", "two", "1.5"):
        with pytest.raises(CaseError, match="np"):
            LiggghtsAdapter().profile(np=bad)


# ----------------------------------------------------------------------------- reader (committed output)
def test_reader_takes_the_version_and_the_snapshot_labels_from_the_log(tmp_path):
    _, run = read_committed("liggghts", "liggghts_on_floor", tmp_path)
    assert run.meta["engine"]["version"].startswith("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0")
    assert list(run.snapshots.label) == ["initial", "periodic", "periodic", "periodic", "end of run"]


def test_reader_refuses_inconsistent_output(tmp_path):
    src = HERE / "data" / "liggghts_on_floor"
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    text = (eng / "lig_particles.dump").read_text()
    (eng / "lig_particles.dump").write_text(text[:text.rindex("ITEM: TIMESTEP")])
    with pytest.raises(ResultError, match="inconsistent"):
        read_liggghts(load_case(src / "case.toml"), eng, tmp_path, {})


# ----------------------------------------------------------------------------- live
def test_live_disc_rolling_on_a_frictional_floor_agrees_with_the_reference(tmp_path):
    require("liggghts")
    d = on_floor()
    d["effects"]["coulomb"]["wall_phi_deg"] = 20.0      # frictional floor: same lever R - overlap/2
    d["particles"]["list"][0].update(vx=0.2, omega=-5.0)      # slides, then rolls
    d["output"]["snapshot_every"] = 250
    run_case(case(d), tmp_path / "ref")
    LiggghtsAdapter().run(case(d), tmp_path / "lig")
    r, y = load_run(tmp_path / "ref"), load_run(tmp_path / "lig")
    m = 2650.0 * math.pi * 0.01 ** 2 * 0.01
    for run in (r, y):
        _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
        assert cons.overlap.iloc[0] == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
        assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)
    for col in ("x", "y", "vx", "omega"):
        scale = float(np.abs(r.particles[col]).max())
        assert np.max(np.abs(r.particles[col] - y.particles[col])) <= RTOL_ROLLING * scale, col
    mc = r.contacts.merge(y.contacts, on=["snapshot", "i", "j"], suffixes=("_r", "_l"))
    assert len(mc) == len(r.contacts) and float(np.abs(mc.ft_r).max()) > 0.01   # the floor carried friction
    for col in ("fn", "ft"):
        assert np.max(np.abs(mc[col + "_r"] - mc[col + "_l"])) <= RTOL_ROLLING * float(mc.fn_r.max()), col


def test_live_mpi_run_agrees_with_serial(tmp_path):
    require("liggghts")
    require("mpirun")
    c = load_case(ROOT / "cases" / "deposit46.toml", ["stages.deposition.duration=0.2",
                                                       "output.snapshot_every=1000"])
    LiggghtsAdapter().run(c, tmp_path / "np1")
    meta = LiggghtsAdapter().run(c, tmp_path / "np2", np="2")[c.name]
    assert meta["engine_run"]["command"][:4] == ["mpirun", "--allow-run-as-root", "-np", "2"] or \
        meta["engine_run"]["command"][:3] == ["mpirun", "-np", "2"]
    a, b = load_run(tmp_path / "np1"), load_run(tmp_path / "np2")
    assert len(a.snapshots) == len(b.snapshots) >= 3
    pa, ca = a.snapshot(int(a.snapshots.snapshot.iloc[-1]))
    pb, cb = b.snapshot(int(b.snapshots.snapshot.iloc[-1]))
    assert np.max(np.hypot(pa.x - pb.x, pa.y - pb.y)) <= ATOL_MPI_POSITION
    assert abs(len(ca) - len(cb)) <= 2 and len(ca) > 40
    ke = a.series.e_kin_trans.to_numpy()
    assert np.max(np.abs(ke - b.series.e_kin_trans.to_numpy())) <= RTOL_MPI_KE * ke.max()
