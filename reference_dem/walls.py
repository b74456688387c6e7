"""Wall geometry: infinite planes and finite segments, at any angle.

A plane (``shape = "plane"``) is the line through ``point`` with the unit ``normal`` pointing into the
domain; a disc touches it from the inside only (signed distance s = (c - P).n, overlap r - s, contact
normal -n from the disc to the wall). A segment (``shape = "segment"``) joins its end points A
(``point``) and B (``end``); it is thin and two-sided (a disc touches it from either side), and its
``normal`` (unit, perpendicular, default the left of A->B) is only its inward side: what servo motion
and ``span`` use and on which side the discs start. ``segment_contact`` is the one definition of a
disc's contact with a segment: t = ((c - A).(B - A)) / |B - A|^2; interior (0 < t < 1): distance |s|,
s = (c - A).n, normal -sign(s) n (-n at s = 0), contact point Q = c - s n; end point E (A for
t <= 0, B for t >= 1): d = c - E, distance |d|, normal -d/|d|, Q = E; overlap r - distance.

``span(a, b)`` is the distance from wall a to wall b measured along a's normal (for two parallel walls
facing each other: the width or height of the specimen between them; a segment's point is A).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .errors import CaseError
from .names import check_name
from .stages import WallMotion, parse_motion
from .tables import Table

SHAPES = ("plane", "segment")
SHAPE_CODE = {"plane": 0, "segment": 1}       # wshape[w] in the step
PERPENDICULAR_TOL = 1e-9                      # |n.(B - A)| <= tol |B - A|
UNIT_TOL = 1e-9                               # | |n| - 1 | <= tol


@dataclass(frozen=True)
class Wall:
    name: str
    point: tuple[float, float]                # a plane's point; a segment's first end point A
    normal: tuple[float, float]               # unit, into the domain (a segment: its inward side)
    motion: WallMotion
    shape: str = "plane"                      # 'plane' | 'segment'
    end: tuple[float, float] | None = None    # a segment's second end point B


def _unit(t: Table, normal) -> tuple[float, float]:
    if abs(math.hypot(*normal) - 1.0) > UNIT_TOL:
        raise CaseError(t.key("normal"), list(normal), "a unit vector (length 1) pointing into the domain")
    return normal


def _segment(t: Table) -> tuple[tuple, tuple, tuple]:
    """A segment's ends A, B and its normal (given: unit and perpendicular; default: the left of A->B)."""
    if t.has("point"):
        raise CaseError(t.key("point"), t.raw("point"), "no 'point' for a segment: it is given by its end points, "
                        "ends = [[ax, ay], [bx, by]] (m)")
    ends = t.raw("ends")
    if (not isinstance(ends, list) or len(ends) != 2 or not all(
            isinstance(e, list) and len(e) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool)
                                                        and math.isfinite(c) for c in e) for e in ends)):
        raise CaseError(t.key("ends"), ends, "two end points [[ax, ay], [bx, by]] of finite numbers (m)")
    a, b = (tuple(float(c) for c in e) for e in ends)
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dx, dy)
    if not length > 1e-12 * max(1.0, *map(abs, a + b)):
        raise CaseError(t.key("ends"), ends, "two distinct end points (A == B: a segment of zero length)")
    if t.has("normal"):
        normal = _unit(t, t.vector("normal"))
        if abs(normal[0] * dx + normal[1] * dy) > PERPENDICULAR_TOL * length:
            raise CaseError(t.key("normal"), list(normal), f"a unit vector perpendicular to the segment (|n.(B - A)| "
                            f"<= {PERPENDICULAR_TOL:g} |B - A|; the left of A->B is {[-dy / length, dx / length]})")
    else:
        normal = (0.0 - dy / length, dx / length + 0.0)       # (+ 0.0: no -0.0 in the case)
    return a, b, normal


def parse_walls(items) -> tuple[Wall, ...]:
    """The ``[[walls]]`` tables: name, shape (plane: point, normal; segment: ends, optional normal), motion."""
    if not isinstance(items, list):
        raise CaseError("walls", items, "an array of tables [[walls]]")
    walls, names = [], set()
    for k, item in enumerate(items):
        t = Table(item, f"walls[{k}]")
        name = check_name("wall", t.key("name"), t.string("name"))
        if name in names:
            raise CaseError(t.key("name"), name, "a wall name not used before")
        names.add(name)
        shape = t.string("shape", "plane", SHAPES)
        if shape == "segment":
            point, end, normal = _segment(t)
        else:
            if t.has("ends"):
                raise CaseError(t.key("ends"), t.raw("ends"), "no 'ends' for a plane (an infinite line through "
                                "'point'); shape = \"segment\" for a finite wall")
            point, end, normal = t.vector("point"), None, _unit(t, t.vector("normal"))
        walls.append((t, name, point, normal, shape, end))
    out = []
    for t, name, point, normal, shape, end in walls:   # names first, so that a servo's target_scale may name any wall
        motion = parse_motion(t, names, shape)
        t.done()
        out.append(Wall(name, point, normal, motion, shape, end))
    return tuple(out)


def wall_table(w: Wall, point=None, end=None, normal=None) -> dict:
    """A wall's geometry as a state file or meta entry: name, shape, point, normal (and a segment's end)."""
    d = {"name": w.name, "shape": w.shape, "point": list(w.point if point is None else point),
         "normal": list(w.normal if normal is None else normal)}
    if w.shape == "segment":
        d["end"] = list(w.end if end is None else end)
    return d


def wall_arrays(case) -> dict:
    """The step's arrays of a case's walls besides point and normal (``assemble.SEGMENT_ARRAYS``): second end
    points (a plane's: its point, unused), shape codes, their rebuild references, and the rotation of the walls
    that rotate in some stage: centre (the first one given), angular velocity (n+1/2, n-1/2), torque of the
    discs' forces about the centre, its dashpot share and the rolling-resistance couple on the wall, angle since
    t = 0, the rotating walls' indices."""
    nw = len(case.walls)
    wend = np.array([w.end if w.shape == "segment" else w.point for w in case.walls], dtype=np.float64).reshape(nw, 2)
    centre = np.zeros((nw, 2))
    for k, w in enumerate(case.walls):
        first = next((st.walls[w.name] for st in case.stages if st.walls[w.name].kind == "rotate"), None)
        if first is not None:
            centre[k] = first.centre
    return {"wend": wend, "wshape": np.array([SHAPE_CODE[w.shape] for w in case.walls], dtype=np.int64),
            "wendref": wend.copy(), "wcentre": centre, "womega": np.zeros((nw, 2)), "wtorque": np.zeros(nw),
            "wtdamp": np.zeros(nw), "wroll": np.zeros(nw), "wangle": np.zeros(nw),
            "rotors": np.zeros(0, dtype=np.int64)}


@njit(cache=True, error_model="numpy")
def span(wpoint, wnormal, a, b):
    return (wpoint[b, 0] - wpoint[a, 0]) * wnormal[a, 0] + (wpoint[b, 1] - wpoint[a, 1]) * wnormal[a, 1]


@njit(cache=True, error_model="numpy")
def segment_contact(cx, cy, r, ax, ay, bx, by):
    """A disc (centre c, radius r) against the segment A-B: (delta, nx, ny, qx, qy), overlap, the contact
    normal from the disc to the wall and the contact point Q on the segment (the module's definition)."""
    ex = bx - ax
    ey = by - ay
    ll = ex * ex + ey * ey
    px = cx - ax
    py = cy - ay
    t = (px * ex + py * ey) / ll
    if t <= 0.0:
        qx = ax
        qy = ay
    elif t >= 1.0:
        qx = bx
        qy = by
    else:
        length = np.sqrt(ll)
        mx = -ey / length              # the left of A->B (the sign does not change Q or the normal)
        my = ex / length
        s = px * mx + py * my
        if s >= 0.0:
            return r - s, -mx, -my, cx - s * mx, cy - s * my
        return r + s, mx, my, cx - s * mx, cy - s * my
    dx = cx - qx
    dy = cy - qy
    dist = np.sqrt(dx * dx + dy * dy)
    if dist == 0.0:                    # the centre on the end point: no direction; the line's normal
        length = np.sqrt(ll)
        return r, ey / length, -ex / length, qx, qy
    return r - dist, -dx / dist, -dy / dist, qx, qy


@njit(cache=True, error_model="numpy")
def segment_contacts(x, y, r, ax, ay, bx, by):
    """``segment_contact`` of many discs against one segment: arrays delta, nx, ny, qx, qy."""
    n = x.shape[0]
    out = np.empty((5, n))
    for i in range(n):
        d, nx, ny, qx, qy = segment_contact(x[i], y[i], r[i], ax, ay, bx, by)
        out[0, i] = d
        out[1, i] = nx
        out[2, i] = ny
        out[3, i] = qx
        out[4, i] = qy
    return out


def contact_normals(sim, i, w) -> tuple[np.ndarray, np.ndarray]:
    """The contact normals (disc -> wall) of the disc-wall pairs (i[k], w[k]) of a run's state ``sim``
    (arrays pos, rad, wpoint, wnormal, wend, wshape): -n for a plane, ``segment_contact``'s for a segment."""
    nx, ny = -sim.wnormal[w, 0], -sim.wnormal[w, 1]
    for k in np.nonzero(sim.wshape == SHAPE_CODE["segment"])[0]:
        on = w == k
        _, nx[on], ny[on], _, _ = segment_contacts(sim.pos[i[on], 0], sim.pos[i[on], 1], sim.rad[i[on]],
                                                   *sim.wpoint[k], *sim.wend[k])
    return nx, ny


def turn(point, centre, angle: float) -> tuple[float, float]:
    """``point`` turned by ``angle`` (rad, counter-clockwise) about ``centre``."""
    c, s = math.cos(angle), math.sin(angle)
    dx, dy = point[0] - centre[0], point[1] - centre[1]
    return centre[0] + c * dx - s * dy, centre[1] + s * dx + c * dy
