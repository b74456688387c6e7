"""YADE 2023.02a (Debian package ``yade``): template, profile and reader.

Template (pure text): the case becomes one deterministic script for ``yade -n -x``. Mapping (see
ARCHITECTURE.md and the engines notes):

| case | YADE |
|---|---|
| normal_spring (total, clip) | `ViscElMat(kn = 2 Kn)` + `Ip2_ViscElMat_ViscElMat_ViscElPhys` + `Law2_ScGeom_ViscElPhys_Basic` (pair value = series combination k1 k2/(k1+k2) = Kn) |
| tangential_spring (lever contact_point) | `ks = 2 Kt` (YADE's lever is R - overlap/2) |
| dashpots | `cn = 2 beta Kn`, `cs = 2 beta Kt` |
| coulomb | `frictionAngle = phi` on discs, `wall_phi` on walls (the pair takes min) |
| no coulomb | `frictionAngle = 90 deg` (tan = 1.6e16: no slip) |
| gravity | `NewtonIntegrator(gravity=(0, -g, 0))`, otherwise `(0, 0, 0)`; `damping = 0` always |
| rolling_resistance (model viscous) | `ViscElMat(mR, mRtype=1)`: YADE 2023.02a computes -mR abs(Fn) w_rel (its `normalized()` result is discarded); discs mR = mu_r, walls mR so that 2/(1/mR + 1/mR_w) = wall_mu_r |
| discs (C1) | `sphere()` with `blockedDOFs = 'zXY'`, mass rho pi R^2 t and inertia m R^2/2 set explicitly |
| walls | `utils.wall(point, axis, sense)`, axis-aligned, moved kinematically through `state.vel` |
| servo (C11) | one PyRunner after the forces and before Newton: v = G (F_target - abs(F.n)) clipped, as ours |
| initial velocities | half-step v(-dt/2) from the reference's F(0) (YADE's state.vel is v(n-1/2)) |
| stages | `STAGES` from `reference_dem.stages.plan_stages` (steps, check_every, criteria, on_timeout), run by `control()`; `yade_stages.csv` logs each end; on_timeout = fail stops the run there and the reader fails it; a `crossdem-progress` line on stdout at each stage's start and end and at most once a second (adapters.external.ProgressRelay) |

Refused before any file is written: cohesion, incremental normal spring, tension allowed,
lever 'radius' with a tangential spring, frictional walls (YADE's wall lever R - overlap differs),
wall friction above disc friction, non-axis-aligned walls.
Reader: half-step velocities become whole-step ones with the forces of the same step; contact
forces act on id2 (walls are id1); YADE stores only the elastic shear force, so the script
adds back the viscous part of sticking contacts, computed as YADE computes it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from reference_dem import effects
from reference_dem.errors import ResultError

from reference_dem.stages import plan_stages, stage_reports

from .external import fmt as _f, off_axis, wall_axis, ExternalAdapter, Profile

PRECISIONS = {"double": "yade", "longdouble": "yade-longdouble", "float128": "yade-float128",
              "mpfr150": "yade-mpfr150"}


AXIS_ALIGNED = "YADE walls are axis-aligned"


def _axis(wall) -> tuple[int, int]:
    return wall_axis(wall, "yade", AXIS_ALIGNED)


class YadeAdapter(ExternalAdapter):
    name = "yade"
    supported_effects = frozenset({"gravity", "normal_spring", "tangential_spring", "dashpots", "coulomb",
                                   "rolling_resistance"})

    wall_geometry = "axis-aligned lines (YADE's infinite utils.wall)"
    precisions = PRECISIONS
    engine_options = {**ExternalAdapter.engine_options,
                      "precision": "YADE's build: " + ", ".join(PRECISIONS) + " (default double)"}
    # check() (ExternalAdapter): the effects' own declarations for YADE (reference_dem/effects/*.py,
    # SPEC.engines["yade"]), the stage options, the walls, all at once

    def wall_refusals(self, case) -> list[tuple[str, str]]:
        return off_axis(case.walls, AXIS_ALIGNED)

    def profile(self, precision: str = "double", timeout_s: float = 3600.0, **_) -> Profile:
        if precision not in PRECISIONS:
            from reference_dem.errors import CaseError
            from reference_dem.tables import unknown
            raise CaseError("--engine-opt precision", precision, unknown("precision", precision, PRECISIONS))
        return Profile(PRECISIONS[precision], "install it with `apt-get install yade`", timeout_s=timeout_s)

    # -------------------------------------------------------------- template
    def write_input(self, case, engine_dir: Path, **_) -> list[str]:
        (engine_dir / "script.py").write_text(script(case))
        return ["-n", "-x", "script.py"]

    # -------------------------------------------------------------- reader
    def read_output(self, case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
        return read_yade(case, engine_dir, out_dir, meta)


def script(case) -> str:
    """The YADE script for a case: deterministic text, one block per listed effect."""
    from reference_dem.engine import Simulation
    sim = Simulation(case, force_dt=True)       # F(0) of the same model gives the half-step start velocities
    e = case.effects
    kn = e["normal_spring"].params["kn"]
    kt = e["tangential_spring"].params["kt"] if "tangential_spring" in e else 0.0
    beta = e["dashpots"].params["beta"] if "dashpots" in e else 0.0
    phi = e["coulomb"].params["phi_deg"] if "coulomb" in e else 90.0
    g = e["gravity"].params["g"] if "gravity" in e else 0.0
    nw = len(case.walls)
    L = [f"# Generated by crossdem (adapters/yade.py) for case '{case.name}'. Run: yade -n -x script.py",
         "# Model: paper-model.md (C1-C14). Native output: yade_*.csv, converted by crossdem's reader.",
         "from yade import *", "from yade import utils", "import math", "",
         f"DT = {_f(case.dt)}", f"THICK = {_f(case.thickness)}", f"RHO = {_f(case.density)}",
         f"NW = {nw}", "O.dt = DT", ""]
    if "gravity" in e:
        L += ["# gravity (paper eq. 5): along -y", f"G_ACC = {_f(g)}", ""]
    else:
        L += ["G_ACC = 0.0   # no gravity in this case: used only to turn half-step velocities into whole-step ones", ""]
    L += ["# normal_spring: pair kn = series(2 Kn, 2 Kn) = Kn"]
    L.append(f"KN = {_f(kn)}")
    if "tangential_spring" in e:
        L += ["# tangential_spring: pair ks = Kt (lever R - overlap/2 in YADE, as the case asks)", f"KT = {_f(kt)}"]
    else:
        L += ["# no tangential_spring: ks = 0", "KT = 0.0"]
    if "dashpots" in e:
        L += ["# dashpots (Rayleigh): cn = beta Kn, cs = beta Kt", f"CN = {_f(beta * kn)}", f"CT = {_f(beta * kt)}"]
    else:
        L += ["# no dashpots", "CN = 0.0", "CT = 0.0"]
    if "coulomb" in e:
        L += ["# coulomb: disc friction angle; walls frictionless (C4), the pair takes min(phi1, phi2)",
              f"PHI = math.radians({_f(phi)})", "PHI_W = 0.0"]
    else:
        L += ["# no coulomb: no slip (friction angle 90 deg)", "PHI = math.pi / 2", "PHI_W = math.pi / 2"]
    roll = ""
    if "rolling_resistance" in effects.in_step(case):      # model viscous (checked): YADE's mRtype 1 as it computes
        from reference_dem.effects.rolling_resistance import yade_wall_mr
        L += ["# rolling_resistance (model viscous): torque -mR |Fn| w_rel; pairs combine 2/(1/mR1 + 1/mR2)",
              f"MR = {_f(case.param('rolling_resistance', 'mu_r'))}",
              f"MR_W = {_f(yade_wall_mr(case) if case.walls else 0.0)}"]
        roll = ", mR=MR, mRtype=1"
    L += [f"dmat = O.materials.append(ViscElMat(kn=2 * KN, ks=2 * KT, cn=2 * CN, cs=2 * CT, frictionAngle=PHI, "
          f"density=RHO{roll}, label='disc'))",
          f"wmat = O.materials.append(ViscElMat(kn=2 * KN, ks=2 * KT, cn=2 * CN, cs=2 * CT, frictionAngle=PHI_W, "
          f"density=RHO{roll.replace('MR', 'MR_W', 1)}, label='wall'))", "", "# walls (ids 0 .. NW-1): infinite, axis-aligned, moved kinematically",
          "WALLS = []"]
    for w in case.walls:
        axis, sense = _axis(w)
        L.append(f"WALLS.append(O.bodies.append(utils.wall(({_f(w.point[0])}, {_f(w.point[1])}, 0.0), axis={axis}, "
                 f"sense={sense}, material=wmat)))   # {w.name}")
    first = case.stages[0].walls
    for k, w in enumerate(case.walls):
        if first[w.name].kind == "velocity":     # a prescribed wall moves from the start: v(-dt/2) = v
            vx, vy = first[w.name].velocity
            L.append(f"O.bodies[WALLS[{k}]].state.vel = Vector3({_f(vx)}, {_f(vy)}, 0.0)   # {w.name}")
    L.append("WALL_NORMALS = [" + ", ".join(f"({_f(w.normal[0])}, {_f(w.normal[1])})" for w in case.walls) + "]")
    L += ["", "# discs (C1): mass rho pi R^2 t, inertia m R^2 / 2, 2D by blocked DOFs; v and spin are v(-dt/2)",
          "DISCS = [  # x, y, r, vx(-dt/2), vy(-dt/2), omega(-dt/2)"]
    p = case.particles
    for k in range(p.n):
        L.append(f"    ({_f(p.x[k])}, {_f(p.y[k])}, {_f(p.r[k])}, {_f(sim.vel[k, 0])}, {_f(sim.vel[k, 1])}, "
                 f"{_f(sim.omega[k])}),")
    L += ["]",
          "for x, y, r, vx, vy, w in DISCS:",
          "    b = utils.sphere((x, y, 0.0), r, material=dmat)",
          "    m = RHO * math.pi * r * r * THICK",
          "    b.state.mass = m",
          "    b.state.inertia = Vector3(0.5 * m * r * r, 0.5 * m * r * r, 0.5 * m * r * r)",
          "    b.state.blockedDOFs = 'zXY'",
          "    b.state.vel = Vector3(vx, vy, 0.0)",
          "    b.state.angVel = Vector3(0.0, 0.0, w)",
          "    O.bodies.append(b)", ""]
    # stages
    names = [w.name for w in case.walls]
    L.append("# stages (reference_dem.stages.StagePlan): wall motions (fixed / velocity / servo C11), stop criteria,")
    L.append("# check cadence, length in steps and on_timeout ('fail': the run stops at that stage's end)")
    L.append("STAGES = [")
    for plan in plan_stages(case):
        st = plan.stage
        motions = []
        for k, name in enumerate(names):
            m = st.walls[name]
            if m.kind == "fixed":
                motions.append("('fixed',)")
            elif m.kind == "velocity":
                motions.append(f"('velocity', {_f(m.velocity[0])}, {_f(m.velocity[1])})")
            else:
                sc = tuple(names.index(x) for x in m.target_scale) if m.target_scale else None
                motions.append(f"('servo', {_f(m.target_force)}, {_f(m.gain)}, {_f(m.v_max)}, {sc!r})")
        until = {}
        for c, v in st.until.items():
            until[c] = {names.index(kk): float(vv) for kk, vv in v.items()} if c == "wall_force_above" else float(v)
        L.append(f"    dict(name={st.name!r}, steps={plan.steps}, check_every={plan.check_every}, until={until!r},")
        L.append(f"         fail={plan.fails_on_timeout!r}, motions=[{', '.join(motions)}]),")
    L.append("]")
    axial = [names.index(x) for x in case.specimen["axial"]] if case.specimen else None
    L += [f"AXIAL = {axial!r}", f"SERIES_EVERY = {plan.series_every}", f"SNAPSHOT_EVERY = {plan.snapshot_every}",
          f"SNAPSHOT_STEPS = frozenset({list(plan.snapshot_steps)!r})   # [output] snapshot_times as run steps", ""]
    has_servo = any(m.kind == "servo" for st in case.stages for m in st.walls.values())
    L.append(_CONTROL)
    L.append(_SERVO if has_servo else _NO_SERVO)
    grav = "gravity=(0.0, -G_ACC, 0.0), " if "gravity" in e else ""
    L += ["O.engines = [",
          "    ForceResetter(),",
          "    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Wall_Aabb()]),",
          "    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_Wall_Sphere_ScGeom()],",
          "                    [Ip2_ViscElMat_ViscElMat_ViscElPhys()], [Law2_ScGeom_ViscElPhys_Basic()]),",
          "    PyRunner(command='control()', iterPeriod=1, initRun=True),   # after the forces of step n, before Newton (C11)",
          f"    NewtonIntegrator({grav}damping=0.0),   # damping 0: the default 0.2 is not the model",
          "]",
          "start_stage(0)",
          "O.run(TOTAL_STEPS + 10, True)",
          "finish()", ""]
    return "\n".join(L)


_CONTROL = r'''
import csv as _csv
import time as _time
OUT = {k: open('yade_%s.csv' % k, 'w', newline='') for k in ('series', 'snapshots', 'bodies', 'contacts', 'stages')}
W = {k: _csv.writer(f) for k, f in OUT.items()}
W['series'].writerow(['iter', 't', 'stage'] + ['w%d_%s' % (k, c) for k in range(NW) for c in ('x', 'y', 'fx', 'fy')]
                     + ['n_contacts', 'e_kin_trans', 'e_kin_rot', 'e_spring_n', 'e_spring_t'])
W['snapshots'].writerow(['snapshot', 'iter', 't', 'stage', 'label'])
W['bodies'].writerow(['snapshot', 'id', 'x', 'y', 'r', 'vx_half', 'vy_half', 'wz_half', 'fx', 'fy', 'tz', 'mass',
                      'inertia', 'theta'])
W['contacts'].writerow(['snapshot', 'id1', 'id2', 'nx', 'ny', 'pen', 'fnx', 'fny', 'fsx', 'fsy', 'visc_x', 'visc_y'])
W['stages'].writerow(['stage', 'iter', 'met'])
TOTAL_STEPS = sum(s['steps'] for s in STAGES)
S = dict(stage=0, start=0, snap=0, done=False, h0=None, shown=0.0)
R = lambda x: repr(float(x))


def report_progress(done, it, met=None):
    # for crossdem's progress display (adapters/external.py ProgressRelay): stage, steps done of at most
    # the stage's, run step, and at the stage's end whether its criteria were met
    S['shown'] = _time.time()
    print('crossdem-progress %d %d %d %d%s' % (S['stage'], done, STAGES[S['stage']]['steps'], it,
                                               '' if met is None else ' %d' % met), flush=True)


def span(a, b):
    pa, pb = O.bodies[WALLS[a]].state.pos, O.bodies[WALLS[b]].state.pos
    n = WALL_NORMALS[a]
    return (pb[0] - pa[0]) * n[0] + (pb[1] - pa[1]) * n[1]


def wall_fn(k):
    f = O.forces.f(WALLS[k])
    n = WALL_NORMALS[k]
    return abs(f[0] * n[0] + f[1] * n[1])


def discs():
    return [b for b in O.bodies if b.id >= NW]


def whole(b):
    f, t = O.forces.f(b.id), O.forces.t(b.id)
    v = b.state.vel
    return (v[0] + 0.5 * DT * f[0] / b.state.mass, v[1] + 0.5 * DT * (f[1] / b.state.mass - G_ACC),
            b.state.angVel[2] + 0.5 * DT * t[2] / b.state.inertia[2])


def kinetic():
    et = er = 0.0
    for b in discs():
        vx, vy, w = whole(b)
        et += 0.5 * b.state.mass * (vx * vx + vy * vy)
        er += 0.5 * b.state.inertia[2] * w * w
    return et, er


def series_row(it):
    et, er = kinetic()
    en = es = 0.0
    nc = 0
    for i in O.interactions:
        if not i.isReal:
            continue
        nc += 1
        en += 0.5 * i.phys.kn * i.geom.penetrationDepth ** 2
        if i.phys.ks > 0:
            es += 0.5 * i.phys.shearForce.squaredNorm() / i.phys.ks
    row = [it, R(it * DT), STAGES[S['stage']]['name']]
    for k in range(NW):
        p, f = O.bodies[WALLS[k]].state.pos, O.forces.f(WALLS[k])
        row += [R(p[0]), R(p[1]), R(f[0]), R(f[1])]
    W['series'].writerow(row + [nc, R(et), R(er), R(en), R(es)])


def snapshot(it, label):
    k = S['snap']
    W['snapshots'].writerow([k, it, R(it * DT), STAGES[S['stage']]['name'], label])
    for b in discs():
        f, t = O.forces.f(b.id), O.forces.t(b.id)
        aa = b.state.ori.toAxisAngle()
        W['bodies'].writerow([k, b.id, R(b.state.pos[0]), R(b.state.pos[1]), R(b.shape.radius), R(b.state.vel[0]),
                              R(b.state.vel[1]), R(b.state.angVel[2]), R(f[0]), R(f[1]), R(t[2]), R(b.state.mass),
                              R(b.state.inertia[2]), R(aa[1] * aa[0][2])])
    for i in O.interactions:
        if not i.isReal:
            continue
        n, ph = i.geom.normal, i.phys
        fnv, fs = ph.normalForce, ph.shearForce
        # the viscous shear force of a sticking contact, as Law2_ScGeom_ViscElPhys_Basic computes it
        visc = Vector3(0, 0, 0)
        cap = ph.tangensOfFrictionAngle * fnv.norm()
        if ph.cs > 0 and fs.norm() < cap * (1.0 - 1e-9):
            b1, b2 = O.bodies[i.id1], O.bodies[i.id2]
            c = i.geom.contactPoint
            v1 = b1.state.vel + b1.state.angVel.cross(c - b1.state.pos)
            v2 = b2.state.vel + b2.state.angVel.cross(c - b2.state.pos)
            rel = v1 - v2
            vs = rel - n * n.dot(rel)
            visc = vs * ph.cs         # force on id2 (id1 gets the opposite): the law adds +cs vs to id2's force
        W['contacts'].writerow([k, i.id1, i.id2, R(n[0]), R(n[1]), R(i.geom.penetrationDepth), R(fnv[0]), R(fnv[1]),
                                R(fs[0]), R(fs[1]), R(visc[0]), R(visc[1])])
    S['snap'] += 1
    for f in OUT.values():
        f.flush()


def start_stage(k):
    S['stage'], S['start'] = k, O.iter
    S['h0'] = span(AXIAL[0], AXIAL[1]) if AXIAL else None
    report_progress(0, O.iter)


def criteria(st):
    for name, v in st['until'].items():
        if name == 'kinetic_energy_below' and not sum(kinetic()) < v:
            return False
        if name == 'servo_force_within':
            errs = []
            for k, m in enumerate(st['motions']):
                if m[0] == 'servo':
                    errs.append(abs(wall_fn(k) - target(m)) / target(m))
            if not errs or max(errs) >= v:
                return False
        if name == 'axial_strain_above' and not (S['h0'] - span(AXIAL[0], AXIAL[1])) / S['h0'] > v:
            return False
        if name == 'wall_force_above':
            for k, f in v.items():
                if not wall_fn(k) > f:
                    return False
    return True


def control():
    if S['done']:
        return
    it = O.iter
    if it == 0:
        series_row(0)
        snapshot(0, 'initial')
    st = STAGES[S['stage']]
    done = it - S['start']
    ended = met = False
    if it > 0:
        if done > 0 and it % SERIES_EVERY == 0:
            series_row(it)
        if done > 0 and ((SNAPSHOT_EVERY and it % SNAPSHOT_EVERY == 0) or it in SNAPSHOT_STEPS):
            snapshot(it, 'periodic')
        met = bool(st['until']) and done > 0 and done % st['check_every'] == 0 and criteria(st)
        ended = met or done >= st['steps']
    if ended:
        W['stages'].writerow([S['stage'], it, int(met)])
        report_progress(done, it, int(met))
        if st['fail'] and not met:      # on_timeout = 'fail' (criteria not met): the run ends here, the reader fails it
            S['done'] = True
            O.pause()
            return
        if it % SERIES_EVERY != 0:
            series_row(it)
        snapshot(it, 'end of %s' % st['name'])
        if S['stage'] + 1 == len(STAGES):
            S['done'] = True
            O.pause()
            return
        start_stage(S['stage'] + 1)
        st = STAGES[S['stage']]
    elif _time.time() - S['shown'] >= 1.0:      # at most once a second of wall time
        report_progress(done, it)
    apply_motions(st)


def finish():
    for f in OUT.values():
        f.close()
    open('yade_done.txt', 'w').write('%d\n' % O.iter)
'''


_SERVO = r'''
def target(m):
    t = m[1]
    if m[4] is not None:
        a, b, c, d = m[4]
        t *= span(a, b) / span(c, d)
    return t


def apply_motions(st):
    for k, m in enumerate(st['motions']):
        body = O.bodies[WALLS[k]]
        n = WALL_NORMALS[k]
        if m[0] == 'fixed':
            body.state.vel = Vector3(0, 0, 0)
        elif m[0] == 'velocity':
            body.state.vel = Vector3(m[1], m[2], 0)
        else:                                  # servo, C11: v = G (F_target - |F|), clipped to v_max, from F(n)
            v = m[2] * (target(m) - wall_fn(k))
            v = max(-m[3], min(m[3], v))
            body.state.vel = Vector3(v * n[0], v * n[1], 0)
'''

_NO_SERVO = r'''
def apply_motions(st):
    for k, m in enumerate(st['motions']):
        body = O.bodies[WALLS[k]]
        body.state.vel = Vector3(0, 0, 0) if m[0] == 'fixed' else Vector3(m[1], m[2], 0)
'''


def read_yade(case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
    """Convert YADE's native CSVs into the common result format (reference_dem.results)."""
    import pandas as pd
    from reference_dem.results import RunWriter
    if not (engine_dir / "yade_done.txt").exists():
        raise ResultError(f"{engine_dir}: YADE ended without finishing its stages (no yade_done.txt)")
    try:
        if (engine_dir / "yade_stages.csv").exists() or any(st.until for st in case.stages):
            ends = [(int(r.iter), bool(r.met)) for r in pd.read_csv(engine_dir / "yade_stages.csv").itertuples()]
        else:       # output of a script before yade_stages.csv: stages without criteria end at their snapshots
            snaps = pd.read_csv(engine_dir / "yade_snapshots.csv")
            ends = [(int(r.iter), False) for r in snaps.itertuples() if str(r.label).startswith("end of ")]
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise ResultError(f"{engine_dir}: unreadable YADE output: {e}") from None
    # meta.stages; a stage that timed out with on_timeout = 'fail' fails the run here (EngineFailedError)
    stages = stage_reports(case, ends)
    try:
        ser = pd.read_csv(engine_dir / "yade_series.csv")
        snaps = pd.read_csv(engine_dir / "yade_snapshots.csv")
        bodies = pd.read_csv(engine_dir / "yade_bodies.csv")
        cons = pd.read_csv(engine_dir / "yade_contacts.csv")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise ResultError(f"{engine_dir}: unreadable YADE output: {e}") from None
    nw = len(case.walls)
    g = case.param("gravity", "g") if case.has("gravity") else 0.0
    dt = case.dt
    names = [w.name for w in case.walls]
    case_text = (out_dir / "case.toml").read_text()
    writer = RunWriter(out_dir, {k: v for k, v in meta.items() if k != "status"}, case_text, names)
    nan = float("nan")
    for _, r in ser.iterrows():
        row = [int(r.iter), float(r.t), r.stage]
        for k in range(nw):
            row += [r[f"w{k}_x"], r[f"w{k}_y"], r[f"w{k}_fx"], r[f"w{k}_fy"]]
        writer.series(row + [int(r.n_contacts), r.e_kin_trans, r.e_kin_rot, r.e_spring_n, r.e_spring_t]
                      + [nan] * 6)
    for _, s in snaps.iterrows():
        b = bodies[bodies.snapshot == s.snapshot]
        particles = {"id": (b.id - nw).to_numpy(), "x": b.x.to_numpy(), "y": b.y.to_numpy(), "r": b.r.to_numpy(),
                     # YADE's state.vel is v(n-1/2): whole-step v(n) = v(n-1/2) + a(n) dt/2
                     "vx": (b.vx_half + 0.5 * dt * b.fx / b.mass).to_numpy(),
                     "vy": (b.vy_half + 0.5 * dt * (b.fy / b.mass - g)).to_numpy(),
                     "omega": (b.wz_half + 0.5 * dt * b.tz / b.inertia).to_numpy(), "theta": b.theta.to_numpy()}
        c = cons[cons.snapshot == s.snapshot]
        wall = (c.id1 < nw).to_numpy()
        nx, ny = c.nx.to_numpy(), c.ny.to_numpy()
        tx, ty = -ny, nx
        fn = c.fnx.to_numpy() * nx + c.fny.to_numpy() * ny            # normalForce acts on id2 along n
        ft = (c.fsx + c.visc_x).to_numpy() * tx + (c.fsy + c.visc_y).to_numpy() * ty
        i = np.where(wall, c.id2 - nw, c.id1 - nw)
        j = np.where(wall, -(c.id1.to_numpy() + 1), c.id2 - nw)
        # wall contacts: YADE's n points wall -> disc; ours disc -> wall, and the force is the one on the wall:
        # fn is unchanged, t flips with n and the force flips too, so ft is unchanged
        contacts = {"i": i, "j": j, "nx": np.where(wall, -nx, nx), "ny": np.where(wall, -ny, ny), "fn": fn,
                    "ft": ft, "overlap": c.pen.to_numpy()}
        writer.snapshot(int(s.iter), float(s.t), s.stage, s.label, particles, contacts)
    run = meta.get("engine_run", {})
    writer.finish("complete", steps=int(ser.iter.iloc[-1]), t_end=float(ser.t.iloc[-1]),
                  wall_time_s=run.get("wall_time_s", nan),
                  step_time_us=1e6 * run.get("wall_time_s", nan) / max(int(ser.iter.iloc[-1]), 1), stages=stages,
                  energy={"balance_error_J": nan, "balance_error_rel": nan,
                          "note": "YADE's run reports kinetic and spring energies only"})
    return writer.meta
