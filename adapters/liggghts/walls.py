"""LIGGGHTS wall geometry: one STL mesh per wall, the box that holds every mesh, the walls' contacts at the set-up,
and what LIGGGHTS' meshes cannot follow (pure arithmetic and text, no subprocess).

A wall becomes a strip of triangles along z (z periodic, the disc plane at z = 0), split into strips of at most
``STRIP_DIAMETERS`` disc diameters (long triangles trip LIGGGHTS' assertion ``region_neighbor_list_I.h:165``):

| case | mesh |
|---|---|
| axis-aligned plane, never rotating | today's strips spanning the box (``legacy``: the deck byte for byte as before) |
| plane at any angle | the line clipped to the box shrunk by the wall's travel, so its ends stay inside the box (LIGGGHTS drops a mesh element that leaves it); the box holds the discs' reach plus 2 r_max + skin, so no disc reaches an end |
| segment A-B | the strip from A to B; a disc beyond an end touches the end edge at its closest point, z = 0: the end point (``tri_mesh_I.h`` ``resolveEdgeContactBary``) |

Contact on a mesh (LIGGGHTS-PUBLIC 3.8.0 ``tri_mesh_I.h`` ``resolveTriSphereContactBary``, ``fix_wall_gran.cpp``
``post_force_mesh``, ``fix_contact_history_mesh_I.h`` ``handleContact``): the closest point of each triangle,
two-sided (face: the centre's projection, distance abs(s); edge or corner: the closest point of the edge, distance to
it); edges and corners shared by coplanar triangles are inactive (``skip_inactive``), and a face contact with a
triangle coplanar to one already in contact is not added (``coplanarContactAlready``), its history copied
(``checkCoplanarContactHistory``): no double contact on the diagonals and strip joints. Normal: from the disc to its
closest point; lever R - overlap/2 along it (``surface_model_default.h``); wall velocity at the contact: the nodes'
velocities interpolated with the contact's barycentric weights (exact for a rigid motion: v_w(Q)). So planes and
segments, interior and end points, match the reference's ``segment_contact`` with ``lever = contact_point``.

Motions: translation ``move/mesh linear/variable`` (any direction for a segment; a plane only along its normal),
servo along the normal (any angle: ``axis nx ny 0``), rotation ``move/mesh rotate/variable origin cx cy 0 axis 0 0 1
omega v_om`` (``mesh_mover_rotation.cpp``: each step the nodes turn by omega dt about the origin, a quaternion
increment, as the reference turns A and B each step; the mesh velocity omega x (node - origin)). The stress
module's reference point (``p_ref``, ``frame_general``) turns with the mesh: a rotating wall's reference point is its
end farther from the centre, and A(t), B(t) follow from it. Torque ``f_w[6]`` is sum (Q - p_ref) x F_w
(``mesh_module_stress.cpp`` ``add_particle_contribution``, Q the contact point on the wall), so the torque about the
centre is f_w[6] + (p_ref - c) x F_w.
"""
from __future__ import annotations

import math

import numpy as np

from ..external import axis_of, fmt as _f

STRIP_DIAMETERS = 3.0        # strip length in disc diameters (long triangles trip an assertion, see the notes)


# ----------------------------------------------------------------------------- what a wall is
def shape(wall) -> str:
    return getattr(wall, "shape", "plane")


def motions(case, wall) -> list:
    """The wall's own motion and its motion in each stage."""
    return [wall.motion] + [st.walls[wall.name] for st in case.stages]


def rotating(case, wall) -> bool:
    return any(m.kind == "rotate" for m in motions(case, wall))


def legacy(case) -> bool:
    """Every wall an axis-aligned plane that never rotates: today's meshes and deck, byte for byte."""
    return all(shape(w) == "plane" and axis_of(w) is not None and not rotating(case, w) for w in case.walls)


def centre(case, wall) -> tuple[float, float]:
    """A rotating wall's centre (check() makes sure all its rotating stages share one)."""
    for m in motions(case, wall):
        if m.kind == "rotate":
            return tuple(float(c) for c in m.centre)
    return (0.0, 0.0)


def omegas(case, wall) -> list[float]:
    """The angular velocity of the first step (the wall's own motion), of each stage, and the last again."""
    seq = [m.omega if m.kind == "rotate" else 0.0 for m in motions(case, wall)]
    return seq + [seq[-1]]


def turn(p, c, cos_t: float, sin_t: float) -> np.ndarray:
    p, c = np.asarray(p, float), np.asarray(c, float)
    d = p - c
    return c + np.array([cos_t * d[0] - sin_t * d[1], sin_t * d[0] + cos_t * d[1]])


def start_ends(case, wall, point) -> tuple[np.ndarray, np.ndarray]:
    """A segment's ends at LIGGGHTS' start (one step back, as ``point``): translated with the point, and for a wall
    whose own motion rotates, turned back by omega dt."""
    a0 = np.asarray(wall.point, float)
    a = np.asarray(point, float)
    b = np.asarray(wall.end, float) + (a - a0)
    m = wall.motion
    if m.kind == "rotate" and m.omega != 0.0:
        th = -m.omega * case.dt
        c = m.centre
        a, b = turn(a, c, math.cos(th), math.sin(th)), turn(b, c, math.cos(th), math.sin(th))
    return a, b


def reference_end(case, wall) -> int:
    """0 (A) or 1 (B): the end a rotating wall's reference point sits on (the farther from the centre)."""
    c = np.asarray(centre(case, wall))
    da = np.hypot(*(np.asarray(wall.point, float) - c))
    db = np.hypot(*(np.asarray(wall.end, float) - c))
    return 0 if da >= db else 1


def travel(case, wall) -> float:
    """How far the wall's points can move in the run (velocity and servo stages)."""
    d = 0.0
    for st in case.stages:
        m = st.walls[wall.name]
        if m.kind == "velocity":
            d += math.hypot(*m.velocity) * st.duration
        elif m.kind == "servo":
            d += m.v_max * st.duration
    return d


# ----------------------------------------------------------------------------- the box
def swept(case, wall) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) of every position of a segment in the run (a rotating one: its circle)."""
    if shape(wall) != "segment":
        p = wall.point
        return p[0], p[0], p[1], p[1]
    a, b = np.asarray(wall.point, float), np.asarray(wall.end, float)
    if rotating(case, wall):
        c = np.asarray(centre(case, wall))
        rad = max(np.hypot(*(a - c)), np.hypot(*(b - c)))
        return c[0] - rad, c[0] + rad, c[1] - rad, c[1] + rad
    d = travel(case, wall)
    return min(a[0], b[0]) - d, max(a[0], b[0]) + d, min(a[1], b[1]) - d, max(a[1], b[1]) + d


def box(case, free) -> tuple[float, ...]:
    """The fixed box of a case with walls at any angle, segments or rotating walls: discs and every wall's swept
    area, plus on each side the distance a wall facing it travels (an axis-aligned plane, or walls met by the rays
    from every disc that way: ``enclosed``, a drum or a hopper, the box reaching those walls) or the free discs can
    go (``free(axis, sense)``, with gravity along x too: discs slide down a slope), plus a disc diameter and the
    skin; a tilted plane's travel on every side (its clipped mesh is shrunk by it). A disc that leaves the box
    stops LIGGGHTS (``thermo_modify lost error``): the run fails, it is never silently wrong."""
    p = case.particles
    rmax = float(p.r.max())
    xs = [float((p.x - p.r).min()), float((p.x + p.r).max())]
    ys = [float((p.y - p.r).min()), float((p.y + p.r).max())]
    for w in case.walls:
        x0, x1, y0, y1 = swept(case, w)
        xs += [x0, x1]
        ys += [y0, y1]
    size = max(max(xs) - min(xs), max(ys) - min(ys), 4 * rmax)
    faces = {}
    tilted = 0.0
    moves = min(max([travel(case, w) for w in case.walls], default=0.0), 2.0 * size)
    for w in case.walls:
        if shape(w) == "plane":
            ax = axis_of(w)
            if ax is not None:
                faces[ax] = max(faces.get(ax, 0.0), min(travel(case, w), 2.0 * size))
            else:
                tilted = max(tilted, travel(case, w))
    for side in ((0, 1), (0, -1), (1, 1), (1, -1)):
        hit = None if side in faces else enclosed(case, side)
        if hit is not None:                 # every disc has a wall that way (a drum, a hopper): up to it
            faces[side] = moves
            (xs if side[0] == 0 else ys).append(hit)
    pad = 2.0 * rmax + case.skin + tilted

    def margin(axis, sense):
        return (faces[(axis, sense)] if (axis, sense) in faces else free(axis, sense)) + pad
    zh = 2.0 * rmax + case.skin                 # periodic z: no disc meets its own image
    return (min(xs) - margin(0, 1), max(xs) + margin(0, -1), min(ys) - margin(1, 1), max(ys) + margin(1, -1),
            -zh, zh)


def enclosed(case, side) -> float | None:
    """Where the rays from the disc centres towards the box side (axis, sense: sense 1 is the low side) meet a wall
    at the start (a plane facing that way, a segment across the ray): the farthest coordinate along the axis of
    each ray's nearest wall; None when some ray meets none."""
    axis, sense = side
    d = np.zeros(2)
    d[axis] = -float(sense)
    x = np.column_stack([case.particles.x, case.particles.y])
    near = np.full(len(x), np.inf)              # distance along the ray to its nearest wall
    for w in case.walls:
        if shape(w) == "plane":
            n = np.asarray(w.normal, float)
            if float(d @ n) < -1e-12:
                near = np.minimum(near, ((x - np.asarray(w.point, float)) @ n) / -float(d @ n))
            continue
        a, b = np.asarray(w.point, float), np.asarray(w.end, float)
        o = 1 - axis                       # the ray runs along axis at fixed x[:, o]
        lo, hi = min(a[o], b[o]), max(a[o], b[o])
        if hi == lo:
            continue
        t = (x[:, o] - a[o]) / (b[o] - a[o])
        s = (a[axis] + t * (b[axis] - a[axis]) - x[:, axis]) * d[axis]    # where the segment crosses the ray
        near = np.where((x[:, o] >= lo) & (x[:, o] <= hi) & (s > 0.0), np.minimum(near, s), near)
    if not np.isfinite(near).all():
        return None
    return float(np.max(x[:, axis] + d[axis] * near) if d[axis] > 0 else np.min(x[:, axis] + d[axis] * near))


def clip_plane(point, normal, box, shrink: float) -> tuple[np.ndarray, np.ndarray]:
    """The ends of the plane's line inside the box shrunk by ``shrink`` (and a millionth of its size)."""
    xlo, xhi, ylo, yhi = box[:4]
    eps = 1e-6 * max(xhi - xlo, yhi - ylo) + shrink
    lo = np.array([xlo + eps, ylo + eps])
    hi = np.array([xhi - eps, yhi - eps])
    p = np.asarray(point, float)
    u = np.array([-normal[1], normal[0]], float)
    s0, s1 = -math.inf, math.inf
    for i in (0, 1):
        if abs(u[i]) < 1e-15:
            continue
        a, b = (lo[i] - p[i]) / u[i], (hi[i] - p[i]) / u[i]
        s0, s1 = max(s0, min(a, b)), min(s1, max(a, b))
    return p + s0 * u, p + s1 * u


# ----------------------------------------------------------------------------- STL
def stl(name: str, a, b, normal, zhi: float, dmax: float, at_least: int) -> str:
    """The strip from a to b, z in [-zhi/2, zhi/2], as strips of two triangles each."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(at_least, int(math.ceil(math.hypot(*(b - a)) / (STRIP_DIAMETERS * dmax))))
    zh = 0.5 * zhi
    L = [f"solid {name}"]
    for k in range(n):
        p0 = a + (b - a) * (k / n)
        p1 = a + (b - a) * ((k + 1) / n) if k + 1 < n else b
        A, B, C, D = (p0[0], p0[1], -zh), (p1[0], p1[1], -zh), (p1[0], p1[1], zh), (p0[0], p0[1], zh)
        for tri in ((A, B, C), (A, C, D)):
            L.append(f"  facet normal {float(normal[0])!r} {float(normal[1])!r} 0.0")
            L.append("    outer loop")
            for v in tri:
                L.append(f"      vertex {_f(v[0])} {_f(v[1])} {_f(v[2])}")
            L.append("    endloop")
            L.append("  endfacet")
    L.append(f"endsolid {name}")
    return "\n".join(L) + "\n"


def mesh_text(case, wall, point, box, dmax: float) -> str:
    """The STL of a wall in the general geometry (a tilted plane clipped to the box, or a segment)."""
    if shape(wall) == "segment":
        a, b = start_ends(case, wall, point)
        return stl(wall.name, a, b, wall.normal, box[5], dmax, 1)
    a, b = clip_plane(point, wall.normal, box, travel(case, wall))
    return stl(wall.name, a, b, wall.normal, box[5], dmax, 2)


def spanning_stl(wall, axis: int, point, box, dmax: float) -> str:
    """An axis-aligned plane through point as strips of two triangles each spanning the box, z in [-zh/2, zh/2]
    (today's meshes, ``legacy``)."""
    xlo, xhi, ylo, yhi, zlo, zhi = box
    lo, hi = (ylo, yhi) if axis == 0 else (xlo, xhi)
    eps = 1e-6 * (hi - lo)
    lo, hi = lo + eps, hi - eps
    n = max(2, int(math.ceil((hi - lo) / (STRIP_DIAMETERS * dmax))))
    zh = 0.5 * zhi
    c = float(point[axis])
    L = [f"solid {wall.name}"]
    nv = (1.0, 0.0, 0.0) if axis == 0 else (0.0, 1.0, 0.0)
    for k in range(n):
        s0 = lo + (hi - lo) * k / n
        s1 = lo + (hi - lo) * (k + 1) / n
        if axis == 0:
            A, B, C, D = (c, s0, -zh), (c, s1, -zh), (c, s1, zh), (c, s0, zh)
        else:
            A, B, C, D = (s0, c, -zh), (s1, c, -zh), (s1, c, zh), (s0, c, zh)
        for tri in ((A, B, C), (A, C, D)):
            L.append(f"  facet normal {nv[0]!r} {nv[1]!r} {nv[2]!r}")
            L.append("    outer loop")
            for v in tri:
                L.append(f"      vertex {_f(v[0])} {_f(v[1])} {_f(v[2])}")
            L.append("    endloop")
            L.append("  endfacet")
    L.append(f"endsolid {wall.name}")
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------- contacts (set-up, reader)
def segment_contacts(x, r, a, b):
    """(overlap, nx, ny, qx, qy) of discs at x (n x 2) with the segment a-b, the reference's definition: interior
    distance abs(s), normal -sign(s) n; beyond an end the end point."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    L2 = float(ab @ ab)
    t = ((x[:, 0] - a[0]) * ab[0] + (x[:, 1] - a[1]) * ab[1]) / L2
    tc = np.clip(t, 0.0, 1.0)
    qx, qy = a[0] + tc * ab[0], a[1] + tc * ab[1]
    dx, dy = qx - x[:, 0], qy - x[:, 1]
    dist = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        nx, ny = dx / dist, dy / dist
    return r - dist, nx, ny, qx, qy


def set_up_contacts(case, k, wall, x, r, point):
    """(hit, overlap, nx, ny) of the discs with wall k at LIGGGHTS' start (``point`` one step back)."""
    if shape(wall) == "segment":
        a, b = start_ends(case, wall, point)
        delta, nx, ny, _, _ = segment_contacts(x, r, a, b)
        hit = delta > 0.0
        return hit, delta[hit], nx[hit], ny[hit]
    wn = np.asarray(wall.normal, float)
    delta = r - ((x[:, 0] - point[0]) * wn[0] + (x[:, 1] - point[1]) * wn[1])
    hit = delta > 0.0
    return hit, delta[hit], -wn[0], -wn[1]


# ----------------------------------------------------------------------------- refusals
def refusals(case) -> list[tuple[str, str]]:
    """Every wall motion LIGGGHTS' meshes cannot follow (geometry at any angle is accepted)."""
    out = []
    vlim = case.skin / (2.0 * case.dt)
    for w in case.walls:
        ms = motions(case, w)
        kinds = {m.kind for m in ms}
        if "rotate" in kinds:
            if kinds & {"velocity", "servo"}:
                out.append((f"wall '{w.name}' rotates and {'translates' if 'velocity' in kinds else 'is a servo'}",
                            "a rotating mesh here only rotates or rests (its centre would move with a translation "
                            "fix defined before the rotation, and a servo mesh cannot take move/mesh)"))
            centres = sorted({tuple(m.centre) for m in ms if m.kind == "rotate"})
            if len(centres) > 1:
                out.append((f"wall '{w.name}' centres {[list(c) for c in centres]}",
                            "one rotation centre per wall (its reference point and torque are taken about it)"))
            if shape(w) == "segment":
                c = np.asarray(centre(case, w))
                reach = max(np.hypot(*(np.asarray(w.point, float) - c)), np.hypot(*(np.asarray(w.end, float) - c)))
                for st in case.stages:
                    m = st.walls[w.name]
                    if m.kind == "rotate" and abs(m.omega) * reach >= vlim:
                        out.append((f"wall '{w.name}' speed {abs(m.omega) * reach:g} m/s at its far end in stage "
                                    f"'{st.name}'", f"LIGGGHTS needs wall speeds below skin/(2 dt) = {vlim:g} m/s "
                                    "(raise neighbours.skin)"))
        if "servo" in kinds:
            for m in ms[1:]:
                if m.kind == "velocity" and abs(m.velocity[0] * w.normal[1] - m.velocity[1] * w.normal[0]) > 1e-12 * max(
                        abs(m.velocity[0] * w.normal[0] + m.velocity[1] * w.normal[1]), 1e-300):
                    out.append((f"wall '{w.name}' velocity {list(m.velocity)} of a servo wall", "a servo mesh moves "
                                "along its axis only (the wall normal)"))
                    break
        elif shape(w) == "plane":
            for m in ms[1:]:
                if m.kind == "velocity":
                    vx, vy = m.velocity
                    along = vx * w.normal[0] + vy * w.normal[1]
                    if abs(vx * w.normal[1] - vy * w.normal[0]) > 1e-12 * max(abs(along), 1e-300):
                        out.append((f"wall '{w.name}' velocity {[vx, vy]}", "an infinite plane's mesh may only move "
                                    "along its normal (its strips span the fixed box and would leave it; a segment "
                                    "may move in any direction)"))
                        break
    return out


def speed(wall, m) -> float:
    """The speed of a wall's mesh in a motion (translation; rotations are checked in ``refusals``)."""
    if m.kind == "velocity":
        if shape(wall) == "segment":
            return math.hypot(*m.velocity)
        return abs(m.velocity[0] * wall.normal[0] + m.velocity[1] * wall.normal[1])
    if m.kind == "servo":
        return m.v_max
    return 0.0


# ----------------------------------------------------------------------------- deck lines (general geometry)
def reference_point(case, wall, point) -> np.ndarray:
    """The stress module's reference point at LIGGGHTS' start: the point (a plane's, a segment's A), for a rotating
    wall its end farther from the centre (turned back with the mesh), so that it follows the rotation."""
    if not rotating(case, wall):
        return np.asarray(point, float)
    return start_ends(case, wall, point)[reference_end(case, wall)]


def rotation_lines(case, ks) -> list[str]:
    """The rotating walls' angular velocities (index-style lists advanced by `next` at each stage, the first value
    for the first step: the wall's own motion) and their ``move/mesh rotate/variable`` fixes."""
    if not ks:
        return []
    L = ["# rotating walls: omega per stage (index-style lists, `next` at each stage; the first value for the first",
         "# step, to t = 0); the nodes turn by omega dt about the centre each step (mesh_mover_rotation.cpp)"]
    for k in ks:
        w = case.walls[k]
        L.append(f"variable w{k}oml index " + " ".join(_f(o) for o in omegas(case, w)))
        L.append(f"variable w{k}om equal v_w{k}oml")
    for k in ks:
        cx, cy = centre(case, case.walls[k])
        L.append(f"fix rot{k} all move/mesh mesh w{k} rotate/variable origin {_f(cx)} {_f(cy)} 0.0 axis 0 0 1 "
                 f"omega v_w{k}om")
    return L


def output_lines(case, k, wall) -> list[str]:
    """The deck's variables of a rotating wall: cos and sin of its angle since t = 0 from its reference point,
    A(t) (w<k>x, w<k>y), the force, the force along its turned normal and the torque about the centre."""
    c = np.asarray(centre(case, wall))
    p0 = np.asarray((wall.point, wall.end)[reference_end(case, wall)], float) - c
    a0 = np.asarray(wall.point, float) - c
    n0 = wall.normal
    r2 = float(p0 @ p0)
    cx, cy = _f(c[0]), _f(c[1])
    px, py = f"(f_w{k}[7]-{cx})", f"(f_w{k}[8]-{cy})"
    return [f"variable w{k}c equal ({px}*{_f(p0[0])}+{py}*{_f(p0[1])})/{_f(r2)}",
            f"variable w{k}s equal ({_f(p0[0])}*{py}-{_f(p0[1])}*{px})/{_f(r2)}",
            f"variable w{k}x equal {cx}+v_w{k}c*{_f(a0[0])}-v_w{k}s*{_f(a0[1])}",
            f"variable w{k}y equal {cy}+v_w{k}s*{_f(a0[0])}+v_w{k}c*{_f(a0[1])}",
            f"variable w{k}fx equal f_w{k}[1]", f"variable w{k}fy equal f_w{k}[2]",
            f"variable w{k}fn equal f_w{k}[1]*(v_w{k}c*{_f(n0[0])}-v_w{k}s*{_f(n0[1])})"
            f"+f_w{k}[2]*(v_w{k}s*{_f(n0[0])}+v_w{k}c*{_f(n0[1])})",
            f"variable w{k}tq equal f_w{k}[6]+{px}*f_w{k}[2]-{py}*f_w{k}[1]"]


def contact_terms(case) -> tuple[list[str], list[str]]:
    """(atom-style definitions, terms) counting each disc's contact with each wall for n_contacts: a plane's signed
    distance (today's term), a segment's distance to its closest point (the end points beyond its ends)."""
    defs, terms = [], []
    for k, w in enumerate(case.walls):
        if shape(w) != "segment":
            terms.append(f"(c_prop[1]-((x-f_w{k}[7])*{_f(w.normal[0])}+(y-f_w{k}[8])*{_f(w.normal[1])})>0)")
            continue
        ab = np.asarray(w.end, float) - np.asarray(w.point, float)
        length = float(math.hypot(*ab))
        u = ab / length
        if rotating(case, w):
            ax, ay = f"v_w{k}x", f"v_w{k}y"
            ux, uy = (f"(v_w{k}c*{_f(u[0])}-v_w{k}s*{_f(u[1])})", f"(v_w{k}s*{_f(u[0])}+v_w{k}c*{_f(u[1])})")
        else:
            ax, ay, ux, uy = f"f_w{k}[7]", f"f_w{k}[8]", _f(u[0]), _f(u[1])
        ln = _f(length)
        defs += [f"variable w{k}t atom (x-{ax})*{ux}+(y-{ay})*{uy}",
                 f"variable w{k}tc atom v_w{k}t*(v_w{k}t>0)*(v_w{k}t<{ln})+{ln}*(v_w{k}t>={ln})"]
        terms.append(f"(c_prop[1]^2-((x-{ax}-v_w{k}tc*{ux})^2+(y-{ay}-v_w{k}tc*{uy})^2)>0)")
    return defs, terms


# ----------------------------------------------------------------------------- reader
def angle(case, wall, ends, step: int) -> float:
    """A rotating wall's angle since t = 0 at a run step: omega dt for each step of each stage (stage k runs the
    steps after ends[k-1] up to ends[k]), as the mesh turned."""
    th, start = 0.0, 0
    for k, end in enumerate(ends):
        m = case.stages[k].walls[wall.name]
        n = max(0, min(step, int(end)) - start)
        if m.kind == "rotate":
            th += m.omega * case.dt * n
        start = int(end)
        if step <= start:
            break
    return th


def contact_geometry(case, mesh, x, r, srow, ends, step: int, vwall, ks: int, code: int):
    """(nx, ny, wall velocity) of each disc-wall contact (walls ``mesh``, discs at x with radii r) at a snapshot:
    a plane's -n and its velocity; a segment's own normal from its position then (its A from the deck, B from
    the angle) and for a rotating one the velocity omega x (Q - centre) of the step at its contact point Q."""
    nx, ny = np.empty(len(mesh)), np.empty(len(mesh))
    vw = vwall[mesh].copy()
    for k, w in enumerate(case.walls):
        sel = mesh == k
        if not sel.any():
            continue
        if shape(w) != "segment":
            nx[sel], ny[sel] = -w.normal[0], -w.normal[1]
            continue
        a = np.array([srow[f"w{k}_x"], srow[f"w{k}_y"]], float)
        d0 = np.asarray(w.end, float) - np.asarray(w.point, float)
        if rotating(case, w):
            th = angle(case, w, ends, step)
            b = turn(a + d0, a, math.cos(th), math.sin(th))
        else:
            b = a + d0
        _, cnx, cny, qx, qy = segment_contacts(x, r, a, b)
        nx[sel], ny[sel] = cnx[sel], cny[sel]
        if rotating(case, w):
            m = w.motion if code == 0 else case.stages[ks].walls[w.name]
            om = m.omega if m.kind == "rotate" else 0.0
            c = centre(case, w)
            vw[sel, 0] = -om * (qy[sel] - c[1])
            vw[sel, 1] = om * (qx[sel] - c[0])
    return nx, ny, vw


def half_step_work(case, ser: dict, ends):
    """What the reference adds to its wall work when it reads the account at a row: the rotating walls' half step
    n - 1/2 -> n, -dt/2 T(n) omega(n) (the torque about the centre and the step's angular velocity; row 0: the mean
    of the wall's own and its first stage's), not yet booked by the deck's running sum."""
    if not any(rotating(case, w) for w in case.walls):
        return None
    steps = ser["step"].astype(np.int64)
    out = np.zeros(len(steps))
    for k, w in enumerate(case.walls):
        if not rotating(case, w):
            continue
        om = np.array([m.omega if m.kind == "rotate" else 0.0 for m in (st.walls[w.name] for st in case.stages)])
        idx = np.minimum(np.searchsorted(np.asarray(ends), steps, side="left"), len(om) - 1)
        now = om[idx]
        own = w.motion.omega if w.motion.kind == "rotate" else 0.0
        now = np.where(steps == 0, 0.5 * (own + om[0]), now)
        out -= 0.5 * case.dt * ser[f"w{k}_tq"] * now
    return out


def past_plane_ends(case, box, x, r, srow) -> str | None:
    """The first disc (at a snapshot: centres x, radii r, wall points from ``srow``) whose contact with a tilted
    plane would fall beyond the ends of its clipped mesh (the reference's plane is infinite), as a message; None
    when every disc is clear of them."""
    for k, w in enumerate(case.walls):
        if shape(w) != "plane" or axis_of(w) is not None:
            continue
        p0 = np.asarray(w.point, float)
        a, b = clip_plane(p0, w.normal, box, travel(case, w))
        shift = np.array([srow[f"w{k}_x"], srow[f"w{k}_y"]], float) - p0
        a, b = a + shift, b + shift
        delta = segment_contacts(x, r, a, b)[0]
        t = ((x[:, 0] - a[0]) * (b[0] - a[0]) + (x[:, 1] - a[1]) * (b[1] - a[1])) / float((b - a) @ (b - a))
        end = (delta > -case.skin) & ((t <= 0.0) | (t >= 1.0))
        if end.any():
            i = int(np.nonzero(end)[0][0])
            return (f"disc {i} at ({x[i, 0]:.6g}, {x[i, 1]:.6g}) reached the end of plane '{w.name}' (its mesh is "
                    "clipped to the box): LIGGGHTS' plane is finite there, the reference's is not")
    return None
