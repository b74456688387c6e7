"""reference_dem.quantities: the registry of compared quantities, and measuring a run in memory.

The registry's lists are checked against the lists the tools had before it (their table columns and
the sweep's floors must not move), the tolerance kinds against hand-computed differences, and the
in-memory cut of a run to one stage against the same cut written to disk and read back (what
``crossdem sweep`` did before), on a short biaxial run of the reference engine.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from crossdem.cli import main
from reference_dem import quantities as Q
from reference_dem.case import COMPARE_DEFAULTS
from reference_dem.errors import ResultError
from reference_dem.fileio import atomic_json
from reference_dem.results import load_run
from reference_dem.specimen import cut_to_stage, measure_stage

CASE = Path(__file__).resolve().parent.parent / "cases" / "biaxial46.toml"
SHORT = ["branches.phi30.stages.compression.duration=0.4", "branches.phi15.stages.compression.duration=0.4"]
# what the tools listed before the registry (crossdem.compare.QUANTITIES, sweep.QUANTS and FLOORS,
# stiffness.QUANTITIES, adapters.rigid.RIGID_INDEPENDENT, the keys of the biaxial report's summary)
COMPARE_BEFORE = ("peak_stress_ratio", "eps1_at_peak", "eps_v_at_peak", "eps_v_end", "coordination_start",
                  "fabric_a_peak", "fabric_theta_peak_deg", "a_n_peak", "a_t_peak", "dilatancy_rate")
SWEEP_BEFORE = ("peak_stress_ratio", "eps1_at_peak", "eps_v_at_peak", "eps_v_end", "fabric_a_peak")
FLOORS_BEFORE = {"peak_stress_ratio": 0.0, "eps1_at_peak": 0.01, "eps_v_at_peak": 0.01, "eps_v_end": 0.01,
                 "fabric_a_peak": 0.01}
STIFFNESS_BEFORE = ("peak_stress_ratio", "eps1_at_peak", "eps_v_at_peak", "eps_v_end", "dilatancy_rate",
                    "fabric_a_peak", "coordination_start")
RIGID_BEFORE = {"peak_stress_ratio", "dilatancy_rate", "fabric_a_peak", "fabric_theta_peak_deg"}
TOLERANCE_BEFORE = {"peak_stress_ratio": ("rel", "peak_ratio_rtol"), "eps1_at_peak": ("abs", "eps1_at_peak_atol"),
                    "eps_v_at_peak": ("abs", "eps_v_atol"), "eps_v_end": ("abs", "eps_v_atol"),
                    "coordination_start": ("abs", "coordination_atol"), "fabric_a_peak": ("abs", "fabric_a_atol"),
                    "fabric_theta_peak_deg": ("abs", "fabric_theta_atol_deg"), "a_n_peak": ("abs", "fabric_a_atol"),
                    "a_t_peak": ("abs", "fabric_a_atol"), "dilatancy_rate": ("abs", "dilatancy_rate_atol")}
REPORT_META_KEYS = ("phi_deg", "energy_balance_error_rel", "wall_time_s", "step_time_us")


# ----------------------------------------------------------------------------- the registry
def test_every_tolerance_key_is_a_compare_key_and_the_kinds_are_unchanged():
    assert set(Q.tolerance_keys()) <= set(COMPARE_DEFAULTS)
    assert COMPARE_DEFAULTS["dilatancy_rate_atol"] == 0.1                # compare's former built-in value
    for name in Q.COMPARED:
        q = Q.get(name)
        assert (q.tolerance, q.key) == TOLERANCE_BEFORE[name]
        assert q.limit(COMPARE_DEFAULTS) == COMPARE_DEFAULTS[q.key]
    for name, q in Q.REGISTRY.items():
        assert (q.key is None) == ("compare" not in q.uses), name
        assert q.label and q.scene in Q.SCENES


def test_each_tool_reads_the_lists_it_had():
    assert Q.COMPARED == Q.names("compare") == COMPARE_BEFORE
    assert Q.SWEPT == SWEEP_BEFORE and {n: Q.floor(n) for n in Q.SWEPT} == FLOORS_BEFORE
    assert Q.names("stiffness") == STIFFNESS_BEFORE
    assert set(Q.stiffness_independent()) == RIGID_BEFORE
    assert Q.names("compare", rigid_limit=True) == tuple(n for n in COMPARE_BEFORE if n in RIGID_BEFORE)
    assert [n for n, q in Q.REGISTRY.items() if q.single_decisive] == ["coordination_start"]
    with pytest.raises(ValueError, match="use"):
        Q.names("colour")
    with pytest.raises(KeyError, match="peak_stress_ratio"):
        Q.get("peak")


def test_the_rigid_limit_engine_takes_its_quantities_from_the_registry():
    from adapters.rigid import RIGID_INDEPENDENT, PymunkAdapter
    from crossdem.compare import rigid_limit_quantities
    assert RIGID_INDEPENDENT == Q.stiffness_independent() == PymunkAdapter.rigid_independent
    assert rigid_limit_quantities("pymunk") == Q.stiffness_independent()
    assert rigid_limit_quantities("reference") is None


def test_differences_and_relative_errors_on_known_numbers():
    peak, eps = Q.get("peak_stress_ratio"), Q.get("eps_v_end")
    assert peak.difference(2.0, 2.1) == pytest.approx(0.05, rel=1e-12)      # relative to the first
    assert eps.difference(0.003, -0.001) == pytest.approx(0.004, rel=1e-12)  # absolute
    assert Q.rel_error(0.003, 0.001, "eps_v_end") == pytest.approx(0.2, rel=1e-12)   # floor 0.01 > |ref|
    assert Q.rel_error(0.3, 0.2, "eps_v_end") == pytest.approx(0.5, rel=1e-12)       # |ref| > floor
    assert Q.rel_error(2.2, 2.0, "peak_stress_ratio") == pytest.approx(0.1, rel=1e-12)
    assert math.isnan(Q.rel_error(float("nan"), 1.0, "peak_stress_ratio"))
    assert Q.rel_error(0.0, 0.0, "peak_stress_ratio") == 0.0
    assert Q.rel_error(1.0, 0.0, "peak_stress_ratio") == math.inf
    with pytest.raises(KeyError):
        Q.rel_error(1.0, 1.0, "colour")


def test_an_inconsistent_entry_is_refused():
    with pytest.raises(ValueError):
        Q.Quantity("x", "x", "", lambda m: 0.0, tolerance="rel")                  # a kind without its key
    with pytest.raises(ValueError):
        Q.Quantity("x", "x", "", lambda m: 0.0, tolerance="ratio", key="peak_ratio_rtol")
    with pytest.raises(ValueError):
        Q.Quantity("x", "x", "", lambda m: 0.0, uses=frozenset({"plot"}))


# ----------------------------------------------------------------------------- measuring a run
@pytest.fixture(scope="module")
def biaxial(tmp_path_factory):
    out = tmp_path_factory.mktemp("quantities")
    assert main(["run", str(CASE), "--out", str(out), "--quiet"] + sum((["--set", s] for s in SHORT), [])) == 0
    return out


def _old_sweep_cut(run, d: Path):
    """What ``crossdem sweep`` measured before the registry (its ``run_quantities``): the run cut to its last
    stage, relabelled as "compression", written to a run directory and read back."""
    ser, snaps = run.series, run.snapshots
    stage = ser.stage.iloc[-1]
    rows = np.nonzero((ser.stage == stage).to_numpy())[0]
    ser = ser.iloc[max(int(rows[0]) - 1, 0):].reset_index(drop=True).copy()
    s_rows = np.nonzero((snaps.stage == stage).to_numpy())[0]
    snaps = snaps.iloc[max(int(s_rows[0]) - 1, 0):].reset_index(drop=True).copy()
    snaps["stage"] = snaps["stage"].astype(object)
    snaps.loc[0, "stage"] = stage
    ser["stage"] = ser["stage"].astype(object)
    if stage != "compression":
        ser.loc[ser.stage == stage, "stage"] = "compression"
        snaps["stage"] = "compression"
    keep = set(snaps.snapshot) | {0}
    d.mkdir()
    atomic_json(d / "meta.json", dict(run.meta, status="complete"))
    ser.to_csv(d / "series.csv", index=False)
    snaps.to_csv(d / "snapshots.csv", index=False)
    run.particles[run.particles.snapshot.isin(keep)].to_csv(d / "particles.csv", index=False)
    run.contacts[run.contacts.snapshot.isin(keep)].to_csv(d / "contacts.csv", index=False)
    return load_run(d, allow_changed=True)         # (written here: not the files its manifest lists)


def _on_disk(run, stage, d: Path):
    """The run cut to ``stage`` in memory, written as a run directory and read back."""
    cut = cut_to_stage(run, stage)
    d.mkdir()
    atomic_json(d / "meta.json", dict(run.meta, status="complete"))
    for name in ("series", "snapshots", "particles", "contacts"):
        getattr(cut, name).to_csv(d / f"{name}.csv", index=False)
    return load_run(d, allow_changed=True)


def _same(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(x == y or (x != x and y != y) for x, y in zip(a.values(), b.values()))


@pytest.mark.parametrize("run_name", ["phi30", "prepare"])
def test_every_quantity_in_memory_equals_the_old_on_disk_cut(biaxial, tmp_path, run_name):
    """A branch run and a whole-protocol run (the preparation, measured over its last stage)."""
    run = load_run(biaxial / run_name)
    every = list(Q.REGISTRY)
    mem = Q.values(Q.measure(run, None), every)
    old = Q.values(measure_stage(_old_sweep_cut(run, tmp_path / "cut"), "compression"), every)
    assert _same(mem, old), (mem, old)
    assert all(np.isfinite(v) for v in mem.values()), mem


def test_a_cut_to_an_inner_stage_reads_back_the_same(biaxial, tmp_path):
    run = load_run(biaxial / "prepare")
    every = list(Q.REGISTRY)
    mem = Q.values(Q.measure(run, "platen"), every)
    disk = Q.values(measure_stage(_on_disk(run, "platen", tmp_path / "cut"), "platen"), every)
    assert _same(mem, disk), (mem, disk)


def test_a_stage_cut_starts_where_the_previous_stage_ends(biaxial):
    run = load_run(biaxial / "prepare")
    cut = cut_to_stage(run, "platen")
    ser, snaps = run.series, run.snapshots
    platen = np.nonzero((ser.stage == "platen").to_numpy())[0]
    assert cut.series.stage.iloc[0] == "deposition" and (cut.series.stage.iloc[1:] == "platen").all()
    assert len(cut.series) == len(platen) + 1 and cut.series.step.iloc[0] == ser.step.iloc[platen[0] - 1]
    assert (cut.snapshots.stage == "platen").all()
    first = np.nonzero((snaps.stage == "platen").to_numpy())[0][0]
    assert cut.snapshots.snapshot.iloc[0] == snaps.snapshot.iloc[first - 1]
    spec = Q.measure(run, "platen").spec
    assert spec.step.iloc[0] == ser.step.iloc[platen[0]]                 # the stage's own rows
    assert Q.measure(run, None).stage == "consolidation"                 # None: the last stage
    with pytest.raises(ResultError, match="compression"):
        Q.measure(run)                                                   # the preparation has no compression


def test_peak_and_strains_against_the_wall_columns(biaxial):
    """peak_stress_ratio, eps1_at_peak and eps_v_end straight from the series (axis-aligned walls)."""
    run = load_run(biaxial / "phi30")
    q = Q.extract(run)
    s = run.series
    t = run.meta["thickness"]
    W = (s.wall_right_x - s.wall_left_x).to_numpy()
    H = (s.wall_top_y - s.wall_bottom_y).to_numpy()
    sigma1 = s.wall_top_fy.to_numpy() / (W * t)                          # the discs push the top up
    sigma3 = 0.5 * (-s.wall_left_fx.to_numpy() + s.wall_right_fx.to_numpy()) / (H * t)
    comp = (s.stage == "compression").to_numpy()
    ratio = np.where(comp, sigma1 / sigma3, -np.inf)
    k = int(np.argmax(ratio))
    assert q["peak_stress_ratio"] == pytest.approx(ratio[k], rel=1e-12)
    assert q["eps1_at_peak"] == pytest.approx((H[0] - H[k]) / H[0], rel=1e-12)
    assert q["eps_v_end"] == pytest.approx((H[0] - H[-1]) / H[0] + (W[0] - W[-1]) / W[0], rel=1e-9, abs=1e-15)


def test_the_biaxial_summary_is_the_registry_s_report_quantities(biaxial):
    summary = json.loads((biaxial / "summary.json").read_text())
    for b in ("phi30", "phi15"):
        values = Q.values(Q.measure(load_run(biaxial / b)), Q.names("report"))
        assert list(summary[b]) == [REPORT_META_KEYS[0], *values, *REPORT_META_KEYS[1:]]
        assert _same({k: summary[b][k] for k in values}, values)
