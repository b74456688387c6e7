"""YADE's walls: which body and geometry functor stands for each case wall, and the script lines that make them.

Read from YADE's source (2023.02a; the same code in yade/trunk's forks cosurgi/trunk and bchareyre/yade-mpi):

| functor | contact point | lever (disc) | the reference's wall |
|---|---|---|---|
| ``Ig2_Wall_Sphere_ScGeom`` (``utils.wall``) | the disc's centre projected on the plane | R - overlap | axis-aligned planes only (``Wall`` has an axis and a sense, no orientation): convention ``wall_lever_full_overlap`` |
| ``Ig2_Box_Sphere_ScGeom`` (``utils.box``), disc outside the box | 0.5 (pt1 + pt2): pt1 the box's point nearest the centre (each box-local coordinate clamped to the extents), pt2 = c + r u (u towards pt1): the middle of the overlap | R - overlap/2 | a box of zero half-thickness along its local y is the segment itself: the clamp of local x to [-L/2, L/2] is the segment's interior (normal along local y) and its end points (normal (c - E)/abs(c - E)), on either side: the reference's ``segment_contact`` exactly; a rotating box's velocity and torque at that point: convention ``wall_velocity_mid_overlap`` |
| ``Ig2_Facet_Sphere_ScGeom`` | c - (R - overlap/2) n | R - overlap/2 | not used: a strip along z needs two triangles whose diagonal edge gives normals out of the plane and a double contact |

So a case whose walls are all axis-aligned planes keeps today's ``utils.wall`` (its script is unchanged); any
other case makes every wall a box of zero thickness (``BOX`` mode): a segment is a box of half-length L/2
centred on (A + B)/2 and turned by atan2(B - A); a plane is a box of half-length ``PLANE_HALF`` (10^4 times
the scene) through its point, local y = its normal. Both are two-sided (a plane's disc would have to cross
its line, an overlap above its radius, to see the difference). A box wall's lever is R - overlap/2, the
reference's own (``lever = contact_point``) without ``wall_lever_full_overlap``: that convention applies only where
``reference_dem.conventions.yade_plane_walls`` holds, so ``conventions=yade`` drops it for box cases.

Motion: a box is a non-dynamic body (``fixed = True``, mass 0): ``NewtonIntegrator`` adds no acceleration
(blockedDOFs all), moves ``pos += vel dt`` and turns ``ori`` by ``angVel dt`` about ``pos``
(``leapfrogSphericalRotate``: useAspherical needs free rotations). A rotating wall (about C at omega) gets
from the script's PyRunner, each step: P(n+1) = C + R(omega dt)(P(n) - C), ``angVel = omega``, ``vel = omega
x (P(n+1) - C)`` and ``pos = P(n+1) - vel dt``: Newton lands on P(n+1) and turns the box by omega dt, as the
reference turns A, B and n; the law then sees the wall's velocity at its contact point M as ``vel + angVel x
(M - pos) = omega x (M - C)`` (ViscoelasticPM.cpp computeForceTorqueViscEl: ``c1x = contactPoint - de1.pos``,
``de1.vel + de1.angVel.cross(c1x)``). ``RotationEngine(rotateAroundZero)`` would give the chord velocity
(R(omega dt) - 1)(P - C)/dt instead, off by omega^2 dt abs(P - C)/2 (KinematicEngines.cpp RotationEngine::apply).
With a rotating wall the collider runs every step (``verletDist = 0``, adapters/yade.py): a box turning about its
own position moves no bound's reference point (``NewtonIntegrator::saveMaximaDisplacement`` reads pos only), so
the collider's stride kept the old bound and the box passed through a disc at rest outside it.
"""
from __future__ import annotations

import math

from reference_dem.conventions import yade_plane_walls

from .external import fmt as _f

# a plane as a box: half-length PLANE_SCALE x the scene's extent (discs, wall points and ends, from the origin)
PLANE_SCALE = 1e4


def uses_boxes(case) -> bool:
    """True when some wall is not an axis-aligned plane: then every wall is a box (this module's docstring). The
    reference's conventions read the same predicate (``reference_dem.conventions.yade_plane_walls``: where it
    holds, ``wall_lever_full_overlap`` applies)."""
    return not yade_plane_walls(case)


def refusals(case) -> list[tuple[str, str]]:
    """What YADE's walls cannot do exactly, (what, why) for each: nothing at present. Rolling resistance against a
    rotating wall runs: YADE's mRtype 1 moment -mR abs(Fn) (angVel1 - angVel2) (ViscoelasticPM.cpp
    computeForceTorqueViscEl, torque1 += it, torque2 -= it) uses the wall body's spin, as the reference's
    (w_disc - omega_wall, the couple on the wall: effects/rolling_resistance.py); measured 4.2e-15 r_min."""
    return []


def _scene(case) -> float:
    p = case.particles
    ext = [abs(float(v)) + float(r) for v, r in zip(list(p.x) + list(p.y), list(p.r) * 2)]
    for w in case.walls:
        ext += [abs(c) for c in w.point] + [abs(c) for c in (w.end or ())]
    return max(ext + [1.0])


def frames(case) -> list[tuple]:
    """Per wall: (centre x, centre y, half-length, angle of local x, nsign, offset of the wall's point along -x):
    the wall's normal is nsign times the box's local y; its point (a plane's point, a segment's A) is
    centre - offset * local x."""
    out = []
    half = PLANE_SCALE * _scene(case)
    for w in case.walls:
        nx, ny = w.normal
        if w.shape == "segment":
            (ax, ay), (bx, by) = w.point, w.end
            dx, dy = bx - ax, by - ay
            length = math.hypot(dx, dy)
            sign = 1 if -dy * nx + dx * ny > 0 else -1
            out.append((0.5 * (ax + bx), 0.5 * (ay + by), 0.5 * length, math.atan2(dy, dx), sign, 0.5 * length))
        else:
            out.append((w.point[0], w.point[1], half, math.atan2(-nx, ny), 1, 0.0))
    return out


def rotation_centre(case, name: str):
    """The centre a wall's torque is taken about: its first rotate motion's (None: it never rotates)."""
    for st in case.stages:
        m = st.walls[name]
        if m.kind == "rotate":
            return m.centre
    return None


def box_lines(case) -> list[str]:
    """The script lines that make the walls as boxes (ids 0 .. NW-1) and their frames, fields and centres."""
    rmax = max(float(r) for r in case.particles.r)
    L = ["# walls (ids 0 .. NW-1): boxes of zero thickness (adapters/yade_walls.py), Ig2_Box_Sphere_ScGeom:",
         "# a segment is its box, a plane a box of half-length PLANE_SCALE x the scene; moved by vel and angVel",
         f"BOX_DEPTH = {_f(rmax)}   # the boxes' half-extent along z",
         "# centre x, centre y, half-length, angle of local x, normal = nsign * local y, point = centre - offset * x",
         "BOX = ["]
    for w, fr in zip(case.walls, frames(case)):
        L.append("    (" + ", ".join(_f(v) if isinstance(v, float) else repr(v) for v in fr) + f"),   # {w.name}")
    L += ["]",
          "WALLS = []",
          "for cx, cy, hl, th, sg, off in BOX:",
          "    WALLS.append(O.bodies.append(utils.box((cx, cy, 0.0), (hl, 0.0, BOX_DEPTH), "
          "orientation=Quaternion((0, 0, 1), th), fixed=True, material=wmat)))"]
    centres = [rotation_centre(case, w.name) for w in case.walls]
    L.append("ROT_CENTRE = [" + ", ".join("None" if c is None else f"({_f(c[0])}, {_f(c[1])})" for c in centres)
             + "]   # the torque's centre (the rotate motion's, the first one until it applies); None: never rotates")
    # the velocity field u + omega x (X - C) of each wall's first half step, set before the first InteractionLoop
    L.append("FIELD = []")
    first = case.stages[0].walls
    for k, w in enumerate(case.walls):
        m = first[w.name]
        if m.kind == "velocity":
            f = (m.velocity[0], m.velocity[1], 0.0, 0.0, 0.0)
        elif m.kind == "rotate":
            f = (0.0, 0.0, m.omega, m.centre[0], m.centre[1])
        else:
            f = (0.0, 0.0, 0.0, 0.0, 0.0)
        L.append(f"FIELD.append(({', '.join(_f(v) for v in f)}))   # {w.name}: {m.kind}")
        if m.kind == "velocity":
            L.append(f"O.bodies[WALLS[{k}]].state.vel = Vector3({_f(f[0])}, {_f(f[1])}, 0.0)")
        elif m.kind == "rotate":
            L.append(f"set_rotation({k}, {_f(m.omega)}, ({_f(m.centre[0])}, {_f(m.centre[1])}), 0.0)")
    L.append("FIELD_PREV = list(FIELD)")
    return L
