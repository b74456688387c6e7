"""pymunk (Chipmunk2D) adapter: the rigid-contact limit of a case, run in-process.

(The package is ``rigid`` so that it does not shadow ``pymunk``; the simulation is ``rigid.sim``.)

pymunk solves contacts with impulses (sequential impulses, warm-started, ``iterations`` passes a
step): there is no Kn, Kt or dashpot, so a case runs in the limit Kn, Kt -> infinity of our model.
It is an engine written by nobody in the DEM world, hence independent evidence on the quantities
that do not depend on the contact stiffness.

Mapping (see ARCHITECTURE.md for the case model):

| case | pymunk |
|---|---|
| discs (C1) | ``Body(m, I)``, ``m = rho pi R^2 t``, ``I = m R^2 / 2``, one ``Circle`` each |
| planes (any angle) | one body per wall at its point, one ``Segment`` of radius 0 along it, 20 domain sizes long (a disc within 2 r of its line beyond that fails the run); walls never collide with walls |
| segments | one body per wall, one ``Segment`` of radius 0 from A to B: Chipmunk's closest point (t clamped to [0, 1]) is the reference's contact, interior or end point, two-sided (``adapters.rigid.walls``) |
| fixed / velocity walls | ``KINEMATIC`` bodies with that velocity (prescribed platen motion) |
| rotate | a ``KINEMATIC`` body moved to the centre of rotation (the segment's ends re-expressed in its frame) with ``angular_velocity = omega``: pymunk turns it before finding contacts, and the solve sees v_w(Q) = omega x (Q - centre) |
| servo walls (C11) | ``servo = implicit`` (default): a ``DYNAMIC`` body of mass dt/G that does not rotate; before the solve its velocity is set to G F_target, and the solve takes off the contact impulse / (dt/G) = G abs(F.n): v = G (F_target - abs(F.n)) with the contact force of the same step (backward Euler of C11), clipped to v_max where the position moves. ``servo = explicit``: a kinematic body with v = G (F_target - abs(F(n).n)) from the force of step n, set before the step, as ours; ``target_scale`` with the spans at step n in both |
| servo walls that friction or an end point can push sideways | as above, held on the line along their normal by a ``GrooveJoint`` to the static body (else the body of mass dt/G yields sideways within the solve: 5.8e-4 m/s after one step of a sliding disc under a 1 N, G = 1e-3 platen) |
| coulomb | pair friction ``tan(phi)`` disc-disc, ``tan(wall_phi)`` disc-wall: pymunk multiplies the shapes' values, so discs get ``sqrt(tan phi)`` and walls ``tan(wall_phi) / sqrt(tan phi)`` (``phi = 0`` with ``wall_phi > 0``: a pre-solve callback sets the disc-wall pair value) |
| tangential_spring without coulomb | no slip (friction 1e12) |
| no tangential_spring | friction 0: no tangential force, no rotation (as ours) |
| gravity | ``Space.gravity = (0, -g)`` only if listed; ``Space.damping = 1`` (none) |
| dashpots | dropped: impacts are plastic (elasticity 0); engine option ``restitution = e`` gives every shape the elasticity sqrt(e) (pair value e) |
| contact forces | the arbiters' impulses of the step / dt (``total_impulse`` via ``pymunk.batch``), on j along n from i to j and t = n + 90 deg (wall contacts: n from the disc to the wall, -n of a plane, pymunk's arbiter normal at a segment); overlap = minus pymunk's contact-point distance |
| rotating walls in series.csv | ``wall_<w>_angle`` (the body's angle) and ``wall_<w>_torque``: (Q - centre) x F_w summed over the wall's contacts, Q pymunk's contact point on the wall, averaged as the forces |
| wall forces in series.csv | the mean impulse rate over the steps since the previous row (``series_force = mean``, default), since the force of one step of a rigid hyperstatic packing is not unique; ``series_force = step``: that step's |
| time step | the case's dt; 100 solver iterations (``iterations``) |

Why the servo is implicit. With rigid contacts the force a wall meets is the impulse that stops the
packing in one step, F ~ M v / dt, so the explicit law has the loop gain G M / dt (about 20 for the
biaxial case): the walls oscillate and the forces run to 1e3 N. The implicit form has the same
steady state, v = G (F_target - abs(F.n)), and is stable for any stiffness.

Iterations. From the biaxial initial state, wall forces averaged over 300 steps agree within 0.8 N
(of 20 to 37 N) for 30 to 3000 iterations and do not converge further: the force distribution of a
hyperstatic rigid packing is indeterminate, and step-to-step forces scatter by about 3 N at any
iteration count. 100 iterations cost 150 us a step for 46 discs (a biaxial branch: about 6 s).

Time stepping. ``Space.step`` moves the bodies with the velocity they carry, detects contacts at the
new positions and solves for the impulses there: from (x(n), v(n-1/2)) it gives x(n+1), the
impulse of step n+1 and v(n+3/2), the order of our leapfrog (C10) with F(n+1) = impulse/dt (free
flight is leapfrog-exact). Whole-step velocities (``particles.csv``, kinetic energy) are the means of
the velocities before and after a step. The start: the case's v(0) is taken as whole-step; one step
from x(0) - dt v(-1/2) to x(0) with v(-1/2) = v(0) + g dt/2 and the first stage's wall motions (kinematic
walls held) gives F(0) (the impulses at x(0)) and v(1/2); positions are then reset to x(0) exactly.

Overlaps. A state prepared by the reference (``initial_state.json``) carries the overlaps of its
springs (biaxial46 at the paper's Kn: 1.7 % of the diameter on average, up to 19 % of R6). By
default (``overlaps = frozen``) pymunk's position correction is off (``collision_bias = 1``): contacts
are rigid at the separation they have, and new contacts penetrate by at most one step's approach. A
contact that opens and closes again does so at zero overlap, so a run from a soft state dilates more
than one from a stiff state (``crossdem stiffness`` runs pymunk from both). ``overlaps = relax`` turns
the correction on (time constant ``relax_time_s``): the overlaps are pushed out by pseudo-velocities
at the start, which inflates the specimen further; not the default. ``meta.json`` records the
overlaps at the start and at the end (``initial_overlap``, ``final_overlap``).

What it cannot represent (``NOT_REPRESENTED``), and the rule of ``check``:
- refused: cohesion (``coulomb.cohesion``, ``wall_cohesion`` > 0), tension (``normal_spring.tension
  = allow``): rigid contacts only push and slip at ``tan(phi) Fn``; these change the physics even in
  the rigid limit;
- dropped (the rigid limit): Kn, Kt, the normal form (total / incremental), the lever (R or
  R - overlap/2: pymunk's lever is R, its contact point on a disc c + R n), the dashpots (beta);
- a case without ``[specimen]`` that is no example scene is refused: its outputs (overlaps, contact
  durations, the restitution of the spring-dashpot, a resting overlap m g / Kn) are stiffness-specific.
  A specimen case (the biaxial test) runs as "the rigid limit", compared only on its peak stress ratio,
  dilatancy rate and fabric (``RIGID_INDEPENDENT``: the ``rigid`` quantities of
  ``reference_dem.quantities``); strains to peak, elastic volume change, coordination and force
  anisotropies depend on the stiffness (see ``crossdem stiffness``). The example scenes
  (``reference_dem.scenes.scene_of`` names them: incline, slope, hopper, drum) run too: compare judges
  pymunk on their stiffness-independent quantities only (``crossdem.compare.scenes``: the incline's
  acceleration, the slope's wall load and smooth retaining ratio, the hopper's rate where the run gives
  an error estimate, the drum's angle). ``scope = "any"`` (Python API only, for the engine's own sanity
  tests) lets a contact-level case run.
Energies other than the kinetic ones are NaN (no springs, no dissipation account).
"""
from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import numpy as np

from reference_dem import effects
from reference_dem.errors import EngineFailedError
from reference_dem.quantities import stiffness_independent
from reference_dem.scenes import scene_of
from reference_dem.stages import rotating_walls
from reference_dem.walls import wall_table

from ..external import ExternalAdapter
from .sim import DEFAULT_ITERATIONS, NO_SLIP_FRICTION, RigidSim, frictions, pymunk_module
from .walls import shape_of

__all__ = ["DEFAULT_ITERATIONS", "NO_SLIP_FRICTION", "NOT_REPRESENTED", "RIGID_INDEPENDENT", "InProcessProfile",
           "PymunkAdapter", "RigidSim", "frictions"]

NOT_REPRESENTED = {
    "normal_spring.kn": "dropped: contacts are rigid (no normal stiffness; overlaps are the solver's residual)",
    "normal_spring.form": "dropped: no spring, so total and incremental are the same",
    "normal_spring.tension = allow": "refused: a rigid contact only pushes",
    "tangential_spring.kt": "dropped: sticking contacts are rigid (no elastic tangential displacement)",
    "tangential_spring.lever": "dropped: the lever is R (Chipmunk's contact point on a disc is c + R n; measured: "
                               "2/3 g sin(theta) rolling at a 2 % overlap)",
    "dashpots.beta": "dropped: plastic impacts (elasticity 0) unless the engine option restitution is given",
    "coulomb.cohesion": "refused: Chipmunk's friction cap is mu Fn, without a cohesion term",
    "coulomb.wall_cohesion": "refused: as coulomb.cohesion",
}
# the comparison quantities that have a rigid limit: derived from reference_dem.quantities (Quantity.rigid)
RIGID_INDEPENDENT = stiffness_independent()

class InProcessProfile:
    """What the CLI and the comparison ask an engine profile: which() and version()."""
    executable = "pymunk"

    def which(self) -> str:
        pm = pymunk_module()
        return str(Path(pm.__file__).parent)

    def version(self, *_) -> str:
        pm = pymunk_module()
        return f"pymunk {pm.version} (Chipmunk2D {pm.chipmunk_version.split('-')[0]})"


def wall_meta(case) -> list[dict]:
    """meta.json's walls, as the reference writes them: a plane's name, point and normal; a segment's
    ``wall_table`` entry (shape, end), with ``"rotates": true`` where it rotates in the run's stages."""
    rot = rotating_walls(case)
    return [{"name": w.name, "point": w.point, "normal": w.normal} if shape_of(w) == "plane" else
            dict(wall_table(w), **({"rotates": True} if w.name in rot else {})) for w in case.walls]


def _overlap_stats(ov, case) -> dict:
    r_min = float(case.particles.r.min())
    return {"max_over_r": float(np.max(ov) / r_min) if len(ov) else 0.0,
            "mean_m": float(np.mean(ov)) if len(ov) else 0.0, "r_min": r_min}


class PymunkAdapter(ExternalAdapter):
    """The rigid-contact limit. Runs in-process (no subprocess); branches start, as for every external
    engine, from the state the reference prepared (``ExternalAdapter.run``)."""
    name = "pymunk"
    supported_effects = frozenset({"gravity", "normal_spring", "tangential_spring", "dashpots", "coulomb"})
    rigid_limit = True
    wall_geometry = ("planes at any angle (point, normal) and finite segments (two end points, two-sided); fixed, "
                     "velocity, servo and rotate motions")
    not_represented = NOT_REPRESENTED
    rigid_independent = RIGID_INDEPENDENT
    engine_options = {"protocol": ExternalAdapter.engine_options["protocol"],
                      "iterations": f"solver iterations per step (default {DEFAULT_ITERATIONS})",
                      "restitution": "pair restitution e in [0, 1] (default 0: plastic impacts)",
                      "overlaps": "'frozen' (default: the prepared overlaps stay) or 'relax' (pushed out by pymunk's "
                                  "position correction)",
                      "relax_time_s": "the time constant of the 'relax' position correction, in s (default 0.01)",
                      "servo": "'implicit' (default: backward Euler of C11) or 'explicit' (as the reference)",
                      "series_force": "'mean' (default: wall forces averaged since the previous row) or 'step'"}

    @staticmethod
    def _scope_refusals(case, scope: str) -> list[tuple[str, str]]:
        if scope not in ("specimen", "any"):
            from reference_dem.errors import CaseError
            raise CaseError("pymunk scope", scope, "'specimen' or 'any'")
        if scope == "specimen" and case.specimen is None and scene_of(case.name) is None:
            return [(
                "a case without [specimen]",
                "pymunk is the rigid-contact limit (no Kn, Kt, dashpots); the outputs of a case without a specimen "
                "(overlaps, contact durations, the restitution of the spring-dashpot, a resting overlap m g / Kn) "
                "are stiffness-specific. Specimen cases run as the rigid limit; compare them on "
                + ", ".join(RIGID_INDEPENDENT))]
        return []

    def refusals(self, case, scope: str = "specimen") -> list[tuple[str, str]]:
        return super().refusals(case) + self._scope_refusals(case, scope)

    def check(self, case, scope: str = "specimen") -> None:
        # the effects' own declarations for pymunk (reference_dem/effects/*.py, SPEC.engines["pymunk"]), the stage
        # options and the missing specimen, all named at once
        effects.check_engine(case, self.name, self.own_refusals(case) + self._scope_refusals(case, scope))

    def profile(self, **_) -> InProcessProfile:
        return InProcessProfile()

    @staticmethod
    def _options(iterations=DEFAULT_ITERATIONS, restitution=0.0, overlaps="frozen", relax_time_s=0.01,
                 servo="implicit", series_force="mean", **_):
        from reference_dem.errors import CaseError
        try:
            iterations = int(iterations)
            restitution = float(restitution)
            relax_time_s = float(relax_time_s)
        except (TypeError, ValueError):
            raise CaseError("--engine-opt", {"iterations": iterations, "restitution": restitution},
                            "an integer iterations, a number restitution") from None
        if iterations < 1:
            raise CaseError("--engine-opt iterations", iterations, "an integer >= 1")
        if not 0.0 <= restitution <= 1.0:
            raise CaseError("--engine-opt restitution", restitution, "a number in [0, 1]")
        if overlaps not in ("frozen", "relax"):
            raise CaseError("--engine-opt overlaps", overlaps, "'frozen' or 'relax'")
        if not relax_time_s > 0:
            raise CaseError("--engine-opt relax_time_s", relax_time_s, "a positive time in s")
        if servo not in ("implicit", "explicit"):
            raise CaseError("--engine-opt servo", servo, "'implicit' or 'explicit'")
        if series_force not in ("mean", "step"):
            raise CaseError("--engine-opt series_force", series_force, "'mean' or 'step'")
        return {"iterations": iterations, "restitution": restitution, "overlaps": overlaps,
                "relax_time_s": relax_time_s, "servo": servo, "series_force": series_force}

    def run(self, case, out_dir, force_dt: bool = False, progress=None, command=None, case_text=None,
            scope: str = "specimen", **options) -> dict:
        self.check(case, scope)
        self._options(**options)
        if not case.branches:
            return {case.name: self.run_one(case, out_dir, command, case_text, scope=scope, progress=progress,
                                            **options)}
        return super().run(case, out_dir, force_dt=force_dt, progress=progress, command=command,
                           case_text=case_text, **options)

    def run_one(self, case, out_dir, command=None, case_text=None, scope: str = "specimen", progress=None,
                **options) -> dict:
        from reference_dem.case import dump_toml
        from reference_dem.results import RunWriter
        from reference_dem.timestep import critical_step
        self.check(case, scope)
        opts = self._options(**options)
        prof = self.profile()
        prof.which()
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if (out / "engine").exists():
            shutil.rmtree(out / "engine")
        t_start = time.perf_counter()
        e = case.effects
        dropped = {k: dict(v.params) for k, v in e.items() if k in ("normal_spring", "tangential_spring", "dashpots")}
        fd, fw, mu, mu_w = frictions(case)
        meta = {"case_name": case.name, "case_file": case.source, "case": case.raw,
                "engine": {"name": self.name, "version": prof.version(), "executable": "in-process",
                           "python": sys.version.split()[0], **opts,
                           "pair_friction": {"disc-disc": mu, "disc-wall": mu_w},
                           "shape_friction": {"disc": fd, "wall": fw},
                           "rigid_limit": {"dropped": dropped, "not_represented": NOT_REPRESENTED,
                                           "compare_only": list(RIGID_INDEPENDENT)}},
                "command": command if command is not None else sys.argv, "dt": case.dt,
                "dt_crit": critical_step(case)[0], "n_particles": case.particles.n, "thickness": case.thickness,
                "density": case.density,
                "walls": wall_meta(case),
                "effects": {k: dict(v.params) for k, v in e.items()}, "velocity_convention": "whole-step",
                "specimen": dict(case.specimen) if case.specimen else None,
                "solid_area": float(np.sum(np.pi * case.particles.r ** 2))}
        gen = case.particles.generator
        if gen is not None and "packing" in gen:     # a run from a saved state: no contact history (no springs)
            meta["history"] = "reset"
        writer = RunWriter(out, meta, case_text if case_text is not None else dump_toml(case.raw),
                           [w.name for w in case.walls], rotating_walls(case))
        reports = []
        sim = None
        try:
            sim = RigidSim(case, **opts)
            ov0 = sim.contacts_table()["overlap"]
            writer.meta["initial_overlap"] = _overlap_stats(ov0, case)
            sim.stage_name = case.stages[0].name
            writer.series(sim.series_row())
            sim.write_snapshot(writer, "initial")
            for stage in case.stages:
                reports.append(sim.run_stage(stage, writer, progress))
        except KeyboardInterrupt:
            writer.finish("interrupted", steps=sim.step if sim else 0, error="interrupted by the user",
                          wall_time_s=time.perf_counter() - t_start)
            raise
        except (EngineFailedError, ValueError, ArithmeticError) as err:
            writer.finish("failed", steps=sim.step if sim else 0, error=str(err),
                          wall_time_s=time.perf_counter() - t_start)
            raise EngineFailedError(str(err)) from err
        except Exception as err:             # anything unexpected: never leave a run that looks alive
            writer.finish("failed", steps=sim.step if sim else 0, error=f"{type(err).__name__}: {err}",
                          wall_time_s=time.perf_counter() - t_start)
            raise
        wall = time.perf_counter() - t_start
        nan = float("nan")
        ov = sim.contacts_table()["overlap"]
        writer.finish("complete", steps=sim.step, t_end=sim.t, wall_time_s=wall,
                      step_time_us=1e6 * sum(r.wall_time_s for r in reports) / max(sim.step, 1),
                      stages=[r.__dict__ for r in reports], plan=[f"pymunk rigid contacts, {opts['iterations']} iterations",
                                            f"friction disc-disc {mu:.6g}, disc-wall {mu_w:.6g}",
                                            f"elasticity {opts['restitution']:g}, overlaps {opts['overlaps']}"]
                      + (["gravity"] if case.has("gravity") else []),
                      energy={"balance_error_J": nan, "balance_error_rel": nan,
                              "note": "rigid contacts: kinetic energies only"},
                      final_overlap=_overlap_stats(ov, case))
        return writer.meta
