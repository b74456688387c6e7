"""The paper's 46-disc biaxial test end to end (cases/biaxial46.toml), with the figures.

The whole case runs once per test session (about 5 s plus compilation). The assertions are
the paper's qualitative results and the protocol's own criteria.
"""
import json
from pathlib import Path

import numpy as np
import pytest

from crossdem.cli import main
from reference_dem.case import load_case
from reference_dem.results import load_run

CASE = Path(__file__).resolve().parent.parent / "cases" / "biaxial46.toml"
SERVO_TOL = 0.01          # C5: consolidation ends with every servo force within 1 %
KE_AT_REST = 1.0e-6       # J, the case's consolidation threshold
# Rothenburg-Bathurst q/p = (a + a_n + a_t)/2 neglects the branch-length anisotropy of a
# three-size packing; with 46 discs that term is a few hundredths, so the relation is held to 0.1.
SFF_TOL = 0.10


@pytest.fixture(scope="module")
def biaxial(tmp_path_factory):
    out = tmp_path_factory.mktemp("biaxial46")
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 0
    return out


def test_initial_state_meets_the_consolidation_criteria(biaxial):
    prep = load_run(biaxial / "prepare")
    last = prep.series.iloc[-1]
    assert last.stage == "consolidation"
    fl, fr = abs(last.wall_left_fx), abs(last.wall_right_fx)
    W = last.wall_right_x - last.wall_left_x
    H = last.wall_top_y - last.wall_bottom_y
    ftop = abs(last.wall_top_fy)
    for f, target in ((fl, 20.0), (fr, 20.0), (ftop, 20.0 * W / H)):
        assert abs(f - target) / target < SERVO_TOL
    assert last.e_kin_trans + last.e_kin_rot < KE_AT_REST
    sigma1, sigma3 = ftop / (W * 0.01), 0.5 * (fl + fr) / (H * 0.01)
    assert sigma1 / sigma3 == pytest.approx(1.0, abs=2 * SERVO_TOL)


def test_both_compressions_start_from_the_identical_saved_state(biaxial):
    state = json.loads((biaxial / "initial_state.json").read_text())
    runs = [load_run(biaxial / b) for b in ("phi30", "phi15")]
    p0 = [r.snapshot(0)[0] for r in runs]
    for c in ("x", "y", "r"):
        assert np.array_equal(p0[0][c].to_numpy(), p0[1][c].to_numpy())            # bitwise
        assert np.array_equal(p0[0][c].to_numpy(), np.asarray(state["particles"][c]))
    assert runs[0].meta["effects"]["coulomb"]["phi_deg"] == 30.0
    assert runs[1].meta["effects"]["coulomb"]["phi_deg"] == 15.0


def test_the_physics_the_paper_reports(biaxial):
    s = json.loads((biaxial / "summary.json").read_text())
    assert s["phi30"]["peak_stress_ratio"] > s["phi15"]["peak_stress_ratio"] > 1.0
    for b in ("phi30", "phi15"):
        assert s[b]["fabric_a_peak"] > s[b]["fabric_a_start"]
        assert abs(s[b]["fabric_theta_peak_deg"] - 90.0) < 30.0      # aligned with the vertical (sigma1)
        assert s[b]["sff_max_abs_diff"] < SFF_TOL
        assert s[b]["inertial_number_median"] < 1e-3                  # quasi-static (C6)
        assert abs(s[b]["energy_balance_error_rel"]) < 1e-2


def test_figures_vtk_and_summary_are_written(biaxial):
    for name in ("fig3_stress_strain.png", "fig4_force_chains_phi30.png", "fig4_force_chains_phi15.png",
                 "fig5_contact_directions_phi30.png", "fig5_contact_directions_phi15.png"):
        assert (biaxial / name).stat().st_size > 10000, name          # a real plot, not an empty canvas
    summary = (biaxial / "summary.md").read_text()
    assert "peak_stress_ratio" in summary and "void ratio" in summary
    # ParaView output of every run directory (crossdem/paraview.py), no legacy .vtk files any more
    assert 'name="discs"' in (biaxial / "phi30" / "run.pvd").read_text()
    assert sorted((biaxial / "phi30" / "vtk").glob("discs_*.vtu")) and not list(biaxial.glob("**/*.vtk"))


def test_case_file_holds_the_paper_parameters():
    c = load_case(CASE)
    assert c.particles.n == 46 and sorted(set(c.particles.r)) == [0.006, 0.008, 0.010]
    assert c.param("normal_spring", "kn") == 1e4 and c.param("tangential_spring", "kt") == 5e3
    assert c.param("dashpots", "beta") == 5e-4 and c.dt == 1e-4 and c.density == 2650.0
    assert [b.overrides["effects.coulomb.phi_deg"] for b in c.branches] == [30.0, 15.0]


def test_the_measures_of_a_snapshots_numpy_tables_are_those_of_its_dataframes(biaxial):
    """reference_dem.measure on tables_by_snapshot's arrays (what snapshot_measures, write_run and the figures use)
    gives the very numbers it gives on RunResult.snapshot's DataFrames."""
    from reference_dem import measure
    run = load_run(biaxial / "phi30")
    parts_of, cons_of = measure.tables_by_snapshot(run.particles), measure.tables_by_snapshot(run.contacts)
    for k in (0, len(run.snapshots) // 2, len(run.snapshots) - 1):
        parts, cons = run.snapshot(k)
        p, c = parts_of(k), cons_of(k)
        assert len(c["fn"]) == len(cons) > 0 and len(p["id"]) == len(parts)
        want, got = measure.fabric(cons), measure.fabric(c)
        assert want.keys() == got.keys()
        for key, value in want.items():
            assert np.array_equal(value, got[key], equal_nan=True), key
        area = 0.1 * 0.3
        assert np.array_equal(measure.love_stress(cons, parts, area, 0.01), measure.love_stress(c, p, area, 0.01))
        assert measure.coordination_number(cons, len(parts)) == measure.coordination_number(c, len(p["id"]))
        for a, b in zip(measure.direction_histogram(cons), measure.direction_histogram(c)):
            assert np.array_equal(a, b)
    assert len(parts_of(10 ** 6)["id"]) == 0                       # a snapshot the run lacks: empty arrays


def test_the_rose_bars_drawn_as_one_collection_look_like_bar():
    """crossdem.report.polar_bars (one PathCollection, fig5) against matplotlib's polar bar (one Rectangle a bar):
    the same r limits and, rendered, the same picture up to antialiasing."""
    from crossdem.figures import pyplot
    from crossdem.report import polar_bars
    plt = pyplot()
    centres = np.radians(np.arange(5.0, 360.0, 10.0))
    heights = np.concatenate([[0, 3, 7, 2, 0, 1, 9, 4, 4] * 2] * 2).astype(float)
    pictures, limits = [], []
    for draw in ("bar", "collection"):
        fig, ax = plt.subplots(subplot_kw={"projection": "polar"}, figsize=(3, 3))
        style = {"edgecolor": "k", "linewidth" if draw == "bar" else "linewidths": 0.4}
        if draw == "bar":
            ax.bar(centres, heights, width=np.radians(10.0), color="tab:orange", **style)
        else:
            polar_bars(ax, centres, heights, np.radians(10.0), facecolor="tab:orange", **style)
        fig.canvas.draw()
        limits.append(ax.get_ylim())
        pictures.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int))
        plt.close(fig)
    assert limits[0] == limits[1]
    diff = np.abs(pictures[0] - pictures[1]).max(axis=2)
    assert diff.max() <= 16 and (diff > 0).mean() < 0.01        # antialiasing of the edges only
