"""The example scenes' checks of one pair of runs (``reference_dem.scenes`` measures, this module judges).

A scene is named by its case name's first word (``reference_dem.scenes.scene_of``). What each check says
and why its tolerance is what it is:

- incline: each engine's down-slope acceleration against the analytic value (rolling 2/3 g sin(theta) or
  sliding g (sin(theta) - mu cos(theta))), within ``INCLINE_RTOL`` on both: the fit starts after the start
  transient (the unloaded tangential spring rings for ~20 ms: 1.5e-8 of a left by t = 0.02 s); the engines'
  levers (R - overlap/2, YADE's R - overlap) change the rolling value by 2.4e-4 of itself. Decisive.
- slope: at rest (averaged over the stage 'rest') the walls carry the weight, within ``SLOPE_LOAD_RTOL`` on
  both; frictionless walls: the retaining wall carries M g tan(theta) (statics, any packing) within
  ``SLOPE_SMOOTH_RTOL``; frictional walls: the floor takes a share, the ratio below ``SLOPE_ROUGH_MAX`` on
  both (an engine that dropped wall friction would give 1). The rough ratio's value depends on the packing
  (a chaotic deposition): reported, not judged between engines.
- hopper (discharge rate) and drum (angle of repose): time averages of a chaotic flow. Two engines agree
  when |A - B| <= k sqrt(u_A^2 + u_B^2), u each run's standard error (hopper: the spread of 4 block slopes of
  the discharged count; drum: std sqrt(2 tau / n) with tau the angle's autocorrelation time, since the
  avalanches correlate the snapshots over more than a block) and k the case's
  ``[compare] ensemble_k``; a jammed hopper or a run without an error estimate is NOT JUDGED, never AGREE.
  This tests whether the engines give the same flow within its own noise; it is strict where a long window
  makes u small, which is the honest direction.

A rigid-limit engine (pymunk: no Kn, Kt, dashpots; ``runs.rigid_limit_quantities``) is judged only on the rows
that do not depend on the contact stiffness: the incline's acceleration (the overlap's lever changes it by
2.4e-4), the slope's wall load and smooth retaining ratio (statics), the hopper's rate and the drum's angle
(flows, within their errors; a jammed hopper NOT JUDGED). ``RIGID_NOT_JUDGED`` lists the others, reported: the
rough retaining ratio, since the wall forces of a rigid frictional pile are statically indeterminate.
"""
from __future__ import annotations

import math

from reference_dem import scenes as S

from .verdicts import Verdict

INCLINE_RTOL = 1.0e-3
SLOPE_LOAD_RTOL = 5.0e-3       # measured: 2.5e-4 (smooth), 5.6e-5 (rough) on the reference after 0.3 s at rest
SLOPE_SMOOTH_RTOL = 5.0e-3     # measured: 4.6e-4 on the reference
SLOPE_ROUGH_MAX = 0.95         # measured: 0.78 on the reference (seed 1)
RIGID_NOT_JUDGED = {           # rows a rigid-limit engine is not judged on: {quantity: why}
    "retaining force / (M g tan theta) < 1": "rigid limit: the wall forces of a rigid frictional pile are not "
                                             "unique (statically indeterminate; pymunk measured 1.20): reported"}


def _row(name, quantity, pair, values, diff, tol, passed, note=""):
    return Verdict("scene", name, quantity, pair, values, float(diff), float(tol), passed, note)


def _both(a: float, b: float) -> str:
    return f"{a:.6g} / {b:.6g}"


def scene_checks(case, name: str, run_a, run_b, pair: str, tol, rigid_limit: bool = False) -> list[Verdict]:
    """The scene's rows of one pair (none for a case of no scene); a measurement that cannot be made is one
    row, not judged, naming why. ``rigid_limit``: ``run_b`` is a rigid-limit engine's, judged only on the
    stiffness-independent rows (``RIGID_NOT_JUDGED``: the others, reported)."""
    rows = _scene_rows(case, name, run_a, run_b, pair, tol)
    for v in rows if rigid_limit else ():
        if v.quantity in RIGID_NOT_JUDGED and v.passed is not None:
            v.passed = None
            v.note = f"{v.note}; {RIGID_NOT_JUDGED[v.quantity]}" if v.note else RIGID_NOT_JUDGED[v.quantity]
    return rows


def _scene_rows(case, name: str, run_a, run_b, pair: str, tol) -> list[Verdict]:
    scene = S.scene_of(case.name)
    if scene is None:
        return []
    try:
        ma, mb = S.measure_scene(run_a, scene), S.measure_scene(run_b, scene)
    except (KeyError, ValueError, IndexError) as e:
        return [_row(name, f"{scene} measurement", pair, "", math.nan, math.nan, None,
                     f"not judged: the {scene} measurement failed ({type(e).__name__}: {e})")]
    if scene == "incline":
        worst = max(ma["rel_error"], mb["rel_error"])
        return [_row(name, f"acceleration ({ma['regime']}) vs analytic", pair,
                     f"{_both(ma['a'], mb['a'])} m/s^2 (analytic {ma['analytic']:.6g})", worst, INCLINE_RTOL,
                     worst <= INCLINE_RTOL,
                     f"relative errors {ma['rel_error']:.2e} / {mb['rel_error']:.2e}; fit from t = "
                     f"{S.INCLINE_T_FROM} s over {ma['snapshots']} / {mb['snapshots']} snapshots")]
    if scene == "slope":
        worst = max(ma["load_rel_error"], mb["load_rel_error"])
        rows = [_row(name, "wall load = weight at rest", pair,
                     f"|F + M g e_y| / M g = {ma['load_rel_error']:.2e} / {mb['load_rel_error']:.2e}", worst,
                     SLOPE_LOAD_RTOL, worst <= SLOPE_LOAD_RTOL, f"M g = {ma['weight']:.4g} N")]
        ra, rb = ma["retaining_ratio"], mb["retaining_ratio"]
        smooth = float(case.param("coulomb", "wall_phi_deg")) == 0.0 if case.has("coulomb") else True
        if smooth:
            worst = max(abs(ra - 1.0), abs(rb - 1.0))
            rows.append(_row(name, "retaining force / (M g tan theta) = 1", pair, _both(ra, rb), worst,
                             SLOPE_SMOOTH_RTOL, worst <= SLOPE_SMOOTH_RTOL,
                             "frictionless walls: statically determinate"))
        else:
            rows.append(_row(name, "retaining force / (M g tan theta) < 1", pair, _both(ra, rb), max(ra, rb),
                             SLOPE_ROUGH_MAX, max(ra, rb) < SLOPE_ROUGH_MAX,
                             "frictional walls: the floor carries a share"))
            rows.append(_row(name, "retaining force / (M g tan theta)", pair, _both(ra, rb), abs(ra - rb),
                             math.nan, None, "depends on the packing (one deposition per engine): reported"))
        rows.append(_row(name, "pile extent along the slope (m)", pair, _both(ma["extent"], mb["extent"]),
                         abs(ma["extent"] - mb["extent"]), math.nan, None, "reported"))
        return rows
    if scene == "hopper":
        return [_flow_row(name, "discharge rate (discs/s)", pair, ma["rate"], ma["rate_err"], mb["rate"],
                          mb["rate_err"], tol,
                          f"D = {ma['width'] * 1e3:.4g} mm = {ma['width'] / ma['d_mean']:.3g} d; mass rate "
                          f"{_both(ma['mass_rate'], mb['mass_rate'])} kg/s; window {S.HOPPER_WINDOW} discharged"
                          + ("; jammed: " + " / ".join(f"{m['discharged']} of {m['n']}" for m in (ma, mb))
                             if ma["jammed"] or mb["jammed"] else ""))]
    if scene == "drum":
        return [_flow_row(name, "dynamic angle of repose (deg)", pair, ma["angle"], ma["angle_err"], mb["angle"],
                          mb["angle_err"], tol,
                          f"principal axis of the bed, {ma['snapshots']} / {mb['snapshots']} snapshots from "
                          f"t = {ma['t_start']:.3g} s; snapshot-to-snapshot std "
                          f"{_both(ma['angle_std'], mb['angle_std'])}")]
    return []


def _flow_row(name, quantity, pair, a, ua, b, ub, tol, note) -> Verdict:
    k = float(tol.get("ensemble_k", 2.0))
    lim = k * math.sqrt(ua * ua + ub * ub)
    if not all(math.isfinite(v) for v in (a, ua, b, ub)):
        return _row(name, quantity, pair, _both(a, b), math.nan, math.nan, None,
                    "not judged: no steady window or no error estimate in one run; " + note)
    return _row(name, quantity, pair, f"{a:.4g} +- {ua:.2g} / {b:.4g} +- {ub:.2g}", abs(a - b), lim,
                abs(a - b) <= lim, f"k = {k:g} x the runs' standard errors combined; " + note)
