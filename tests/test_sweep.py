"""crossdem sweep: on the biaxial branch shortened to 1 % axial strain (from the case's own saved state), the
error falls as dt falls (observed order reported), the converged setting (smallest dt, and on the rate axis
the slowest speed at that dt) has zero error against itself, an interrupted sweep resumed equals an
uninterrupted one, and an unfinished point is run again, never read. An axis added as one ``Axis`` class runs
through the plan, the analysis, the report and resuming with nothing else changed."""
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.helpers import require

from crossdem import sweep as sw  # noqa: E402
from crossdem.cli import main  # noqa: E402
from reference_dem import quantities as Q  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "biaxial46.toml"
SHORT = ["branches.phi30.stages.compression.until.axial_strain_above=0.01"]
DTS = [1e-4, 5e-5, 2.5e-5, 1.25e-5]
KW = dict(axes=("dt", "rate"), engines=("reference",), dt_values=",".join(map(str, DTS)),
          rate_values="0.01,0.005", rate_dt=1.25e-5)


def _sweep(out, callback=None, **kw):
    return sw.sweep(CASE, out, SHORT, log=lambda *a: None, callback=callback, quiet=True, **{**KW, **kw})


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "full"
    return _sweep(out), out


def _q(results):
    return [(r["axis"], r["engine"], r["label"], r["q"]) for r in results]


def test_error_falls_as_dt_falls_and_the_order_is_reported(full):
    rep, out = full
    df = rep["df"]
    d = df[df.axis == "dt"].sort_values("dt", ascending=False)
    assert list(d["dt"]) == pytest.approx(DTS)
    e = d.err_eps_v_at_peak.to_numpy()
    assert np.all(np.diff(e) < 0) and e[-1] == 0.0, e          # strictly falling to the converged run
    pk = d.err_peak_stress_ratio.to_numpy()
    # the peak ratio to 1 % strain moves by only ~1e-5 between these steps, where rounding (e.g. whether the
    # compiler fuses a multiply-add) can swap neighbouring errors: the coarsest step's error must exceed the
    # finest one's, not each of its neighbours'
    assert pk[0] > pk[-2] and pk[-1] == 0.0, pk
    orders = {o["quantity"]: o["order"] for o in rep["analysis"]["orders"]}
    print(f"observed order of eps_v_at_peak: {orders['eps_v_at_peak']:.2f}, of fabric_a_peak: "
          f"{orders['fabric_a_peak']:.2f}, of peak_stress_ratio: {orders['peak_stress_ratio']:.2f}")
    assert 0.8 < orders["eps_v_at_peak"] < 3.5
    md = (out / "sweep.md").read_text()
    assert "Observed order" in md and "Machine:" in md and "cheapest within 1 %" in md
    for f in ("sweep.csv", "recommendations.csv", "sweep_dt.png", "sweep_rate.png"):
        assert (out / f).stat().st_size > 200, f
    # every point is its own run directory in the common result format, with its result
    for _, r in df.iterrows():
        pj = json.loads((out / "points" / r.axis / r.engine / r.label / "point.json").read_text())
        assert pj["status"] == "complete" and pj["wall_time_s"] > 0


def test_the_converged_setting_has_zero_error_against_itself(full):
    df = full[0]["df"]
    conv = df[df.converged]
    assert set(conv.axis) == {"dt", "rate"} and len(conv) == 2
    for q in Q.SWEPT:
        assert (conv[f"err_{q}"] == 0.0).all()
    rate = conv[conv.axis == "rate"].iloc[0]
    assert rate["dt"] == pytest.approx(min(DTS)) and rate.speed == pytest.approx(0.005)   # slowest, smallest dt
    assert (df[~df.converged].err_eps_v_at_peak > 0).all()
    # the dt points' output intervals keep their times: same series times and snapshot times for every dt
    times = []
    for lab in df[df.axis == "dt"].label:
        ser = pd.read_csv(full[1] / "points" / "dt" / "reference" / lab / "series.csv")
        times.append(np.round(ser.t.to_numpy()[:-1], 9))
    assert all(np.array_equal(times[0], t) for t in times[1:])


def test_a_sweep_interrupted_in_a_run_and_resumed_equals_an_uninterrupted_one(full, tmp_path):
    out = tmp_path / "resumed"
    seen = []

    def interrupt(ev):
        if ev["event"] == "point":
            seen.append(ev["label"])
        if ev["event"] == "step" and len(seen) == 3 and ev["done"] > 100:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        _sweep(out, callback=interrupt)
    stopped = out / "points" / "dt" / "reference" / seen[-1]
    assert json.loads((stopped / "meta.json").read_text())["status"] == "interrupted"
    assert not (stopped / "point.json").exists()
    done_before = {p.parent.name for p in (out / "points").rglob("point.json")}
    assert len(done_before) == 2
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "points").rglob("meta.json")}
    ran = []
    rep = _sweep(out, callback=lambda ev: ran.append(ev["label"]) if ev["event"] == "point" else None)
    assert seen[-1] in ran and not set(ran) & done_before          # the unfinished one again, no finished one
    assert len(ran) == len(rep["results"]) - 2
    for p, t in mtimes.items():
        if p.parent.name in done_before:
            assert p.stat().st_mtime_ns == t                       # finished runs untouched
    assert _q(rep["results"]) == _q(full[0]["results"])           # bitwise the same quantities
    a = rep["df"][["axis", "label"] + [f"err_{q}" for q in Q.SWEPT]]
    b = full[0]["df"][["axis", "label"] + [f"err_{q}" for q in Q.SWEPT]]
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True))


def test_an_unfinished_point_is_run_again_not_read(tmp_path):
    out = tmp_path / "s"
    kw = dict(axes=("dt",), dt_values="1e-4,5e-5")
    first = _sweep(out, **kw)
    true = first["results"][0]["q"]["eps_v_at_peak"]
    d0 = out / "points" / "dt" / "reference" / first["results"][0]["label"]
    d1 = out / "points" / "dt" / "reference" / first["results"][1]["label"]
    # point 0: a result on disk but the run says 'running' (e.g. killed while rewriting it): run again
    meta = json.loads((d0 / "meta.json").read_text())
    (d0 / "meta.json").write_text(json.dumps(dict(meta, status="running")))
    pj = json.loads((d0 / "point.json").read_text())
    pj["q"]["eps_v_at_peak"] = 123.0
    (d0 / "point.json").write_text(json.dumps(pj))
    # point 1: the run completed but its result was never written: read from the run, not run again
    (d1 / "point.json").unlink()
    t1 = (d1 / "meta.json").stat().st_mtime_ns
    ran = []
    again = _sweep(out, callback=lambda ev: ran.append(ev["label"]) if ev["event"] == "point" else None, **kw)
    assert again["results"][0]["q"]["eps_v_at_peak"] == true != 123.0
    assert json.loads((d0 / "meta.json").read_text())["status"] == "complete"
    assert (d1 / "meta.json").stat().st_mtime_ns == t1 and (d1 / "point.json").exists()
    assert _q(again["results"]) == _q(first["results"])
    # a third pass finds everything finished and runs nothing
    ran.clear()
    _sweep(out, callback=lambda ev: ran.append(ev["label"]) if ev["event"] == "point" else None, **kw)
    assert ran == []


def test_quantities_of_a_cut_run_are_those_of_the_comparison(full):
    """A branch run cut to its last stage, as a whole-protocol (form) point is measured, gives the comparison's
    quantities bitwise, and the point's result holds exactly those."""
    from crossdem.compare import branch_results
    from reference_dem.results import load_run
    d = full[1] / "points" / "dt" / "reference" / full[0]["results"][0]["label"]
    q = branch_results(d)["q"]
    assert Q.values(sw.measure_point(load_run(d), whole_protocol=True)) == q
    assert Q.values(sw.measure_point(load_run(d), whole_protocol=False)) == q
    assert json.loads((d / "point.json").read_text())["q"] == q


def test_scale_raw_keeps_the_protocol_and_46_is_the_case_itself():
    import tomllib
    from reference_dem.case import case_from_dict
    raw = tomllib.loads(CASE.read_text())
    assert sw.scale_raw(raw, 46) == raw
    big = sw.scale_raw(raw, 368)
    s = math.sqrt(8.0)
    g = big["particles"]["generate"]
    assert g["counts"] == [128, 120, 120] and g["region"] == pytest.approx([0, 0, 0.1 * s, 0.32 * s])
    cons = next(st for st in big["stages"] if st["name"] == "consolidation")
    assert cons["walls"]["left"]["target_force"] == pytest.approx(20 * s)
    assert cons["walls"]["left"]["gain"] == pytest.approx(0.01 / s)                 # the 46-disc loop gain
    assert big["branches"][0]["stages"][0]["walls"]["left"]["gain"] == pytest.approx(0.01 / math.sqrt(s))
    assert cons["until"]["kinetic_energy_below"] == pytest.approx(1e-6 * s ** 3)
    comp = big["branches"][0]["stages"][0]
    assert comp["walls"]["top"]["velocity"] == pytest.approx([0.0, -0.01 * s])     # same strain rate
    assert comp["until"]["axial_strain_above"] == 0.15 and comp["duration"] == 5.0
    c = case_from_dict(big, source=str(CASE))
    assert c.particles.n == 368


def test_pareto_front_and_observed_order_on_known_data():
    assert sw.pareto([1, 2, 3, 4], [0.5, 0.6, 0.1, 0.0]) == [True, False, True, True]
    assert sw.pareto([1, 1, 2], [0.2, 0.1, 0.1]) == [False, True, False]
    h = np.array([8.0, 4.0, 2.0, 1.0])
    for p in (1.0, 2.0):
        e = 3.0 * (h ** p - 1.0)
        assert sw.observed_order(h, e, 1.0)[0] == pytest.approx(p, abs=0.011)
    df = pd.DataFrame({"axis": "dt", "dt": [4.0, 3.0, 2.0, 1.0]})
    e = pd.Series([0.001, 0.5, 0.002, 0.0])          # the coarsest is near by chance, beyond one that is not
    assert sw.axes.get("dt").converged_prefix(df, e) == [3, 2]


def test_dt_values_snap_to_the_time_grid_and_stay_below_the_critical_step():
    from reference_dem.case import load_case
    from reference_dem.timestep import critical_step
    plan = sw.make_plan(CASE, axes=("dt",))
    crit = critical_step(load_case(CASE))[0]
    dts = plan.settings["dt_values"]
    assert max(dts) <= crit and 1e-4 in dts and min(dts) == pytest.approx(1e-4 / 16)
    for p in plan.points:
        M = p.setting["steps_per_unit"]
        assert p.overrides["output.series_every"] == 10 * M and p.overrides["stages.compression.check_every"] == M


def test_cli_sweep_count_axis_and_bad_input(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["sweep", str(CASE), "--out", str(tmp_path / "bad"), "--axes", "dt,colour"]) == 2
    assert "colour" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    code = main(["sweep", str(CASE), "--out", str(out), "--axes", "count", "--engines", "reference",
                 "--values-count", "46:2", "--quiet", "--set", SHORT[0]])
    assert code == 0
    df = pd.read_csv(out / "sweep.csv")
    assert list(df.label) == ["n46_seed1", "n46_seed2"] and (df.status == "complete").all()
    assert (df.err_peak_stress_ratio > 0).all()                     # the ensemble's standard error
    assert "seeds for SE 1 %" in (out / "sweep.md").read_text() and (out / "sweep_count.png").exists()


def test_a_sweep_without_points_reports_why(tmp_path, capsys):
    out = tmp_path / "none"
    assert main(["sweep", str(CASE), "--out", str(out), "--axes", "precision", "--engines", "reference",
                 "--quiet"]) == 0
    md = (out / "sweep.md").read_text()
    assert "Axis precision: no points: the reference engine computes in float64 only" in md
    assert not (out / "points").exists() and not list(out.glob("*.png"))


def test_form_axis_runs_the_whole_protocol_per_seed(tmp_path):
    rep = _sweep(tmp_path / "form", axes=("form",), form_seeds=1)
    df = rep["df"]
    assert sorted(df.form) == ["incremental", "total"] and (df.status == "complete").all()
    from reference_dem.results import load_run
    run = load_run(tmp_path / "form" / "points" / "form" / "reference" / "total_seed1")
    assert [s["name"] for s in run.meta["stages"]][-1] == "compression" and len(run.meta["stages"]) == 4
    cut = sw.measure_point(run, whole_protocol=True)
    e1 = cut.spec.eps1
    assert 0.0 < e1.iloc[0] < 1e-3 and 0.0099 < e1.iloc[-1] < 0.0102     # strains from the compression's start
    assert any(e["axis"] == "form" for e in rep["analysis"]["ensembles"])
    assert rep["results"][0]["q"] == Q.values(cut)                    # the point's result: that cut, measured


def test_yade_precision_axis_on_a_short_run(tmp_path):
    require("yade")
    require("yade-longdouble")
    rep = _sweep(tmp_path / "prec", axes=("precision",), engines=("yade",), precisions=["double", "longdouble"],
                 precision_strain=0.002)
    df = rep["df"]
    assert (df.status == "complete").all() and list(df.precision) == ["double", "longdouble"]
    assert df.converged.tolist() == [False, True]
    assert 0 <= df.err_peak_stress_ratio.iloc[0] < 1e-6            # round-off: what precision buys here
    assert set(df.executable) == {"yade", "yade-longdouble"}


def test_a_point_above_the_critical_step_is_refused_and_reported_not_run(tmp_path):
    rep = _sweep(tmp_path / "crit", axes=("dt",), dt_values="2crit,1e-4")
    st = {r["label"]: r["status"] for r in rep["results"]}
    refused = [k for k, v in st.items() if v == "refused"]           # the 2 x critical point, labelled by its dt
    assert len(st) == 2 and len(refused) == 1 and st["dt0.0001"] == "complete"
    assert not (tmp_path / "crit" / "points" / "dt" / "reference" / refused[0] / "meta.json").exists()
    md = (tmp_path / "crit" / "sweep.md").read_text()
    assert "did not complete" in md and "refused" in md
    df = pd.read_csv(tmp_path / "crit" / "sweep.csv")
    assert df.converged.tolist() == [False, True]


class Skin(sw.Axis):
    """An axis added as ARCHITECTURE.md's recipe says, by this one class: the Verlet skin of the neighbour
    lists, a cost setting. Converged: the smallest skin."""
    name = "skin"
    options = {"skin_values": (0.003,)}
    xlabel, xquantity = "Verlet skin (m)", "skin"
    columns = ("skin",)

    def points(self, base, engines, skin_values=(0.003,)) -> list:
        return [base.point(self.name, eng, f"skin{v:g}", base.prep(), {"neighbours.skin": v}, {"skin": v})
                for eng in engines for v in skin_values]

    def fineness(self, g) -> list:
        return list(g["skin"].sort_values(kind="stable").index)

    def describe(self, plan, an) -> list[str]:
        return ["The neighbour lists' Verlet skin.", ""]


def test_a_new_axis_is_one_class_and_runs_through_plan_analysis_report_and_resume(tmp_path, monkeypatch):
    monkeypatch.setattr(sw.axes, "ALL", sw.axes.ALL + (Skin(),))
    out = tmp_path / "skin"
    with pytest.raises(TypeError, match="skin_value"):                # its options are the plan's keywords
        sw.make_plan(CASE, axes=("skin",), skin_value=(1.0,))
    rep = _sweep(out, axes=("skin",), skin_values=(0.004, 0.002))
    df = rep["df"]
    assert list(df.label) == ["skin0.004", "skin0.002"] and (df.status == "complete").all()
    assert df.converged.tolist() == [False, True]
    assert (df[df.converged][[f"err_{q}" for q in Q.SWEPT]].to_numpy() == 0.0).all()
    meta = json.loads((out / "points" / "skin" / "reference" / "skin0.004" / "meta.json").read_text())
    assert meta["case"]["neighbours"]["skin"] == 0.004                # the point ran its own case
    recs = pd.read_csv(out / "recommendations.csv")
    assert list(recs.quantity) == list(Q.SWEPT) and set(recs.axis) == {"skin"} and set(recs.converged) == {"skin0.002"}
    md = (out / "sweep.md").read_text()
    assert "## Axis: skin" in md and "The neighbour lists' Verlet skin." in md
    assert "| reference | skin0.002 (converged) | 0.002 |" in md
    assert (out / "sweep_skin.png").stat().st_size > 200
    ran = []
    _sweep(out, callback=lambda ev: ran.append(ev["label"]) if ev["event"] == "point" else None, axes=("skin",),
           skin_values=(0.004, 0.002))
    assert ran == []                                                  # resumable like every axis
