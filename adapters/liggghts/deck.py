"""LIGGGHTS template: a case as the input deck ``in.deck``, the data file ``discs.data`` and one STL mesh
per wall (pure text, no subprocess); the mapping table is in the package's docstring."""
from __future__ import annotations

import math

import numpy as np

from reference_dem.stages import plan_stages

from ..external import PROGRESS_TAG, fmt as _f, wall_axis
from . import energy
from .schedule import criteria, snapshot_at
from .strict import DONE_TAG
from . import walls as meshes

PROGRESS_LINES = 100           # progress lines per stage, about (crossdem's display; none is read back)

HUGE_TARGET = 2.0 ** 996     # servo target of a wall moving at a prescribed speed (|F| is lost against it)
PARTICLE_DUMP = "id type x y vx vy omegaz fx fy tqz radius mass"     # the columns of lig_particles.dump


AXIS_ALIGNED = "LIGGGHTS mesh walls here are axis-aligned strips spanning the box"


def mesh_axis(wall) -> tuple[int, int]:
    return wall_axis(wall, "liggghts", AXIS_ALIGNED)


def contact_params(case):
    e = case.effects
    kn = e["normal_spring"].params["kn"]
    kt = e["tangential_spring"].params["kt"] if "tangential_spring" in e else 0.0
    beta = e["dashpots"].params["beta"] if "dashpots" in e else 0.0
    if "coulomb" in e:
        mu = math.tan(math.radians(e["coulomb"].params["phi_deg"]))
        mu_w = math.tan(math.radians(e["coulomb"].params["wall_phi_deg"]))
    else:
        mu = mu_w = math.inf
    return dict(kn=kn, kt=kt, cn=beta * kn, ct=beta * kt, mu=mu, mu_w=mu_w,
                clip=e["normal_spring"].params["tension"] == "clip", rot="tangential_spring" in e,
                wall_tang="tangential_spring" in e and ("coulomb" not in e or mu_w > 0))


# ----------------------------------------------------------------------------- template
def fixed_box(case):
    """The fixed box: discs and walls, plus on each side the distance the walls (or, where no wall
    faces that side, the free discs) can travel, plus a disc diameter."""
    p = case.particles
    rmax = float(p.r.max())
    xs = [float((p.x - p.r).min()), float((p.x + p.r).max())] + [w.point[0] for w in case.walls]
    ys = [float((p.y - p.r).min()), float((p.y + p.r).max())] + [w.point[1] for w in case.walls]
    size = max(max(xs) - min(xs), max(ys) - min(ys), 4 * rmax)
    g = case.param("gravity", "g") if case.has("gravity") else 0.0
    total_t = sum(st.duration for st in case.stages)
    speed0 = float(np.max(np.hypot(p.vx, p.vy) + np.abs(p.omega) * p.r)) if p.n else 0.0
    def free(axis, sense):
        """How far free discs can go on a side without a wall: flight at twice the fastest start speed
        (collisions), a fall under gravity, and a rise bounded by the energy (four times v^2 / 2g)."""
        if axis == 0 or g == 0.0:
            return 2.0 * speed0 * total_t
        if sense > 0:                                     # the low-y side: a fall
            return 2.0 * speed0 * total_t + 0.5 * g * total_t ** 2
        return 2.0 * speed0 ** 2 / g                      # the high-y side: a rise
    if not meshes.legacy(case):         # walls at any angle: discs may also slide along x under gravity
        return meshes.box(case, lambda axis, sense: free(axis, sense) + (0.25 * g * total_t ** 2 if axis == 0 else 0.0))
    travel = 0.0
    for w in case.walls:
        d = 0.0
        for st in case.stages:
            m = st.walls[w.name]
            if m.kind == "velocity":
                d += math.hypot(*m.velocity) * st.duration
            elif m.kind == "servo":
                d += m.v_max * st.duration
        travel = max(travel, d)
    walled = min(travel, 2.0 * size)
    faces = {mesh_axis(w) for w in case.walls}          # (axis, sense): a wall facing +x bounds the low-x side
    pad = 2.0 * rmax + case.skin

    def margin(axis, sense):
        return (walled if (axis, sense) in faces else free(axis, sense)) + pad
    zh = 2.0 * rmax + case.skin                 # periodic z: no disc meets its own image
    return (min(xs) - margin(0, 1), max(xs) + margin(0, -1), min(ys) - margin(1, 1), max(ys) + margin(1, -1),
            -zh, zh)


def _pairs(x, r):
    """Disc pairs (i < j) with overlap > 0 (a cell grid, numpy only)."""
    n = len(r)
    if n < 2:
        return np.zeros(0, int), np.zeros(0, int)
    cell = 2.0 * float(r.max())
    ij = np.floor((x - x.min(axis=0)) / cell).astype(np.int64)
    ny = int(ij[:, 1].max()) + 3
    key = (ij[:, 0] + 1) * ny + (ij[:, 1] + 1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    I, J = [], []
    for off in (0, ny - 1, ny, ny + 1, 1):
        lo = np.searchsorted(skey, key + off, "left")
        cnt = np.searchsorted(skey, key + off, "right") - lo
        ii = np.repeat(np.arange(n), cnt)
        first = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
        jj = order[first + np.arange(cnt.sum())]
        if off == 0:
            keep = ii < jj
            ii, jj = ii[keep], jj[keep]
        I.append(ii)
        J.append(jj)
    i, j = np.concatenate(I), np.concatenate(J)
    i, j = np.minimum(i, j), np.maximum(i, j)
    d = x[j] - x[i]
    hit = (d[:, 0] ** 2 + d[:, 1] ** 2) < (r[i] + r[j]) ** 2
    return i[hit], j[hit]


def _setup_acceleration(case, x, v, w, wall_points):
    """LIGGGHTS' set-up force (run with set-up): as a step, but no shear history increment, so a
    contact's tangential force is its dashpot alone (stick branch, also on frictionless walls), and
    mesh walls at rest. Returns the accelerations (with gravity) and angular accelerations."""
    P = contact_params(case)
    p = case.particles
    r = np.asarray(p.r, float)
    m = case.mass()
    inertia = case.inertia()
    f = np.zeros_like(x)
    tq = np.zeros(len(r))
    roll = case.effects["rolling_resistance"].params if case.has("rolling_resistance") else None
    i, j = _pairs(x, r)
    if len(i):
        d = x[j] - x[i]
        dist = np.hypot(d[:, 0], d[:, 1])
        nx, ny = d[:, 0] / dist, d[:, 1] / dist
        delta = r[i] + r[j] - dist
        vr = v[i] - v[j]
        vn = vr[:, 0] * nx + vr[:, 1] * ny
        fn = P["kn"] * delta + P["cn"] * vn
        if P["clip"]:
            fn = np.maximum(fn, 0.0)
        ci, cj = r[i] - 0.5 * delta, r[j] - 0.5 * delta
        ft = P["ct"] * (-vr[:, 0] * ny + vr[:, 1] * nx + w[i] * ci + w[j] * cj)
        fx, fy = fn * nx - ft * ny, fn * ny + ft * nx
        np.add.at(f[:, 0], i, -fx)
        np.add.at(f[:, 1], i, -fy)
        np.add.at(f[:, 0], j, fx)
        np.add.at(f[:, 1], j, fy)
        np.add.at(tq, i, -ci * ft)
        np.add.at(tq, j, -cj * ft)
        if roll:      # rolling_friction cdt: mu_r R1 R2/(R1+R2) Kn delta against the relative spin
            mr = roll["mu_r"] * r[i] * r[j] / (r[i] + r[j]) * P["kn"] * delta * np.sign(w[i] - w[j])
            np.add.at(tq, i, -mr)
            np.add.at(tq, j, mr)
    for k, wl in enumerate(case.walls):
        hit, dh, nx, ny = meshes.set_up_contacts(case, k, wl, x, r, wall_points[k])     # contact's own normal
        vn = v[hit, 0] * nx + v[hit, 1] * ny
        fn = P["kn"] * dh + P["cn"] * vn
        if P["clip"]:
            fn = np.maximum(fn, 0.0)
        ci = r[hit] - 0.5 * dh
        ft = P["ct"] * (-v[hit, 0] * ny + v[hit, 1] * nx + w[hit] * ci)
        f[hit, 0] -= fn * nx - ft * ny
        f[hit, 1] -= fn * ny + ft * nx
        tq[hit] -= ci * ft
        if roll:      # walls: mu_r R Kn delta against the spin
            tq[hit] -= roll["wall_mu_r"] * r[hit] * P["kn"] * dh * np.sign(w[hit])
    a = f / m[:, None]
    if case.has("gravity"):
        a[:, 1] -= case.param("gravity", "g")
    return a, tq / inertia


def start_state(case):
    """LIGGGHTS starts one step early, at x(-dt) = x(0) - dt v(-dt/2), with walls moving in stage 0 one
    step back, so that its first step lands on x(0) and evaluates F(0) exactly as the reference does
    (v(-dt/2) in the dashpots, one shear increment, servo velocities from F(0) next). The start
    velocities v_L are solved so that LIGGGHTS' first half kick v_L + dt a_setup(v_L)/2 gives the
    reference's v(-dt/2) (C10). Returns x(-dt), v_L, omega_L, wall points at -dt."""
    from reference_dem.engine import Simulation
    sim = Simulation(case, force_dt=True, history="reset")   # no history, as the engine: v(-dt/2) = v(0) - a(0) dt/2
    dt = case.dt
    vh = sim.vel.copy()
    wh = sim.omega.copy() if case.has("tangential_spring") else np.asarray(case.particles.omega, float).copy()
    x = sim.pos - dt * vh
    points = []
    for wl in case.walls:
        m = wl.motion            # the reference's F(0) sees the walls' own motion, stage 0 starts after it
        shift = np.asarray(m.velocity, float) * dt if m.kind == "velocity" and _wall_kinds_one(case, wl) == "moved" \
            else np.zeros(2)
        points.append(np.asarray(wl.point, float) - shift)
    v, w = vh.copy(), wh.copy()
    rot = case.has("tangential_spring")
    for _ in range(60):
        a, alpha = _setup_acceleration(case, x, v, w, points)
        v_new = vh - 0.5 * dt * a
        w_new = wh - 0.5 * dt * alpha if rot else wh
        change = max(float(np.max(np.abs(v_new - v), initial=0.0)), float(np.max(np.abs(w_new - w), initial=0.0)))
        v, w = v_new, w_new
        if change == 0.0:
            break
    return x, v, w, points


def _data(case, state) -> str:
    p = case.particles
    box = fixed_box(case)
    x, v, w, _ = state
    rho_areal = case.density * case.thickness
    L = [f"crossdem discs of case '{case.name}' at t = -dt (C1: LIGGGHTS' 2D mass is pi r^2 density, "
         "density = rho t)", "", f"{p.n} atoms", "2 atom types", "",
         f"{_f(box[0])} {_f(box[1])} xlo xhi", f"{_f(box[2])} {_f(box[3])} ylo yhi",
         f"{_f(box[4])} {_f(box[5])} zlo zhi", "", "Atoms", ""]
    for k in range(p.n):
        L.append(f"{k + 1} 1 {_f(2.0 * p.r[k])} {_f(rho_areal)} {_f(x[k, 0])} {_f(x[k, 1])} 0.0")
    L += ["", "Velocities", ""]
    for k in range(p.n):
        L.append(f"{k + 1} {_f(v[k, 0])} {_f(v[k, 1])} 0.0 0.0 0.0 {_f(w[k])}")
    return "\n".join(L) + "\n"


def _wall_kinds_one(case, wall) -> str:
    kinds = {st.walls[wall.name].kind for st in case.stages}
    return "servo" if "servo" in kinds else "moved" if kinds & {"velocity", "rotate"} else "static"


def wall_kinds(case) -> list[str]:
    """'static' (fixed throughout), 'moved' (fixed / velocity stages: move/mesh), 'servo' (a servo in some stage)."""
    return [_wall_kinds_one(case, w) for w in case.walls]


def _servo_vel_max(case, wall) -> float:
    """The one vel_max of a servo wall: LIGGGHTS reads vel_max only at set-up (fix_modify vel_max is not used
    before the next init), so every stage of the wall is expressed with it (check() makes sure it can be)."""
    return max(st.walls[wall.name].v_max for st in case.stages if st.walls[wall.name].kind == "servo")


def _servo_settings(case, wall, m) -> tuple[float, float] | None:
    """(target_val, kp) that give the wall motion m on a servo mesh, None for a wall at rest."""
    vmax = _servo_vel_max(case, wall)
    if m.kind == "servo":
        return m.target_force, m.gain * m.target_force / vmax        # v = vel_max kp (F_t - |F|) / F_t
    if m.kind == "velocity":
        along = m.velocity[0] * wall.normal[0] + m.velocity[1] * wall.normal[1]
        if along != 0.0:                       # v = vel_max kp (1 - |F| / 2^996) = vel_max kp exactly
            return math.copysign(HUGE_TARGET, along), abs(along) / vmax
    return None


def _motion_commands(case, motions, kinds, first: bool) -> list[str]:
    """Commands that put each servo wall into its motion (name -> WallMotion) at a stage start (the moved
    walls follow their index-style velocity lists); first: stage 0, set by the definitions."""
    L = []
    if first:
        return L
    for k, w in enumerate(case.walls):
        if kinds[k] != "servo":
            continue
        st = _servo_settings(case, w, motions[w.name])
        if st is None:
            L.append(f"fix_modify w{k} ctrlParam 0.0 0.0 0.0")
        else:
            L += [f"fix_modify w{k} integrate start", f"fix_modify w{k} target_val {_f(st[0])}",
                  f"fix_modify w{k} ctrlParam {_f(st[1])} 0.0 0.0"]
    return L


def _servo_definition(case, k: int, w) -> list[str]:
    m = case.stages[0].walls[w.name]
    nx, ny = w.normal
    vmax = _servo_vel_max(case, w)
    head = (f"fix w{k} all mesh/surface/stress/servo file wall_{k}_{w.name}.stl type 2 com {_f(w.point[0])} "
            f"{_f(w.point[1])} 0.0 ctrlPV force axis {_f(nx)} {_f(ny)} 0.0 vel_max {_f(vmax)}")
    st = _servo_settings(case, w, m)
    L = [f"# {w.name}: servo mesh, axis = wall normal. C11 v = G (F_t - |F|) clipped at v_max is LIGGGHTS' "
         "v = vel_max kp (F_t - |F|)/F_t with kp = G F_t / vel_max;",
         "#   a stage at velocity v along the normal: target 2^996, kp = |v| / vel_max; at rest: kp 0"]
    if st is None:
        return L + [head + " target_val 1.0 kp 1.0", f"fix_modify w{k} integrate stop   # at rest until it moves"]
    return L + [head + f" target_val {_f(st[0])} kp {_f(st[1])}"]


def deck(case) -> dict[str, str]:
    """All input files of a case: {file name: text}. Deterministic; one block per listed effect."""
    e = case.effects
    p = case.particles
    box = fixed_box(case)
    dmax = 2.0 * float(p.r.max())
    nw = len(case.walls)
    kinds = wall_kinds(case)
    rot = "tangential_spring" in e
    kn = e["normal_spring"].params["kn"]
    clip = e["normal_spring"].params["tension"] == "clip"
    state = start_state(case)
    points = state[3]
    files = {"discs.data": _data(case, state)}
    L = [f"# Generated by crossdem (adapters/liggghts/deck.py) for case '{case.name}'.",
         "# Run: liggghts -in in.deck (or mpirun -np N liggghts -in in.deck). Model: paper-model.md (C1-C14).",
         "# Native output: lig_*.csv, lig_*.dump, converted by crossdem's reader.", "",
         "# 2D discs (C1): plane xy, periodic z, mass = pi r^2 density with density = rho t",
         "atom_style granular", "atom_modify map array", "dimension 2", "boundary f f p", "newton off",
         "communicate single vel yes", "units si", "processors * * 1", "read_data discs.data",
         f"neighbor {_f(case.skin)} bin", "neigh_modify delay 0", f"timestep {_f(case.dt)}", "",
         "# contact properties per type pair: 1-1 disc-disc, 1-2 disc-wall (C4: same Kn, Kt, beta), 2-2 unused"]

    def pairs(name, a, b=None):
        b = a if b is None else b
        return f"fix m_{name} all property/global {name} peratomtypepair 2 {_f(a)} {_f(b)} {_f(b)} {_f(b)}"

    L += ["# normal_spring (C8 total overlap" + (", C9 clipped: limitForce on)" if clip else
                                                  ", tension allowed: limitForce off)"), pairs("kn", kn)]
    if rot:
        kt = e["tangential_spring"].params["kt"]
        L += ["# tangential_spring: shear history, lever R - overlap/2 (pairs and walls)", pairs("kt", kt)]
    else:
        kt = 0.0
        L += ["# no tangential_spring: kt 0 (hooke/stiffness needs the property)", pairs("kt", 0.0)]
    if "dashpots" in e:
        beta = e["dashpots"].params["beta"]
        L += ["# dashpots (Rayleigh): gamman_abs = beta Kn, gammat_abs = beta Kt (sticking contacts only)",
              pairs("gamman_abs", beta * kn), pairs("gammat_abs", beta * kt)]
    else:
        L += ["# no dashpots: gamman_abs 0, gammat_abs 0", pairs("gamman_abs", 0.0), pairs("gammat_abs", 0.0)]
    if "coulomb" in e:
        c = e["coulomb"].params
        L += [f"# coulomb: mu = tan(phi) = tan({_f(c['phi_deg'])} deg) between discs, tan(wall_phi) = "
              f"tan({_f(c['wall_phi_deg'])} deg) on walls",
              pairs("coefficientFriction", math.tan(math.radians(c["phi_deg"])),
                    math.tan(math.radians(c["wall_phi_deg"])))]
    elif rot:
        L += ["# no coulomb: no slip (a huge mu; Fn is never clipped to 0 in this case)",
              pairs("coefficientFriction", 1e30)]
    else:
        L += ["# no tangential force at all: mu 0", pairs("coefficientFriction", 0.0)]
    if "rolling_resistance" in e:
        r = e["rolling_resistance"].params
        L += ["# rolling_resistance (CDT): M = mu_r R_eff Kn delta against the relative spin, R_eff = R1 R2/(R1+R2),",
              "# walls R - overlap/2", pairs("coefficientRollingFriction", r["mu_r"], r["wall_mu_r"])]
    model = "model hooke/stiffness tangential history" + (" rolling_friction cdt" if "rolling_resistance" in e else "")
    opts = "absolute_damping on limitForce " + ("on" if clip else "off")
    L += [f"pair_style gran {model} {opts}", "pair_coeff * *", ""]

    names = [w.name for w in case.walls]
    legacy = meshes.legacy(case)
    turning = [k for k, w in enumerate(case.walls) if meshes.rotating(case, w)]
    if nw:
        L.append("# walls: axis-aligned lines as meshes spanning the box, in strips; force [1..3], point [7..9]" if legacy
                 else "# walls: planes clipped to the box and segments as meshes, in strips (walls.py); force [1..3], "
                      "torque [4..6] about the point [7..9]")
        for k, w in enumerate(case.walls):
            files[f"wall_{k}_{w.name}.stl"] = (meshes.spanning_stl(w, mesh_axis(w)[0], points[k], box, dmax) if legacy
                                               else meshes.mesh_text(case, w, points[k], box, dmax))
            if kinds[k] == "servo":
                L += _servo_definition(case, k, w)
            else:
                ref = meshes.reference_point(case, w, points[k])
                L.append(f"fix w{k} all mesh/surface/stress file wall_{k}_{w.name}.stl type 2 reference_point "
                         f"{_f(ref[0])} {_f(ref[1])} 0.0"
                         + ("   # one step back: it moves in the first step" if points[k] is not None
                            and tuple(points[k]) != tuple(w.point) else "")
                         + ("   # its end farther from the centre: it turns with the mesh" if k in turning else ""))
        L.append(f"fix walls all wall/gran {model} mesh n_meshes {nw} meshes "
                 + " ".join(f"w{k}" for k in range(nw)) + f" {opts}")
        L += meshes.rotation_lines(case, turning)     # before any translation of the same mesh (none: check())
        moved = [k for k in range(nw) if kinds[k] == "moved" and k not in turning]
        if moved:
            L.append("# prescribed wall velocities: one index-style list per wall, advanced by `next` at each stage")
            L.append("# (a redefined variable would move in LIGGGHTS' variable table under move/mesh); the first")
            L.append("# value, for the first step (to t = 0), is the wall's own motion, as the reference's F(0)")
            for k in moved:
                w = case.walls[k]
                seq = [w.motion] + [st.walls[w.name] for st in case.stages]
                seq.append(seq[-1])
                for c, comp in (("x", 0), ("y", 1)):
                    vals = " ".join(_f(m.velocity[comp] if m.kind == "velocity" else 0.0) for m in seq)
                    L.append(f"variable w{k}v{c}l index {vals}")
                    L.append(f"variable w{k}v{c} equal v_w{k}v{c}l")
            L.append("variable zero equal 0.0")
            for k in moved:
                L.append(f"fix mv{k} all move/mesh mesh w{k} linear/variable v_w{k}vx v_w{k}vy v_zero")
        L.append("")
    if "gravity" in e:
        L += ["# gravity (paper eq. 5): along -y", f"fix grav all gravity {_f(e['gravity'].params['g'])} vector "
              "0.0 -1.0 0.0", ""]
    L += ["# integration: velocity Verlet (whole-step v(n)); dashpots see v(n+1/2) at x(n+1), as C10",
          "fix integr all nve/sphere", "fix e2d all enforce2d", ""]

    # ------------------------------------------------------------------ outputs we ask for ourselves
    L += ["# outputs: walls (point, force of the discs on the wall), energies, contacts.",
          "# LIGGGHTS' step 1 is the case's step 0 (the run starts one step early, see discs.data)",
          "variable stepnow equal step-1"]
    for k, w in enumerate(case.walls):
        L += (meshes.output_lines(case, k, w) if k in turning else
              [f"variable w{k}x equal f_w{k}[7]", f"variable w{k}y equal f_w{k}[8]",
               f"variable w{k}fx equal f_w{k}[1]", f"variable w{k}fy equal f_w{k}[2]",
               f"variable w{k}fn equal f_w{k}[1]*{_f(w.normal[0])}+f_w{k}[2]*{_f(w.normal[1])}"])
    servo_walls = [k for k in range(nw) if kinds[k] == "servo"]
    if servo_walls:
        L.append("# servo walls: mean point of the last two steps (their velocity in the step, for the reader)")
        L.append("fix wavg all ave/time 1 1 1 " + " ".join(f"f_w{k}[7] f_w{k}[8]" for k in servo_walls)
                 + " ave window 2")
        for a, k in enumerate(servo_walls):
            L += [f"variable a{k}x equal f_wavg[{2 * a + 1}]", f"variable a{k}y equal f_wavg[{2 * a + 2}]"]
    if case.specimen:
        a, b = (names.index(x) for x in case.specimen["axial"])
        na = case.walls[a].normal
        L.append(f"variable H equal (v_w{b}x-v_w{a}x)*{_f(na[0])}+(v_w{b}y-v_w{a}y)*{_f(na[1])}")
    L += ["compute prop all property/atom radius omegaz", "variable ekt atom 0.5*mass*(vx*vx+vy*vy)"]
    L.append("variable ekr atom 0.25*mass*c_prop[1]*c_prop[1]*c_prop[2]*c_prop[2]" if rot else
             "variable ekr atom 0.0   # no tangential spring: no rotation in the model")
    L.append("compute cont all contact/atom")
    if nw:
        wc_defs, wc_terms = meshes.contact_terms(case)
        L += wc_defs + ["variable wc atom " + "+".join(wc_terms)]
    else:
        L.append("variable wc atom 0.0")
    L += ["variable my atom mass*y", "compute red all reduce sum v_ekt v_ekr c_cont v_wc v_my",
          "variable ket equal c_red[1]", "variable ker equal c_red[2]",
          "variable ncon equal c_red[3]/2+c_red[4]",
          "# thermo at the end of every run also makes these computes current for the checks between runs",
          "thermo_style custom step atoms c_red[1] c_red[2] c_red[3] c_red[4]",
          "thermo_modify norm no lost error", f"thermo {max(case.series_every, 1000)}"]
    se, sn = case.series_every, case.snapshot_every
    wall_cols = [f"w{k}_{c}" for k in range(nw) for c in ("x", "y", "fx", "fy")] + [f"w{k}_tq" for k in turning]
    L += ["compute pp all pair/gran/local id history delta"]
    if nw:
        L.append("compute pw all wall/gran/local id history delta")
    e_title, e_row = energy.series_extra(case)
    e_defs, e_cmds = energy.deck_lines(case, every_step=(se == 1))
    L += e_defs
    row = ",".join(["${stepnow}"] + [f"${{w{k}{c}}}" for k in range(nw) for c in ("x", "y", "fx", "fy")]
                   + [f"${{w{k}tq}}" for k in turning] + ["${ncon}", "${ket}", "${ker}"] + e_row)
    title = ",".join(["step"] + wall_cols + ["n_contacts", "e_kin_trans", "e_kin_rot"] + e_title)
    series_cmds = [f"print '{row}' append lig_series.csv screen no"] + e_cmds     # one series row
    series_cmd = " ".join(f'"{c}"' for c in series_cmds)                          # (as the commands of an if)
    L.append(f'print "{title}" file lig_series.csv screen no')
    if se == 1:
        L.append(f'fix series all print 1 "{row}" append lig_series.csv screen no title none')
    fmt7 = " ".join(["%.17g"] * 7)
    snap_vals = ["${stepnow}", "${stagek}", "${snapcode}"]
    snap_cols = ["step", "stage", "code"]
    for k in range(nw):
        snap_vals += [f"${{w{k}x}}", f"${{w{k}y}}"]
        snap_cols += [f"w{k}_x", f"w{k}_y"]
        if kinds[k] == "servo":
            snap_vals += [f"${{a{k}x}}", f"${{a{k}y}}"]
            snap_cols += [f"w{k}_ax", f"w{k}_ay"]
    # snapshot commands (single quotes inside, so that an if can run them: include is not allowed there)
    S = [f"print '{','.join(snap_vals)}' append lig_snapshots.csv screen no",
         f"write_dump all custom lig_particles.dump {PARTICLE_DUMP} modify append yes "
         "format '%d %d " + " ".join(["%.17g"] * 10) + "'",
         "write_dump all local lig_pairs.dump " + " ".join(f"c_pp[{i}]" for i in range(1, 8))
         + f" modify append yes format '{fmt7}'"]
    if nw:
        S.append("write_dump all local lig_wallc.dump " + " ".join(f"c_pw[{i}]" for i in range(1, 8))
                 + f" modify append yes format '{fmt7}'")
    snapshot_if = " ".join(f'"{c}"' for c in S)
    L += [f'print "{",".join(snap_cols)}" file lig_snapshots.csv screen no',
          'print "stage,step,reason" file lig_stages.csv screen no', ""]

    # ------------------------------------------------------------------ stages
    L += ["# the first step, from x(-dt) to x(0): F(0) with v(-dt/2) and one shear increment, as the reference",
          "variable stagek equal 0", "run 1 post no"]
    if se != 1:
        L += series_cmds
    L += ["variable snapcode equal 0"] + S + [""]
    plans = plan_stages(case)           # the schedule (reference_dem.stages): steps, check points, on_timeout
    reach = 0
    for plan in plans:
        k, st, total = plan.index, plan.stage, plan.steps
        L.append(f"# ---- stage {k} '{st.name}': at most {total} steps"
                 + (f", until {dict(st.until)} (checked every {st.check_every} steps)" if st.until else ""))
        L.append(f"variable stagek equal {k}")
        moved = [i for i in range(nw) if kinds[i] == "moved"]
        if moved:
            L.append("next " + " ".join(f"w{i}oml" if i in turning else f"w{i}vxl w{i}vyl" for i in moved))
        L += _motion_commands(case, st.walls, kinds, first=(k == 0)) + energy.stage_lines(case, st)
        L.append("variable s0 equal ${stepnow}")
        if case.specimen:
            L.append("variable H0 equal ${H}")
        L.append("variable dn equal v_stepnow-v_s0")
        # progress for crossdem's display (adapters/external.py ProgressRelay): stage, steps done, of at most,
        # run step (and at the end whether the criteria were met); on the screen only, no file reads it
        progress = f'print "{PROGRESS_TAG} {k} ${{dn}} {total} ${{stepnow}}'
        L.append(progress + '"')
        parts = ["toend"]
        L.append(f"variable toend equal {total}-v_dn")
        if st.until:
            c = st.check_every
            parts.append("tocheck")
            L.append(f"variable tocheck equal {c}-(v_dn%{c})")
            L.append(f"variable crit equal {criteria(case, st, k)}")
            L.append(f"variable checkok equal ((v_dn%{c})==0)&&v_crit")
        reach += total                  # the furthest run step this stage can reach
        at = [s for s in plan.snapshot_steps if s <= reach]     # [output] snapshot_times as run steps
        if sn:
            parts.append("tosnap")
            L.append(f"variable tosnap equal {sn}-(v_stepnow%{sn})")
            L.append(f"variable snapdue equal (v_stepnow%{sn})==0")
        elif at:
            parts.append("tosnap")
            L += snapshot_at(at, total)
        if se != 1:
            parts.append("toseries")
            L.append(f"variable toseries equal {se}-(v_stepnow%{se})")
            L.append(f"variable seriesdue equal (v_stepnow%{se})==0")
        if len(parts) == 1:
            L += [f"run {total} pre no post no", "variable reason equal 0"]
        else:
            # the next stop is the nearest of them (min(a, b) = (a<b)*a+(a>=b)*b)
            prev = f"v_{parts[0]}"
            for i, q in enumerate(parts[1:]):
                name = "chunk" if i == len(parts) - 2 else f"near{i}"
                L.append(f"variable {name} equal ({prev}<v_{q})*{prev}+({prev}>=v_{q})*v_{q}")
                prev = f"v_{name}"
            # a progress line about every PROGRESS_LINES-th of the stage, at chunk ends that fall on a multiple
            # of a cadence the chunks already stop at (a print after every chunk cost up to 50 % of the run)
            base, var = ((st.check_every, "dn") if st.until else (se, "stepnow") if se != 1 else
                         (sn, "stepnow") if sn else (None, None))
            if base:
                every = base * max(1, round(total / (base * PROGRESS_LINES)))
                L.append(f"variable progdue equal (v_{var}%{every})==0")
            L += [f"label loop_{k}", "run ${chunk} pre no post no",
                  f"if \"${{progdue}} > 0\" then '{progress}\"'" if base else progress + '"']
            if se != 1:
                L.append(f'if "${{seriesdue}} > 0" then {series_cmd}')
            if sn or at:
                L.append('if "${snapdue} > 0" then "variable snapcode equal 1" ' + snapshot_if)
            if st.until:
                L.append(f'if "${{checkok}} > 0" then "variable reason equal 1" "jump SELF end_{k}"')
            L += [f'if "${{dn}} >= {total}" then "variable reason equal 0" "jump SELF end_{k}"',
                  f"jump SELF loop_{k}", f"label end_{k}"]
        if se != 1:
            L += [f'if "${{seriesdue}} == 0" then {series_cmd}']
        L += ["variable snapcode equal 2"] + S
        L.append(f'print "{k},${{stepnow}},${{reason}}" append lig_stages.csv screen no')
        L.append(progress + ' ${reason}"')
        if plan.fails_on_timeout:
            L.append('if "${reason} == 0" then "jump SELF stages_failed"   # on_timeout = fail: no further stage')
        L.append("")
    if any(plan.fails_on_timeout for plan in plans):
        L.append("label stages_failed")
    # the done marker: what the deck knows at its end (run step, time, atoms, stage), checked by the reader
    L += ["variable tnow equal (step-1)*dt", "variable natoms equal atoms",
          f'print "{DONE_TAG} ${{stepnow}} ${{tnow}} ${{natoms}} ${{stagek}}" file lig_done.txt screen no', ""]
    files["in.deck"] = "\n".join(L)
    return files

