"""Properties of one disc-disc contact force, F(0), over random two-disc configurations.

``Simulation(case)`` evaluates F(0) with the case's whole-step velocities in its constructor
(then shifts the velocities to v(-dt/2), which does not touch ``force``/``torque``/``hist``).
Effects: normal_spring + tangential_spring + dashpots + coulomb, no gravity, no walls (one
compiled kernel), and the same without dashpots (a second one) for the plain Coulomb cap.

Tolerances are REL_TOL times the force scale of ``expected_contact``: the sum of the magnitudes of
every term that enters the contact law (so a cancellation between terms can neither hide a real
error behind a small result nor fail a test on round-off).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, example, given, note, settings
from hypothesis import strategies as st

from reference_dem import assemble as asm
from reference_dem.case import case_from_dict
from reference_dem.engine import Simulation

REL_TOL = 1e-9            # relative to the force scale: round-off only
DT = 1e-5                 # s; forced (only F(0) is read, stability is irrelevant)
DENSITY, THICKNESS = 2650.0, 0.01

# When an example fails, hypothesis' pytest plugin imports libcst (to print an @example patch); here that
# import warns (mypy_extensions.TypedDict), and pyproject's filterwarnings = error would turn a plain test
# failure into an INTERNALERROR that aborts the session.
pytestmark = pytest.mark.filterwarnings("ignore:mypy_extensions.TypedDict is deprecated:DeprecationWarning")

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=150,
                    suppress_health_check=[HealthCheck.too_slow])


# ----------------------------------------------------------------------------- configurations
@st.composite
def two_discs(draw):
    """Two overlapping discs (overlap in [1e-3, 0.3) x the smaller radius) and the contact law."""
    f = st.floats
    r0 = draw(f(0.005, 0.02))
    r1 = draw(f(0.005, 0.02))
    overlap = draw(f(1e-3, 0.3, exclude_max=True)) * min(r0, r1)
    alpha = draw(f(0.0, 2 * math.pi))                 # direction from disc 0 to disc 1
    x0, y0 = draw(f(-0.05, 0.05)), draw(f(-0.05, 0.05))
    dist = r0 + r1 - overlap
    v = [draw(f(-2.0, 2.0)) for _ in range(4)]
    kn = draw(f(1e3, 1e6))
    return {
        "r": (r0, r1),
        "x": (x0, x0 + dist * math.cos(alpha)), "y": (y0, y0 + dist * math.sin(alpha)),
        "vx": (v[0], v[2]), "vy": (v[1], v[3]),
        "omega": (draw(f(-500.0, 500.0)), draw(f(-500.0, 500.0))),
        "kn": kn, "kt": kn * draw(f(0.1, 1.0)),
        "beta": draw(f(0.0, 1e-3)),
        "phi_deg": draw(f(0.0, 60.0)),
    }


SLIPPING = {  # fast spin, light overlap, low friction: the elastic tangential force exceeds the cap
    "r": (0.01, 0.008), "x": (0.0, 0.0179), "y": (0.0, 0.0), "vx": (0.0, 0.0), "vy": (0.0, 0.0),
    "omega": (400.0, 300.0), "kn": 1e4, "kt": 1e4, "beta": 1e-4, "phi_deg": 5.0}
STICKING = dict(SLIPPING, omega=(1.0, 0.0), phi_deg=45.0, x=(0.0, 0.017))


def case_dict(c: dict, dashpots: bool = True) -> dict:
    effects = {"normal_spring": {"kn": c["kn"]}, "tangential_spring": {"kt": c["kt"]},
               "coulomb": {"phi_deg": c["phi_deg"]}}
    if dashpots:
        effects["dashpots"] = {"beta": c["beta"]}
    return {
        "case": {"name": "contact_property"},
        "geometry": {"thickness": THICKNESS}, "material": {"density": DENSITY},
        "particles": {"overlap_tolerance": 0.49, "list": [
            {"x": c["x"][k], "y": c["y"][k], "r": c["r"][k], "vx": c["vx"][k], "vy": c["vy"][k],
             "omega": c["omega"][k]} for k in (0, 1)]},
        "effects": effects,
        "time": {"dt": DT, "force": True},
        "stages": [{"name": "s", "duration": 10 * DT}],
    }


def simulate(c: dict, dashpots: bool = True) -> Simulation:
    return Simulation(case_from_dict(case_dict(c, dashpots)))


def rotated(c: dict, theta: float) -> dict:
    cs, sn = math.cos(theta), math.sin(theta)
    out = dict(c)
    out["x"] = tuple(cs * x - sn * y for x, y in zip(c["x"], c["y"]))
    out["y"] = tuple(sn * x + cs * y for x, y in zip(c["x"], c["y"]))
    out["vx"] = tuple(cs * x - sn * y for x, y in zip(c["vx"], c["vy"]))
    out["vy"] = tuple(sn * x + cs * y for x, y in zip(c["vx"], c["vy"]))
    return out


def expected_contact(c: dict, dashpots: bool = True) -> dict:
    """The contact law of assemble._contact_block, written out independently (paper eqs. 1-4, C8, C9).

    n from disc 0 to disc 1, t = n rotated +90 deg; fn, ft are the force on disc 1 (disc 0 gets
    the opposite); vt is the tangential velocity of disc 0's contact point relative to disc 1's.
    """
    (x0, x1), (y0, y1), (r0, r1) = c["x"], c["y"], c["r"]
    dx, dy = x1 - x0, y1 - y0
    dist = math.hypot(dx, dy)
    nx, ny = dx / dist, dy / dist
    delta = r0 + r1 - dist
    vrx, vry = c["vx"][0] - c["vx"][1], c["vy"][0] - c["vy"][1]
    vn = vrx * nx + vry * ny
    vt = -vrx * ny + vry * nx + c["omega"][0] * r0 + c["omega"][1] * r1
    beta = c["beta"] if dashpots else 0.0
    fn = max(0.0, c["kn"] * delta + beta * c["kn"] * vn)
    ft_el = c["kt"] * vt * DT
    cap = math.tan(math.radians(c["phi_deg"])) * fn
    slipping = abs(ft_el) > cap
    ft = math.copysign(cap, ft_el) if slipping else ft_el + beta * c["kt"] * vt
    scale = (c["kn"] * delta + beta * c["kn"] * (abs(vrx) + abs(vry))
             + (c["kt"] * DT + beta * c["kt"]) * (abs(vrx) + abs(vry) + abs(c["omega"][0] * r0)
                                                 + abs(c["omega"][1] * r1)))
    return {"fn": fn, "ft": ft, "ft_el": ft_el, "cap": cap, "slipping": slipping, "n": (nx, ny),
            "delta": delta, "vt": vt, "beta": beta, "kt": c["kt"], "scale": max(scale, 1e-300)}


def away_from_slip_threshold(e: dict) -> bool:
    """With dashpots the law jumps by Ct*vt where |elastic| = cap: stay clear of that set (unless no jump)."""
    jump = e["beta"] * e["kt"] * abs(e["vt"])
    return jump <= REL_TOL * e["scale"] or abs(abs(e["ft_el"]) - e["cap"]) > 1e-6 * e["scale"]


def the_contact(sim: Simulation) -> dict:
    ct = sim.contacts_table()
    assert list(ct["i"]) == [0] and list(ct["j"]) == [1], ct
    return {k: float(v[0]) for k, v in ct.items()}


# ----------------------------------------------------------------------------- (a) Newton's third law
@SETTINGS
@given(c=two_discs())
@example(c=SLIPPING)
@example(c=STICKING)
def test_newton_third_law(c):
    sim = simulate(c)
    e = expected_contact(c)
    note(f"expected {e}")
    f0, f1 = sim.force
    assert np.all(np.abs(f0 + f1) <= REL_TOL * e["scale"]), (f0, f1)
    # torques: each disc gets -(its lever) * ft, so tau_0 / r_0 == tau_1 / r_1
    t0, t1 = sim.torque
    r0, r1 = c["r"]
    assert abs(t0 * r1 - t1 * r0) <= REL_TOL * e["scale"] * r0 * r1, (t0, t1)


# ----------------------------------------------------------------------------- (b) rotation invariance
@SETTINGS
@given(c=two_discs(), theta=st.floats(-math.pi, math.pi))
@example(c=SLIPPING, theta=1.0)
@example(c=STICKING, theta=-2.5)
def test_rotation_invariance(c, theta):
    e = expected_contact(c)
    assume(away_from_slip_threshold(e))
    a, b = simulate(c), simulate(rotated(c, theta))
    cs, sn = math.cos(theta), math.sin(theta)
    rot = np.array([[cs, -sn], [sn, cs]])
    tol = REL_TOL * e["scale"]
    assert np.all(np.abs(b.force - a.force @ rot.T) <= tol), (a.force, b.force)
    lever = max(c["r"])
    assert np.all(np.abs(b.torque - a.torque) <= tol * lever), (a.torque, b.torque)
    ca, cb = the_contact(a), the_contact(b)
    assert abs(ca["fn"] - cb["fn"]) <= tol and abs(ca["ft"] - cb["ft"]) <= tol


# ----------------------------------------------------------------------------- (c) the Coulomb cap
@SETTINGS
@given(c=two_discs())
@example(c=SLIPPING)
@example(c=STICKING)
def test_coulomb_cap_without_dashpots(c):
    """No dashpots: the whole tangential force is elastic, so |ft| <= tan(phi) fn, equal when slipping."""
    e = expected_contact(c, dashpots=False)
    sim = simulate(c, dashpots=False)
    k = the_contact(sim)
    tol = REL_TOL * e["scale"]
    tanphi = math.tan(math.radians(c["phi_deg"]))
    assert abs(k["ft"]) <= tanphi * k["fn"] + tol, (k, e)
    assert abs(k["fn"] - e["fn"]) <= tol
    if e["slipping"]:
        assert abs(abs(k["ft"]) - tanphi * k["fn"]) <= tol
    # the stored history is the (capped) elastic force
    h = sim.hist[0]
    assert abs(h[asm.H_FT] - k["ft"]) <= tol


@SETTINGS
@given(c=two_discs())
@example(c=SLIPPING)
@example(c=STICKING)
def test_coulomb_cap_with_dashpots_on_the_history(c):
    """With dashpots the tangential dashpot is added uncapped while sticking; the elastic history is capped."""
    e = expected_contact(c)
    sim = simulate(c)
    k = the_contact(sim)
    tol = REL_TOL * e["scale"]
    h = sim.hist[0]
    tanphi = math.tan(math.radians(c["phi_deg"]))
    assert abs(h[asm.H_FT]) <= tanphi * h[asm.H_OUT_FN] + tol, (h, e)
    assert h[asm.H_OUT_FN] == k["fn"] and h[asm.H_OUT_FT] == k["ft"]


def test_the_examples_slip_and_stick():
    """The explicit examples cover both branches of the slip law (else the cap tests could be vacuous)."""
    assert expected_contact(SLIPPING)["slipping"] and expected_contact(SLIPPING, dashpots=False)["slipping"]
    assert not expected_contact(STICKING)["slipping"]
    k = the_contact(simulate(SLIPPING, dashpots=False))
    assert k["ft"] > 0.0 and k["ft"] == pytest.approx(math.tan(math.radians(5.0)) * k["fn"], rel=REL_TOL)


# ----------------------------------------------------------------------------- (d) the contact law itself
@SETTINGS
@given(c=two_discs())
@example(c=SLIPPING)
@example(c=STICKING)
def test_force_equals_the_contact_law(c):
    """F(0) and the torques against the law written out by hand: catches sign errors (a)-(c) cannot.

    F(0) is evaluated with the half-step velocities v(-dt/2) the engine starts from (C10), so the
    hand-written law is fed those."""
    assume(away_from_slip_threshold(expected_contact(c)))
    sim = simulate(c)
    c = dict(c, vx=tuple(sim.vel[:, 0]), vy=tuple(sim.vel[:, 1]), omega=tuple(sim.omega))
    e = expected_contact(c)
    assume(away_from_slip_threshold(e))
    event("slipping" if e["slipping"] else "sticking")
    event("tension clipped" if e["fn"] == 0.0 else "compressive")
    tol = REL_TOL * e["scale"]
    k = the_contact(sim)
    assert abs(k["fn"] - e["fn"]) <= tol and abs(k["ft"] - e["ft"]) <= tol, (k, e)
    assert abs(k["overlap"] - e["delta"]) <= 1e-12 * max(c["r"])
    nx, ny = e["n"]
    f1 = np.array([e["fn"] * nx - e["ft"] * ny, e["fn"] * ny + e["ft"] * nx])
    assert np.all(np.abs(sim.force[1] - f1) <= tol) and np.all(np.abs(sim.force[0] + f1) <= tol)
    r0, r1 = c["r"]
    assert abs(sim.torque[0] + r0 * e["ft"]) <= tol * r0 and abs(sim.torque[1] + r1 * e["ft"]) <= tol * r1
