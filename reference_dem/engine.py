"""The reference engine: holds the state arrays, runs the case's stages, writes the results.

``Simulation(case)`` builds the arrays (float64, SI) and the Verlet list; ``run_case(case, out)``
runs every stage in order with the step assembled from the listed effects (``assemble``),
checks stop criteria between compiled chunks, writes the time series and snapshots, and keeps
the energy account. State between steps (C10): x(n), v(n-1/2), F(n). The velocities in a case
are whole-step values at t = 0; the engine starts from v(-dt/2) = v(0) - a(0) dt/2.
"""
from __future__ import annotations

import sys
import time

import numba
import numpy as np

from . import assemble as asm
from . import runaway
from . import effects
from . import restart
from . import threads as threading_
from .errors import EngineFailedError
from .conventions import book_motion_switch, for_case as conventions_for_case, n_hist as conventions_n_hist
from .conventions import resolve as conventions_of
from .stages import StageReport, run_stage
from .neighbours import (INFO_NEED_CELLS, INFO_NEED_PAIRS, INFO_STATUS, STATUS_GROW, STATUS_NONFINITE,
                         build_cross, build_segment_candidates, build_verlet, build_wall_candidates)
from .stages import rotating_walls
from .timestep import check_time_step
from .walls import contact_normals, span, wall_arrays, wall_table
from .account import kinetic_terms, spring_terms




class Simulation:
    """State of one reference run. Arrays are allocated once; the step never allocates."""

    def __init__(self, case, force_dt: bool = False, history: str = "keep", conventions=(), threads=None):
        """``threads``: for N >= threads.THREADS_FROM the threaded kernel runs on this many threads (default
        CROSSDEM_THREADS, else every core; the results are the same whatever the count).
        ``history`` (a case whose particles come from a saved state, ``[particles] packing``): ``keep`` starts
        from the state's contact history and exact integrator state with a fresh clock and energy account,
        ``continue`` continues its clock and account too (a restart), ``reset`` starts from the whole-step
        velocities with no history (``reference_dem.restart``). ``self.history``: what this run did."""
        self.case = case
        self.conventions = conventions_for_case(conventions_of(conventions), case)   # engine conventions (for_case)
        self.n_hist = conventions_n_hist(self.conventions)
        self.dt_crit = check_time_step(case, force_dt)
        p = case.particles
        n, nw = p.n, len(case.walls)
        self.n, self.nw = n, nw
        self.threaded = threading_.uses_threads(case)      # by N and the wall shapes: never by the thread count
        self.threads = threading_.thread_count(threads) if self.threaded else 1
        self.scratch = None
        self.pos = np.column_stack([p.x, p.y]).astype(np.float64)
        self.vel = np.column_stack([p.vx, p.vy]).astype(np.float64)
        self.omega = np.array(p.omega, dtype=np.float64)
        self.theta = np.zeros(n)
        self.rad = np.array(p.r, dtype=np.float64)
        self.mass = case.mass()
        self.inertia = case.inertia()
        self.inv_m = 1.0 / self.mass
        self.inv_I = 1.0 / self.inertia
        self.force = np.zeros((n, 2))
        self.torque = np.zeros(n)
        self.wpoint = np.array([w.point for w in case.walls], dtype=np.float64).reshape(nw, 2)
        self.wnormal = np.array([w.normal for w in case.walls], dtype=np.float64).reshape(nw, 2)
        self.wvel = np.zeros((nw, 2))
        self.wvel_prev = np.zeros((nw, 2))
        self.fdamp = np.zeros((n, 2))
        self.tdamp = np.zeros(n)
        for name in effects.ARRAYS:       # per-disc arrays of the effects (rolling resistance: troll)
            setattr(self, name, np.zeros(n))
        self.wdamp = np.zeros((nw, 2))
        self.wforce = np.zeros((nw, 2))
        self.whist = np.zeros((n * nw, self.n_hist))
        self.acc = np.zeros(asm.N_ACC)
        self.info = np.zeros(4, dtype=np.int64)
        self.p = self._params()
        self._alloc_lists(pairs=max(16, 4 * n), cells=max(16, 4 * n))
        self.ref_pos = np.zeros_like(self.pos)
        self.wcand = np.zeros((max(n * nw, 1), 2), dtype=np.int64)
        self.wcount = np.zeros(1, dtype=np.int64)
        self.wref = self.wpoint.copy()
        self._wall_geometry()
        self._rebuild()
        self.step = 0
        self.t = 0.0
        self.y0 = self.pos[:, 1].copy()
        self.stage_name = ""
        self.set_wall_motions({w.name: w.motion for w in case.walls})
        self.wvel_prev[:] = self.wvel
        self.womega[:, 1] = self.womega[:, 0]
        saved = restart.saved_history(self, history)      # sets self.history, self.history_source
        if saved is None:
            self._start_half_step()
        else:
            restart.restore_physics(self, saved, self.history_source)
            if self.history == "keep":
                restart.start_account(self)
            else:
                restart.restore_clock(self, saved, self.history_source)
        self.e0 = None
        self.e0 = self.energies()["e_total"] if self.history != "continue" else saved["account"]["e0"]

    # -------------------------------------------------------------- set-up
    def _wall_geometry(self) -> None:
        """Segment ends, shapes and the rotation arrays (``walls.wall_arrays``)."""
        self.segments = any(w.shape == "segment" for w in self.case.walls)
        self.rotating = rotating_walls(self.case)
        for name, a in wall_arrays(self.case).items():
            setattr(self, name, a)

    def _segment_args(self) -> tuple:
        return tuple(getattr(self, a) for a in asm.SEGMENT_ARRAYS) if self.plan.segments else ()

    def _params(self) -> np.ndarray:
        """The run-time values (P_<name>) that the case's effects declare; those of unlisted effects stay 0."""
        c = self.case
        p = np.zeros(asm.N_PARAMS)
        p[asm.P_DT] = c.dt
        p[asm.P_SKIN] = c.skin
        for name in effects.in_step(c):
            for key, value in effects.MODULES[name].values(c).items():
                p[effects.INDEX["P_" + key]] = value
        return p

    def _alloc_lists(self, pairs: int, cells: int, keep: bool = False):
        n = self.n
        old = (self.start, self.nbr, self.hist, self.pair_i) if keep else None
        self.start = np.zeros(n + 1, dtype=np.int64)
        self.nbr = np.zeros(pairs, dtype=np.int64)
        self.pair_i = np.zeros(pairs, dtype=np.int64)
        self.hist = np.zeros((pairs, self.n_hist))
        if old is not None:
            self.start[:] = old[0]
            m = old[0][-1]
            self.nbr[:m] = old[1][:m]
            self.pair_i[:m] = old[3][:m]
            self.hist[:m] = old[2][:m]
        self.start2 = np.zeros(n + 1, dtype=np.int64)
        self.nbr2 = np.zeros(pairs, dtype=np.int64)
        self.hist2 = np.zeros((pairs, self.n_hist))
        self.cell_head = np.zeros(cells, dtype=np.int64)
        self.cell_next = np.zeros(n, dtype=np.int64)
        if self.threaded:          # the transpose, pair outputs and block sums of the threaded kernel
            self.scratch = threading_.Scratch(n, pairs, self.scratch.n_out if self.scratch is not None else 2)

    def _rebuild(self, at_step: int | None = None):
        while not build_verlet(self.pos, self.rad, self.case.skin, self.start, self.nbr, self.pair_i, self.hist,
                               self.start2, self.nbr2, self.hist2, self.cell_head, self.cell_next, self.ref_pos,
                               self.info):
            if self.info[INFO_STATUS] == STATUS_NONFINITE:
                raise EngineFailedError(f"non-finite position at step {self.step} while building the neighbour list")
            pairs = max(self.nbr.shape[0], int(1.5 * self.info[INFO_NEED_PAIRS]) + 16)
            cells = max(self.cell_head.shape[0], int(1.5 * self.info[INFO_NEED_CELLS]) + 16)
            if cells > max(256 * self.n, 1 << 22):     # the discs spread over a huge area: a blow-up, not a gas
                lo, hi = self.pos.min(axis=0), self.pos.max(axis=0)
                far = int(np.argmax(np.hypot(*(self.pos - np.median(self.pos, axis=0)).T)))
                raise EngineFailedError(
                    f"at step {self.step if at_step is None else at_step} the discs spread over [{lo[0]:.3g}, "
                    f"{hi[0]:.3g}] x [{lo[1]:.3g}, {hi[1]:.3g}] m ({self.info[INFO_NEED_CELLS]} neighbour cells "
                    f"for {self.n} discs; the farthest is disc {far}): the run blew up")
            self._alloc_lists(pairs, cells, keep=True)
        if self.threaded:
            s = self.scratch
            build_cross(self.start, self.nbr, s.block, s.cross_h, s.cstart, s.tcstart, s.tclist,
                        self.start2)
            s.wstate[0] = 0.0
        if self.segments:
            build_segment_candidates(self.pos, self.rad, self.case.skin, self.wpoint, self.wnormal, self.wend,
                                     self.wshape, self.wref, self.wendref, self.whist, self.wcand, self.wcount,
                                     self.p[asm.P_KN], self.p[asm.P_KT], self.acc)
        else:
            build_wall_candidates(self.pos, self.rad, self.case.skin, self.wpoint, self.wnormal, self.wref,
                                  self.whist, self.wcand, self.wcount, self.p[asm.P_KN], self.p[asm.P_KT], self.acc)

    def set_wall_motions(self, motions) -> None:
        """Wall motions (name -> WallMotion, e.g. a stage's ``walls``) from now on: velocities set, the step made."""
        if "wall_work_at_switch" in self.conventions and hasattr(self, "moving"):   # not at the first call
            book_motion_switch(self, motions)
        names = [w.name for w in self.case.walls]
        moving, servo, target, gain, vmax, scale, rotors = [], [], [], [], [], [], []
        for k, name in enumerate(names):
            m = motions[name]
            if m.kind == "rotate":
                self.womega[k, 0] = m.omega
            else:                                # at rest: a later rotation starts from omega(n-1/2) = 0
                self.womega[k] = 0.0
            if m.kind in ("fixed", "rotate"):
                self.wvel[k] = 0.0
                if m.kind == "rotate":
                    rotors.append(k)
                    self.wcentre[k] = m.centre
            elif m.kind == "velocity":
                self.wvel[k] = m.velocity
                moving.append(k)
            else:
                moving.append(k)
                servo.append(k)
                target.append(m.target_force)
                gain.append(m.gain)
                vmax.append(m.v_max)
                scale.append([names.index(x) for x in m.target_scale] if m.target_scale else [-1, -1, -1, -1])
        self.moving = np.array(moving, dtype=np.int64)
        self.rotors = np.array(rotors, dtype=np.int64)
        self.servo = np.array(servo, dtype=np.int64)
        self.starget = np.array(target, dtype=np.float64)
        self.sgain = np.array(gain, dtype=np.float64)
        self.svmax = np.array(vmax, dtype=np.float64)
        self.sscale = np.array(scale, dtype=np.int64).reshape(len(scale), 4)
        self.plan = asm.plan(self.case, motions, self.conventions)
        self.kernel = threading_.compile_threaded(self.plan) if self.threaded else asm.compile_step(self.plan)
        if self.threaded:
            self.scratch.size_outputs(self.kernel.N_OUT)
        self._call_chunk(0)          # compile (or load from numba's cache) now, not inside a timed stage

    def _forces(self):
        self.kernel.forces(self.p, self.pos, self.vel, self.omega, self.force, self.torque, self.rad, self.start,
                           self.nbr, self.pair_i, self.hist, self.wpoint, self.wnormal, self.wvel, self.wforce,
                           self.whist, self.acc, self.fdamp, self.tdamp, self.wdamp, self.wcand, self.wcount,
                           *(getattr(self, name) for name in effects.ARRAYS), *self._segment_args(),
                           *self._scratch_args())

    def _scratch_args(self) -> tuple:
        """The threaded kernel's own arguments (none for the serial one); sets numba's thread count."""
        if not self.threaded:
            return ()
        numba.set_num_threads(self.threads)
        return self.scratch.args()

    def _start_half_step(self):
        """v(-dt/2) = v(0) - a(0) dt/2 with a(0) from F(x(0), v(0)); then F(0) is evaluated again at x(0)
        with v(-dt/2) in the dashpots, which is what YADE and LIGGGHTS compute from that same start (C10).
        Convention ``start_stage_walls`` (YADE, reference_dem.conventions): that second F(0) with the first
        stage's prescribed wall velocities."""
        dt, g = self.case.dt, self.p[asm.P_G]
        h0, wh0 = self.hist.copy(), self.whist.copy()
        self._forces()
        self.vel[:, 0] -= 0.5 * dt * self.force[:, 0] * self.inv_m
        self.vel[:, 1] -= 0.5 * dt * (self.force[:, 1] * self.inv_m - g)
        if self.plan.rotation:
            self.omega -= 0.5 * dt * self.torque * self.inv_I
        stage_walls = "start_stage_walls" in self.conventions and self._first_stage_velocities()
        if self.plan.dashpots or self.plan.rotation or stage_walls:   # forces that depend on the velocity
            self.hist[:], self.whist[:] = h0, wh0            # F(0) adds one increment to the histories, once
            self._forces()
        # The first kick books F(0)'s dissipated power (dashpots, rolling resistance) and wall work over a
        # whole step with v(0); only the half step after t = 0 belongs to the run, so half of it is credited
        # back (each effect's start_credit).
        restart.start_account(self)

    def _first_stage_velocities(self) -> bool:
        """Convention start_stage_walls (YADE): the first stage's velocity and rotating walls move in F(0) already,
        the start's credit counts them (``moving``, ``rotors`` until the stage's own); True if any motion changed."""
        changed = False
        moving, rotors = set(self.moving.tolist()), set(self.rotors.tolist())
        for k, w in enumerate(self.case.walls):
            m = self.case.stages[0].walls[w.name]
            if m.kind == "velocity" and tuple(self.wvel[k]) != tuple(m.velocity):
                self.wvel[k] = m.velocity
                self.wvel_prev[k] = m.velocity
                moving.add(k)
                changed = True
            elif m.kind == "rotate" and (self.womega[k, 0] != m.omega or tuple(self.wcentre[k]) != tuple(m.centre)):
                self.womega[k] = m.omega              # YADE's script: angVel and vel set before the first step
                self.wcentre[k] = m.centre
                rotors.add(k)
                changed = True
        if changed:
            self.moving = np.array(sorted(moving), dtype=np.int64)
            self.rotors = np.array(sorted(rotors), dtype=np.int64)
        return changed

    # -------------------------------------------------------------- stepping
    def _call_chunk(self, nsteps: int) -> int:
        return self.kernel.run_chunk(
            nsteps, self.p, self.pos, self.vel, self.theta, self.omega, self.force, self.torque, self.rad,
            self.inv_m, self.inv_I, self.start, self.nbr, self.pair_i, self.hist, self.start2, self.nbr2, self.hist2,
            self.cell_head, self.cell_next, self.ref_pos, self.info, self.wpoint, self.wnormal, self.wvel,
            self.wvel_prev, self.wforce, self.whist, self.moving, self.servo, self.starget, self.sgain,
            self.svmax, self.sscale, self.acc, self.fdamp, self.tdamp, self.wdamp, self.wcand, self.wcount,
            self.wref, *(getattr(self, name) for name in effects.ARRAYS), *self._segment_args(),
            *self._scratch_args())

    def advance(self, nsteps: int) -> None:
        """Advance nsteps steps (compiled); grows the lists if needed; raises EngineFailedError on blow-up."""
        left = nsteps
        while left > 0:
            done = self._call_chunk(left)
            self.step += done
            left -= done
            status = self.info[INFO_STATUS]
            if status == STATUS_NONFINITE:
                bad = np.nonzero(~(np.isfinite(self.pos).all(axis=1) & np.isfinite(self.omega)))[0]
                who = f"disc {int(bad[0])}" if bad.size else "a disc"
                self.t = self.step * self.case.dt
                raise EngineFailedError(f"non-finite position or spin of {who} at step {self.step + 1} "
                                        f"(t = {(self.step + 1) * self.case.dt:.6g} s): the run blew up")
            if status == STATUS_GROW:
                # this step has kicked and drifted but not rebuilt nor evaluated forces: finish it here
                self._rebuild(at_step=self.step + 1)
                self._forces()
                self.step += 1
                left -= 1
        self.t = self.step * self.case.dt

    # -------------------------------------------------------------- observables (only when asked)
    def energies(self) -> dict:
        c, pl = self.case, self.plan
        kn, kt = self.p[asm.P_KN], self.p[asm.P_KT]
        et, er = kinetic_terms(self.vel, self.omega, self.force, self.torque, self.mass, self.inertia, c.dt,
                          self.p[asm.P_G], pl.rotation)
        en1, ek1, n1 = spring_terms(self.hist, self.start[-1], kn, kt, pl.normal_form == "total", pl.tangential)
        en2, ek2, n2 = spring_terms(self.whist, self.whist.shape[0], kn, kt, pl.normal_form == "total",
                                      pl.wall_tangential)
        wg = float(np.sum(self.mass * self.p[asm.P_G] * (self.y0 - self.pos[:, 1])))
        e = {"e_kin_trans": et, "e_kin_rot": er, "e_spring_n": en1 + en2, "e_spring_t": ek1 + ek2,
             "w_gravity": wg, "w_walls": self.acc[asm.A_WALLWORK], "d_dashpot": 0.0, "d_slip": 0.0,
             "d_break": self.acc[asm.A_BREAK]}
        # what the effects dissipate, each accumulator into the column its effect declares (rolling: d_slip)
        for col, names in effects.energy_columns(n for n, _ in pl.active).items():
            for k, name in enumerate(names):
                e[col] = self.acc[effects.INDEX[name]] if k == 0 else e[col] + self.acc[effects.INDEX[name]]
        for name, _ in pl.active:          # terms an effect adds when the account is read (rolling resistance)
            energy = getattr(effects.MODULES[name], "energy", None)
            if energy is not None:
                energy(self, e)
        if self.rotors.size:               # rotating walls: their work over the half step n-1/2 -> n, not yet booked
            om = 0.5 * (self.womega[self.rotors, 0] + self.womega[self.rotors, 1])
            e["w_walls"] -= 0.5 * c.dt * float(self.wtorque[self.rotors] @ om)
            if pl.dashpots:
                e["d_dashpot"] -= 0.5 * c.dt * float(self.wtdamp[self.rotors] @ om)
        e["e_total"] = et + er + en1 + en2 + ek1 + ek2
        e["n_contacts"] = n1 + n2
        if self.e0 is not None:
            e["e_balance_error"] = (e["e_total"] - self.e0 - wg - e["w_walls"]
                                    + e["d_dashpot"] + e["d_slip"] + e["d_break"])
        return e

    RUNAWAY = 1.0     # balance error above all the energy the run was given: created by the integration

    def check_runaway(self, e: dict) -> None:
        """A blow-up, at a series row: a non-finite energy term, an energy account's error above everything the
        run was given, or energy created beyond the completion contract's bound (``reference_dem.runaway``).
        Raises EngineFailedError naming the step and the disc with the largest kinetic energy."""
        runaway.check(self, e)

    def kinetic_energy(self) -> float:
        e = self.energies()
        return e["e_kin_trans"] + e["e_kin_rot"]

    def energy_scale(self, e: dict) -> float:
        """A magnitude to judge the balance error against: the largest term of the account."""
        return max(abs(self.e0), abs(e["e_total"]), abs(e["w_gravity"]), abs(e["w_walls"]),
                   e["d_dashpot"] + e["d_slip"] + e["d_break"], 1e-300)

    def whole_step_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """v(n) = v(n-1/2) + a(n) dt/2 and the same for the spin."""
        dt = self.case.dt
        v = self.vel.copy()
        v[:, 0] += 0.5 * dt * self.force[:, 0] * self.inv_m
        v[:, 1] += 0.5 * dt * (self.force[:, 1] * self.inv_m - self.p[asm.P_G])
        w = self.omega + (0.5 * dt * self.torque * self.inv_I if self.plan.rotation else 0.0)
        return v, w

    def particles_table(self) -> dict:
        v, w = self.whole_step_velocity()
        return {"id": np.arange(self.n), "x": self.pos[:, 0], "y": self.pos[:, 1], "r": self.rad,
                "vx": v[:, 0], "vy": v[:, 1], "omega": w, "theta": self.theta}

    def contacts_table(self) -> dict:
        """Contacts with overlap > 0 at step n, with the forces of the last evaluation."""
        m = self.start[-1]
        rows_i = np.repeat(np.arange(self.n), np.diff(self.start))
        h = self.hist[:m]
        sel = h[:, asm.H_OUT_OV] > 0.0
        i, j = rows_i[sel], self.nbr[:m][sel]
        d = self.pos[j] - self.pos[i]
        dist = np.hypot(d[:, 0], d[:, 1])
        nx, ny = d[:, 0] / dist, d[:, 1] / dist
        wh = self.whist
        wsel = wh[:, asm.H_OUT_OV] > 0.0
        idx = np.nonzero(wsel)[0]
        wi, ww = idx // max(self.nw, 1), idx % max(self.nw, 1)
        wnx, wny = contact_normals(self, wi, ww)     # the contact's own (at a segment's end point: not the wall's)
        return {"i": np.concatenate([i, wi]), "j": np.concatenate([j, -ww - 1]),
                "nx": np.concatenate([nx, wnx]), "ny": np.concatenate([ny, wny]),
                "fn": np.concatenate([h[sel, asm.H_OUT_FN], wh[wsel, asm.H_OUT_FN]]),
                "ft": np.concatenate([h[sel, asm.H_OUT_FT], wh[wsel, asm.H_OUT_FT]]),
                "overlap": np.concatenate([h[sel, asm.H_OUT_OV], wh[wsel, asm.H_OUT_OV]])}

    def series_row(self, e: dict | None = None) -> list:
        from .results import ENERGY_COLUMNS
        e = e or self.energies()
        row = [self.step, self.t, self.stage_name]
        for k, w in enumerate(self.case.walls):
            row += [self.wpoint[k, 0], self.wpoint[k, 1], self.wforce[k, 0], self.wforce[k, 1]]
            if w.name in self.rotating:
                row += [self.wangle[k], self.wtorque[k]]
        return row + [e["n_contacts"]] + [e[c] for c in ENERGY_COLUMNS]

    # -------------------------------------------------------------- stages
    def servo_targets(self) -> np.ndarray:
        t = self.starget.copy()
        for s in range(len(t)):
            a, b, c, d = self.sscale[s]
            if a >= 0:
                t[s] *= span(self.wpoint, self.wnormal, a, b) / span(self.wpoint, self.wnormal, c, d)
        return t

    def servo_errors(self) -> np.ndarray:
        """Relative error (|F.n| - target)/target of each servo wall at step n."""
        f = np.abs(np.sum(self.wforce[self.servo] * self.wnormal[self.servo], axis=1))
        t = self.servo_targets()
        return (f - t) / t

    def specimen_height(self) -> float:
        names = [w.name for w in self.case.walls]
        a, b = (names.index(x) for x in self.case.specimen["axial"])
        return span(self.wpoint, self.wnormal, a, b)

    def _checks_to_skip(self, stage, done: int) -> int:
        """Steps (a multiple of check_every, from a check point) over which 'axial_strain_above' certainly
        stays unmet: the specimen height cannot fall faster than its axial walls move (a velocity wall at
        its speed, a servo wall at its v_max). The check points are the same as when every one is
        evaluated; those skipped could not have stopped the stage, so the run is the same, in fewer chunks."""
        limit = stage.until.get("axial_strain_above")
        if limit is None or done % stage.check_every or self.stage_h0 is None:
            return 0
        names = [w.name for w in self.case.walls]
        rate = 0.0
        for name in self.case.specimen["axial"]:
            k = names.index(name)
            if k in self.servo:
                rate += float(self.svmax[list(self.servo).index(k)])
            else:
                rate += float(np.hypot(*self.wvel[k]))
        need = limit * self.stage_h0 - (self.stage_h0 - self.specimen_height())   # height still to lose
        if need <= 0.0:
            return 0
        if rate == 0.0:
            return sys.maxsize        # the height cannot change: the criterion cannot become true
        steps = int(need / (rate * self.case.dt) * (1.0 - 1e-9))
        return (steps // stage.check_every) * stage.check_every

    def criteria_met(self, until) -> bool:
        """All stop criteria of a stage hold at step n."""
        for name, value in until.items():
            if name == "kinetic_energy_below" and not self.kinetic_energy() < value:
                return False
            if name == "servo_force_within" and not (len(self.servo) and np.all(np.abs(self.servo_errors()) < value)):
                return False
            if name == "axial_strain_above" and not (self.stage_h0 - self.specimen_height()) / self.stage_h0 > value:
                return False
            if name == "wall_force_above":
                names = [w.name for w in self.case.walls]
                for wname, f in value.items():
                    k = names.index(wname)
                    if not abs(self.wforce[k] @ self.wnormal[k]) > f:
                        return False
        return True

    def state(self) -> dict:
        """The state at step n as a packing file any engine can start from (whole-step velocities), with the
        reference's contact history and exact integrator state (``history``, ``reference_dem.restart``)."""
        from .case import STATE_FORMAT
        v, w = self.whole_step_velocity()
        return {"format": STATE_FORMAT, "case": self.case.name, "stage": self.stage_name, "step": self.step,
                "t": self.t,
                "particles": {"x": self.pos[:, 0].tolist(), "y": self.pos[:, 1].tolist(), "r": self.rad.tolist(),
                              "vx": v[:, 0].tolist(), "vy": v[:, 1].tolist(), "omega": w.tolist()},
                "walls": [dict(wall_table(wl, self.wpoint[k].tolist(), self.wend[k].tolist(), self.wnormal[k].tolist()),
                               **({"angle": float(self.wangle[k])} if wl.name in self.rotating else {}))
                          for k, wl in enumerate(self.case.walls)],
                "history": restart.history_table(self),
                "note": "particles: whole-step velocities, what any engine starts from; history: the reference's "
                        "contact history and leapfrog state (engine option history = keep / continue / reset)"}

    def begin_stage(self, stage) -> None:
        self.stage_name = stage.name
        self.set_wall_motions(stage.walls)
        self.stage_h0 = self.specimen_height() if self.case.specimen else None

    def checks_to_skip(self, stage, done: int) -> int:
        return self._checks_to_skip(stage, done)

    def record_series(self, writer) -> None:
        e = self.energies()
        self.check_runaway(e)
        if writer is not None:
            writer.series(self.series_row(e))

    def run_stage(self, stage, writer=None, progress=None) -> StageReport:
        """One stage along its schedule (``reference_dem.stages.run_stage``)."""
        return run_stage(self, stage, self.case, writer, progress)

    def write_snapshot(self, writer, label: str) -> int:
        return writer.snapshot(self.step, self.t, self.stage_name, label, self.particles_table(),
                               self.contacts_table())


def run_case(case, out_dir, command=None, force_dt: bool = False, progress=None, case_text: str | None = None,
             history: str = "keep", conventions=(), threads=None):
    """Run all stages of a case into ``out_dir`` in the common result format. Returns the meta dict.
    ``history``: how a case from a saved state starts (``Simulation``); meta['history'] says what it did.
    ``conventions``: engine conventions reproduced (``reference_dem.conventions``; meta['conventions'])."""
    from . import __version__
    from .results import ENERGY_COLUMNS, RunWriter
    t_start = time.perf_counter()
    # raises TimeStepError before anything is written
    sim = Simulation(case, force_dt=force_dt, history=history, conventions=conventions, threads=threads)
    meta = {
        "case_name": case.name, "case_file": case.source, "case": case.raw,
        "engine": {"name": "reference", "version": __version__, "numba": numba.__version__,
                   "numpy": np.__version__, "python": sys.version.split()[0],
                   "kernel": "threaded" if sim.threaded else "serial", "threads": sim.threads},
        "command": command if command is not None else sys.argv,
        "dt": case.dt, "dt_crit": sim.dt_crit, "n_particles": sim.n, "thickness": case.thickness,
        "density": case.density,
        "walls": [{"name": w.name, "point": w.point, "normal": w.normal} if w.shape == "plane" else
                  dict(wall_table(w), **({"rotates": True} if w.name in sim.rotating else {})) for w in case.walls],
        "effects": {k: dict(v.params) for k, v in case.effects.items()},
        "velocity_convention": "whole-step",
        "specimen": dict(case.specimen) if case.specimen else None,
        "solid_area": float(np.sum(np.pi * sim.rad ** 2)),
        **({"history": sim.history} if sim.history is not None else {}),     # a run from a saved state
        **({"start_step": sim.step} if sim.step else {}),     # history = continue: the saved run's step count
        **({"conventions": list(sim.conventions)} if sim.conventions else {}),   # engine conventions reproduced
    }
    writer = RunWriter(out_dir, meta, case_text if case_text is not None else _case_text(case), 
                       [w.name for w in case.walls], sim.rotating)
    reports = []
    try:                                         # from the first row on: every exit finishes the run directory
        sim.record_series(writer)                # row 0 (stage ''), its account checked: a non-finite start fails
        sim.stage_name = case.stages[0].name
        sim.write_snapshot(writer, "initial")
        for stage in case.stages:
            reports.append(sim.run_stage(stage, writer, progress))
        e = sim.energies()
    except KeyboardInterrupt:
        writer.finish("interrupted", steps=sim.step, error="interrupted by the user",
                      wall_time_s=time.perf_counter() - t_start)
        raise
    except EngineFailedError as e:
        writer.finish("failed", steps=sim.step, error=str(e), wall_time_s=time.perf_counter() - t_start)
        raise
    except Exception as e:                       # anything unexpected: never leave a run that looks alive
        writer.finish("failed", steps=sim.step, error=f"{type(e).__name__}: {e}",
                      wall_time_s=time.perf_counter() - t_start)
        raise
    wall = time.perf_counter() - t_start
    # completion.verify reads the written files back: a problem there writes 'failed' and raises ResultError
    writer.finish("complete", steps=sim.step, t_end=sim.t, wall_time_s=wall,
                  step_time_us=1e6 * sum(r.wall_time_s for r in reports) / max(sim.step, 1),
                  stages=[r.__dict__ for r in reports], plan=sim.plan.effects(),
                  energy={"balance_error_J": e["e_balance_error"],
                          "balance_error_rel": e["e_balance_error"] / sim.energy_scale(e),
                          "terms": [c for c in ENERGY_COLUMNS if c != "e_balance_error"],
                          "source": "reference: the step's own accumulators"})
    return writer.meta


def _case_text(case) -> str:
    import json
    return "# case as run (JSON of the validated TOML tables)\n# " + json.dumps(dict(case.raw), default=str) + "\n"


def run_protocol(case, out_dir, command=None, force_dt: bool = False, progress=None, case_text=None,
                 history: str = "keep", conventions=(), threads=None) -> dict:
    """Run a case; with branches: main stages into OUT/prepare, the saved state as OUT/initial_state.json,
    then each branch from that one state into OUT/<branch> (``history = 'keep'``: with its contact history and
    exact integrator state, as the paper's protocol; ``'reset'``: from whole-step velocities, no history).
    Returns {run name: meta}."""
    import shutil
    from pathlib import Path
    from .case import branch_case, read_state
    out = Path(out_dir)
    if not case.branches:
        return {case.name: run_case(case, out, command, force_dt, progress, case_text, history=history,
                                    conventions=conventions, threads=threads)}
    metas = {"prepare": run_case(case, out / "prepare", command, force_dt, progress, case_text, history=history,
                                 conventions=conventions, threads=threads)}
    saved = [st for st in case.stages if st.save_state][-1]
    state_path = out / "initial_state.json"
    shutil.copyfile(out / "prepare" / f"state_{saved.name}.json", state_path)
    state = read_state(state_path)
    for b in case.branches:
        bc = branch_case(case, b, state, state_path=state_path.resolve())
        from .case import dump_toml
        metas[b.name] = run_case(bc, out / b.name, command, force_dt, progress, dump_toml(bc.raw), history=history,
                                 conventions=conventions, threads=threads)
    return metas
