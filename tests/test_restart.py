"""Saved states lose nothing (issue 19, item 6): a stopped and restarted reference run writes the same bytes.

A small granular scene (the paper's 46 discs: deposition, then a platen and servo-held sides, so that
contacts slide and stick, walls move, the servo acts and the neighbour list is rebuilt) runs its two
stages A and B in one run; then B runs again from the state A saved, once as a case whose particles
are that state (``[particles] packing``), once as a branch. With ``history = continue`` every series
row, snapshot, particle and contact line of stage B is the same text, byte for byte (the snapshot
counter aside, which counts the run's own snapshots). ``keep`` (the default) is the same physics
on a fresh clock and energy account; ``reset`` is the whole-step start without history of before.
"""
import copy
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from reference_dem.case import STATE_FORMAT, case_from_dict, read_state, state_history
from reference_dem.engine import Simulation, run_protocol
from reference_dem.errors import CaseError

CASES = Path(__file__).resolve().parent.parent / "cases"
A_STEPS, B_STEPS = 4000, 1500         # dt = 1e-4 s: 0.4 s of deposition, 0.15 s of loading


def scene() -> dict:
    """biaxial46's tables with two stages: A (deposition, fixed length) and B (platen down, servo sides)."""
    raw = tomllib.loads((CASES / "biaxial46.toml").read_text())
    for k in ("branches", "compare"):
        raw.pop(k)
    raw["output"] = {"series_every": 50, "snapshot_every": 250}
    servo = {"motion": "servo", "target_force": 2.0, "gain": 0.01, "v_max": 0.1}
    raw["stages"] = [
        {"name": "A", "duration": A_STEPS * 1e-4, "save_state": True},
        {"name": "B", "duration": B_STEPS * 1e-4,
         "walls": {"left": servo, "right": servo, "top": {"motion": "velocity", "velocity": [0.0, -0.2]}}}]
    return raw


def from_state(raw: dict, state_path: Path, stages: list) -> dict:
    """The scene's tables starting from a saved state: particles and wall points from it, the given stages."""
    raw = copy.deepcopy(raw)
    state = read_state(state_path)
    raw["particles"] = {"packing": str(state_path)}
    points = {w["name"]: w["point"] for w in state["walls"]}
    for w in raw["walls"]:
        w["point"] = list(points[w["name"]])
    raw["stages"] = copy.deepcopy(stages)
    return raw


def lines(path: Path) -> list[str]:
    return path.read_text().splitlines()[1:]


def stage_rows(run: Path, stage: str) -> dict:
    """Stage ``stage`` of a run directory as text: its series lines (the first row of a run from a state, the
    state's own step, excluded), and per snapshot of the stage its snapshot, particle and contact lines without
    the snapshot counter."""
    series = [s for s in lines(run / "series.csv") if s.split(",")[2] == stage]
    snaps = [s.split(",", 1) for s in lines(run / "snapshots.csv")]
    keep = [k for k, rest in snaps if rest.split(",")[2] == stage and not rest.endswith(",initial")]
    parts = {}
    for name in ("particles", "contacts"):
        by = {}
        for s in lines(run / f"{name}.csv"):
            k, rest = s.split(",", 1)
            by.setdefault(k, []).append(rest)
        parts[name] = [by.get(k, []) for k in keep]
    return {"series": series, "snapshots": [rest for k, rest in snaps if k in keep], **parts}


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """A then B in one run (A saves its state)."""
    out = tmp_path_factory.mktemp("whole")
    raw = scene()
    run_protocol(case_from_dict(raw, source=str(CASES / "biaxial46.toml")), out, command=["test"])
    return raw, out


def run_b(raw, state_path, out, history):
    case = case_from_dict(from_state(raw, state_path, raw["stages"][1:]), source=str(CASES / "biaxial46.toml"))
    return run_protocol(case, out, command=["test"], history=history)[case.name]


def test_the_scene_exercises_what_a_state_must_carry(whole):
    raw, out = whole
    state = json.loads((out / "state_A.json").read_text())
    assert state["format"] == STATE_FORMAT == "crossdem-state-2"
    h = state_history(state)
    assert h["step"] == A_STEPS and h["dt"] == 1e-4 and h["kept"] == ["FT"]
    rows = np.asarray(h["pairs"]["rows"])
    ft = rows[:, h["columns"].index("FT")]
    assert len(rows) > 20 and np.count_nonzero(ft) > 20          # tangential springs loaded at the restart
    assert h["wall_pairs"]["i"] and h["pairs"]["i"] == sorted(h["pairs"]["i"])
    # the half-step velocities are not the whole-step ones of the particles table
    assert not np.array_equal(h["discs"]["vy"], state["particles"]["vy"])
    b = [s.split(",") for s in lines(out / "series.csv") if s.split(",")[2] == "B"]
    cols = (out / "series.csv").read_text().splitlines()[0].split(",")
    left = [float(r[cols.index("wall_left_x")]) for r in b]
    assert max(left) - min(left) > 1e-5                            # the servo moves the sides in B
    assert float(b[-1][cols.index("d_slip")]) > float(b[0][cols.index("d_slip")])   # contacts slide in B


def test_continue_from_a_packing_is_byte_identical_to_the_uninterrupted_run(whole, tmp_path):
    raw, out = whole
    meta = run_b(raw, out / "state_A.json", tmp_path / "restart", "continue")
    assert meta["status"] == "complete" and meta["history"] == "continue"
    a, b = stage_rows(out, "B"), stage_rows(tmp_path / "restart", "B")
    assert len(a["series"]) == B_STEPS // 50 and len(a["snapshots"]) == B_STEPS // 250 + 1   # and the end of B
    for k in a:
        assert a[k] == b[k], k                                    # text, byte for byte
    # the restart's own first row is the uninterrupted run's last row of A, but for its stage label
    first = lines(tmp_path / "restart" / "series.csv")[0].split(",")
    last_a = [s for s in lines(out / "series.csv") if s.split(",")[2] == "A"][-1].split(",")
    assert first[:2] == last_a[:2] and first[3:] == last_a[3:]
    # and its state at the end is the uninterrupted run's state at the end, bit for bit (JSON repr floats)
    s1 = Simulation(case_from_dict(from_state(raw, out / "state_A.json", raw["stages"][1:]),
                                   source=str(CASES / "biaxial46.toml")), history="continue")
    assert s1.step == A_STEPS and s1.t == json.loads((out / "state_A.json").read_text())["t"]


def test_continue_as_a_branch_is_byte_identical_too(whole, tmp_path):
    raw, out = whole
    braw = copy.deepcopy(raw)
    braw["stages"] = [raw["stages"][0]]
    braw["branches"] = [{"name": "b", "stages": [raw["stages"][1]]}]
    metas = run_protocol(case_from_dict(braw, source=str(CASES / "biaxial46.toml")), tmp_path, command=["test"],
                         history="continue")
    assert metas["b"]["history"] == "continue"
    a, b = stage_rows(out, "B"), stage_rows(tmp_path / "b", "B")
    for k in a:
        assert a[k] == b[k], k


def physics(run: Path) -> dict:
    """What does not depend on the clock or the energy account: particle x, y, r, vx, vy, omega, every contact
    column, wall points and forces, contact count, kinetic and spring energies (series columns 3 to 24)."""
    s = [r.split(",")[3:24] for r in lines(run / "series.csv")[1:]]
    p = [r.split(",")[2:8] for r in lines(run / "particles.csv")]
    c = [r.split(",")[1:] for r in lines(run / "contacts.csv")]
    return {"series": s, "particles": p, "contacts": c}


def test_keep_is_the_same_physics_on_a_fresh_clock_and_account(whole, tmp_path):
    raw, out = whole
    keep = run_b(raw, out / "state_A.json", tmp_path / "keep", "keep")
    cont = run_b(raw, out / "state_A.json", tmp_path / "cont", "continue")
    assert keep["history"] == "keep" and keep["steps"] == B_STEPS and cont["steps"] == A_STEPS + B_STEPS
    assert physics(tmp_path / "keep") == physics(tmp_path / "cont")        # A_STEPS is a multiple of the rows'
    rows = lines(tmp_path / "keep" / "series.csv")
    assert rows[0].startswith("0,0.0,") and rows[-1].startswith(f"{B_STEPS},")
    cols = (tmp_path / "keep" / "series.csv").read_text().splitlines()[0].split(",")
    first = [float(x) for x in rows[0].split(",")[cols.index("w_gravity"):]]
    # the account starts afresh: no work yet; the dashpots' start credit (half of the first kick's booking)
    assert first[:2] == [0.0, 0.0] and abs(first[2]) < 1e-6 and first[3:5] == [0.0, 0.0]
    assert abs(keep["energy"]["balance_error_rel"]) < 1e-3
    assert all(float(r.split(",")[-1]) == 0.0 for r in lines(tmp_path / "keep" / "particles.csv")[:46])  # theta


def test_reset_starts_without_history_and_differs(whole, tmp_path):
    raw, out = whole
    reset = run_b(raw, out / "state_A.json", tmp_path / "reset", "reset")
    assert reset["history"] == "reset"
    keep = run_b(raw, out / "state_A.json", tmp_path / "keep", "keep")
    ft = {m: [float(r.split(",")[6]) for r in lines(tmp_path / m / "contacts.csv") if r.startswith("0,")]
          for m in ("reset", "keep")}
    # at its first snapshot the reset run has only the one increment of its start on each tangential spring
    assert max(abs(x) for x in ft["reset"]) < 0.2 * max(abs(x) for x in ft["keep"])
    assert physics(tmp_path / "reset") != physics(tmp_path / "keep")
    assert keep["history"] == "keep"


def test_a_state_without_history_is_started_as_reset(whole, tmp_path):
    """A crossdem-state-1 file (or a -2 file from another engine's snapshot) is read as 'no history'; the run
    is the reset start, bit for bit, and its meta says so; 'continue' is refused."""
    raw, out = whole
    state = json.loads((out / "state_A.json").read_text())
    old = {k: v for k, v in state.items() if k != "history"}
    old["format"] = "crossdem-state-1"
    (tmp_path / "old.json").write_text(json.dumps(old))
    meta = run_b(raw, tmp_path / "old.json", tmp_path / "old", "keep")
    assert meta["history"] == "reset"
    run_b(raw, out / "state_A.json", tmp_path / "reset", "reset")
    for f in ("series.csv", "particles.csv", "contacts.csv"):
        assert (tmp_path / "old" / f).read_bytes() == (tmp_path / "reset" / f).read_bytes(), f
    with pytest.raises(CaseError) as e:
        run_b(raw, tmp_path / "old.json", tmp_path / "cont", "continue")
    assert e.value.key == "particles.packing"
    with pytest.raises(CaseError) as e:
        run_b(raw, out / "state_A.json", tmp_path / "bad", "kept")
    assert e.value.key == "--engine-opt history"


def test_continue_needs_the_states_time_step_keep_takes_another(whole, tmp_path):
    raw, out = whole
    r2 = copy.deepcopy(raw)
    r2["time"] = {"dt": 5e-5}
    with pytest.raises(CaseError) as e:
        run_b(r2, out / "state_A.json", tmp_path / "c", "continue")
    assert e.value.key == "time.dt"
    meta = run_b(r2, out / "state_A.json", tmp_path / "k", "keep")
    assert meta["history"] == "keep" and meta["status"] == "complete"
    assert math.isfinite(meta["energy"]["balance_error_rel"]) and abs(meta["energy"]["balance_error_rel"]) < 1e-3


def test_the_incremental_normal_spring_restarts_exactly_and_refuses_a_reset(tmp_path):
    """Eq. (1)'s normal force is history too (H_FN): kept in the state, it restarts bit for bit; a start from it
    without that history (reset, or a state that lacks it) is refused rather than run from zero force."""
    raw = scene()
    raw["effects"]["normal_spring"]["form"] = "incremental"
    raw["stages"][1]["duration"] = 500 * 1e-4
    run_protocol(case_from_dict(raw, source=str(CASES / "biaxial46.toml")), tmp_path / "whole", command=["test"])
    state = json.loads((tmp_path / "whole" / "state_A.json").read_text())
    h = state_history(state)
    assert h["kept"] == ["FN", "FT"] and np.count_nonzero(np.asarray(h["pairs"]["rows"])[:, h["columns"].index("FN")])
    run_b(raw, tmp_path / "whole" / "state_A.json", tmp_path / "restart", "continue")
    a, b = stage_rows(tmp_path / "whole", "B"), stage_rows(tmp_path / "restart", "B")
    assert a["series"] and all(a[k] == b[k] for k in a)
    with pytest.raises(CaseError) as e:
        run_b(raw, tmp_path / "whole" / "state_A.json", tmp_path / "reset", "reset")
    assert e.value.key == "--engine-opt history"
    old = dict(state, format="crossdem-state-1")
    old.pop("history")
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(CaseError) as e:
        run_b(raw, tmp_path / "old.json", tmp_path / "old", "keep")
    assert e.value.key == "effects.normal_spring.form"


def test_an_external_engine_starts_its_branches_with_the_history_reset(tmp_path):
    """YADE cannot take the reference's contact history (adapters.external.ExternalAdapter.run): its branches
    start from positions and whole-step velocities only, and their meta says so."""
    from crossdem.cli import main
    from tests.helpers import require
    require("yade")
    short = [f"branches.{b}.stages.compression.duration=0.005" for b in ("phi30", "phi15")]
    assert main(["run", str(CASES / "biaxial46.toml"), "--engine", "yade", "--out", str(tmp_path), "--quiet",
                 *[x for s in short for x in ("--set", s)]]) == 0
    for b in ("phi30", "phi15"):
        meta = json.loads((tmp_path / b / "meta.json").read_text())
        assert meta["status"] == "complete" and meta["history"] == "reset"
    assert "history" not in json.loads((tmp_path / "prepare" / "meta.json").read_text())
    assert state_history(json.loads((tmp_path / "initial_state.json").read_text())) is not None   # the reference's


def test_reset_effect_measures_what_the_reset_changes(tmp_path):
    from crossdem.history import EARLY_STRAIN, MEASURED, reset_effect
    from reference_dem.case import load_case
    short = [f"branches.{b}.stages.compression.duration=0.1" for b in ("phi30", "phi15")]
    r = reset_effect(load_case(CASES / "biaxial46.toml", short), tmp_path)
    assert set(r["branches"]) == {"phi30", "phi15"} and r["early_strain"] == EARLY_STRAIN
    for b, e in r["branches"].items():
        assert set(e["keep"]) == set(e["reset"]) == set(MEASURED)
        assert all(math.isfinite(e["keep"][q]) and math.isfinite(e["reset"][q]) for q in MEASURED), b
        assert e["difference"]["early_stiffness_Pa"] == e["reset"]["early_stiffness_Pa"] - e["keep"]["early_stiffness_Pa"]
        assert e["keep"]["early_stiffness_Pa"] != e["reset"]["early_stiffness_Pa"]       # the history matters
        assert json.loads((tmp_path / "keep" / b / "meta.json").read_text())["history"] == "keep"
        assert json.loads((tmp_path / "reset" / b / "meta.json").read_text())["history"] == "reset"
    assert state_history(json.loads((tmp_path / "keep" / "initial_state.json").read_text())) is not None
