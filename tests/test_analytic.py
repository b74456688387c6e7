"""The reference engine against closed-form solutions (verification-benchmarks.md, sections 1.3-1.5).

Each test runs a small scene and compares what the engine gives with an exact solution. Where
the engine's answer carries a discretisation error, the test runs a sequence of time steps and
checks that the error falls with dt at the expected order, and that the finest one is within a
tolerance taken from the measured first-order error coefficient. Where the answer holds exactly
in the discrete scheme too (a fixed point, a conserved quantity), the tolerance is round-off.

One part of the contact law (C9) makes the engine differ from rigid-body Coulomb friction, on
purpose (it is what YADE and LIGGGHTS do): while a contact "sticks" (elastic tangential force
below the cap) the tangential dashpot Ct*v_t is added uncapped, so on a fresh contact with a large
slip velocity the total tangential force exceeds mu*Fn for the few steps the elastic part needs
to reach the cap. With the paper's beta this matters (about 21 % more spin in the oblique impact
below, 1.7 % earlier end of slip for the rolling disc). The tests compare the engine with the
exact solution of the continuous C9 model (derived below) and with the rigid-body closed form
where the C9 onset is absent (beta = 0); with the paper's beta the size of the discrepancy is
asserted, so that it stays visible and a change of the model shows up.

Sign conventions: y up, gravity along -y, omega positive counter-clockwise; a wall's normal points
into the domain; Simulation.wforce is the force of the discs on each wall.
"""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from reference_dem.case import case_from_dict
from reference_dem.engine import Simulation


def brentq(f, a, b, xtol=1e-16, rtol=1e-14, maxiter=200):
    """A root of f in [a, b] (f(a), f(b) of opposite signs) by bisection, to |b - a| <= xtol + rtol |x|."""
    fa, fb = f(a), f(b)
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    assert fa * fb < 0.0, (a, b, fa, fb)
    for _ in range(maxiter):
        m = 0.5 * (a + b)
        fm = f(m)
        if fm == 0.0 or b - a <= xtol + rtol * abs(m):
            return m
        if (fm < 0.0) == (fa < 0.0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)

ROOT = Path(__file__).resolve().parents[1]
TWO_DISC_TOML = ROOT / "cases" / "two_disc_impact.toml"

# ----------------------------------------------------------------------------- constants of the scenes
# The paper's constants (paper-model.md section 2) and C1.
R = 0.010                 # m, disc radius
RHO = 2650.0              # kg/m^3
THICKNESS = 0.01          # m (C1)
KN = 1.0e4                # N/m
KT = 5.0e3                # N/m
BETA = 5.0e-4             # s: Cn = BETA*KN, Ct = BETA*KT
G = 9.81                  # m/s^2
MASS = RHO * math.pi * R ** 2 * THICKNESS      # C1: 8.3e-3 kg

# ----------------------------------------------------------------------------- tolerances (module constants)
# Convergence studies halve dt twice by a factor 4; every error must fall, at an observed order of at
# least MIN_ORDER. The leapfrog is second order for smooth forces; at contact onset the normal force
# jumps from 0 to Cn*v0 between two steps (and the Coulomb stick/slip switch is a jump too), which
# makes the impact results first order: measured orders 0.99-1.02 (impact), 0.90-0.98 (slip time).
MIN_ORDER = 0.8

# 1. Head-on impact, tension clipped (C9). First-order error coefficients measured over 25 steps
#    from 1e-4 s to 1e-6 s: e: -242 /s * dt, duration: -273 /s * dt (both constant to 1 %), i.e.
#    1.51e-3 and 1.71e-3 at dt = 6.25e-6 s. Tolerance: twice that.
DTS_IMPACT = (1.0e-4, 2.5e-5, 6.25e-6)
RTOL_IMPACT_FINEST = 3.0e-3
#    Richardson extrapolation with the first-order term removed, (4 f(dt/4) - f(dt))/3, from the two
#    finest steps: measured residual 1.3e-5 (e) and 3.9e-5 (duration); the tolerance is 2.5x that.
RTOL_IMPACT_EXTRAPOLATED = 1.0e-4
#    Tension allowed: the contact ends at overlap 0 with the attractive dashpot force Cn*e*v0 still on;
#    the discrete contact ends at a step boundary, so that force acts for up to one step too long or
#    too short: |e error| / e <= Cn*dt/m* (derived; measured at most 0.87 of it over 25 steps). The
#    duration, from positions, converges like the clipped one (coefficient -248 /s).
ALLOW_EXIT_STEPS = 1.0
N_FREE_STEPS = 3          # steps of free flight before the contact; the first contact comes half a step later

# 2. Disc resting on a wall: the static state is a fixed point of the leapfrog (Kn*delta = m*g, v = 0),
#    so after settling only the residual of the damped oscillation (exp(-zeta*w0*T) ~ e^-90) and the
#    round-off of the position (ulp(y) / delta ~ 2e-13) remain. Measured: 3.3e-13 (overlap), 1.7e-16 (force).
DT_REST = 2.0e-5
T_REST = 0.3              # s: zeta*w0*T = 0.274 * 1096 /s * 0.3 s = 90
DROP_GAP = 5.0e-4         # m: the disc starts this far above the wall and bounces before it settles
RTOL_STATIC = 1.0e-9

# 3. Disc sliding then rolling on a frictional wall (u0 = 0.5 m/s, wall_phi = 30 deg).
U0 = 0.5                  # m/s
WALL_PHI_SLIDE = 30.0     # deg
DTS_SLIDE = (6.25e-6, 1.5625e-6, 3.90625e-7)
DT_SLIDE_COARSE = 2.5e-5
#    During gross sliding v, omega and the slip velocity change at constant rates -mu*g, -2*mu*g/R and
#    -3*mu*g exactly (Fn = m*g at rest vertically, Ft = mu*Fn): round-off only (measured 6e-14).
RTOL_SLIDE_RATE = 1.0e-9
#    Angular momentum about the contact line, I*omega - m*R*v, is conserved exactly by the scheme
#    (lever = radius), so v = (2*u0 + slip)/3; once the slip has decayed (zeta_t = 0.34, 16 decay
#    times) v = 2*u0/3 to round-off. Measured 4.3e-14.
RTOL_ROLLING_SPEED = 1.0e-9
#    End of slip (first zero of v + omega*R, linearly interpolated) against the exact solution of the
#    compliant model with beta = 0: first order, measured 1.77e-4, 5.07e-5, 1.31e-5 at DTS_SLIDE.
#    Tolerance 3x the finest.
RTOL_SLIP_TIME_FINEST = 4.0e-5
#    The same against the rigid-body u0/(3 mu g): the elastic ramp of the tangential spring delays the
#    end of slip by cap/(2 kt u0) = 3.2e-4 * t_s (derived); tolerance 3x.
RTOL_SLIP_TIME_CLOSED_FORM = 1.0e-3
#    With beta > 0 the discrete stick ramp at the start (a few steps of the uncapped dashpot Ct*u0)
#    ends at a step boundary: the error is bounded by ONSET_STEPS steps of that dashpot impulse,
#    Ct*v*dt, relative to the total friction impulse (derived; measured at most 1.37 steps over 10
#    steps from 2.5e-5 to 3.9e-7 s for the slide, 0.83 for the oblique impact).
ONSET_STEPS = 2.0

# 4. Oblique impact on a frictional wall (v_n = 0.5 m/s, tan(theta) = 5, wall_phi = 15 deg).
V_N = 0.5                 # m/s
TAN_THETA = 5.0           # > 3 mu (1+e) = 1.07 (gross sliding) and > mu*Kn/Kt = 0.54 (slides from step 1)
WALL_PHI_IMPACT = 15.0    # deg
DT_OBLIQUE = 1.0e-5
DTS_OBLIQUE = (2.5e-5, 6.25e-6, 1.5625e-6)
#    beta = 0: every contact step slides, so the tangential impulse is mu times the normal one step by
#    step and omega' = 2 mu Delta(v_n) / R holds exactly in the scheme; measured 1e-15.
RTOL_SLIDING_IMPULSE = 1.0e-9
#    beta = 0: e = 1 up to the second-order error of the undamped spring, (1-e) = 0.073 (w0 dt)^2
#    (measured 3.1e-6 at 6.25e-6 s, 4.5e-5 at 2.5e-5 s): 1-e at DT_OBLIQUE is about 8e-6.
ATOL_ELASTIC_RESTITUTION = 3.0e-5
#    Rigid-body spin with the paper's damping: a tolerance well above the discretisation error
#    (measured 4e-5 at 1.6e-6 s against the C9 solution), far below the 21 % C9 excess.
RTOL_OBLIQUE_SPIN_CLOSED_FORM = 1.0e-2
#    beta > 0: the normal restitution of the wall impact converges at first order (coefficient -95 /s;
#    measured 2.4e-3, 5.9e-4, 1.49e-4 at DTS_OBLIQUE). Tolerance 2x the finest.
RTOL_OBLIQUE_E_FINEST = 3.0e-4

# 5. Energy. Eight discs in a 0.1 m box. Conservative (normal spring only): the leapfrog conserves a
#    shadow energy, but each contact onset (a kink of the force, between two steps) leaves an
#    O((w dt)^2) error in the energy, of either sign, and these add up over the collisions like a
#    random walk. Max |E - E0|/E0 over 2e5 steps for this scene: 1.3e-2 (dt = 1e-4 s), 1.0e-2 (5e-5 s),
#    1.56e-3 (2.5e-5 s), 2.4e-4 (1.25e-5 s); at DT_ENERGY (w dt <= 0.065 for the lightest pair,
#    dt = 0.032 dt_crit) over 12 seeds: median 1.06e-3, worst 1.75e-3. Tolerance 2.3x the worst seed.
BOX = 0.1                 # m
DT_ENERGY = 2.5e-5
STEPS_ENERGY = 200_000
RTOL_ENERGY_DRIFT = 4.0e-3
#    Dissipative (dashpots, tangential spring, Coulomb on discs and walls, gravity), 1 s (the discs
#    settle): max over time of |balance error| / (dissipated energy at the end): 2.41e-3 at 5e-5 s and
#    9.8e-4 at 2.5e-5 s for this scene, worst of 8 seeds 3.68e-3 and 1.81e-3. The error at the end
#    (nearly settled) falls at an observed order 1.91 (1.74 to 2.12 over the seeds); the maximum over time
#    falls only about 2x per halving because a sample taken inside a contact carries the O(dt)
#    half-step term of the current dashpot force. Tolerance 1.36x the worst seed at the coarser dt.
DTS_BALANCE = (5.0e-5, 2.5e-5)
T_BALANCE = 1.0
RTOL_BALANCE = 5.0e-3
MIN_BALANCE_ORDER = 1.5
#    One damped two-disc impact, the balance error after separation: starting half a step before the
#    contact it is -1.20e-7 J = 6.7e-5 of the dissipated energy at dt = 1e-5 s and -2.79e-8 J at
#    5e-6 s (order 2.1); the same tolerance and order as above.
DTS_BALANCE_IMPACT = (1.0e-5, 5.0e-6)
START_OVERLAP = 1.0e-4    # m: the "inside" run starts with the discs already overlapping, approaching


# ----------------------------------------------------------------------------- case factory
def _case_dict(particles, effects, dt, walls=(), overlap_tolerance=0.0, name="analytic"):
    return {
        "case": {"name": name},
        "geometry": {"thickness": THICKNESS},
        "material": {"density": RHO},
        "particles": {"list": [dict(p) for p in particles], "overlap_tolerance": overlap_tolerance},
        "walls": [dict(w) for w in walls],
        "effects": copy.deepcopy(effects),
        "time": {"dt": dt},
        "stages": [{"name": "run", "duration": 1.0}],
    }


def _wall(name, point, normal):
    return {"name": name, "point": list(point), "normal": list(normal)}


BOTTOM = _wall("bottom", (0.0, 0.0), (0.0, 1.0))


def _box():
    return [BOTTOM, _wall("top", (0.0, BOX), (0.0, -1.0)),
            _wall("left", (0.0, 0.0), (1.0, 0.0)), _wall("right", (BOX, 0.0), (-1.0, 0.0))]


def _frictional_effects(wall_phi_deg, beta, gravity=True, phi_deg=30.0):
    """normal + tangential spring + dashpots + Coulomb (discs and walls), optionally gravity.

    beta is a run-time parameter, so beta = 0 and beta = BETA share one compiled kernel.
    """
    e = {"normal_spring": {"kn": KN}, "tangential_spring": {"kt": KT}, "dashpots": {"beta": beta},
         "coulomb": {"phi_deg": phi_deg, "wall_phi_deg": wall_phi_deg}}
    if gravity:
        e["gravity"] = {"g": G}
    return e


def _sim(particles, effects, dt, walls=(), overlap_tolerance=0.0):
    return Simulation(case_from_dict(_case_dict(particles, effects, dt, walls, overlap_tolerance)))


# ----------------------------------------------------------------------------- helpers
def _rel(a, b):
    return (a - b) / abs(b)


def _orders(dts, errs):
    return [math.log(abs(errs[k]) / abs(errs[k + 1])) / math.log(dts[k] / dts[k + 1]) for k in range(len(errs) - 1)]


def _assert_converges(label, dts, errs, finest_tol, min_order=MIN_ORDER):
    """|errs| falls monotonically with dt, at an observed order >= min_order, to <= finest_tol."""
    orders = _orders(dts, errs)
    msg = (f"{label}: dt = {', '.join(f'{d:.4g}' for d in dts)} s; relative errors = "
           f"{', '.join(f'{e:+.3e}' for e in errs)}; observed orders = {', '.join(f'{p:.2f}' for p in orders)}")
    assert all(abs(errs[k + 1]) < abs(errs[k]) for k in range(len(errs) - 1)), "not decreasing: " + msg
    assert min(orders) >= min_order, f"order below {min_order}: " + msg
    assert abs(errs[-1]) <= finest_tol, f"finest error above {finest_tol:g}: " + msg
    return msg


def _damped_oscillator(v0, k, m, c):
    """x(t), x'(t) of m x'' = -(k x + c x'), x(0) = 0, x'(0) = v0 (under-damped); and w0, zeta, wd."""
    w0 = math.sqrt(k / m)
    zeta = c / (2.0 * math.sqrt(k * m))
    assert zeta < 1.0
    wd = w0 * math.sqrt(1.0 - zeta * zeta)

    def x(t):
        return v0 / wd * math.exp(-zeta * w0 * t) * math.sin(wd * t)

    def xdot(t):
        return v0 / wd * math.exp(-zeta * w0 * t) * (wd * math.cos(wd * t) - zeta * w0 * math.sin(wd * t))

    return x, xdot, w0, zeta, wd


def normal_impact_exact(m_star, kn, cn, v0, clip):
    """(e, contact duration, t*) of the linear spring-dashpot impact (section 1.3).

    Tension allowed: the contact ends at delta = 0, t = pi/wd, e = exp(-pi zeta / sqrt(1 - zeta^2)).
    Tension clipped (C9): the force Kn delta + Cn delta' reaches zero at t* < pi/wd, while delta > 0;
    from then on no force acts, the bodies separate at the constant rate delta'(t*), so
    e = -delta'(t*)/v0 and the time with overlap > 0 is t* + delta(t*)/(-delta'(t*)).
    """
    delta, rate, w0, zeta, wd = _damped_oscillator(v0, kn, m_star, cn)
    if not clip or cn == 0.0:
        return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta)), math.pi / wd, math.pi / wd
    t_star = brentq(lambda t: kn * delta(t) + cn * rate(t), 0.0, math.pi / wd, xtol=1e-16, rtol=1e-14)
    return -rate(t_star) / v0, t_star + delta(t_star) / (-rate(t_star)), t_star


def _stick_ramp_end(u0, cap, kt, m_eff, ct, cap_of_t=None):
    """End t1 of the onset 'stick' phase of a fresh contact with slip velocity u0 (C9), and s(t1).

    While the elastic part kt*x is below the cap the contact point obeys m_eff x'' = -(kt x + ct x')
    (x the tangential spring's stretch, s = x' the slip velocity); the phase ends when kt*x reaches
    the cap (a constant, or a function of time).
    """
    x, xdot, w0, zeta, wd = _damped_oscillator(u0, kt, m_eff, ct)
    t_peak = math.atan2(wd, zeta * w0) / wd           # x is largest here
    cap_f = cap_of_t if cap_of_t is not None else (lambda t: cap)
    assert kt * x(t_peak) > cap_f(t_peak), "the contact would stick: no gross sliding"
    g = lambda t: kt * x(t) - cap_f(t)
    if g(0.0) >= 0.0:
        return 0.0, u0
    t1 = brentq(g, 0.0, t_peak, xtol=1e-16, rtol=1e-14)
    return t1, xdot(t1)


def slide_roll_exact(u0, mu, beta):
    """Slip end time of a disc put on a wall with speed u0, no spin (C9 model, exact; section 1.5).

    Rigid body: t_s = u0/(3 mu g). The contact point of a disc (I = m R^2/2) on a wall has the
    effective mass m/3. C9 adds the onset stick phase (_stick_ramp_end) with cap = mu m g; after it,
    the slip velocity falls at 3 mu g: t_s = t1 + s(t1)/(3 mu g).
    """
    cap = mu * MASS * G
    t1, s1 = _stick_ramp_end(u0, cap, KT, MASS / 3.0, beta * KT)
    return t1 + s1 / (3.0 * mu * G)


def oblique_spin_exact(v_n, v_t, mu, beta):
    """(omega', e) after an oblique impact on a wall of a disc with no initial spin (C9 model, exact).

    Normal: the clipped spring-dashpot (normal_impact_exact, m* = m). Tangential: the onset stick phase
    against the growing cap mu*Fn(t), then gross sliding (Ft = mu Fn) to the end. Tangential impulse
    J_t = (m/3)(v_t - s(t1)) + mu (m (1+e) v_n - integral_0^t1 Fn dt), with integral_0^t1 Fn dt =
    m (v_n - delta'(t1)). beta = 0 gives the rigid-body result J_t = mu m (1+e) v_n, omega' = 2 J_t/(m R).
    Returns the magnitude of omega' (its sign follows from the geometry).
    """
    cn = beta * KN
    e, _, _ = normal_impact_exact(MASS, KN, cn, v_n, clip=True)
    delta, rate, *_ = _damped_oscillator(v_n, KN, MASS, cn)
    t1, s1 = _stick_ramp_end(v_t, None, KT, MASS / 3.0, beta * KT,
                             cap_of_t=lambda t: mu * (KN * delta(t) + cn * rate(t)))
    j_t = MASS / 3.0 * (v_t - s1) + mu * MASS * (e * v_n + rate(t1))
    return 2.0 * j_t / (MASS * R), e


# ============================================================================= 1. head-on impact
def _two_disc_case(dt, tension, start_overlap=None):
    """cases/two_disc_impact.toml with dt, the tension option, and the discs placed so that the contact
    begins half a step after N_FREE_STEPS steps of free flight (never exactly touching at a step, C12),
    or, with start_overlap, already overlapping by that much at t = 0."""
    d = tomllib.loads(TWO_DISC_TOML.read_text())
    a, b = d["particles"]["list"]
    assert a["r"] == b["r"] and a["y"] == b["y"]
    v_rel = a["vx"] - b["vx"]
    gap = (N_FREE_STEPS + 0.5) * v_rel * dt if start_overlap is None else -start_overlap
    a["x"], b["x"] = -(a["r"] + 0.5 * gap), a["r"] + 0.5 * gap
    if start_overlap is not None:
        d["particles"]["overlap_tolerance"] = 2.0 * start_overlap / a["r"]
    d["time"]["dt"] = dt
    d["effects"]["normal_spring"]["tension"] = tension
    return case_from_dict(d)


def _run_head_on(case, t_max):
    """Step one step at a time; (e, duration), the contact start and end taken from the overlaps.

    Before and after the contact the discs fly freely, so the overlap is exactly linear in time over
    those steps: the contact begins where the line through the last two free steps before it crosses
    zero, and ends where the line through the first two free steps after it does.
    """
    sim = Simulation(case)
    dt = case.dt
    v0, _ = sim.whole_step_velocity()
    v_in = v0[0, 0] - v0[1, 0]
    rsum = sim.rad[0] + sim.rad[1]
    n = int(math.ceil(t_max / dt))
    ov = np.empty(n)
    for k in range(n):
        ov[k] = rsum - math.hypot(*(sim.pos[1] - sim.pos[0]))
        sim.advance(1)
    inside = np.nonzero(ov > 0.0)[0]
    first, last = int(inside[0]), int(inside[-1])
    assert first >= 2 and last + 2 < n and np.all(ov[first:last + 1] > 0.0), "one contact, free flight around it"
    t_in = (first - 1) * dt - ov[first - 1] / (ov[first - 1] - ov[first - 2]) * dt
    t_out = (last + 1) * dt - ov[last + 1] / (ov[last + 2] - ov[last + 1]) * dt
    v1, _ = sim.whole_step_velocity()
    return (v1[1, 0] - v1[0, 0]) / v_in, t_out - t_in


def _impact_reference(tension):
    case = _two_disc_case(DTS_IMPACT[0], tension)
    m = case.mass()
    m_star = m[0] * m[1] / (m[0] + m[1])
    cn = case.param("dashpots", "beta") * case.param("normal_spring", "kn")
    v0 = case.particles.vx[0] - case.particles.vx[1]
    return m_star, cn, v0, normal_impact_exact(m_star, case.param("normal_spring", "kn"), cn, v0,
                                               clip=(tension == "clip"))


def test_two_disc_clipped_impact_restitution_and_duration_converge_to_exact_solution():
    m_star, cn, v0, (e_ex, dur_ex, t_star) = _impact_reference("clip")
    _, dur_allow, _ = normal_impact_exact(m_star, KN, cn, v0, clip=False)
    assert t_star < dur_ex < dur_allow            # the clip ends the force before the overlap ends
    runs = [_run_head_on(_two_disc_case(dt, "clip"), 2.5 * dur_ex) for dt in DTS_IMPACT]
    e_err = [_rel(e, e_ex) for e, _ in runs]
    d_err = [_rel(d, dur_ex) for _, d in runs]
    msg_e = _assert_converges(f"restitution (exact e = {e_ex:.6f})", DTS_IMPACT, e_err, RTOL_IMPACT_FINEST)
    msg_d = _assert_converges(f"contact duration (exact {dur_ex:.6e} s)", DTS_IMPACT, d_err, RTOL_IMPACT_FINEST)
    # first-order Richardson extrapolation from the two finest steps (ratio 4)
    ratio = DTS_IMPACT[-2] / DTS_IMPACT[-1]
    e_x = (ratio * runs[-1][0] - runs[-2][0]) / (ratio - 1.0)
    d_x = (ratio * runs[-1][1] - runs[-2][1]) / (ratio - 1.0)
    assert abs(_rel(e_x, e_ex)) <= RTOL_IMPACT_EXTRAPOLATED, f"extrapolated e = {e_x:.8f} vs {e_ex:.8f}; {msg_e}"
    assert abs(_rel(d_x, dur_ex)) <= RTOL_IMPACT_EXTRAPOLATED, \
        f"extrapolated duration = {d_x:.8e} vs {dur_ex:.8e} s; {msg_d}"


def test_two_disc_impact_with_tension_allowed_matches_textbook_restitution_and_duration():
    m_star, cn, v0, (e_ex, dur_ex, _) = _impact_reference("allow")
    runs = [_run_head_on(_two_disc_case(dt, "allow"), 2.5 * dur_ex) for dt in DTS_IMPACT]
    d_err = [_rel(d, dur_ex) for _, d in runs]
    _assert_converges(f"contact duration pi/wd = {dur_ex:.6e} s", DTS_IMPACT, d_err, RTOL_IMPACT_FINEST)
    for dt, (e, _) in zip(DTS_IMPACT, runs):
        bound = ALLOW_EXIT_STEPS * cn * dt / m_star
        assert abs(_rel(e, e_ex)) <= bound, \
            f"dt = {dt:g} s: e = {e:.6f} vs exp(-pi zeta/sqrt(1-zeta^2)) = {e_ex:.6f} " \
            f"(rel {_rel(e, e_ex):+.3e}, exit-step bound {bound:.3e})"


# ============================================================================= 2. disc resting on a wall
def test_disc_settled_on_wall_has_overlap_mg_over_kn_and_pushes_the_wall_with_its_weight():
    sim = _sim([{"x": 0.0, "y": R + DROP_GAP, "r": R}], _frictional_effects(30.0, BETA), DT_REST, [BOTTOM])
    sim.advance(int(round(T_REST / DT_REST)))
    weight = MASS * G
    overlap_pos = R - sim.pos[0, 1]
    ct = sim.contacts_table()
    v, w = sim.whole_step_velocity()
    assert len(ct["overlap"]) == 1 and ct["j"][0] == -1, f"one disc-wall contact expected, got {ct}"
    assert abs(_rel(overlap_pos, weight / KN)) <= RTOL_STATIC, \
        f"overlap {overlap_pos:.12e} m vs m g/Kn = {weight / KN:.12e} m"
    assert abs(_rel(ct["overlap"][0], weight / KN)) <= RTOL_STATIC
    assert abs(_rel(ct["fn"][0], weight)) <= RTOL_STATIC, f"contact fn {ct['fn'][0]:.12e} N vs m g = {weight:.12e} N"
    # the force of the disc on the wall: its weight, downward
    assert abs(_rel(sim.wforce[0, 1], -weight)) <= RTOL_STATIC, f"wall force {sim.wforce[0]} N vs (0, {-weight:.12e})"
    assert abs(sim.wforce[0, 0]) <= RTOL_STATIC * weight
    assert np.all(np.abs(v) <= RTOL_STATIC * math.sqrt(2 * G * DROP_GAP)) and abs(w[0]) * R <= 1e-12


# ============================================================================= 3. sliding, then rolling
def _slide_sim(dt, beta, u0=U0, wall_phi=WALL_PHI_SLIDE):
    """A disc resting on the wall at its static overlap (no vertical motion), sliding with u0 along +x."""
    return _sim([{"x": 0.0, "y": R - MASS * G / KN, "r": R, "vx": u0}],
                _frictional_effects(wall_phi, beta), dt, [BOTTOM], overlap_tolerance=1e-3)


def _slip(sim):
    """Slip velocity of the contact point along +x: v + omega*R (omega counter-clockwise)."""
    v, w = sim.whole_step_velocity()
    return v[0, 0] + w[0] * sim.rad[0]


def _slip_end(sim, t_guess):
    """Time of the first zero of the slip velocity (linear between the two steps around it)."""
    dt = sim.case.dt
    sim.advance(int(0.9 * t_guess / dt))
    s_prev, t_prev = _slip(sim), sim.t
    assert s_prev > 0.0, "slip ended before 0.9 t_s"
    for _ in range(int(0.2 * t_guess / dt) + 2):
        sim.advance(1)
        s = _slip(sim)
        if s <= 0.0:
            return t_prev + s_prev / (s_prev - s) * dt
        s_prev, t_prev = s, sim.t
    raise AssertionError(f"slip still {s_prev:.3e} m/s at 1.1 t_s")


def test_sliding_disc_decelerates_at_mu_g_and_ends_rolling_at_two_thirds_u0():
    mu = math.tan(math.radians(WALL_PHI_SLIDE))
    t_s = U0 / (3.0 * mu * G)
    dt = DT_SLIDE_COARSE
    sim = _slide_sim(dt, BETA)
    ts, vs, ws = [], [], []
    for _ in range(int(t_s / dt)):
        sim.advance(1)
        if 0.2 * t_s <= sim.t <= 0.8 * t_s:           # gross sliding, away from both ends
            v, w = sim.whole_step_velocity()
            ts.append(sim.t)
            vs.append(v[0, 0])
            ws.append(w[0])
    ts, vs, ws = map(np.asarray, (ts, vs, ws))
    a_v = np.polyfit(ts, vs, 1)[0]
    a_w = np.polyfit(ts, ws, 1)[0]
    a_s = np.polyfit(ts, vs + ws * R, 1)[0]
    assert abs(_rel(a_v, -mu * G)) <= RTOL_SLIDE_RATE, f"dv/dt = {a_v:.10g} vs -mu g = {-mu * G:.10g} m/s^2"
    assert abs(_rel(a_w, -2 * mu * G / R)) <= RTOL_SLIDE_RATE, \
        f"domega/dt = {a_w:.10g} vs -2 mu g/R = {-2 * mu * G / R:.10g} rad/s^2 (clockwise spin-up)"
    assert abs(_rel(a_s, -3 * mu * G)) <= RTOL_SLIDE_RATE
    sim.advance(int(2.0 * t_s / dt))                   # well past the end of slip: rolling, oscillation decayed
    v, w = sim.whole_step_velocity()
    assert abs(_rel(v[0, 0], 2.0 * U0 / 3.0)) <= RTOL_ROLLING_SPEED, \
        f"final speed {v[0, 0]:.12g} vs 2 u0/3 = {2 * U0 / 3:.12g} m/s"
    assert abs(v[0, 0] + w[0] * R) <= RTOL_ROLLING_SPEED * U0, f"still slipping: v + omega R = {v[0, 0] + w[0] * R:.3e}"
    assert w[0] < 0.0                                  # rolling to +x is a clockwise spin


def _slip_time_errors(beta, reference):
    """Relative errors of the slip end time against reference, at each of DTS_SLIDE."""
    return [_rel(_slip_end(_slide_sim(dt, beta), reference), reference) for dt in DTS_SLIDE]


def test_slip_end_time_without_tangential_damping_converges_and_matches_u0_over_3_mu_g():
    mu = math.tan(math.radians(WALL_PHI_SLIDE))
    t_rigid = U0 / (3.0 * mu * G)
    t_model = slide_roll_exact(U0, mu, beta=0.0)
    errs = _slip_time_errors(0.0, t_model)
    msg = _assert_converges(f"slip end vs the compliant-spring solution {t_model:.8e} s", DTS_SLIDE, errs,
                            RTOL_SLIP_TIME_FINEST)
    t_fine = t_model * (1.0 + errs[-1])
    assert abs(_rel(t_fine, t_rigid)) <= RTOL_SLIP_TIME_CLOSED_FORM, \
        f"slip end {t_fine:.8e} s vs u0/(3 mu g) = {t_rigid:.8e} s ({_rel(t_fine, t_rigid):+.3e}); {msg}"


def test_slip_end_time_with_paper_damping_converges_to_exact_c9_solution():
    mu = math.tan(math.radians(WALL_PHI_SLIDE))
    t_model = slide_roll_exact(U0, mu, beta=BETA)
    errs = _slip_time_errors(BETA, t_model)
    friction_impulse = mu * MASS * G * t_model
    for dt, err in zip(DTS_SLIDE, errs):
        bound = ONSET_STEPS * BETA * KT * U0 * dt / friction_impulse
        assert abs(err) <= bound, f"dt = {dt:g} s: slip end off the C9 solution {t_model:.8e} s by {err:+.3e} " \
                                  f"(bound {bound:.3e}); all: {[f'{e:+.2e}' for e in errs]}"
    assert abs(errs[-1]) < abs(errs[0])


def test_paper_damping_ends_slip_earlier_than_u0_over_3_mu_g_by_the_c9_onset():
    """C9: the uncapped tangential dashpot at contact onset (Ct*u0 ~ 27 mu*Fn for ~2e-5 s) takes momentum
    out early: slip ends about 1.7 % before the rigid-body u0/(3 mu g). Asserted as a finding of the model."""
    mu = math.tan(math.radians(WALL_PHI_SLIDE))
    t_rigid = U0 / (3.0 * mu * G)
    t = _slip_end(_slide_sim(DTS_SLIDE[-1], BETA), t_rigid)
    assert -0.03 < _rel(t, t_rigid) < -0.005, \
        f"slip end {t:.8e} s vs u0/(3 mu g) = {t_rigid:.8e} s ({_rel(t, t_rigid):+.3e})"


# ============================================================================= 4. oblique impact
# (wall normal n_w, direction u of the tangential velocity, expected sign of the spin after impact):
# the friction on the disc is -f u at the contact point -R n_w, its torque R f (n_w x u).
OBLIQUE_WALLS = {
    "bottom": ((0.0, 1.0), (1.0, 0.0), -1.0),        # moving right onto the floor: clockwise
    "left": ((1.0, 0.0), (0.0, 1.0), +1.0),          # moving up along the left wall: counter-clockwise
    "tilted": ((0.6, 0.8), (0.8, -0.6), -1.0),
}


def _oblique(dt, beta, wall, v_n=V_N, tan_theta=TAN_THETA):
    """Run a disc into a wall through (0, 0) at v_n normal and v_n tan(theta) along u, no spin; the
    contact begins half a step after N_FREE_STEPS steps. Returns (e, v_t', omega') after separation."""
    nw, u, _ = OBLIQUE_WALLS[wall]
    nw, u = np.array(nw), np.array(u)
    v_t = v_n * tan_theta
    c = (R + (N_FREE_STEPS + 0.5) * v_n * dt) * nw
    vel = -v_n * nw + v_t * u
    sim = _sim([{"x": c[0], "y": c[1], "r": R, "vx": vel[0], "vy": vel[1]}],
               _frictional_effects(WALL_PHI_IMPACT, beta, gravity=False), dt,
               [_wall(wall, (0.0, 0.0), tuple(nw))])
    seen = False
    for _ in range(int(0.02 / dt)):
        sim.advance(1)
        ov = R - float((sim.pos[0] @ nw))
        seen = seen or ov > 0.0
        if seen and ov < -2.0 * v_n * dt:                # separated, two free steps away
            break
    assert seen and ov < 0.0
    v, w = sim.whole_step_velocity()
    return float(v[0] @ nw) / v_n, float(v[0] @ u), float(w[0])


@pytest.mark.parametrize("wall", list(OBLIQUE_WALLS))
def test_oblique_impact_in_gross_sliding_spins_disc_at_2_mu_1_plus_e_vn_over_r(wall):
    """beta = 0 (the dashpots effect listed with beta 0: the same kernel as the damped run)."""
    mu = math.tan(math.radians(WALL_PHI_IMPACT))
    sign = OBLIQUE_WALLS[wall][2]
    e, v_t_out, omega = _oblique(DT_OBLIQUE, 0.0, wall)
    assert TAN_THETA >= 3.0 * mu * (1.0 + e), "not the gross-sliding regime"
    assert abs(1.0 - e) <= ATOL_ELASTIC_RESTITUTION, f"e = {e:.9f} without dashpots"
    expected = sign * 2.0 * mu * (1.0 + e) * V_N / R
    assert np.sign(omega) == sign, f"spin {omega:+.6f} rad/s, expected sign {sign:+.0f}"
    assert abs(_rel(omega, expected)) <= RTOL_SLIDING_IMPULSE, \
        f"omega' = {omega:.12g} vs 2 mu (1+e) v_n/R = {expected:.12g} rad/s (e = {e:.9f})"
    v_t_expected = V_N * TAN_THETA - mu * (1.0 + e) * V_N
    assert abs(_rel(v_t_out, v_t_expected)) <= RTOL_SLIDING_IMPULSE, \
        f"v_t' = {v_t_out:.12g} vs v_t - mu (1+e) v_n = {v_t_expected:.12g} m/s"


def test_oblique_impact_with_paper_damping_converges_to_exact_c9_solution():
    mu = math.tan(math.radians(WALL_PHI_IMPACT))
    omega_model, e_model = oblique_spin_exact(V_N, V_N * TAN_THETA, mu, BETA)
    j_t = omega_model * MASS * R / 2.0
    errs_w, errs_e = [], []
    for dt in DTS_OBLIQUE:
        e, _, omega = _oblique(dt, BETA, "bottom")
        errs_w.append(_rel(-omega, omega_model))
        errs_e.append(_rel(e, e_model))
        bound = ONSET_STEPS * BETA * KT * V_N * TAN_THETA * dt / j_t
        assert omega < 0.0
        assert abs(errs_w[-1]) <= bound, f"dt = {dt:g} s: omega' = {omega:.8g} vs C9 solution {-omega_model:.8g} " \
                                         f"rad/s ({errs_w[-1]:+.3e}, bound {bound:.3e})"
    _assert_converges(f"normal restitution (exact {e_model:.6f})", DTS_OBLIQUE, errs_e, RTOL_OBLIQUE_E_FINEST)
    assert abs(errs_w[-1]) < abs(errs_w[0])


def test_paper_damping_spins_oblique_impact_above_rigid_body_by_the_c9_onset():
    """C9: the uncapped tangential dashpot at contact onset (Ct*v_t ~ 9 mu*Fn for ~6e-5 s) adds about 21 %
    to the rigid-body gross-sliding spin 2 mu (1+e) v_n / R. Asserted as a finding of the model."""
    mu = math.tan(math.radians(WALL_PHI_IMPACT))
    e, _, omega = _oblique(DTS_OBLIQUE[-1], BETA, "bottom")
    expected = -2.0 * mu * (1.0 + e) * V_N / R
    assert omega * expected > 0 and 0.15 < abs(omega) / abs(expected) - 1.0 < 0.27, \
        f"omega' = {omega:.8g} vs -2 mu (1+e) v_n/R = {expected:.8g} rad/s with e = {e:.6f} " \
        f"({_rel(omega, expected):+.3e})"


# ============================================================================= 5. energy
def _box_discs(seed=20240611, n=8, speed=0.5):
    """n discs (R = 10, 8, 6 mm in turn) on a 3x3 grid in the box, random velocities and spins."""
    rng = np.random.default_rng(seed)
    radii = (0.010, 0.008, 0.006)
    grid = [(x, y) for y in (0.02, 0.05, 0.08) for x in (0.02, 0.05, 0.08)]
    out = []
    for k in range(n):
        ang = rng.uniform(0.0, 2.0 * math.pi)
        sp = speed * rng.uniform(0.5, 1.0)
        out.append({"x": grid[k][0], "y": grid[k][1], "r": radii[k % 3], "vx": sp * math.cos(ang),
                    "vy": sp * math.sin(ang), "omega": rng.uniform(-20.0, 20.0)})
    return out


def test_elastic_discs_in_box_conserve_total_energy():
    sim = _sim(_box_discs(), {"normal_spring": {"kn": KN}}, DT_ENERGY, _box())
    assert DT_ENERGY < 0.1 * sim.dt_crit
    e0 = sim.e0
    drift, contact_samples, every = 0.0, 0, 20
    for _ in range(STEPS_ENERGY // every):
        sim.advance(every)
        e = sim.energies()
        drift = max(drift, abs(e["e_total"] - e0) / e0)
        contact_samples += e["n_contacts"] > 0
    assert contact_samples > 100, f"only {contact_samples} samples with a contact: the test proves nothing"
    assert drift <= RTOL_ENERGY_DRIFT, f"max |E - E0|/E0 = {drift:.3e} over {STEPS_ENERGY} steps of {DT_ENERGY:g} s"


def _balance_run(dt):
    sim = _sim(_box_discs(), _frictional_effects(20.0, BETA), dt, _box())
    n, every = int(round(T_BALANCE / dt)), int(round(1e-2 / dt))
    worst, dissipated = 0.0, []
    for _ in range(n // every):
        sim.advance(every)
        e = sim.energies()
        worst = max(worst, abs(e["e_balance_error"]))
        dissipated.append((e["d_dashpot"], e["d_dashpot"] + e["d_slip"] + e["d_break"]))
    return e, worst, np.array(dissipated)


def test_energy_balance_with_dissipation_closes_and_converges():
    results = [_balance_run(dt) for dt in DTS_BALANCE]
    for dt, (e, worst, diss) in zip(DTS_BALANCE, results):
        total = e["d_dashpot"] + e["d_slip"] + e["d_break"]
        assert e["d_dashpot"] > 0.0 and e["d_slip"] > 0.0 and e["w_gravity"] > 0.0, e
        assert np.all(np.diff(diss[:, 0]) >= 0.0), "dashpot dissipation decreased"
        assert np.all(np.diff(diss[:, 1]) >= 0.0), "total dissipation decreased"
        assert worst <= RTOL_BALANCE * total, \
            f"dt = {dt:g} s: max |balance error| = {worst:.3e} J = {worst / total:.3e} of the dissipated {total:.4e} J"
    (e1, w1, _), (e2, w2, _) = results
    for e in (e1, e2):     # nearly settled (kinetic energy 1.9e-7 and 6.0e-5 of the dissipated energy)
        assert e["e_kin_trans"] + e["e_kin_rot"] <= 1e-3 * e["d_dashpot"], e
    order = _orders(DTS_BALANCE, [e1["e_balance_error"], e2["e_balance_error"]])[0]
    assert order >= MIN_BALANCE_ORDER and w2 < w1, \
        f"balance error at the end {e1['e_balance_error']:.3e} J (dt = {DTS_BALANCE[0]:g} s) -> " \
        f"{e2['e_balance_error']:.3e} J (dt = {DTS_BALANCE[1]:g} s): order {order:.2f}; max {w1:.3e} -> {w2:.3e} J"


@pytest.mark.parametrize("start", ["before_contact", "inside_contact"])
def test_energy_balance_after_damped_impact_closes_at_second_order(start):
    """The account must not depend on whether a contact is already active at t = 0.

    "inside_contact" guards the start-up: the first kick books F(0)'s dashpot power over a whole
    step, though the half-step shift v(-dt/2) = v(0) - a(0) dt/2 leaves only half of that impulse
    after t = 0; without the half-step credit in Simulation._start_half_step the account is off by
    0.5 dt Cn v_rel(0)^2 for good (first order in dt).
    """
    overlap = START_OVERLAP if start == "inside_contact" else None
    errs, dissipated, half_step_terms = [], [], []
    for dt in DTS_BALANCE_IMPACT:
        case = _two_disc_case(dt, "clip", start_overlap=overlap)
        sim = Simulation(case)
        v_rel = case.particles.vx[0] - case.particles.vx[1]
        p0 = case.param("dashpots", "beta") * case.param("normal_spring", "kn") * v_rel ** 2 if overlap else 0.0
        sim.advance(int(round(0.01 / dt)))
        e = sim.energies()
        assert e["n_contacts"] == 0 and e["d_dashpot"] > 0.0
        errs.append(e["e_balance_error"])
        dissipated.append(e["d_dashpot"])
        half_step_terms.append(0.5 * dt * p0)
    order = _orders(DTS_BALANCE_IMPACT, errs)[0]
    msg = (f"balance error after separation: {errs[0]:.4e} J (dt = {DTS_BALANCE_IMPACT[0]:g} s), {errs[1]:.4e} J "
           f"(dt = {DTS_BALANCE_IMPACT[1]:g} s), observed order {order:.2f}; relative to the dissipated energy "
           f"{errs[-1] / dissipated[-1]:.3e}; 0.5 dt Cn v_rel(0)^2 = {half_step_terms[0]:.4e}, "
           f"{half_step_terms[1]:.4e} J")
    assert abs(errs[-1]) <= RTOL_BALANCE * dissipated[-1], msg
    assert order >= MIN_BALANCE_ORDER, msg
