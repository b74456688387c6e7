"""Committed native output of YADE and LIGGGHTS (tests/data/<engine>_<case>/) read back by each adapter's
reader: it equals a fresh reference run of its case to round-off, follows our sign convention at walls, and
an unfinished output (no done marker) is refused. No engine runs here: the output was written by the
engines and committed (split from tests/test_adapter_conformance.py)."""
import math
import shutil

import numpy as np
import pytest

from adapters import get_adapter
from reference_dem.case import load_case
from reference_dem.engine import run_case
from reference_dem.errors import ResultError
from reference_dem.results import load_run
from tests.engine_cases import DATA, EXTERNAL, read_committed
from tests.helpers import assert_close, assert_scaled, merged_contacts

DATASETS = [(e, name) for e, spec in EXTERNAL.items() for name in spec.data]
# Head-on collision and a disc dropped on a frictionless floor: no shear history, so only round-off
# separates two engines of one model (tests/test_adapter_conformance.py RTOL_HEAD_ON).
RTOL_HEAD_ON = 1e-12
# The analytic resting overlap m g / Kn and floor force m g.
RTOL_STATIC = 1e-9

# Committed output against a fresh reference run of its case: round-off, measured at most 3e-16 of the
# largest value (liggghts_oblique, contact forces and omega) and 2.2e-16 m/s in the velocities. Held to
# RTOL_HEAD_ON, and the translational velocities to 1e-14 m/s absolute as well.
RTOL_COMMITTED = RTOL_HEAD_ON
ATOL_COMMITTED_VELOCITY = 1e-14


@pytest.mark.parametrize("engine, name", DATASETS)
def test_committed_output_reads_back_as_the_reference_run(tmp_path, engine, name):
    c, run = read_committed(engine, name, tmp_path / "read")
    run_case(c, tmp_path / "ref")
    ref = load_run(tmp_path / "ref")
    assert run.meta["status"] == "complete" and ref.meta["status"] == "complete"
    assert len(run.snapshots) == len(ref.snapshots) and len(run.series) == len(ref.series)
    assert_close(ref.particles, run.particles, ("x", "y", "vx", "vy", "omega"), RTOL_COMMITTED, name)
    for col in ("vx", "vy"):
        assert np.allclose(run.particles[col], ref.particles[col], rtol=0, atol=ATOL_COMMITTED_VELOCITY), col
    m = merged_contacts(ref.contacts, run.contacts)
    for col in ("nx", "ny", "fn", "ft", "overlap"):
        assert_scaled(m[col + "_r"], m[col + "_e"], RTOL_COMMITTED, (name, col))
    pairs = run.contacts[run.contacts.j >= 0]
    assert (pairs.i < pairs.j).all()                   # a disc pair once, lower index first
    if name.endswith("head_on"):                       # the discs rebound
        last = run.particles[run.particles.snapshot == run.snapshots.snapshot.iloc[-1]]
        assert last.vx.iloc[0] < 0 < last.vx.iloc[1]
    if c.has("coulomb") and len(m):                  # Coulomb's bound holds in the engine's contacts
        live = m[m.fn_e > 0]
        mu = math.tan(math.radians(c.param("coulomb", "phi_deg")))
        assert np.all(np.abs(live.ft_e[live.j >= 0]) <= mu * live.fn_e[live.j >= 0] * (1 + 1e-12))


@pytest.mark.parametrize("engine, name", [(e, n) for e, n in DATASETS if n.endswith("on_floor")])
def test_committed_wall_contacts_follow_our_convention(tmp_path, engine, name):
    c, run = read_committed(engine, name, tmp_path)
    _, cons = run.snapshot(int(run.snapshots.snapshot.iloc[-1]))
    m = c.mass()[0]
    assert len(cons) == 1
    k = cons.iloc[0]
    assert k.i == 0 and k.j == -1                      # disc 0 against wall 0
    assert (k.nx, k.ny) == (0.0, -1.0)                 # from the disc towards the floor
    assert k.fn == pytest.approx(m * 9.81, rel=RTOL_STATIC)      # pushes the floor down with its weight
    assert k.overlap == pytest.approx(m * 9.81 / 1e4, rel=RTOL_STATIC)
    assert run.series.wall_bottom_fy.iloc[-1] == pytest.approx(-m * 9.81, rel=RTOL_STATIC)


@pytest.mark.parametrize("engine, name", DATASETS)
def test_reader_refuses_unfinished_output(tmp_path, engine, name):
    src = DATA / name
    eng = tmp_path / "engine"
    shutil.copytree(src, eng)
    (eng / EXTERNAL[engine].done_marker).unlink()
    with pytest.raises(ResultError, match="without finishing"):
        get_adapter(engine).read_output(load_case(src / "case.toml"), eng, tmp_path, {})
