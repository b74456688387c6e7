"""Conventions: the ways in which YADE and LIGGGHTS, as our adapters set them up, differ from our model,
each a named switch the reference can reproduce on request (issue 20.2).

``CONVENTIONS`` is the registry: name -> ``Convention`` (what it changes, where the engine does it, by
file and function, which engines follow it, and the effect size measured on the scene of
tests/test_conventions.py that isolates it). ``of_engine(name)`` gives an engine's conventions;
``resolve(spec)`` reads the reference's engine option ``conventions`` ("yade", "liggghts", "none" or
"name1,name2"). A convention may be about some cases only (``Convention.scope``, ``applies``): the run keeps
those that apply to its case (``for_case``, in ``assemble.plan`` and ``engine.Simulation``), so that
``conventions=yade`` is YADE as our adapter sets up that case (utils.wall or boxes). Without conventions (the
default) the reference is today's model: the generated step is byte-identical (tests/test_assemble.py). With
them, the step (``assemble.plan(..., conventions=...)``) or the start-up (``engine.Simulation._start_half_step``)
changes as each convention says, and nothing else.

Checked and found to be no difference (left out, with the evidence):
- servo timing: YADE's ``control()`` PyRunner runs after ``InteractionLoop`` and before
  ``NewtonIntegrator`` (adapters/yade.py), so the velocity of step n+1/2 comes from F(n), as in our step;
  LIGGGHTS' ``fix mesh/surface/stress/servo`` is fed F(0) for its first step by the one-step-early start
  (adapters/liggghts/deck.py) and then F(n) for step n+1. Measured: biaxial46 phi30 from the shared state,
  side walls servo-held, 0.02 s: the reference in conventions=yade matches YADE to 3.3e-15 r_min and in
  conventions=liggghts LIGGGHTS to 5.2e-15 r_min, wall positions included; a servo read one step apart
  would show at 1e-7 r_min. Not reproduced: LIGGGHTS' lag of one step after a stage changes a servo mesh's
  motion (its velocity is computed at the end of a step), tolerated in tests/test_adapter_conformance.py
  (STAGE_LAG_CHECKS).
- contact onset between two discs: YADE (``Ig2_Sphere_Sphere_ScGeom::go``: a new interaction needs
  (R1+R2)^2 - d^2 > 0) and LIGGGHTS (its granular pair loop, src/pair_gran*: ``rsq < radsum*radsum``, the
  engines notes, section 2.1) start a pair contact only at a positive overlap, as
  we do; YADE keeps an existing one at exactly zero overlap (a measure-zero event), not reproduced.
- the model's own account at a stage's motion switch leaves out the old motion's half step n-1/2 -> n of a wall
  that stops or changes from translating to turning (dt/2 F(n).u, dt/2 T(n) omega: first order, once per switch);
  YADE books it, and so does ``wall_work_at_switch``. Booking it in the model would change the account of
  plane-only cases with stage switches (biaxial branches), which stays byte-identical: the coordinator's call.
- YADE without a slip law is not a convention: the script sets 90 deg, and tan(90 deg) abs(Fn) is 0 where
  the clip zeroes Fn, so YADE releases the spring there (a sticking wall impact: 9 % of the disc's travel);
  that refusal (effects/tangential_spring.py _yade_walls) stays.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .errors import CaseError
from .effects import N_HIST as _N_HIST_EFFECTS

# YADE's utils.wall has an axis and a sense: the YADE adapter uses it when every wall is a plane whose normal is
# along x or y within this (adapters.external.axis_of), and boxes of zero thickness for every wall otherwise
AXIS_TOLERANCE = 1e-12


def yade_plane_walls(case) -> bool:
    """True when YADE represents the case's walls with ``utils.wall`` (``Ig2_Wall_Sphere_ScGeom``): every wall an
    infinite plane along an axis. Otherwise (a segment, a plane at any other angle) every wall is a box of zero
    thickness (``Ig2_Box_Sphere_ScGeom``, adapters/yade_walls.py). The one definition both sides use."""
    return all(w.shape == "plane" and any(abs(abs(c) - 1.0) < AXIS_TOLERANCE for c in w.normal) for w in case.walls)


def _has_rotating_walls(case) -> bool:
    from .stages import rotating_walls
    return bool(rotating_walls(case))


@dataclass(frozen=True)
class Convention:
    description: str           # what the engine does differently from our model
    source: str                # where: the engine's file and function names
    engines: tuple[str, ...]   # the engines (as our adapters set them up) that follow it
    effect: str                # the measured effect size (tests/test_conventions.py)
    hist: tuple[str, ...] = ()  # extra contact-history columns it needs (H_<name>)
    part: str = "step"         # what it changes: the generated "step", the "start" (Simulation._start_half_step)
    #                            or the energy "account" at a motion switch (book_motion_switch)
    applies: Callable | None = None   # case -> bool: the cases it is about (None: every case); dropped elsewhere
    scope: str = ""            # those cases, in words

    def applies_to(self, case) -> bool:
        return self.applies is None or bool(self.applies(case))


CONVENTIONS: dict[str, Convention] = {
    "start_stage_walls": Convention(
        "F(0) is evaluated with the first stage's prescribed wall velocities and rotations: YADE's script sets "
        "a velocity wall's state.vel, and a rotating wall's angVel and vel, before the first InteractionLoop, "
        "while our start (and the v(-dt/2) the YADE adapter gives it) takes F(0) with the case's [[walls]] "
        "motion (a branch's walls are fixed there; its stage moves the platen). Discs touching a moving platen "
        "start with vy off by Cn v dt / (2 m); the account's start credit counts those walls' work (half of step 0)",
        "adapters/yade.py script() (`O.bodies[WALLS[k]].state.vel = ...` before O.run; box walls: "
        "adapters/yade_walls.py box_lines, `set_rotation(k, omega, centre, 0.0)`) with YADE "
        "pkg/dem/ViscoelasticPM.cpp computeForceTorqueViscEl (normalVelocity from state.vel and angVel at "
        "iteration 0)",
        ("yade",), part="start", effect=(
            "a disc (R 10 mm, m 8.3e-3 kg) pressed by a platen moving at 0.01 m/s, Cn = 5 N s/m, dt = 1e-4 s: "
            "0.050 N on the platen at step 0, vy(0) off by 3.0e-4 m/s (Cn v dt / 2m), 5.6e-4 m/s at most over "
            "0.01 s; with the switch 1.3e-16 of the largest |vy|, positions identical. biaxial46 phi30 from the "
            "shared state (history reset): YADE vs the reference 2.0e-5 r_min at the first snapshot (step 50) "
            "and 4.5e-4 N in contact forces; 8.6e-8 r_min and 7.4e-7 N with this switch. A segment fixed in "
            "[[walls]] that the first stage turns at 2 rad/s under a resting disc (tests/test_yade_walls.py): "
            "0.2 N (Cn omega x) on it at step 0, 1.5e-4 r_min over 0.02 s; with the switch 6.9e-16 r_min")),
    "wall_onset_at_zero": Convention(
        "a disc-wall contact counts at zero overlap (distance <= R): the dashpot (and a tangential increment) "
        "act at the step the wall touches the disc exactly; ours only for overlap > 0 (C12)",
        "YADE pkg/dem/Ig2_Facet_Sphere_ScGeom.cpp Ig2_Wall_Sphere_ScGeom::go (a geometry while |dist| <= "
        "radius, penetrationDepth = radius - |dist|) and pkg/dem/ViscoelasticPM.cpp computeForceTorqueViscEl "
        "(`if (geom.penetrationDepth<0) return false`: 0 gives a force); LIGGGHTS src/fix_wall_gran.cpp "
        "FixWallGran::post_force_mesh (`if(deltan > skinDistance_)` skips, skinDistance_ 0: a contact while "
        "deltan <= 0)",
        ("yade", "liggghts"), effect=(
            "a disc (R 2^-7 m) arriving at 0.25 m/s on a floor exactly at step 10 (dyadic numbers), Cn = 5 N s/m: "
            "1.25 N of wall force at that step in YADE and LIGGGHTS, 0 in the model; the rebound vy then "
            "differs by 0.028 m/s (11 % of the largest |vy|); with the switch 3.3e-16 relative on both engines")),
    "wall_lever_full_overlap": Convention(
        "the lever arm of a disc-wall contact is R - overlap (the contact point is the disc's centre projected "
        "onto the wall), ours R - overlap/2 (lever = contact_point); it enters the contact's rolling velocity "
        "and the torque of the wall's tangential force",
        "YADE pkg/dem/Ig2_Facet_Sphere_ScGeom.cpp Ig2_Wall_Sphere_ScGeom::go (`contPt = state2.pos + shift2; "
        "contPt[ax] = state1.pos[ax]`) and pkg/dem/ViscoelasticPM.cpp computeForceTorqueViscEl "
        "(`c2x = geom.contactPoint - de2.pos`, torque2 = c2x x force)",
        ("yade",), effect=(
            "a spinning disc (R 10 mm) hitting a frictional floor obliquely (wall_phi 20 deg, 0.46 mm peak "
            "overlap): spin off by 0.9 % (0.25 rad/s), x by 1.7 %, wall friction force by 0.023 N of 1.3 N; "
            "with the switch 1.3e-16 relative"),
        applies=yade_plane_walls, scope=(
            "cases whose walls are all axis-aligned planes (yade_plane_walls: YADE's utils.wall); any other case "
            "YADE runs with boxes of zero thickness, whose contact point is the middle of the overlap "
            "(pkg/dem/Ig2_Box_Sphere_ScGeom.cpp Ig2_Box_Sphere_ScGeom::go: contactPoint = 0.5 (pt1 + pt2)): lever "
            "R - overlap/2, the reference's own, so there the switch does not apply (dropped from the run's "
            "conventions; "
            "measured: a spinning disc on a frictional plane tilted 30 deg, 5.3e-16 r_min from YADE without it, "
            "2.0e-4 r_min (spin 0.010 rad/s) were it applied)")),
    "wall_velocity_mid_overlap": Convention(
        "a rotating wall's velocity at a contact, and the point its contact force acts on it (the torque about "
        "its rotation centre), are taken at the middle of the overlap M = Q + (overlap/2) n (n from the disc to "
        "the wall), YADE's box contact point; ours at Q on the wall. Only a tangential force sees it (a normal "
        "force passes through M and Q; a translating wall's velocity is the same everywhere)",
        "YADE pkg/dem/Ig2_Box_Sphere_ScGeom.cpp Ig2_Box_Sphere_ScGeom::go (disc outside the box: pt1 = cOnBox_box "
        "+ se31.position, pt2 = se32.position + cOnBox_sphere * radius, contactPoint = 0.5 (pt1 + pt2)) and "
        "pkg/dem/ViscoelasticPM.cpp computeForceTorqueViscEl (c1x = contactPoint - de1.pos, relativeVelocity = "
        "(de1.vel + de1.angVel.cross(c1x)) - ..., torque1 = -c1x.cross(force))",
        ("yade",), effect=(
            "two discs (R 10 mm) dropped on a segment rotating at 2 rad/s about its middle, wall_phi 20 deg, "
            "dt 2e-5 s, 0.04 s: positions 3.5e-5 r_min from YADE, spin 4.8e-3 rad/s of 2.1, wall fx 2.1e-4 N of "
            "1.9e-2 N; with the switch 1.6e-15 r_min, 1.1e-14 rad/s"),
        applies=_has_rotating_walls,
        scope="cases with a wall that rotates in some stage (elsewhere it changes nothing)"),
    "wall_work_at_switch": Convention(
        "at a stage's motion switch the wall work (and its dashpot and rolling shares) of step n is booked with "
        "the wall's whole-step velocity, the mean of the old motion's half step n-1/2 and the new one's n+1/2, "
        "for every wall; the model books the walls of the new motion only (a wall that stops, or turns instead "
        "of translating, loses the old motion's dt/2 F(n).u or dt/2 T(n) omega). The account only; trajectories "
        "are the same",
        "adapters/yade_control.py book_step (w_walls and d_dashpot at each step from the mean of the walls' old "
        "and new half-step fields, FIELD_PREV and FIELD; utils.wall walls: WVEL and state.vel), which YADE's "
        "NewtonIntegrator moves by (pos += vel dt)",
        ("yade",), part="account", effect=(
            "tests/test_yade_walls.py staged (a segment: velocity (0, 0.05) m/s -> rotate 3 rad/s -> fixed; a "
            "servo lid -> fixed): w_walls 2.8e-7 J below YADE's after the first switch, 3.3e-7 J after the "
            "second, of 2.3e-4 J; with the switch 7.2e-17 J")),
    "shear_rotation_first_order": Convention(
        "the stored shear force is a vector turned each step by a first-order rotation, "
        "F -= F x (n_old x n_new) (it grows by about dtheta^2/2, a normal part appears and is applied as a "
        "normal force) and the cap tests the whole vector; ours is a scalar along t (an exact rotation)",
        "YADE pkg/dem/ScGeom.cpp ScGeom::rotate and ScGeom::precompute (orthonormal_axis = normal x "
        "currentNormal; twist_axis from normal . (w1 + w2), 0 in 2D); pkg/dem/ViscoelasticPM.cpp "
        "computeForceTorqueViscEl (`shearForce = geom.rotate(shearForce)`, cap on shearForce.squaredNorm(), "
        "`force = normalForce + shearForce + shearForceVisc`)",
        ("yade",), hist=("NXO", "NYO", "FSN"), effect=(
            "the oblique two-disc impact that sticks (phi 50 deg, tests/engine_cases.py sticking): spin off by "
            "7.7e-6 of the largest |omega| (5.9e-4 rad/s), vy by 7.2e-6; with the switch 3.7e-16. With all four "
            "YADE conventions biaxial46 phi30 matches YADE to 3.3e-15 r_min and 1.5e-13 N over 0.02 s")),
    "shear_projection": Convention(
        "the shear history (a displacement vector) is projected onto the new tangent plane each step, "
        "shear -= (shear . n) n, without rescaling: ft shrinks by cos(dtheta) = n_old . n_new; ours turns "
        "with the contact exactly",
        "LIGGGHTS src/tangential_model_history.h TangentialModel<TANGENTIAL_HISTORY>::surfacesIntersect "
        "(`shear += vtr dt; rsht = shear . en; shear -= rsht en`)",
        ("liggghts",), hist=("NXO", "NYO"), effect=(
            "the oblique two-disc impact that sticks (phi 50 deg): spin off by 7.7e-6 of the largest |omega|, "
            "vy by 7.2e-6; with the switch 4.6e-16. biaxial46 phi30 from the shared state: LIGGGHTS vs the "
            "reference 8.6e-8 r_min and 7.4e-7 N over 0.02 s; 5.2e-15 r_min and 8.6e-12 N with "
            "conventions=liggghts")),
}

# extra contact-history columns, after the effects' own (reference_dem.effects.N_HIST): allocated only in a
# run whose conventions need them, so that the default step and its arrays are unchanged
HIST_NAMES: tuple[str, ...] = ("NXO", "NYO", "FSN")
HIST: dict[str, int] = {f"H_{n}": _N_HIST_EFFECTS + k for k, n in enumerate(HIST_NAMES)}
globals().update(HIST)
EXCLUSIVE = (("shear_rotation_first_order", "shear_projection"),)


def of_engine(name: str, case=None) -> tuple[str, ...]:
    """The conventions an engine follows (as our adapter sets it up), in registry order; () for the reference
    and engines without any. With ``case``: only those that apply to it (``for_case``)."""
    names = tuple(k for k, c in CONVENTIONS.items() if name in c.engines)
    return names if case is None else for_case(names, case)


def for_case(names, case) -> tuple[str, ...]:
    """Those of ``names`` that apply to ``case`` (``Convention.scope``): the engine represents the case so that
    the convention is about it. The others are not about it and dropped, so that a run (its generated step and
    meta['conventions']) names only what it reproduces: e.g. ``wall_lever_full_overlap`` only where YADE uses
    utils.wall (``yade_plane_walls``)."""
    return tuple(n for n in names if CONVENTIONS[n].applies_to(case))


def resolve(spec, key: str = "--engine-opt conventions") -> tuple[str, ...]:
    """The conventions named by ``spec``: None, "" or "none" (today's model), an engine's name ("yade",
    "liggghts"), or names separated by commas (or a sequence of them); in registry order. Raises CaseError."""
    if spec is None:
        return ()
    words = [w.strip() for w in (spec.split(",") if isinstance(spec, str) else list(spec))]
    words = [w for w in words if w and w != "none"]
    out: set[str] = set()
    engines = {e for c in CONVENTIONS.values() for e in c.engines}
    for w in words:
        if w in CONVENTIONS:
            out.add(w)
        elif w in engines:
            out.update(of_engine(w))
        else:
            from .tables import unknown
            raise CaseError(key, spec, unknown("convention", w, [*CONVENTIONS, *sorted(engines), "none"]))
    for a, b in EXCLUSIVE:
        if a in out and b in out:
            raise CaseError(key, spec, f"at most one of '{a}' and '{b}' (both turn the shear history)")
    return tuple(k for k in CONVENTIONS if k in out)


def n_hist(names) -> int:
    """Columns of a contact-history row for a run with these conventions."""
    need = {h for n in names for h in CONVENTIONS[n].hist}
    return _N_HIST_EFFECTS + (len(HIST_NAMES) if need else 0)


def in_step(names) -> tuple[str, ...]:
    """Those of ``names`` that change the generated step (the others change the start-up only)."""
    return tuple(n for n in names if CONVENTIONS[n].part == "step")


def book_motion_switch(sim, motions) -> None:
    """Convention ``wall_work_at_switch``, called as ``sim`` (at step n, F(n) evaluated) takes new wall motions:
    book the old motion's half step n-1/2 -> n of every wall that leaves ``moving`` or ``rotors`` (the step books
    the new motion's half of step n), and clear its n-1/2 velocity so that a later motion starts from rest."""
    from .effects import INDEX
    acc, dt, names = sim.acc, sim.case.dt, [w.name for w in sim.case.walls]
    for k in sim.moving.tolist():
        if motions[names[k]].kind in ("fixed", "rotate"):
            acc[INDEX["A_WALLWORK"]] -= 0.5 * dt * float(sim.wforce[k] @ sim.wvel_prev[k])
            if sim.plan.dashpots:
                acc[INDEX["A_DASH"]] -= 0.5 * dt * float(sim.wdamp[k] @ sim.wvel_prev[k])
            sim.wvel_prev[k] = 0.0
    for k in sim.rotors.tolist():
        if motions[names[k]].kind != "rotate":
            om = float(sim.womega[k, 1])
            acc[INDEX["A_WALLWORK"]] -= 0.5 * dt * float(sim.wtorque[k]) * om
            if sim.plan.dashpots:
                acc[INDEX["A_DASH"]] -= 0.5 * dt * float(sim.wtdamp[k]) * om
            if sim.plan.has("rolling_resistance"):
                acc[INDEX["A_ROLL"]] -= 0.5 * dt * float(sim.wroll[k]) * om
