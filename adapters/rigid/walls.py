"""pymunk's walls: the case's planes and segments as bodies with one ``Segment`` shape each.

A plane is a ``Segment`` of radius 0 through its point along the line, ``half`` long on either side
(20 domain sizes: it never ends inside the scene); its body sits at the point. A segment is a
``Segment`` of radius 0 from A to B: Chipmunk's circle-segment test (``CircleToSegment``) takes the
closest point of the segment to the disc's centre (t clamped to [0, 1]), so a disc beyond an end
touches the end point with the normal along E - c, and a disc on either side touches the interior:
the reference's definition (``reference_dem.walls.segment_contact``), with onset at a positive
overlap (``distsq < r^2``). Its body sits at A, or at the rotation centre while it rotates.

Motions: fixed and velocity walls are ``KINEMATIC`` bodies with that velocity; a rotating wall is a
kinematic body placed at the centre of rotation (``anchor``: the shape's end points re-expressed in
the body frame, so the wall does not move) with ``angular_velocity = omega``. pymunk integrates the
positions and angles of every body first in a step, then finds the contacts and solves them, so the
wall turns by omega dt after the discs drift (step 3 of our time step), and the contact solve sees
the body's velocity at the contact point, v + omega x (Q - centre): the surface velocity v_w(Q) that
friction acts against. Servo walls: ``adapters.rigid.sim`` (a dynamic body of mass dt/G; where its
contacts can push it sideways, a frictional wall or a segment's end point, a ``GrooveJoint`` on the
static body holds it on the line along its normal).

Torque: the discs' contact impulses / dt on the wall, about its rotation centre, at pymunk's contact
point on the wall (``POINT_B``, the closest point Q).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["WallBodies", "rotation_centre", "shape_of"]


def shape_of(wall) -> str:
    return getattr(wall, "shape", "plane")


def rotation_centre(case, name: str, motion=None) -> tuple[float, float]:
    """The centre a wall's torque is taken about: its current motion's if it rotates, else its first rotate
    motion's in the case's stages (the walls that never rotate: their point)."""
    if motion is not None and motion.kind == "rotate":
        return tuple(motion.centre)
    for st in case.stages:
        m = st.walls.get(name)
        if m is not None and m.kind == "rotate":
            return tuple(m.centre)
    return tuple(next(w.point for w in case.walls if w.name == name))


class WallBodies:
    """The walls' bodies and shapes; ``points()``, ``ends()``, ``normals()``, ``angles()`` are their geometry
    now (a segment's point is its end A as it moves; a plane never turns)."""

    def __init__(self, pm, space, case, half: float, friction: float, elasticity: float, collision_type: int):
        self.pm, self.case, self.half = pm, case, half
        self.bodies, self.shapes = [], []
        self.kind = [shape_of(w) for w in case.walls]
        self.n0 = np.array([w.normal for w in case.walls], dtype=float).reshape(len(case.walls), 2)
        for w, kind in zip(case.walls, self.kind):
            b = pm.Body(body_type=pm.Body.KINEMATIC)
            b.position = tuple(w.point)
            if kind == "segment":
                ex, ey = w.end[0] - w.point[0], w.end[1] - w.point[1]
                s = pm.Segment(b, (0.0, 0.0), (ex, ey), 0.0)
            else:
                tx, ty = -w.normal[1], w.normal[0]
                s = pm.Segment(b, (-half * tx, -half * ty), (half * tx, half * ty), 0.0)
            s.friction, s.elasticity, s.collision_type = friction, elasticity, collision_type
            s.filter = pm.ShapeFilter(categories=0b10, mask=0b01)      # walls never touch walls
            space.add(b, s)
            self.bodies.append(b)
            self.shapes.append(s)
        self.segments = [k for k, kind in enumerate(self.kind) if kind == "segment"]
        self.centres = np.array([rotation_centre(case, w.name) for w in case.walls], dtype=float).reshape(-1, 2)

    def points(self) -> np.ndarray:
        """(nw, 2): a plane's point (its body), a segment's end A, as they move."""
        out = np.array([tuple(b.position) for b in self.bodies], dtype=float).reshape(len(self.bodies), 2)
        for k in self.segments:
            out[k] = tuple(self.bodies[k].local_to_world(self.shapes[k].a))
        return out

    def ends(self) -> dict[int, tuple[float, float]]:
        """A segment's end B now, by wall index."""
        return {k: tuple(self.bodies[k].local_to_world(self.shapes[k].b)) for k in self.segments}

    def angles(self) -> np.ndarray:
        return np.array([b.angle for b in self.bodies], dtype=float)

    def normals(self) -> np.ndarray:
        """(nw, 2): the inward normals now (the case's, turned by the body's angle where it has turned)."""
        out = self.n0.copy()
        for k in self.segments:
            a = self.bodies[k].angle
            if a != 0.0:
                c, s = math.cos(a), math.sin(a)
                nx, ny = self.n0[k]
                out[k] = (c * nx - s * ny, s * nx + c * ny)
        return out

    def anchor(self, k: int, centre) -> None:
        """Put wall k's body origin at ``centre`` without moving the wall (its end points re-expressed in the
        body frame, angle kept): a kinematic body rotates about its position."""
        b, s = self.bodies[k], self.shapes[k]
        centre = (float(centre[0]), float(centre[1]))
        if tuple(b.position) == centre:
            return
        a_w, b_w = b.local_to_world(s.a), b.local_to_world(s.b)
        b.position = centre
        s.unsafe_set_endpoints(b.world_to_local(a_w), b.world_to_local(b_w))   # (bounding boxes: each step)

    def past_plane_ends(self, pos: np.ndarray, rad: np.ndarray) -> str | None:
        """What is wrong if a disc within reach of a plane's line (signed distance < 2 r) lies beyond the end of its
        Segment (an infinite line in the case, ``half`` either side of its point here); None if nothing."""
        for k, kind in enumerate(self.kind):
            if kind != "plane" or not len(pos):
                continue
            p, n = np.array(tuple(self.bodies[k].position)), self.n0[k]
            d = pos - p
            s, t = d @ n, d @ np.array([-n[1], n[0]])
            bad = np.nonzero((np.abs(t) > self.half - rad) & (s < 2.0 * rad))[0]
            if len(bad):
                i = int(bad[0])
                return (f"disc {i} is {abs(t[i]):.6g} m along wall '{self.case.walls[k].name}' from its point, beyond "
                        f"the {self.half:.6g} m that pymunk's segment for this infinite plane reaches")
        return None

    def torques(self, wall, q, force) -> np.ndarray:
        """(nw,): the torque about each wall's centre of the forces ``force`` (m, 2) acting at ``q`` (m, 2) on the
        walls ``wall`` (m,) (our wall index k), counter-clockwise positive; ``self.centres`` by wall index."""
        out = np.zeros(len(self.bodies))
        if len(wall):
            c = self.centres[wall]
            np.add.at(out, wall, (q[:, 0] - c[:, 0]) * force[:, 1] - (q[:, 1] - c[:, 1]) * force[:, 0])
        return out
