"""crossdem bench: what it times is what it says it times (no timing is asserted: times are not
deterministic; the targets are read in the report)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from crossdem import bench, bench_targets
from reference_dem.case import case_from_dict, load_case
from reference_dem.engine import Simulation

BIAXIAL = Path(__file__).resolve().parent.parent / "cases" / "biaxial46.toml"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("bench")


def test_compression_is_timed_with_the_stage_walls(work):
    case = bench.compression_case(work, BIAXIAL)
    sim = Simulation(case)
    assert not sim.plan.servo_walls                 # the case's own walls are fixed ...
    us, sim = bench.time_steps(case, 50)
    assert sim.plan.servo_walls and sim.plan.moving_walls    # ... the timed step has the stage's
    assert us > 0.0


@pytest.mark.parametrize("label, drop", bench.VARIANTS)
def test_each_variant_removes_exactly_its_effect(work, label, drop):
    base = bench.compression_case(work, BIAXIAL)
    case = case_from_dict(bench.without_effects(dict(base.raw), drop))
    sim = Simulation(case)
    sim.set_wall_motions(case.stages[0].walls)
    full = Simulation(base)
    full.set_wall_motions(base.stages[0].walls)
    computes, everything = set(sim.plan.effects()), set(full.plan.effects())
    if drop == ["coulomb"]:
        # no slip law: the walls' tangential springs (frictionless only through wall_phi_deg = 0) are unlimited too
        assert computes - everything == {"wall tangential force"}
        computes -= {"wall tangential force"}
    assert computes <= everything
    gone = everything - computes
    if not drop:
        assert not gone
    if "gravity" in drop:
        assert "gravity" in gone and "- g" not in sim.kernel.SOURCE
    if "dashpots" in drop:
        assert "dashpots" in gone and "cn * vn" not in sim.kernel.SOURCE
    if "coulomb" in drop:
        assert "coulomb" in gone
    if "servo" in drop:
        assert "servo walls" in gone and "wall motion" in computes
    if "motion" in drop:
        assert {"servo walls", "wall motion"} <= gone


def test_scaling_case_is_one_file_for_every_engine(work):
    a = bench.scaling_case(300, work)
    b = bench.scaling_case(300, work, duration=0.01)
    assert a.particles.n == 300
    assert (a.particles.x == b.particles.x).all() and (a.particles.vx == b.particles.vx).all()
    assert abs(float((a.particles.vx ** 2).mean()) ** 0.5 - 0.05) < 0.01      # the gas's 0.05 m/s
    assert "gravity" not in a.effects and len(a.walls) == 4


def test_targets_table_reads_the_measurements():
    comp = [{"engine": "reference", "us_per_step": 1.0}, {"engine": "liggghts", "option": "", "us_per_step": 25.0},
            {"engine": "yade", "option": "", "us_per_step": 30.0}]
    whole = [{"what": "reference, cold kernel cache", "wall_s": 6.0}, {"what": "reference, warm cache", "wall_s": 0.7},
             {"what": "liggghts (engine process)", "wall_s": 1.3}]
    scale = [{"engine": "reference", "option": "", "N": 1000, "ns_per_particle_step": 10.0, "maxrss_MB": 200.0,
              "bytes_per_disc": 100.0},
             {"engine": "reference", "option": "", "N": 100000, "ns_per_particle_step": 16.0, "maxrss_MB": 300.0,
              "bytes_per_disc": 1000.0},
             {"engine": "liggghts", "option": "", "N": 100000, "ns_per_particle_step": 40.0}]
    effects = [{"variant": "all", "us_per_step": 1.0, "contacts": 100},
               {"variant": "without x (y)", "us_per_step": 0.9, "contacts": 100, "removed_absent": True}]
    rows = {t: met for t, _, met in bench.targets(comp, whole, scale, effects)}
    assert rows["46-disc compression: reference at most 1/20 of liggghts"] == "yes"
    assert rows["46-disc compression: reference at most 1/35 of yade"] == "**no**"
    assert rows["whole process (warm cache) below LIGGGHTS'"] == "yes"
    assert rows["100000 discs: time per particle-step no worse than LIGGGHTS serial"] == "yes"
    assert rows["scaling within 1.5x from 1000 to 100000 discs"] == "**no**"        # 1.6x
    assert rows["100,000 discs within 1 GB"] == "yes"
    assert [met for t, _, met in bench.targets(comp, whole, scale, effects) if t.startswith("an effect")] == ["yes"]
    effects[1]["removed_absent"] = False
    assert [met for t, _, met in bench.targets(comp, whole, scale, effects) if t.startswith("an effect")] == ["**no**"]


def test_bench_writes_its_report(tmp_path):
    rep = bench.run_bench(tmp_path, BIAXIAL, steps=200, engines=("reference",), sizes=(300, 600),
                          log=lambda *a: None, dense_case=None, issue18="quick")
    md = (tmp_path / "bench.md").read_text()
    assert "## Targets" in md and "without servo walls" in md and "| reference |  | 600 |" in md
    # issue 18's table: the machine named, every target a row, measured or "not measured" with the reason
    i18 = rep["issue18"]
    assert "## Targets of issue 18" in md and f"Machine: {i18['machine_start']['cpu']}" in md
    assert len(i18["targets"]) == len(bench_targets.issue18_targets({})) + 2      # + the two 46-disc rows
    met = {t["target"].split(":")[0].split(" (")[0]: t["met"] for t in i18["targets"]}
    assert met["dense biaxial protocol at 10000 discs"] == "not measured: quick mode"
    assert met["10^6 discs"].startswith("not measured: quick mode")
    assert all(t["met"] in ("yes", "**no**") or t["met"].startswith("not measured: ") for t in i18["targets"])
    m = i18["measurements"]
    (first,) = m["first_run"]
    assert first["case"].endswith("two_disc_impact.toml") and first["warm"]["rc"] == 0
    assert first["warm"]["compile_s"] == 0.0 and first["warm"]["compiled"] == {}   # warm left nothing to compile
    assert first["warm"]["stepping_s"] > 0 and m["warm"]["cases"] == 1
    (nc,) = m["new_combination"]
    assert {"run_chunk", "contacts", "forces"} <= set(nc["kernels"]) and nc["compile_s"] > 0
    assert "rolling_resistance(cdt, pairs, |Fn| elastic)" in nc["effects"] and "servo walls" in nc["effects"]
    assert [(r["scene"], r["threads"], r["N"]) for r in m["threads"]] == [("gas", 1, 600), ("gas", 2, 600)]
    assert (tmp_path / "bench_scaling.png").stat().st_size > 1000
    assert json.loads((tmp_path / "bench.json").read_text())["machine"] == rep["machine"]
    assert {r["N"] for r in rep["scaling"]} == {300, 600}
    for r in rep["scaling"]:               # the process's own peak, above its own start (not the parent's)
        assert 0 < r["base_MB"] < r["maxrss_MB"] < 2048 and r["bytes_per_disc"] > 0
    assert len(rep["effects"]) == len(bench.VARIANTS)
    assert all(r["removed_absent"] for r in rep["effects"])
    assert load_case(tmp_path / "work" / "scale300.toml").particles.n == 300


def test_liggghts_scaling_rows_run_the_same_case(tmp_path):
    from tests.helpers import require
    require("liggghts")
    rows = bench.scaling_rows([300], tmp_path, engines=("liggghts",), log=lambda *a: None, extra_steps=2000)
    got = {(r["engine"], r["option"]) for r in rows}
    assert ("reference", "") in got and ("liggghts", "") in got
    for r in rows:
        assert r["N"] == 300 and r["ns_per_particle_step"] == r["ns_per_particle_step"]
    runs = sorted(tmp_path.glob("scale300_liggghts_*/meta.json"))
    assert len(runs) == 2                             # two run lengths: start-up cancels in the difference
    for m in runs:
        meta = json.loads(m.read_text())
        assert meta["status"] == "complete" and meta["n_particles"] == 300


def test_dense_rows_time_the_protocol_compression(tmp_path):
    """Section 4 on the 46-disc case (the 10,000-disc preparation takes ~100 s): reference and LIGGGHTS
    on the compression stage of the same prepared state."""
    from tests.helpers import require
    require("liggghts")
    rows = bench.dense_rows(tmp_path, BIAXIAL, ("liggghts",), log=lambda *a: None, steps=200, extra_steps=1000)
    assert [(r["engine"], r["option"]) for r in rows][:2] == [("reference", ""), ("liggghts", "")]
    assert all(r["N"] == 46 and math.isfinite(r["us_per_step"]) for r in rows)   # a difference: noisy, any sign
    meta = json.loads(next(tmp_path.glob("dense_biaxial46_liggghts_1200/meta.json")).read_text())
    assert meta["status"] == "complete" and meta["case"]["stages"][0]["walls"]["left"]["motion"] == "servo"


def test_skipped_check_points_change_nothing(work, monkeypatch):
    """Check points where 'axial_strain_above' cannot hold yet are passed over (Simulation._checks_to_skip):
    the stage must end at the same step with the same state as when every check point is evaluated."""
    from reference_dem.case import case_from_dict
    base = bench.compression_case(work, BIAXIAL)
    raw = json.loads(json.dumps(dict(base.raw)))
    raw["stages"][0]["until"] = {"axial_strain_above": 0.01}
    case = case_from_dict(raw)

    def run():
        sim = Simulation(case)
        rep = sim.run_stage(case.stages[0])
        return rep.steps, rep.reason, sim.pos.copy(), sim.vel.copy(), sim.acc.copy()

    skipped = run()
    calls = []
    monkeypatch.setattr(Simulation, "_checks_to_skip", lambda self, stage, done: calls.append(done) or 0)
    every = run()
    assert calls and skipped[0] == every[0] and skipped[1] == every[1]
    assert skipped[0] % case.stages[0].check_every == 0
    for a, b in zip(skipped[2:], every[2:]):
        assert np.array_equal(a, b)


def test_cli_bench_names_the_missing_case_file_and_the_option(tmp_path, monkeypatch, capsys):
    """The case files are explicit paths, by default relative to the current directory."""
    from crossdem.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "'cases/biaxial46.toml' not found" in err and "--case FILE" in err
    assert main(["bench", "--out", str(tmp_path / "b"), "--case", str(BIAXIAL)]) == 2
    err = capsys.readouterr().err
    assert "'cases/biaxial10k.toml' not found" in err and "--dense-case FILE" in err
    assert not (tmp_path / "b").exists()


def test_issue18_targets_read_the_measurements():
    """Each target met, missed or not measured (with the reason) from the measurements alone."""
    gas = [{"scene": "gas", "threads": k, "N": 100000, "ns_per_particle_step": ns} for k, ns in ((1, 20.0), (2, 10.5))]
    scale = [{"scene": "gas", "N": 1000, "ns_per_particle_step": 10.0, "maxrss_MB": 150.0, "bytes_per_disc": 1.6e5},
             {"scene": "gas", "N": 1000000, "ns_per_particle_step": 14.0, "maxrss_MB": 900.0, "bytes_per_disc": 944.0}]
    dense = [{"engine": "reference", "option": "", "N": 10000, "ns_per_particle_step": 25.0},
             {"engine": "liggghts", "option": "np=2", "N": 10000, "ns_per_particle_step": 83.0}]
    first = [{"case": "a.toml", "warm": {"wall_s": 1.2, "stepping_s": 0.2, "compile_s": 0.0, "rc": 0},
              "cold": {"wall_s": 6.0}},
             {"case": "b.toml", "warm": {"wall_s": 9.0, "stepping_s": 7.5, "compile_s": 0.0, "rc": 0},
              "cold": {"wall_s": 15.0}}]
    m = {"threads": gas, "scale": scale, "dense": dense, "first_run": first, "warm": {"wall_s": 40.0},
         "new_combination": [{"compile_s": 2.1, "kernels": {"run_chunk": 2.1}}],
         "compression": [{"engine": "reference", "us_per_step": 1.40}],
         "whole_process": [{"what": "reference, warm cache", "wall_s": 0.7}],
         "notes": {"dense threads": "no dense packing generator in this tree"}}
    got = {t: (x, met) for t, x, met in bench_targets.issue18_targets(m)}
    assert got["threads: 2 threads at least 1.8x faster than 1 at 10^5 discs (gas)"][1] == "yes"       # 1.90x
    assert got["threads: 2 threads at least 1.8x faster than 1 at 10^5 discs (dense)"][1] == \
        "not measured: no dense packing generator in this tree"
    d4 = got["dense biaxial protocol at 10000 discs: at most 1/3 of LIGGGHTS np=2 per particle-step"]
    assert d4[1] == "yes" and d4[0].startswith("the protocol's compression, section 4: 25.0 against 83.0 ns")
    assert got["dense biaxial protocol at 100000 discs: at most 1/3 of LIGGGHTS np=2 per particle-step"][1] \
        .startswith("not measured")
    assert got["10^6 discs (gas): memory under 2 GB, per particle-step within 1.5x of 10^3 discs"][1] == "yes"
    (fr,) = [k for k in got if k.startswith("first run")]
    assert got[fr][1] == "yes" and "worst 1.50 s beyond stepping (b.toml)" in got[fr][0]    # 9.0 - 7.5
    assert got["a new combination of effects compiles in under 3 s"][1] == "yes"
    m["new_combination"].append({"compile_s": 15.0, "kernels": {}, "kernel": "threaded", "N": 10000})
    nc = {t: (x, met) for t, x, met in bench_targets.issue18_targets(m)}[
        "a new combination of effects compiles in under 3 s"]
    assert nc[1] == "**no**" and nc[0].endswith("; the threaded step (N = 10000): 15.0 s")         # every kernel counts
    m["new_combination"].pop()
    assert got["46-disc compression kept at 1.43 us/step or better"][1] == "yes"
    assert got["46-disc whole process (warm cache) kept at 0.62 s or better"][1] == "**no**"
    gas[1]["ns_per_particle_step"] = 12.0                                              # 1.67x
    first[0]["warm"]["compile_s"] = 0.5                                                # something was not warmed
    m["new_combination"][0]["compile_s"] = 3.5
    got = {t: met for t, _, met in bench_targets.issue18_targets(m)}
    assert got["threads: 2 threads at least 1.8x faster than 1 at 10^5 discs (gas)"] == "**no**"
    assert got[fr] == "**no**" and got["a new combination of effects compiles in under 3 s"] == "**no**"
