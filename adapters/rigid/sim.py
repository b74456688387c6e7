"""pymunk's side of the rigid-contact limit: one case stepped in a pymunk Space.

``RigidSim(case, ...)`` builds the space (discs, walls, servo bodies) and runs stages through the
shared stage loop (``reference_dem.stages.run_stage``); ``frictions`` maps the case's friction to
pymunk's per-shape values. The mapping table and why it is so: the package docstring (``adapters.rigid``).
"""
from __future__ import annotations

import math

import numpy as np

from reference_dem.errors import EngineFailedError, EngineMissingError
from reference_dem.stages import StageReport, rotating_walls, run_stage
from reference_dem.walls import wall_table

from .walls import WallBodies, rotation_centre, shape_of

DEFAULT_ITERATIONS = 100
NO_SLIP_FRICTION = 1.0e12
DISC, WALL = 1, 2                      # collision types


def pymunk_module():
    try:
        import pymunk
        import pymunk.batch
    except ImportError as e:
        raise EngineMissingError(f"pymunk is not importable ({e}): install it with `pip install pymunk`") from None
    return pymunk


def frictions(case) -> tuple[float, float, float, float]:
    """(disc shape friction, wall shape friction, pair disc-disc, pair disc-wall)."""
    if not case.has("tangential_spring"):
        return 0.0, 0.0, 0.0, 0.0
    if not case.has("coulomb"):
        f = math.sqrt(NO_SLIP_FRICTION)
        return f, f, NO_SLIP_FRICTION, NO_SLIP_FRICTION
    mu = math.tan(math.radians(case.param("coulomb", "phi_deg")))
    mu_w = math.tan(math.radians(case.param("coulomb", "wall_phi_deg")))
    if mu > 0.0:
        fd = math.sqrt(mu)
        return fd, mu_w / fd, mu, mu_w
    return 0.0, 0.0, 0.0, mu_w             # mu_w > 0 here needs the pre-solve callback


class RigidSim:
    """One pymunk run of a case (no branches). State after ``k`` steps: x(k), v(k+1/2) in the bodies,
    the impulses of step k in the arbiters, ``self.wforce`` = F_w(k)."""

    def __init__(self, case, iterations: int = DEFAULT_ITERATIONS, restitution: float = 0.0,
                 overlaps: str = "frozen", relax_time_s: float = 0.01, servo: str = "implicit",
                 series_force: str = "mean"):
        pm = pymunk_module()
        self.pm, self.case = pm, case
        self.dt = case.dt
        self.servo_mode = servo
        p = case.particles
        self.n, self.nw = p.n, len(case.walls)
        self.mass, self.inertia = case.mass(), case.inertia()
        self.rad = np.array(p.r, dtype=float)
        self.g = case.param("gravity", "g") if case.has("gravity") else 0.0
        sp = pm.Space()
        sp.iterations = int(iterations)
        sp.gravity = (0.0, -self.g)
        sp.damping = 1.0
        if overlaps == "frozen":
            sp.collision_bias = 1.0              # no position correction: contacts rigid where they are
            sp.collision_slop = 0.0
        else:
            sp.collision_bias = math.exp(-1.0 / relax_time_s)
            sp.collision_slop = 1.0e-6 * float(self.rad.min())
        self.space = sp
        fd, fw, self.mu, self.mu_w = frictions(case)
        e_shape = math.sqrt(restitution)
        self.bodies = []
        for k in range(self.n):
            b = pm.Body(float(self.mass[k]), float(self.inertia[k]))
            b.position = (float(p.x[k]), float(p.y[k]))
            s = pm.Circle(b, float(p.r[k]))
            s.friction, s.elasticity, s.collision_type = fd, e_shape, DISC
            s.filter = pm.ShapeFilter(categories=0b01, mask=0b11)
            sp.add(b, s)
            self.bodies.append(b)
        extra = [q for w in case.walls if shape_of(w) == "segment" for q in (w.end, rotation_centre(case, w.name))]
        xs = np.concatenate([p.x, [w.point[0] for w in case.walls], [q[0] for q in extra]])
        ys = np.concatenate([p.y, [w.point[1] for w in case.walls], [q[1] for q in extra]])
        half = 10.0 * (float(np.ptp(xs) + np.ptp(ys)) + 4.0 * float(self.rad.max()))
        self.wallset = WallBodies(pm, sp, case, half, fw, e_shape, WALL)
        self.walls = self.wallset.bodies
        self.wnormal = self.wallset.n0.copy()             # the inward normals now (segments turn)
        self.rotating = rotating_walls(case)
        self._rot = [k for k, w in enumerate(case.walls) if w.name in self.rotating]
        self._grooves = {}
        if self.mu == 0.0 and self.mu_w > 0.0:
            mu_w = self.mu_w

            def _wall_friction(arbiter, space, data):
                arbiter.friction = mu_w
            sp.on_collision(DISC, WALL, pre_solve=_wall_friction)
        ids = np.array([b.id for b in self.bodies + self.walls], dtype=np.uint64)
        self._order = np.argsort(ids)
        self._ids_sorted = ids[self._order]
        # our index of a body: discs 0..n-1, walls -1..-nw (the contacts.csv convention j = -k-1)
        self._index = np.concatenate([np.arange(self.n), -np.arange(1, self.nw + 1)])[self._order]
        self._abuf, self._bbuf = pm.batch.Buffer(), pm.batch.Buffer()
        F = pm.batch.ArbiterFields
        self._aflags = (F.BODY_A_ID | F.BODY_B_ID | F.TOTAL_IMPULSE | F.CONTACT_COUNT | F.DISTANCE_1 | F.NORMAL
                        | F.POINT_A_1 | F.POINT_B_1)
        lay = pm.batch.get_arbiter_layout(self._aflags)
        self._alay = lay
        self._ai = lay.int_stride
        self._af = lay.float_stride
        B = pm.batch.BodyFields
        self._bflags = B.BODY_ID | B.ANGLE | B.POSITION | B.VELOCITY | B.ANGULAR_VELOCITY
        self.step = 0
        self.t = 0.0
        self.stage_name = ""
        self.wforce = np.zeros((self.nw, 2))
        self.motions = {w.name: w.motion for w in case.walls}
        self.stage_h0 = None
        self._arb = None
        self._wsum, self._wcount = np.zeros((self.nw, 2)), 0
        self.wtorque, self._tsum = np.zeros(self.nw), np.zeros(self.nw)
        self.series_force = series_force
        self._start()

    # -------------------------------------------------------------- low level
    def _read_arbiters(self):
        """(a, b, impulse on a (m, 2), overlap, normal from a to b (m, 2), contact point on b (m, 2)) of the
        arbiters of the last step, a, b our indices."""
        buf = self._abuf
        buf.clear()
        self.pm.batch.get_space_arbiters(self.space, self._aflags, buf)
        ints = np.frombuffer(buf.int_buf(), dtype=np.uintp).reshape(-1, self._ai)
        fl = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, self._af)
        L = self._alay
        F = self.pm.batch.ArbiterFields
        keep = ints[:, L[F.CONTACT_COUNT][0]] > 0
        ints, fl = ints[keep], fl[keep]
        a = self._index[np.searchsorted(self._ids_sorted, ints[:, L[F.BODY_A_ID][0]].astype(np.uint64))]
        b = self._index[np.searchsorted(self._ids_sorted, ints[:, L[F.BODY_B_ID][0]].astype(np.uint64))]
        o = L[F.TOTAL_IMPULSE][0]
        imp = fl[:, o:o + 2].copy()
        ov = -fl[:, L[F.DISTANCE_1][0]]
        o = L[F.NORMAL][0]
        nrm = fl[:, o:o + 2].copy()
        o, ob = L[F.POINT_A_1][0], L[F.POINT_B_1][0]
        q = np.where((b < 0)[:, None], fl[:, ob:ob + 2], fl[:, o:o + 2])    # the point on the wall (Q)
        return a, b, imp, ov, nrm, q

    def _bodies(self):
        """(pos (n, 2), vel (n, 2), omega (n,), angle (n,)) of the discs, in our order."""
        buf = self._bbuf
        buf.clear()
        self.pm.batch.get_space_bodies(self.space, self._bflags, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp).astype(np.uint64)
        fl = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, 6).copy()   # angle, x, y, vx, vy, w
        at = np.minimum(np.searchsorted(self._ids_sorted, ids), len(self._ids_sorted) - 1)
        idx = self._index[at]
        disc = (idx >= 0) & (self._ids_sorted[at] == ids)     # (the static body of a servo's groove: not ours)
        out = np.empty((self.n, 6))
        out[idx[disc]] = fl[disc]
        return out[:, 1:3], out[:, 3:5], out[:, 5], out[:, 0]

    def _after_step(self):
        self._arb = self._read_arbiters()
        a, b, imp, _, _, q = self._arb
        wf = np.zeros((self.nw, 2))
        # the impulse is the one on body a; the force of the disc on a wall is minus the impulse on the disc
        sel = a < 0
        np.add.at(wf, -a[sel] - 1, imp[sel] / self.dt)
        sel = b < 0
        np.add.at(wf, -b[sel] - 1, -imp[sel] / self.dt)
        self.wforce = wf
        self._wsum += wf
        self._wcount += 1
        if self._rot:
            k = np.where(a < 0, -a - 1, -b - 1)
            on = (a < 0) | (b < 0)
            f = np.where((a < 0)[:, None], imp, -imp) / self.dt
            self.wtorque = self.wallset.torques(k[on], q[on], f[on])
            self._tsum += self.wtorque
            self.wnormal = self.wallset.normals()

    def _start(self):
        """F(0) and v(1/2) from one step x(0) - dt v(-1/2) -> x(0) with the first stage's wall motions (kinematic
        walls held, implicit servo walls pushing with their target); then every body back at x(0) exactly."""
        p, dt = self.case.particles, self.dt
        self.set_motions(self.case.stages[0].walls)
        v_half = np.column_stack([p.vx, p.vy + 0.5 * dt * self.g])        # v(-1/2) = v(0) - a dt/2, a = -g
        for k, b in enumerate(self.bodies):
            b.velocity = (float(v_half[k, 0]), float(v_half[k, 1]))
            b.angular_velocity = float(p.omega[k])
            b.position = (float(p.x[k] - dt * v_half[k, 0]), float(p.y[k] - dt * v_half[k, 1]))
            b.angle = -dt * float(p.omega[k])
        moving = []
        at = [(tuple(w.position), w.angle) for w in self.walls]      # (a rotating wall's body: at its centre)
        for k, w in enumerate(self.walls):
            if w.body_type == self.pm.Body.KINEMATIC:
                moving.append((w, tuple(w.velocity), w.angular_velocity))
                w.velocity = (0.0, 0.0)
                w.angular_velocity = 0.0
        self.space.step(dt)
        for w, v, om in moving:
            w.velocity = v
            w.angular_velocity = om
        for k, b in enumerate(self.bodies):
            b.position = (float(p.x[k]), float(p.y[k]))
            b.angle = 0.0
        for w, (pos, ang) in zip(self.walls, at):
            w.position = pos
            w.angle = ang
        self._after_step()
        pos, vel, w, ang = self._bodies()
        self._v_whole = (np.column_stack([p.vx, p.vy]), np.array(p.omega, dtype=float))
        self._pos, self._ang = pos, ang

    def wall_points(self) -> np.ndarray:
        """(nw, 2): each wall's point now (a plane's point, a segment's end A)."""
        return self.wallset.points()

    def span(self, a: int, b: int, pts=None) -> float:
        pts = self.wall_points() if pts is None else pts
        return float((pts[b] - pts[a]) @ self.wnormal[a])

    def set_motions(self, motions):
        """Wall motions for a stage. Fixed and prescribed walls are kinematic bodies with that velocity. Servo
        walls: 'implicit' (default) makes them dynamic bodies of mass dt/G, not rotating, with a velocity
        function that sets v = G F_target (clipped) before the contact solve, so that the solve gives
        v = G (F_target - |F.n|) with the contact force of the same step (backward Euler of the C11 law);
        'explicit' keeps them kinematic with v = G (F_target - |F(n).n|) set before the step, as ours."""
        pm = self.pm
        self.motions = dict(motions)
        names = [w.name for w in self.case.walls]
        self._servo = []
        for k, name in enumerate(names):
            m = motions[name]
            body = self.walls[k]
            if m.kind == "servo" and self.servo_mode == "implicit":
                if body.body_type != pm.Body.DYNAMIC:
                    v = tuple(body.velocity)
                    body.body_type = pm.Body.DYNAMIC
                    body.velocity = v
                body.mass = self.dt / m.gain
                body.moment = float("inf")
                body.velocity_func, body.position_func = self._servo_velocity_func(k, m)
            elif body.body_type != pm.Body.KINEMATIC:
                body.velocity_func = pm.Body.update_velocity
                body.position_func = pm.Body.update_position
                body.body_type = pm.Body.KINEMATIC
            self._groove(k, m)
            if m.kind == "rotate":
                self.wallset.anchor(k, m.centre)
                self.wallset.centres[k] = m.centre
                body.velocity = (0.0, 0.0)
                body.angular_velocity = float(m.omega)
                continue
            if body.angular_velocity != 0.0:
                body.angular_velocity = 0.0
            if m.kind == "fixed":
                body.velocity = (0.0, 0.0)
            elif m.kind == "velocity":
                body.velocity = tuple(m.velocity)
            else:
                sc = tuple(names.index(x) for x in m.target_scale) if m.target_scale else None
                self._servo.append((k, m, sc))
        self._targets = self.servo_targets()

    def _groove(self, k, m):
        """An implicit servo wall whose contacts can push it sideways (a frictional wall, a segment: its end points)
        runs in a GrooveJoint along its normal through its point (its mass dt/G would otherwise yield to them
        within the solve); none for a frictionless plane (today's walls, unchanged) and for other motions."""
        old = self._grooves.pop(k, None)
        if old is not None:
            self.space.remove(old)
        if not (m.kind == "servo" and self.servo_mode == "implicit"
                and (self.mu_w > 0.0 or self.wallset.kind[k] == "segment")):
            return
        body, n = self.walls[k], self.wnormal[k]
        half = self.wallset.half
        p = tuple(body.position)
        a = (p[0] - half * n[0], p[1] - half * n[1])
        b = (p[0] + half * n[0], p[1] + half * n[1])
        joint = self.pm.GrooveJoint(self.space.static_body, body, a, b, (0.0, 0.0))
        self.space.add(joint)
        self._grooves[k] = joint

    def _servo_velocity_func(self, k, m):
        """Velocity (before the solve) and position (the clip to v_max) functions of an implicit servo wall."""
        n = (float(self.wnormal[k, 0]), float(self.wnormal[k, 1]))
        pos = len(self._servo)            # index of this wall in self._servo / self._targets
        update_position = self.pm.Body.update_position

        def velocity(body, gravity, damping, dt):
            # backward Euler of v = G (F_t - F) with wall mass dt/G: before the solve v = G F_t; the contact
            # impulse of this step then takes G |F.n| off it
            v = m.gain * self._targets[pos]
            body.velocity = (v * n[0], v * n[1])

        def position(body, dt):
            vx, vy = body.velocity
            v = max(-m.v_max, min(m.v_max, vx * n[0] + vy * n[1]))
            body.velocity = (v * n[0], v * n[1])
            update_position(body, dt)
        return velocity, position

    def servo_targets(self, pts=None) -> list[float]:
        out = []
        for k, m, sc in self._servo:
            t = m.target_force
            if sc is not None:
                t *= self.span(sc[0], sc[1], pts) / self.span(sc[2], sc[3], pts)
            out.append(t)
        return out

    def advance(self, nsteps: int = 1):
        for _ in range(nsteps):
            self._advance_one()

    def _advance_one(self):
        """One step n -> n+1: servo targets (and, explicit, velocities from F_w(n), C11), then pymunk's step."""
        if self._servo:
            pts = self.wall_points()
            self._targets[:] = self.servo_targets(pts)
            if self.servo_mode == "explicit":
                for (k, m, _), target in zip(self._servo, self._targets):
                    n = self.wnormal[k]
                    v = m.gain * (target - abs(float(self.wforce[k] @ n)))
                    v = max(-m.v_max, min(m.v_max, v))
                    self.walls[k].velocity = (v * n[0], v * n[1])
        _, v_old, w_old, _ = self._bodies()
        self.space.step(self.dt)
        self.step += 1
        self.t = self.step * self.dt
        self._after_step()
        pos, v_new, w_new, ang = self._bodies()
        if not np.all(np.isfinite(pos)):
            bad = int(np.nonzero(~np.isfinite(pos).all(axis=1))[0][0])
            raise EngineFailedError(f"pymunk: non-finite position of disc {bad} at step {self.step} "
                                    f"(t = {self.t:.6g} s)")
        self._v_whole = (0.5 * (v_old + v_new), 0.5 * (w_old + w_new))
        self._pos, self._ang = pos, ang

    # -------------------------------------------------------------- observables
    def kinetic(self) -> tuple[float, float]:
        v, w = self._v_whole
        return (float(0.5 * np.sum(self.mass * np.sum(v * v, axis=1))), float(0.5 * np.sum(self.inertia * w * w)))

    def kinetic_energy(self) -> float:
        return sum(self.kinetic())

    def contacts_table(self) -> dict:
        a, b, imp, ov, nrm, _ = self._arb
        pos = self._pos
        # pairs: i < j, n from i to j along the centre line, force on j; walls: i the disc, j = -k-1, n the
        # contact's normal from the disc to the wall (a plane: -(wall normal); a segment: pymunk's, along Q - c),
        # force of the disc on the wall
        i = np.where(a >= 0, a, b)
        j = np.where(a >= 0, b, a)
        f_on_a = imp / self.dt
        f_j = np.where((a >= 0)[:, None], -f_on_a, f_on_a)        # force on j (pairs) / on the wall
        pair = j >= 0
        swap = pair & (i > j)
        i, j = np.where(swap, j, i), np.where(swap, i, j)
        f_j = np.where(swap[:, None], -f_j, f_j)
        n = np.zeros((len(i), 2))
        if pair.any():
            d = pos[j[pair]] - pos[i[pair]]
            n[pair] = d / np.hypot(d[:, 0], d[:, 1])[:, None]
        if (~pair).any():
            n[~pair] = -self.wnormal[-j[~pair] - 1]
            seg = ~pair & np.isin(-j - 1, self.wallset.segments)
            n[seg] = np.where((a[seg] >= 0)[:, None], nrm[seg], -nrm[seg])     # pymunk's normal: from a to b
        fn = np.sum(f_j * n, axis=1)
        ft = f_j[:, 1] * n[:, 0] - f_j[:, 0] * n[:, 1]              # t = (-ny, nx)
        order = np.lexsort((j, i))
        return {"i": i[order], "j": j[order], "nx": n[order, 0], "ny": n[order, 1], "fn": fn[order],
                "ft": ft[order], "overlap": np.maximum(ov[order], 0.0)}

    def particles_table(self) -> dict:
        v, w = self._v_whole
        return {"id": np.arange(self.n), "x": self._pos[:, 0], "y": self._pos[:, 1], "r": self.rad,
                "vx": v[:, 0], "vy": v[:, 1], "omega": w, "theta": self._ang}

    def series_row(self) -> list:
        """A series row. Wall forces: with series_force = 'mean' (default) the mean over the steps since the
        previous row (impulse / elapsed time), else the force of this step alone."""
        bad = self.wallset.past_plane_ends(self._pos, self.rad)
        if bad:
            raise EngineFailedError(f"pymunk: {bad} (step {self.step}, t = {self.t:.6g} s)")
        et, er = self.kinetic()
        row = [self.step, self.t, self.stage_name]
        pts = self.wall_points()
        wf = self._wsum / max(self._wcount, 1) if self.series_force == "mean" else self.wforce
        tq = self._tsum / max(self._wcount, 1) if self.series_force == "mean" else self.wtorque
        self._wsum, self._wcount, self._tsum = np.zeros((self.nw, 2)), 0, np.zeros(self.nw)
        ang = self.wallset.angles()
        for k in range(self.nw):
            row += [pts[k, 0], pts[k, 1], wf[k, 0], wf[k, 1]]
            if k in self._rot:
                row += [ang[k], tq[k]]
        nan = float("nan")
        return row + [len(self._arb[0]), et, er] + [nan] * 8

    def specimen_height(self) -> float:
        names = [w.name for w in self.case.walls]
        a, b = (names.index(x) for x in self.case.specimen["axial"])
        return self.span(a, b)

    def criteria_met(self, until) -> bool:
        names = [w.name for w in self.case.walls]
        for name, value in until.items():
            if name == "kinetic_energy_below" and not self.kinetic_energy() < value:
                return False
            if name == "servo_force_within":
                if not self._servo:
                    return False
                for (k, _, _), target in zip(self._servo, self.servo_targets()):
                    if not abs(abs(float(self.wforce[k] @ self.wnormal[k])) - target) / target < value:
                        return False
            if name == "axial_strain_above" and not (self.stage_h0 - self.specimen_height()) / self.stage_h0 > value:
                return False
            if name == "wall_force_above":
                for wname, f in value.items():
                    k = names.index(wname)
                    if not abs(float(self.wforce[k] @ self.wnormal[k])) > f:
                        return False
        return True

    def state(self) -> dict:
        from reference_dem.case import STATE_FORMAT
        v, w = self._v_whole
        return {"format": STATE_FORMAT, "case": self.case.name, "stage": self.stage_name, "step": self.step,
                "t": self.t, "engine": "pymunk",
                "particles": {"x": self._pos[:, 0].tolist(), "y": self._pos[:, 1].tolist(), "r": self.rad.tolist(),
                              "vx": v[:, 0].tolist(), "vy": v[:, 1].tolist(), "omega": w.tolist()},
                "walls": self.wall_entries()}

    def wall_entries(self) -> list[dict]:
        """The walls of a state file: name, point, normal as today; segments add shape, end (now), rotating walls
        their angle since t = 0."""
        pts, ends, nrm, ang = self.wall_points(), self.wallset.ends(), self.wnormal, self.wallset.angles()
        out = []
        for k, wl in enumerate(self.case.walls):
            d = wall_table(wl, pts[k].tolist(), list(ends[k]) if k in ends else None,
                           nrm[k].tolist() if k in ends else list(wl.normal))
            if k in self._rot:
                d["angle"] = float(ang[k])
            out.append(d)
        return out

    def write_snapshot(self, writer, label: str) -> int:
        return writer.snapshot(self.step, self.t, self.stage_name, label, self.particles_table(),
                               self.contacts_table())

    # -------------------------------------------------------------- the stage loop's hooks (reference_dem.stages)
    def begin_stage(self, stage) -> None:
        self.stage_name = stage.name
        self.set_motions(stage.walls)
        self.stage_h0 = self.specimen_height() if self.case.specimen else None

    def checks_to_skip(self, stage, done: int) -> int:
        return 0                     # every check point is evaluated

    def record_series(self, writer) -> None:
        if writer is not None:       # series_row() restarts the mean wall force: only for rows written
            writer.series(self.series_row())

    def run_stage(self, stage, writer=None, progress=None) -> StageReport:
        """The shared stage loop (``reference_dem.stages.run_stage``): series every series_every steps,
        periodic snapshots, criteria every check_every steps of the stage, on_timeout, save_state."""
        return run_stage(self, stage, self.case, writer, progress)


