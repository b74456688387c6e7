"""The run-time part of the generated YADE script (pure text, appended by ``adapters.yade.script``).

``CONTROL`` is one PyRunner (``control()``, every step, after YADE's forces F(n) and before its
Newton step) that runs the stages, writes the native CSVs and keeps the energy account with the
reference's definitions (``reference_dem.engine.Simulation.energies``):

| column | how the script gets it |
|---|---|
| e_kin_trans, e_kin_rot | whole-step v(n) = v(n-1/2) + a(n) dt/2 (YADE's state.vel is v(n-1/2)) |
| e_spring_n, e_spring_t | 1/2 kn pen^2 (pen > 0), 1/2 abs(shearForce)^2 / ks: ViscElPhys' elastic parts |
| w_gravity | sum m g (y0 - y) |
| w_walls | -sum F_wall(n) . v_wall(n) dt, v_wall(n) the mean of the half-step velocities around n |
| d_dashpot | -sum (dashpot share of each contact force) . (contact-point velocity at v(n)) dt: the normal share max(Fn + Fv, 0) - kn pen (the clip included), cs vs while sticking, both as Law2_ScGeom_ViscElPhys_Basic computes them |
| d_slip | per slipping contact 1/2 (Fs0 + Fs) . (Fs_trial - Fs) / ks (work on the spring minus its change), Fs0 the previous shear force rotated as ScGeom::rotate does; plus the rolling moment's -M . w_rel dt |
| d_break | 1/2 abs(Fs)^2 / ks left in a contact when YADE drops it |

The first step books half its power (the run starts at t = 0), as the reference's start-up does.
``ENERGY = 'light'`` books only the kinetic, spring, gravity and wall terms (the dissipation columns
are 'nan'): the per-contact loop each step costs Python time on large runs. At its end the script
writes ``yade_done.txt``, one JSON line with what it knows: final iteration and time, bodies, rows
and snapshots written, stage ends, the energy mode; the reader checks the CSVs against it.
"""


# The script's run-time text in pieces: a case whose walls are utils.wall planes gets exactly today's text
# (``CONTROL``); box walls (adapters/yade_walls.py) swap in the pieces marked BOX below.
_HEAD = r'''
import csv as _csv
import json as _json
import time as _time
OUT = {k: open('yade_%s.csv' % k, 'w', newline='') for k in ('series', 'snapshots', 'bodies', 'contacts', 'stages')}
W = {k: _csv.writer(f, lineterminator='\n') for k, f in OUT.items()}
'''

_SERIES_HEADER = r'''W['series'].writerow(['iter', 't', 'stage'] + ['w%d_%s' % (k, c) for k in range(NW) for c in ('x', 'y', 'fx', 'fy')]
                     + ['n_contacts', 'e_kin_trans', 'e_kin_rot', 'e_spring_n', 'e_spring_t', 'w_gravity', 'w_walls',
                        'd_dashpot', 'd_slip', 'd_break'])
'''

_A = r'''W['snapshots'].writerow(['snapshot', 'iter', 't', 'stage', 'label'])
W['bodies'].writerow(['snapshot', 'id', 'x', 'y', 'r', 'vx_half', 'vy_half', 'wz_half', 'fx', 'fy', 'tz', 'mass',
                      'inertia', 'theta'])
W['contacts'].writerow(['snapshot', 'id1', 'id2', 'nx', 'ny', 'pen', 'fnx', 'fny', 'fsx', 'fsy', 'visc_x', 'visc_y'])
W['stages'].writerow(['stage', 'iter', 'met'])
TOTAL_STEPS = sum(s['steps'] for s in STAGES)
S = dict(stage=0, start=0, snap=0, done=False, h0=None, shown=0.0, rows=0, ends=0, it=-1)
R = lambda x: repr(float(x))
FULL = ENERGY == 'full'
# the energy account: cumulative terms, the previous step's contacts (shear force, normal) and wall velocities
ACC = dict(w_walls=0.0, d_dashpot=0.0, d_slip=0.0, d_break=0.0)
PREV = {}
SHARES = []
WVEL = []
Y0 = {}


def report_progress(done, it, met=None):
    # for crossdem's progress display (adapters/external.py ProgressRelay): stage, steps done of at most
    # the stage's, run step, and at the stage's end whether its criteria were met
    S['shown'] = _time.time()
    print('crossdem-progress %d %d %d %d%s' % (S['stage'], done, STAGES[S['stage']]['steps'], it,
                                               '' if met is None else ' %d' % met), flush=True)


'''

_SPAN = r'''def span(a, b):
    pa, pb = O.bodies[WALLS[a]].state.pos, O.bodies[WALLS[b]].state.pos
    n = WALL_NORMALS[a]
    return (pb[0] - pa[0]) * n[0] + (pb[1] - pa[1]) * n[1]


def wall_fn(k):
    f = O.forces.f(WALLS[k])
    n = WALL_NORMALS[k]
    return abs(f[0] * n[0] + f[1] * n[1])


'''

_B = r'''def discs():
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


def springs():
    en = es = 0.0
    nc = 0
    for i in O.interactions:
        if not i.isReal or i.geom.penetrationDepth < 0:
            continue
        nc += 1
        en += 0.5 * i.phys.kn * i.geom.penetrationDepth ** 2
        if i.phys.ks > 0:
            es += 0.5 * i.phys.shearForce.squaredNorm() / i.phys.ks
    return nc, en, es


def gravity_work():
    return sum(b.state.mass * G_ACC * (Y0[b.id] - b.state.pos[1]) for b in discs())


def contact_terms(it):
    # what F(n) dissipated in slip and at broken contacts (booked before the row of step n, as the
    # reference's force evaluation does), and each contact's dashpot share for the power of step n
    cur = {}
    del SHARES[:]
    for i in O.interactions:
        if not i.isReal:
            continue
        g, ph = i.geom, i.phys
        if g.penetrationDepth < 0:          # the law dropped it this step
            continue
        key = (i.id1, i.id2)
        n, fs = g.normal, ph.shearForce
        b1, b2 = O.bodies[i.id1], O.bodies[i.id2]
        c1, c2 = g.contactPoint - b1.state.pos, g.contactPoint - b2.state.pos
        rel = (b1.state.vel + b1.state.angVel.cross(c1)) - (b2.state.vel + b2.state.angVel.cross(c2))
        vs = rel - n * n.dot(rel)
        old = PREV.get(key)
        if old is None:
            fs0 = Vector3(0, 0, 0)
        else:
            fs0 = old[0] - old[0].cross(old[1].cross(n))   # ScGeom::rotate (first order; no twist in 2D)
        trial = fs0 + vs * (ph.ks * DT)
        nf = ph.normalForce
        visc = Vector3(0, 0, 0)
        if trial.squaredNorm() > nf.squaredNorm() * ph.tangensOfFrictionAngle ** 2:
            if it > 0 and ph.ks > 0:
                ACC['d_slip'] += 0.5 * (fs0 + fs).dot(trial - fs) / ph.ks
        else:
            visc = vs * ph.cs
        share = nf - n * (ph.kn * g.penetrationDepth) + visc      # the dashpot's part of the force on id2
        mr = Vector3(0, 0, 0)
        if ph.mR > 0:                                             # mRtype 1: -mR abs(Fn) (w1 - w2) on id1
            mr = (b1.state.angVel - b2.state.angVel) * (-ph.mR * nf.norm())
        SHARES.append((i.id1, i.id2, share, c1, c2, mr))
        cur[key] = (Vector3(fs), Vector3(n), 0.5 * fs.squaredNorm() / ph.ks if ph.ks > 0 else 0.0)
    if it > 0:
        for key, old in PREV.items():
            if key not in cur:
                ACC['d_break'] += old[2]
    PREV.clear()
    PREV.update(cur)


'''

_WALL_MOTION = r'''def velocity_at(bid, c):
    # whole-step velocity of body bid at step n at lever c (walls: the mean of their half-step velocities)
    if bid < NW:
        k = WALLS.index(bid)
        v = O.bodies[bid].state.vel
        return Vector3(0.5 * (v[0] + WVEL[k][0]), 0.5 * (v[1] + WVEL[k][1]), 0.0), 0.0
    vx, vy, w = whole(O.bodies[bid])
    return Vector3(vx - w * c[1], vy + w * c[0], 0.0), w


def book_step(it):
    # the power of step n (walls at their new half-step velocity): half of it at the run's first step
    h = 0.5 * DT if it == 0 else DT
    for k in range(NW):
        v, f = O.bodies[WALLS[k]].state.vel, O.forces.f(WALLS[k])
        ACC['w_walls'] -= h * (f[0] * 0.5 * (v[0] + WVEL[k][0]) + f[1] * 0.5 * (v[1] + WVEL[k][1]))
    if FULL:
        for id1, id2, share, c1, c2, mr in SHARES:
            v1, w1 = velocity_at(id1, c1)
            v2, w2 = velocity_at(id2, c2)
            ACC['d_dashpot'] -= h * share.dot(v2 - v1)
            ACC['d_slip'] -= h * mr[2] * (w1 - w2)
    for k in range(NW):
        v = O.bodies[WALLS[k]].state.vel
        WVEL[k] = (v[0], v[1])


def series_row(it):
    et, er = kinetic()
    nc, en, es = springs()
    row = [it, R(it * DT), STAGES[S['stage']]['name']]
    for k in range(NW):
        p, f = O.bodies[WALLS[k]].state.pos, O.forces.f(WALLS[k])
        row += [R(p[0]), R(p[1]), R(f[0]), R(f[1])]
    diss = [R(ACC[k]) for k in ('d_dashpot', 'd_slip', 'd_break')] if FULL else ['nan'] * 3
    W['series'].writerow(row + [nc, R(et), R(er), R(en), R(es), R(gravity_work()), R(ACC['w_walls'])] + diss)
    S['rows'] += 1


'''

_C = r'''def snapshot(it, label):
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
    it = S['it'] = O.iter
    if it == 0:
        for b in discs():
            Y0[b.id] = b.state.pos[1]
        for k in range(NW):
            v = O.bodies[WALLS[k]].state.vel
            WVEL.append((v[0], v[1]))
    if FULL:
        contact_terms(it)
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
        S['ends'] += 1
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
    book_step(it)


def finish():
    for f in OUT.values():
        f.close()
    # what the script knows at its end; the reader checks the CSVs against it
    # (O.iter is one more: YADE finishes the iteration in which control() paused it)
    info = dict(iter=S['it'], t=S['it'] * DT, bodies=len(discs()), walls=NW, series_rows=S['rows'],
                snapshots=S['snap'], stage_ends=S['ends'], finished=S['done'], energy=ENERGY)
    with open('yade_done.txt', 'w') as f:
        f.write(_json.dumps(info, sort_keys=True) + '\n')
'''

CONTROL = _HEAD + _SERIES_HEADER + _A + _SPAN + _B + _WALL_MOTION + _C


SERVO = r'''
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

NO_SERVO = r'''
def apply_motions(st):
    for k, m in enumerate(st['motions']):
        body = O.bodies[WALLS[k]]
        body.state.vel = Vector3(0, 0, 0) if m[0] == 'fixed' else Vector3(m[1], m[2], 0)
'''



# ----------------------------------------------------------------------------- BOX walls (adapters/yade_walls.py)
# Placed before the walls are made (the wall lines call set_rotation): a wall's point (a plane's point, a segment's
# first end A) and normal follow its box's position and orientation; each half step's motion is the velocity
# field u + omega x (X - C), FIELD (n+1/2) and FIELD_PREV (n-1/2), tuples (ux, uy, omega, cx, cy).
BOX_HELPERS = r'''
def wall_point(k):
    s = O.bodies[WALLS[k]].state
    return s.pos - s.ori * Vector3(BOX[k][5], 0.0, 0.0)


def wall_normal(k):
    n = O.bodies[WALLS[k]].state.ori * Vector3(0.0, BOX[k][4], 0.0)
    return (n[0], n[1])


def set_rotation(k, w, c, turn):
    # wall k turns by `turn` (omega dt) about c in this step: P(n+1) = c + R (P(n) - c), vel = omega x (P(n+1) - c),
    # pos = P(n+1) - vel dt: Newton (pos += vel dt, ori turned by angVel dt about pos) lands on P(n+1), and the
    # law then sees vel + angVel x (X - pos) = omega x (X - c) at every point X of the wall
    s = O.bodies[WALLS[k]].state
    x, y = s.pos[0], s.pos[1]
    if turn != 0.0:
        co, si = math.cos(turn), math.sin(turn)
        dx, dy = x - c[0], y - c[1]
        x, y = c[0] + (co * dx - si * dy), c[1] + (si * dx + co * dy)
    v = Vector3(-w * (y - c[1]), w * (x - c[0]), 0.0)
    s.vel = v
    s.angVel = Vector3(0.0, 0.0, w)
    if turn != 0.0:
        s.pos = Vector3(x - v[0] * DT, y - v[1] * DT, 0.0)


def wall_columns():
    out = []
    for k in range(NW):
        out += ['w%d_%s' % (k, c) for c in ('x', 'y', 'fx', 'fy')]
        if ROT_CENTRE[k] is not None:
            out += ['w%d_angle' % k, 'w%d_torque' % k]
    return out
'''

_SERIES_HEADER_BOX = r'''W['series'].writerow(['iter', 't', 'stage'] + wall_columns()
                     + ['n_contacts', 'e_kin_trans', 'e_kin_rot', 'e_spring_n', 'e_spring_t', 'w_gravity', 'w_walls',
                        'd_dashpot', 'd_slip', 'd_break'])
ANGLE = [0.0] * NW     # each wall's rotation since the run's start
WSNAP = [None] * NW    # each wall's position, force and torque (about its position) at F(n), before it moves
'''

_SPAN_BOX = r'''def span(a, b):
    pa, pb = wall_point(a), wall_point(b)
    n = wall_normal(a)
    return (pb[0] - pa[0]) * n[0] + (pb[1] - pa[1]) * n[1]


def wall_fn(k):
    f = O.forces.f(WALLS[k])
    n = wall_normal(k)
    return abs(f[0] * n[0] + f[1] * n[1])


'''

_WALL_MOTION_BOX = r'''def field_at(fl, x, y):
    return fl[0] - fl[2] * (y - fl[4]), fl[1] + fl[2] * (x - fl[3]), fl[2]


def velocity_at(bid, c):
    # whole-step velocity at step n of body bid at lever c: a wall's is the mean of its two half-step fields at
    # the contact point (its position at F(n) plus c)
    if bid < NW:
        k = WALLS.index(bid)
        p = WSNAP[k][0]
        a, b = field_at(FIELD_PREV[k], p[0] + c[0], p[1] + c[1]), field_at(FIELD[k], p[0] + c[0], p[1] + c[1])
        return Vector3(0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.0), 0.5 * (a[2] + b[2])
    vx, vy, w = whole(O.bodies[bid])
    return Vector3(vx - w * c[1], vy + w * c[0], 0.0), w


def torque_about(k, c):
    # the torque of the discs' forces on wall k about c (O.forces.t is about the body's position)
    p, f, t = WSNAP[k]
    return t[2] + (p[0] - c[0]) * f[1] - (p[1] - c[1]) * f[0]


def power(k, fl):
    # sum over wall k's contacts of F . (u + omega x (X - C)) = F . u + omega T_C
    f = WSNAP[k][1]
    return f[0] * fl[0] + f[1] * fl[1] + (fl[2] * torque_about(k, (fl[3], fl[4])) if fl[2] != 0.0 else 0.0)


def book_step(it):
    # the power of step n with the wall fields of n-1/2 and n+1/2 (their mean: v(n)); half of it at the first step
    h = 0.5 * DT if it == 0 else DT
    for k in range(NW):
        ACC['w_walls'] -= h * 0.5 * (power(k, FIELD_PREV[k]) + power(k, FIELD[k]))
    if FULL:
        for id1, id2, share, c1, c2, mr in SHARES:
            v1, w1 = velocity_at(id1, c1)
            v2, w2 = velocity_at(id2, c2)
            ACC['d_dashpot'] -= h * share.dot(v2 - v1)
            ACC['d_slip'] -= h * mr[2] * (w1 - w2)
    for k in range(NW):
        FIELD_PREV[k] = FIELD[k]


def series_row(it):
    et, er = kinetic()
    nc, en, es = springs()
    row = [it, R(it * DT), STAGES[S['stage']]['name']]
    for k in range(NW):
        b = O.bodies[WALLS[k]]
        p, f = wall_point(k), O.forces.f(WALLS[k])
        row += [R(p[0]), R(p[1]), R(f[0]), R(f[1])]
        if ROT_CENTRE[k] is not None:
            c, t, q = ROT_CENTRE[k], O.forces.t(WALLS[k]), b.state.pos
            row += [R(ANGLE[k]), R(t[2] + (q[0] - c[0]) * f[1] - (q[1] - c[1]) * f[0])]
    ww, dd = half_turn() if it > 0 else (0.0, 0.0)     # at t = 0 no half step lies before the row
    rr = rolling_half() if FULL and it > 0 else 0.0
    diss = [R(ACC['d_dashpot'] + dd), R(ACC['d_slip'] + rr), R(ACC['d_break'])] if FULL else ['nan'] * 3
    W['series'].writerow(row + [nc, R(et), R(er), R(en), R(es), R(gravity_work()), R(ACC['w_walls'] + ww)] + diss)
    S['rows'] += 1


def rolling_half():
    # as the reference reads its account (effects/rolling_resistance.py energy): the rolling moments' power over the
    # half step n-1/2 -> n, not yet booked (book_step books step n after the row): -dt/2 M . (w1 - w2) at v(n)
    p = 0.0
    for id1, id2, share, c1, c2, mr in SHARES:
        if mr[2] != 0.0:
            p += mr[2] * (velocity_at(id1, c1)[1] - velocity_at(id2, c2)[1])
    return -0.5 * DT * p


def half_turn():
    # as the reference reads its account (engine.Simulation.energies): a rotating wall's work, and its dashpots'
    # share of it, over the half step n-1/2 -> n, not yet booked: -dt/2 omega T_C (T_C of the forces F(n) on it)
    ww = dd = 0.0
    for k in range(NW):
        fl = FIELD[k]
        if fl[2] == 0.0:
            continue
        b = O.bodies[WALLS[k]]
        c, f, t, q = (fl[3], fl[4]), O.forces.f(WALLS[k]), O.forces.t(WALLS[k]), b.state.pos
        ww -= 0.5 * DT * fl[2] * (t[2] + (q[0] - c[0]) * f[1] - (q[1] - c[1]) * f[0])
        if FULL:
            for id1, id2, share, c1, c2, mr in SHARES:
                if id1 == WALLS[k]:        # the dashpot force on the wall is -share, at the contact point q + c1
                    dd += 0.5 * DT * fl[2] * ((q[0] + c1[0] - c[0]) * share[1] - (q[1] + c1[1] - c[1]) * share[0])
    return ww, dd


'''

BOX_MOTIONS = r'''
def target(m):
    t = m[1]
    if m[4] is not None:
        a, b, c, d = m[4]
        t *= span(a, b) / span(c, d)
    return t


def apply_motions(st):
    # every wall's half-step field from F(n) first (a turn moves a wall's point, which span reads), then set
    for k in range(NW):
        b = WALLS[k]
        WSNAP[k] = (Vector3(O.bodies[b].state.pos), O.forces.f(b), O.forces.t(b))
    new = []
    for k, m in enumerate(st['motions']):
        if m[0] == 'fixed':
            new.append((0.0, 0.0, 0.0, 0.0, 0.0))
        elif m[0] == 'velocity':
            new.append((m[1], m[2], 0.0, 0.0, 0.0))
        elif m[0] == 'rotate':
            new.append((0.0, 0.0, m[3], m[1], m[2]))
        else:                                  # servo, C11: v = G (F_target - |F.n|), clipped, along the normal
            n = wall_normal(k)
            v = m[2] * (target(m) - wall_fn(k))
            v = max(-m[3], min(m[3], v))
            new.append((v * n[0], v * n[1], 0.0, 0.0, 0.0))
    for k, fl in enumerate(new):
        FIELD[k] = fl
        if st['motions'][k][0] == 'rotate':
            ROT_CENTRE[k] = (fl[3], fl[4])
            set_rotation(k, fl[2], ROT_CENTRE[k], fl[2] * DT)
            ANGLE[k] += fl[2] * DT
        else:
            s = O.bodies[WALLS[k]].state
            s.vel = Vector3(fl[0], fl[1], 0.0)
            s.angVel = Vector3(0.0, 0.0, 0.0)
'''


def control_text(boxes: bool = False) -> str:
    """The run-time text: ``CONTROL`` for utils.wall walls; with ``boxes`` the BOX pieces (the caller adds
    ``BOX_HELPERS`` before the walls and ``BOX_MOTIONS`` instead of ``SERVO`` / ``NO_SERVO``)."""
    if not boxes:
        return CONTROL
    return _HEAD + _SERIES_HEADER_BOX + _A + _SPAN_BOX + _B + _WALL_MOTION_BOX + _C
