"""LIGGGHTS adapter: golden deck and meshes, effect blocks, reader on committed output, refusals,
error contract, and live runs against the reference (LIGGGHTS installed; a failure, not a skip, in
CI): the two-disc and disc-on-floor cases, contact forces step by step, a multi-stage case, the
46-disc compression from the shared state, and an MPI run against the serial one."""
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import require  # noqa: E402
from engine_cases import CONTACT, FLOOR, FRICTION, _case, head_on, oblique, on_floor  # noqa: E402

from adapters import get_adapter  # noqa: E402
from adapters.liggghts import (HUGE_TARGET, STRIP_DIAMETERS, LiggghtsAdapter, LiggghtsProfile, deck,  # noqa: E402
                               read_liggghts, start_state)
from crossdem.cli import main  # noqa: E402
from reference_dem.case import case_from_dict, load_case  # noqa: E402
from reference_dem.engine import run_case  # noqa: E402
from reference_dem.errors import (CaseError, EngineFailedError, EngineMissingError, ResultError,  # noqa: E402
                                  UnsupportedEffectError)
from reference_dem.results import load_run  # noqa: E402

HERE = Path(__file__).parent
ROOT = HERE.parent
# Tolerances, measured with the Debian liggghts 3.8.0 (the values found are in the comments).
# Head-on collision: no history; LIGGGHTS starts one step early and lands on the reference's x(0),
# v(-dt/2) and F(0) exactly: measured 0 difference in x and v. Held to round-off.
RTOL_HEAD_ON = 1e-12
# Oblique impact, sliding throughout (phi 15): measured 1.4e-14 relative in omega, 2e-16 in the
# contact forces. Held to 1e-10.
RTOL_OBLIQUE = 1e-10
# Oblique impact that sticks (phi 50): LIGGGHTS projects the shear displacement onto the new
# tangent plane (its length shrinks by cos(dtheta) each step), the reference turns it exactly:
# measured 6e-6 of the largest tangential force, 2e-7 of the normal one. Held to 5e-5.
RTOL_CONTACT_STICK = 5e-5
RTOL_STATIC = 1e-9
# 46 discs from the shared state, first 0.05 s: measured max position difference 5.6e-10 m (phi 30)
# and 2.2e-9 m (phi 15); contact forces 7e-7 N and 3e-6 N (of about 11 N). Held to 2e-8 m and 5e-5 N.
ATOL_BIAXIAL_EARLY = 2e-8
ATOL_BIAXIAL_EARLY_FORCE = 5e-5
# Full compressions: the runs separate chaotically after about 0.3 s; measured peak stress ratios
# 2.961 vs 2.963 (phi 30) and 1.948 vs 1.948 (phi 15). Held to 5 % (a statistical agreement).
RTOL_BIAXIAL_PEAK = 0.05
# MPI (np 2) against serial, 46 discs deposited for 0.2 s: measured 0 difference (the summation
# order did not change here; it may on other machines). Held to 1e-6 m in position and 1e-3 of the
# largest kinetic energy: far below the scatter of a deposit, far above round-off.
ATOL_MPI_POSITION = 1e-6
RTOL_MPI_KE = 1e-3


def case(d):
    return case_from_dict(d)


def biaxial_branch():
    """The phi30 branch of biaxial46 from the case's own initial particles (for template tests)."""
    from reference_dem.case import branch_case, state_of_case
    c = load_case(ROOT / "cases" / "biaxial46.toml")
    return branch_case(c, c.branches[0], state_of_case(c))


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


def test_deck_is_deterministic():
    assert deck(case(oblique())) == deck(case(oblique()))
    assert deck(biaxial_branch()) == deck(biaxial_branch())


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


@pytest.mark.parametrize("edit, effect", [
    (lambda c: c["effects"]["coulomb"].update(cohesion=0.5), "cohesion"),
    (lambda c: c["effects"]["tangential_spring"].update(lever="radius"), "lever"),
    (lambda c: c["effects"]["normal_spring"].update(form="incremental"), "incremental"),
    (lambda c: c["effects"]["normal_spring"].update(tension="allow"), "tension"),
    (lambda c: c["effects"].pop("coulomb"), "tangential_spring without coulomb"),
])
def test_unsupported_effects_are_refused_before_writing(tmp_path, edit, effect):
    d = oblique()
    edit(d)
    out = tmp_path / "run"
    with pytest.raises(UnsupportedEffectError) as e:
        LiggghtsAdapter().run(case(d), out)
    assert "liggghts" in str(e.value) and effect in str(e.value)
    assert not out.exists()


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


def test_tilted_wall_is_refused():
    d = on_floor()
    d["walls"][0]["normal"] = [0.6, 0.8]
    d["walls"][0]["point"] = [-1.0, -1.0]
    with pytest.raises(UnsupportedEffectError, match="axis-aligned"):
        LiggghtsAdapter().check(case(d))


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


def test_cli_refuses_cohesion_with_status_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--engine", "liggghts", "--out", str(out),
               "--set", "effects.coulomb.cohesion=1.0"])
    assert rc == 2 and not out.exists()
    assert "cohesion" in capsys.readouterr().err


def test_missing_executable_says_how_to_install(monkeypatch):
    prof = LiggghtsProfile()
    prof.executable = "liggghts-not-installed-here"
    with pytest.raises(EngineMissingError, match="apt-get install liggghts"):
        prof.which()
    real = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name: None if name == "mpirun" else real(name))
    if real("liggghts"):
        with pytest.raises(EngineMissingError, match="openmpi-bin"):
            LiggghtsProfile(2).which()


def test_np_option_reaches_the_profile():
    prof = LiggghtsAdapter().profile(np="2", timeout_s=5.0)
    assert prof.prefix[0] == "mpirun" and prof.prefix[prof.prefix.index("-np") + 1] == "2"
    assert prof.env["OMPI_ALLOW_RUN_AS_ROOT"] == "1" and prof.timeout_s == 5.0
    assert "mpirun" not in LiggghtsAdapter().profile().prefix
    for bad in ("0", "two", "1.5"):
        with pytest.raises(CaseError, match="np"):
            LiggghtsAdapter().profile(np=bad)


def _bad_deck(text):
    def write_input(self, c, d, **o):
        (d / "in.deck").write_text(text)
        return ["-echo", "screen", "-in", "in.deck", "-log", "log.liggghts"]
    return write_input


def test_crashed_run_is_marked_failed_with_command_code_and_stderr(tmp_path, monkeypatch):
    require("liggghts")
    monkeypatch.setattr(LiggghtsAdapter, "write_input", _bad_deck("units si\nboom_command 1\n"))
    out = tmp_path / "run"
    with pytest.raises(EngineFailedError) as e:
        LiggghtsAdapter().run(case(head_on()), out)
    msg = str(e.value)
    assert "exit code" in msg and "boom_command" in msg and str(out / "engine") in msg and "in.deck" in msg
    assert json.loads((out / "meta.json").read_text())["status"] == "failed"
    with pytest.raises(ResultError):
        load_run(out)


def test_time_limit_is_a_failure(tmp_path, monkeypatch):
    require("liggghts")
    monkeypatch.setattr(LiggghtsAdapter, "write_input", _bad_deck("label a\nshell sleep 1\njump SELF a\n"))
    with pytest.raises(EngineFailedError, match="timed out"):
        LiggghtsAdapter().run(case(head_on()), tmp_path / "run", timeout_s=3)


# ----------------------------------------------------------------------------- reader (committed output)
def _read_committed(name, tmp_path):
    src = HERE / "data" / name
    c = load_case(src / "case.toml")
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    (tmp_path / "case.toml").write_text((src / "case.toml").read_text())
    meta = {"case_name": c.name, "thickness": c.thickness, "density": c.density,
            "walls": [{"name": w.name, "point": w.point, "normal": w.normal} for w in c.walls],
            "engine": {"name": "liggghts"}, "engine_run": {"wall_time_s": 1.0}}
    read_liggghts(c, eng, tmp_path, meta)
    return c, load_run(tmp_path)


def test_reader_converts_wall_contacts_to_our_convention(tmp_path):
    c, run = _read_committed("liggghts_on_floor", tmp_path)
    parts, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
    m = c.mass()[0]
    assert len(cons) == 1
    k = cons.iloc[0]
    assert k.i == 0 and k.j == -1                      # disc 0 against wall 0
    assert (k.nx, k.ny) == (0.0, -1.0)                 # from the disc towards the floor
    assert k.fn == pytest.approx(m * 9.81, rel=RTOL_STATIC)      # pushes the floor down with its weight
    assert k.overlap == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
    assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)
    assert run.meta["engine"]["version"].startswith("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0")
    assert list(run.snapshots.label) == ["initial", "periodic", "periodic", "periodic", "end of run"]


def test_reader_rebuilds_the_applied_contact_forces(tmp_path):
    c, run = _read_committed("liggghts_oblique", tmp_path)
    run_case(c, tmp_path / "ref")
    ref = load_run(tmp_path / "ref")
    assert len(run.contacts) > 5 and (run.contacts.i < run.contacts.j).all()
    m = ref.contacts.merge(run.contacts, on=["snapshot", "i", "j"], suffixes=("_r", "_l"))
    assert len(m) == len(ref.contacts) == len(run.contacts)
    for col in ("nx", "ny", "fn", "ft", "overlap"):
        scale = float(np.abs(m[col + "_r"]).max())
        assert np.max(np.abs(m[col + "_r"] - m[col + "_l"])) <= RTOL_OBLIQUE * scale, col
    live = m[m.fn_l > 0]
    assert np.all(np.abs(live.ft_l) <= math.tan(math.radians(15.0)) * live.fn_l * (1 + 1e-12))   # sliding
    assert np.allclose(run.particles.vx, ref.particles.vx, rtol=0, atol=1e-14)


def test_reader_refuses_unfinished_output(tmp_path):
    src = HERE / "data" / "liggghts_on_floor"
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    (eng / "lig_done.txt").unlink()
    with pytest.raises(ResultError, match="without finishing"):
        read_liggghts(load_case(src / "case.toml"), eng, tmp_path, {})


def test_reader_refuses_inconsistent_output(tmp_path):
    src = HERE / "data" / "liggghts_on_floor"
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    text = (eng / "lig_particles.dump").read_text()
    (eng / "lig_particles.dump").write_text(text[:text.rindex("ITEM: TIMESTEP")])
    with pytest.raises(ResultError, match="inconsistent"):
        read_liggghts(load_case(src / "case.toml"), eng, tmp_path, {})


def test_get_adapter_knows_liggghts():
    assert isinstance(get_adapter("liggghts"), LiggghtsAdapter)


# ----------------------------------------------------------------------------- live
def _both(d, tmp_path, **opts):
    c = case(d)
    run_case(c, tmp_path / "ref")
    LiggghtsAdapter().run(c, tmp_path / "lig", **opts)
    return load_run(tmp_path / "ref"), load_run(tmp_path / "lig")


def test_live_head_on_agrees_with_reference(tmp_path):
    require("liggghts")
    r, y = _both(head_on(), tmp_path)
    for a, b in ((r.particles, y.particles), (r.series, y.series)):
        assert len(a) == len(b)
    assert np.allclose(r.particles.x, y.particles.x, rtol=RTOL_HEAD_ON, atol=1e-15)
    assert np.allclose(r.particles.vx, y.particles.vx, rtol=RTOL_HEAD_ON, atol=1e-15)
    assert (r.series.n_contacts == y.series.n_contacts).all()
    assert y.meta["engine"]["version"].startswith("LIGGGHTS")


def test_live_oblique_impact_agrees_with_reference(tmp_path):
    require("liggghts")
    r, y = _both(oblique(), tmp_path)
    pr, py = r.particles, y.particles
    for col in ("x", "y", "vx", "vy", "omega"):
        scale = float(np.abs(pr[col]).max())
        assert np.max(np.abs(pr[col] - py[col])) <= RTOL_OBLIQUE * scale, col
    assert abs(pr.omega.iloc[-1]) > 1.0                # the impact really spun the discs


def test_live_sticking_contact_follows_the_reference_step_by_step(tmp_path):
    require("liggghts")
    d = oblique()
    d["effects"]["coulomb"]["phi_deg"] = 50.0           # sticks for most of the contact
    d["stages"][0]["duration"] = 0.004
    d["output"] = {"series_every": 1, "snapshot_every": 1}
    r, y = _both(d, tmp_path)
    m = r.contacts.merge(y.contacts, on=["snapshot", "i", "j"], suffixes=("_r", "_l"))
    assert len(m) == len(r.contacts) == len(y.contacts) >= 10
    stick = m[(m.fn_r > 0) & (np.abs(m.ft_r) < 0.99 * math.tan(math.radians(50.0)) * m.fn_r)]
    assert len(stick) >= 5
    for col in ("fn", "ft"):
        scale = float(np.abs(m[col + "_r"]).max())
        assert np.max(np.abs(m[col + "_r"] - m[col + "_l"])) <= RTOL_CONTACT_STICK * scale, col
    assert (r.series.n_contacts == y.series.n_contacts).all()


def test_live_disc_on_floor_matches_analytic(tmp_path):
    require("liggghts")
    d = on_floor()
    d["effects"]["coulomb"]["wall_phi_deg"] = 20.0      # frictional floor: same lever R - overlap/2
    d["particles"]["list"][0].update(vx=0.2, omega=-5.0)      # slides, then rolls
    d["output"]["snapshot_every"] = 250
    r, y = _both(d, tmp_path)
    m = 2650.0 * math.pi * 0.01 ** 2 * 0.01
    for run in (r, y):
        _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
        assert cons.overlap.iloc[0] == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
        assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)
    for col in ("x", "y", "vx", "omega"):
        scale = float(np.abs(r.particles[col]).max())
        assert np.max(np.abs(r.particles[col] - y.particles[col])) <= RTOL_OBLIQUE * scale, col
    mc = r.contacts.merge(y.contacts, on=["snapshot", "i", "j"], suffixes=("_r", "_l"))
    assert len(mc) == len(r.contacts) and float(np.abs(mc.ft_r).max()) > 0.01   # the floor carried friction
    for col in ("fn", "ft"):
        assert np.max(np.abs(mc[col + "_r"] - mc[col + "_l"])) <= RTOL_OBLIQUE * float(mc.fn_r.max()), col


def test_live_stages_end_where_the_reference_ends_them(tmp_path):
    """Four stages, every stop criterion, every wall motion. The servo-mesh top wall takes one step
    to follow a new motion in LIGGGHTS (its velocity is computed at the end of a step), so only the
    stage after a change of a servo wall's motion may end one check later."""
    require("liggghts")
    top = {"name": "top", "point": [0.0, 0.03], "normal": [0.0, -1.0]}
    d = _case("stages", [{"x": 0.0, "y": 0.0105, "r": 0.01}], {**CONTACT, **FRICTION, "gravity": {"g": 9.81}},
              walls=[FLOOR, top])
    d["output"] = {"series_every": 50, "snapshot_every": 0}
    d["specimen"] = {"axial": ["bottom", "top"], "lateral": ["bottom", "top"]}
    d["stages"] = [
        {"name": "settle", "duration": 0.2, "check_every": 100, "until": {"kinetic_energy_below": 1e-10}},
        {"name": "press", "duration": 0.5, "check_every": 10, "until": {"wall_force_above": {"top": 0.2}},
         "walls": {"top": {"motion": "velocity", "velocity": [0.0, -0.05]}}},
        {"name": "hold", "duration": 0.3, "check_every": 50, "until": {"servo_force_within": 0.01},
         "walls": {"top": {"motion": "servo", "target_force": 0.5, "gain": 0.01, "v_max": 0.05}}},
        {"name": "squeeze", "duration": 0.05, "check_every": 10, "until": {"axial_strain_above": 0.0002},
         "walls": {"top": {"motion": "velocity", "velocity": [0.0, -0.002]}}}]
    r, y = _both(d, tmp_path)
    rs, ys = r.meta["stages"], y.meta["stages"]
    assert [s["reason"] for s in rs] == [s["reason"] for s in ys]
    assert all(s["reason"].startswith("criteria met") for s in ys)
    assert [s["steps"] for s in rs[:3]] == [s["steps"] for s in ys[:3]]
    assert abs(rs[3]["steps"] - ys[3]["steps"]) <= d["stages"][3]["check_every"]
    assert list(r.snapshots.label) == list(y.snapshots.label)
    assert r.series.wall_top_fy.iloc[-2] == pytest.approx(y.series.wall_top_fy.iloc[-2], rel=1e-3)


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


@pytest.fixture(scope="module")
def biaxial_liggghts(tmp_path_factory):
    require("liggghts")
    out = tmp_path_factory.mktemp("biaxial_liggghts")
    assert main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--engine", "liggghts", "--out",
                 str(out / "lig"), "--quiet"]) == 0
    assert main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--out", str(out / "ref"), "--quiet"]) == 0
    return out


def test_live_biaxial_compression_follows_the_reference_step_for_step_early(biaxial_liggghts):
    for b in ("phi30", "phi15"):
        r, y = load_run(biaxial_liggghts / "ref" / b), load_run(biaxial_liggghts / "lig" / b)
        early = r.snapshots[r.snapshots.t <= 0.05 + 1e-12].snapshot
        assert len(early) >= 3
        for k in early:
            pr, cr = r.snapshot(int(k))
            py, cy = y.snapshot(int(k))
            assert np.max(np.hypot(pr.x - py.x, pr.y - py.y)) <= ATOL_BIAXIAL_EARLY, (b, int(k))
            m = cr.merge(cy, on=["i", "j"], suffixes=("_r", "_l"))
            assert len(m) == len(cr) == len(cy), (b, int(k))
            assert np.max(np.abs(m.fn_r - m.fn_l)) <= ATOL_BIAXIAL_EARLY_FORCE, (b, int(k))
            assert np.max(np.abs(m.ft_r - m.ft_l)) <= ATOL_BIAXIAL_EARLY_FORCE, (b, int(k))
        s1, s2 = r.series, y.series
        e = s1.t <= 0.05 + 1e-12
        for w in ("left", "right"):
            assert np.max(np.abs(s1[f"wall_{w}_x"][e] - s2[f"wall_{w}_x"][e])) <= ATOL_BIAXIAL_EARLY
            assert np.max(np.abs(s1[f"wall_{w}_fx"][e] - s2[f"wall_{w}_fx"][e])) <= 10 * ATOL_BIAXIAL_EARLY_FORCE


def test_live_biaxial_liggghts_run_yields_figures_and_summary(biaxial_liggghts):
    out = biaxial_liggghts / "lig"
    s = json.loads((out / "summary.json").read_text())
    ref = json.loads((biaxial_liggghts / "ref" / "summary.json").read_text())
    for b in ("phi30", "phi15"):
        assert s[b]["peak_stress_ratio"] > 1.0
        assert s[b]["peak_stress_ratio"] == pytest.approx(ref[b]["peak_stress_ratio"], rel=RTOL_BIAXIAL_PEAK)
    assert s["phi30"]["peak_stress_ratio"] > s["phi15"]["peak_stress_ratio"]
    run = load_run(out / "phi30")
    assert run.meta["engine"]["name"] == "liggghts" and run.meta["stages"][0]["reason"].startswith("criteria")
    for name in ("fig3_stress_strain.png", "fig4_force_chains_phi30.png", "fig5_contact_directions_phi15.png"):
        assert (out / name).stat().st_size > 10000


def test_version_query_leaves_no_log_file(tmp_path, monkeypatch):
    require("liggghts")
    monkeypatch.chdir(tmp_path)
    assert LiggghtsProfile().version().startswith("LIGGGHTS (Version")
    assert not (tmp_path / "log.liggghts").exists()
