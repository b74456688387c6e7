"""YADE adapter: golden script, effect blocks, reader on committed output, refusals, error
contract, and live runs against the reference (YADE installed; a failure, not a skip, in CI)."""
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import require  # noqa: E402
from engine_cases import head_on, oblique, on_floor  # noqa: E402

from adapters import get_adapter  # noqa: E402
from adapters.external import Profile  # noqa: E402
from adapters.yade import YadeAdapter, read_yade, script  # noqa: E402
from crossdem.cli import main  # noqa: E402
from reference_dem.case import case_from_dict, load_case  # noqa: E402
from reference_dem.engine import run_case  # noqa: E402
from reference_dem.errors import EngineFailedError, EngineMissingError, ResultError, UnsupportedEffectError  # noqa
from reference_dem.results import load_run  # noqa: E402

HERE = Path(__file__).parent
ROOT = HERE.parent
# Two engines, one model: the collision has no history, so only round-off separates them.
RTOL_HEAD_ON = 1e-12
# Oblique impact: YADE turns the shear history with a first-order rotation, ours exactly (scalar
# along t); the difference is O(dtheta^2) per step. Measured 1e-7 relative; held to 1e-5.
RTOL_OBLIQUE = 1e-5
RTOL_STATIC = 1e-9
# 46 discs from the shared state: measured max position difference 5e-8 m (phi 30) and 3e-7 m
# (phi 15) over the first 0.06 s; held to 2e-6 m (2e-4 of the smallest radius).
ATOL_BIAXIAL_EARLY = 2e-6


def case(d):
    return case_from_dict(d)


# ----------------------------------------------------------------------------- template (no YADE needed)
def test_golden_script_for_the_oblique_impact():
    text = script(case(oblique()))
    golden = HERE / "golden" / "yade_oblique.py"
    if not golden.exists():                      # first run writes it; review and commit
        golden.write_text(text)
    assert text == golden.read_text()


def test_script_is_deterministic():
    assert script(case(oblique())) == script(case(oblique()))


def test_blocks_absent_when_the_case_lacks_the_effect():
    s = script(case(head_on()))                  # no gravity, no friction, no walls, no servo
    assert "gravity=" not in s and "# gravity" not in s
    assert "math.radians" not in s and "# coulomb" not in s
    assert "def target" not in s and "servo" not in s.split("def apply_motions")[1]
    assert "# no tangential_spring: ks = 0" in s
    s2 = script(load_case(ROOT / "cases" / "biaxial46.toml"))
    assert "gravity=(0.0, -G_ACC, 0.0)" in s2 and "def target" in s2 and "PHI = math.radians(30.0)" in s2


def test_material_values_are_twice_the_pair_values():
    s = script(case(oblique()))
    assert "KN = 10000.0" in s and "kn=2 * KN" in s and "CN = 5.0" in s and "cs=2 * CT" in s


@pytest.mark.parametrize("edit, effect", [
    (lambda c: c["effects"]["coulomb"].update(cohesion=0.5), "cohesion"),
    (lambda c: c["effects"]["tangential_spring"].update(lever="radius"), "lever"),
    (lambda c: c["effects"]["normal_spring"].update(form="incremental"), "incremental"),
    (lambda c: c["effects"]["normal_spring"].update(tension="allow"), "tension"),
    (lambda c: c["effects"]["coulomb"].update(wall_phi_deg=10.0), "wall_phi"),
])
def test_unsupported_effects_are_refused_before_writing(tmp_path, edit, effect):
    d = oblique()
    edit(d)
    out = tmp_path / "run"
    with pytest.raises(UnsupportedEffectError) as e:
        YadeAdapter().run(case(d), out)
    assert "yade" in str(e.value) and effect in str(e.value)
    assert not out.exists()


def test_tilted_wall_is_refused(tmp_path):
    d = on_floor()
    d["walls"][0]["normal"] = [0.6, 0.8]
    d["walls"][0]["point"] = [-1.0, -1.0]
    with pytest.raises(UnsupportedEffectError, match="axis-aligned"):
        YadeAdapter().check(case(d))


def test_cli_refuses_cohesion_with_status_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--engine", "yade", "--out", str(out),
               "--set", "effects.coulomb.cohesion=1.0"])
    assert rc == 2 and not out.exists()
    assert "cohesion" in capsys.readouterr().err


def test_missing_executable_says_how_to_install(tmp_path):
    prof = Profile("yade-not-installed-here", "install it with `apt-get install yade`")
    with pytest.raises(EngineMissingError, match="apt-get install yade"):
        prof.which()


def test_crashed_run_is_marked_failed_with_command_code_and_stderr(tmp_path, monkeypatch):
    require("yade")
    monkeypatch.setattr(YadeAdapter, "write_input",
                        lambda self, c, d, **o: ((d / "script.py").write_text("raise RuntimeError('boom')\n"),
                                                 ["-n", "-x", "script.py"])[1])
    out = tmp_path / "run"
    with pytest.raises(EngineFailedError) as e:
        YadeAdapter().run(case(head_on()), out)
    msg = str(e.value)
    assert "exit code" in msg and "boom" in msg and str(out / "engine") in msg and "script.py" in msg
    assert json.loads((out / "meta.json").read_text())["status"] == "failed"
    with pytest.raises(ResultError):
        load_run(out)


def test_time_limit_is_a_failure(tmp_path, monkeypatch):
    require("yade")
    monkeypatch.setattr(YadeAdapter, "write_input",
                        lambda self, c, d, **o: ((d / "script.py").write_text("import time\ntime.sleep(30)\n"),
                                                 ["-n", "-x", "script.py"])[1])
    with pytest.raises(EngineFailedError, match="timed out"):
        YadeAdapter().run(case(head_on()), tmp_path / "run", timeout_s=3)


# ----------------------------------------------------------------------------- reader (committed output)
def _read_committed(name, tmp_path):
    src = HERE / "data" / name
    c = load_case(src / "case.toml")
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    out = tmp_path
    (out / "case.toml").write_text((src / "case.toml").read_text())
    meta = {"case_name": c.name, "thickness": c.thickness, "density": c.density,
            "walls": [{"name": w.name, "point": w.point, "normal": w.normal} for w in c.walls],
            "engine_run": {"wall_time_s": 1.0}}
    read_yade(c, eng, out, meta)
    return c, load_run(out)


def test_reader_converts_head_on_output_to_whole_step_velocities(tmp_path):
    c, run = _read_committed("yade_head_on", tmp_path)
    ref = run_case(c, tmp_path / "ref")
    r = load_run(tmp_path / "ref")
    last = run.particles[run.particles.snapshot == run.snapshots.snapshot.iloc[-1]]
    last_ref = r.particles[r.particles.snapshot == r.snapshots.snapshot.iloc[-1]]
    assert np.allclose(last.vx, last_ref.vx, rtol=RTOL_HEAD_ON, atol=0)
    assert last.vx.iloc[0] < 0 < last.vx.iloc[1]
    assert ref["status"] == "complete" and run.meta["status"] == "complete"


def test_reader_converts_wall_contacts_to_our_convention(tmp_path):
    c, run = _read_committed("yade_on_floor", tmp_path)
    parts, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
    m = c.mass()[0]
    assert len(cons) == 1
    k = cons.iloc[0]
    assert k.i == 0 and k.j == -1                      # disc 0 against wall 0
    assert (k.nx, k.ny) == (0.0, -1.0)                 # from the disc towards the floor
    assert k.fn == pytest.approx(m * 9.81, rel=RTOL_STATIC)      # pushes the floor down with its weight
    assert k.overlap == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
    assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)


def test_reader_refuses_unfinished_output(tmp_path):
    src = HERE / "data" / "yade_head_on"
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    (eng / "yade_done.txt").unlink()
    with pytest.raises(ResultError, match="without finishing"):
        read_yade(load_case(src / "case.toml"), eng, tmp_path, {})


# ----------------------------------------------------------------------------- live
def _both(d, tmp_path):
    c = case(d)
    run_case(c, tmp_path / "ref")
    YadeAdapter().run(c, tmp_path / "yade")
    return load_run(tmp_path / "ref"), load_run(tmp_path / "yade")


def test_live_head_on_agrees_with_reference(tmp_path):
    require("yade")
    r, y = _both(head_on(), tmp_path)
    for a, b in ((r.particles, y.particles), (r.series, y.series)):
        assert len(a) == len(b)
    assert np.allclose(r.particles.x, y.particles.x, rtol=RTOL_HEAD_ON, atol=1e-15)
    assert np.allclose(r.particles.vx, y.particles.vx, rtol=RTOL_HEAD_ON, atol=1e-15)


def test_live_oblique_impact_agrees_with_reference(tmp_path):
    require("yade")
    r, y = _both(oblique(), tmp_path)
    pr, py = r.particles, y.particles
    for col in ("x", "y", "vx", "vy", "omega"):
        scale = float(np.abs(pr[col]).max())
        assert np.max(np.abs(pr[col] - py[col])) <= RTOL_OBLIQUE * scale, col
    assert abs(pr.omega.iloc[-1]) > 1.0                # the impact really spun the discs


def test_live_disc_on_floor_matches_analytic(tmp_path):
    require("yade")
    r, y = _both(on_floor(), tmp_path)
    m = 2650.0 * math.pi * 0.01 ** 2 * 0.01
    for run in (r, y):
        _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
        assert cons.overlap.iloc[0] == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
        assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)


@pytest.fixture(scope="module")
def biaxial_yade(tmp_path_factory):
    require("yade")
    out = tmp_path_factory.mktemp("biaxial_yade")
    assert main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--engine", "yade", "--out", str(out / "yade"),
                 "--quiet"]) == 0
    assert main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--out", str(out / "ref"), "--quiet"]) == 0
    return out


def test_live_biaxial_compression_follows_the_reference_step_for_step_early(biaxial_yade):
    for b in ("phi30", "phi15"):
        r, y = load_run(biaxial_yade / "ref" / b), load_run(biaxial_yade / "yade" / b)
        early = r.snapshots[r.snapshots.t <= 0.05 + 1e-12].snapshot
        assert len(early) >= 3
        for k in early:
            pr, _ = r.snapshot(int(k))
            py, _ = y.snapshot(int(k))
            assert np.max(np.hypot(pr.x - py.x, pr.y - py.y)) <= ATOL_BIAXIAL_EARLY, (b, int(k))


def test_live_biaxial_yade_run_yields_figures_and_summary(biaxial_yade):
    out = biaxial_yade / "yade"
    s = json.loads((out / "summary.json").read_text())
    assert s["phi30"]["peak_stress_ratio"] > 1.0 and s["phi15"]["peak_stress_ratio"] > 1.0
    assert load_run(out / "phi30").meta["engine"]["name"] == "yade"
    for name in ("fig3_stress_strain.png", "fig4_force_chains_phi30.png", "fig5_contact_directions_phi15.png"):
        assert (out / name).stat().st_size > 10000


def test_get_adapter_knows_yade():
    assert isinstance(get_adapter("yade"), YadeAdapter)


def test_live_whole_protocol_inside_yade(tmp_path):
    """--engine-opt protocol=engine: deposition, platen and consolidation run in YADE too, and the branches
    start from YADE's own saved state."""
    require("yade")
    out = tmp_path / "full"
    assert main(["run", str(ROOT / "cases" / "biaxial46.toml"), "--engine", "yade", "--engine-opt", "protocol=engine",
                 "--out", str(out), "--quiet", "--set", "branches.phi30.stages.compression.duration=0.05",
                 "--set", "branches.phi15.stages.compression.duration=0.05"]) == 0
    prep = load_run(out / "prepare")
    assert prep.meta["engine"]["name"] == "yade"
    assert list(prep.snapshots.label[-3:]) == ["end of deposition", "end of platen", "end of consolidation"]
    state = json.loads((out / "initial_state.json").read_text())
    assert state["engine"] == "yade" and len(state["particles"]["x"]) == 46
    last = prep.series.iloc[-1]
    assert abs(abs(last.wall_left_fx) - 20.0) < 0.2            # consolidated to 20 N within 1 % (C5)
    p0, _ = load_run(out / "phi30").snapshot(0)
    assert np.array_equal(p0.x.to_numpy(), np.asarray(state["particles"]["x"]))
