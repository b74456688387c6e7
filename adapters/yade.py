"""YADE 2023.02a (Debian package ``yade``): template, profile and reader.

Template (pure text): the case becomes one deterministic script for ``yade -n -x``. Mapping (see
ARCHITECTURE.md and the engines notes):

| case | YADE |
|---|---|
| normal_spring (total, clip) | `ViscElMat(kn = 2 Kn)` + `Ip2_ViscElMat_ViscElMat_ViscElPhys` + `Law2_ScGeom_ViscElPhys_Basic` (pair value = series combination k1 k2/(k1+k2) = Kn) |
| tangential_spring (lever contact_point) | `ks = 2 Kt` (YADE's lever is R - overlap/2) |
| dashpots | `cn = 2 beta Kn`, `cs = 2 beta Kt` |
| coulomb | `frictionAngle = phi` on discs, `wall_phi` on walls; the pair's angle from `Ip2_ViscElMat_ViscElMat_ViscElPhys.frictAngle = MatchMaker(matches = ((disc, disc, phi), (disc, wall, wall_phi), (wall, wall, wall_phi)))` (without it YADE takes min(phi1, phi2)) |
| no coulomb | `frictionAngle = 90 deg` (tan = 1.6e16: no slip) |
| gravity | `NewtonIntegrator(gravity=(0, -g, 0))`, otherwise `(0, 0, 0)`; `damping = 0` always |
| rolling_resistance (model viscous) | `ViscElMat(mR, mRtype=1)`: YADE 2023.02a computes -mR abs(Fn) w_rel (its `normalized()` result is discarded); discs mR = mu_r, walls mR so that 2/(1/mR + 1/mR_w) = wall_mu_r |
| discs (C1) | `sphere()` with `blockedDOFs = 'zXY'`, mass rho pi R^2 t and inertia m R^2/2 set explicitly |
| walls | all axis-aligned planes: `utils.wall(point, axis, sense)`; otherwise every wall a box of zero thickness (`utils.box`, `Ig2_Box_Sphere_ScGeom`: a segment's interior and end points as the reference's, planes tilted at any angle; adapters/yade_walls.py); moved kinematically through `state.vel` (and `angVel` for rotating walls) |
| servo (C11) | one PyRunner after the forces and before Newton: v = G (F_target - abs(F.n)) clipped, as ours (a box wall: along its current normal) |
| rotate (box walls) | the same PyRunner: angVel = omega, vel = omega x (P(n+1) - C), pos = P(n+1) - vel dt, so that Newton turns the box exactly by omega dt about C and the law sees omega x (X - C) at every wall point X; series angle (sum of omega dt) and torque about C |
| initial velocities | half-step v(-dt/2) from the reference's F(0) (YADE's state.vel is v(n-1/2)) |
| stages | `STAGES` from `reference_dem.stages.plan_stages` (steps, check_every, criteria, on_timeout), run by `control()`; `yade_stages.csv` logs each end; on_timeout = fail stops the run there and the reader fails it; a `crossdem-progress` line on stdout at each stage's start and end and at most once a second (adapters.external.ProgressRelay) |
| energy account | every series row: the reference's ENERGY_COLUMNS, computed by the script (adapters/yade_control.py); engine option `energy` = full / light / auto |

Refused before any file is written: cohesion, incremental normal spring, tension allowed,
lever 'radius' with a tangential spring. Frictional walls
run: the lever of a `utils.wall` is R - overlap (`Ig2_Wall_Sphere_ScGeom` puts the contact point on the
wall plane: the reference's convention wall_lever_full_overlap, which applies to such cases only), a box
wall's R - overlap/2 (the middle of the overlap, the reference's own; a rotating box's velocity and torque at
that point: convention wall_velocity_mid_overlap).
Reader (adapters/yade_reader.py): strict; half-step velocities become whole-step ones with the
forces of the same step; contact forces act on id2 (walls are id1); YADE stores only the elastic
shear force, so the script adds back the viscous part of sticking contacts, as YADE computes it.
"""
from __future__ import annotations

from pathlib import Path

from reference_dem import effects
from reference_dem.stages import plan_stages, rotating_walls

from . import yade_walls
from .external import fmt as _f, wall_axis, ExternalAdapter, Profile
from .yade_control import BOX_HELPERS, BOX_MOTIONS, NO_SERVO, SERVO, control_text
from .yade_reader import read_yade

ENERGY_MODES = ("auto", "full", "light")
# 'auto': the full account (dissipation booked by the script every step, a Python loop over the contacts)
# while the run's steps x discs stay at most this; beyond it 'light' (dissipation NaN)
FULL_ENERGY_UP_TO = 1_000_000

PRECISIONS = {"double": "yade", "longdouble": "yade-longdouble", "float128": "yade-float128",
              "mpfr150": "yade-mpfr150"}


AXIS_ALIGNED = "YADE walls are axis-aligned"


def _axis(wall) -> tuple[int, int]:
    return wall_axis(wall, "yade", AXIS_ALIGNED)


class YadeAdapter(ExternalAdapter):
    name = "yade"
    supported_effects = frozenset({"gravity", "normal_spring", "tangential_spring", "dashpots", "coulomb",
                                   "rolling_resistance"})

    wall_geometry = ("planes at any angle and segments (YADE's utils.wall for axis-aligned planes, else boxes of "
                     "zero thickness)")
    precisions = PRECISIONS
    engine_options = {**ExternalAdapter.engine_options,
                      "precision": "YADE's build: " + ", ".join(PRECISIONS) + " (default double)",
                      "energy": "the script's energy account: 'full' (dissipation booked every step), 'light' "
                                "(kinetic, spring, gravity and wall work; dissipation NaN) or 'auto' (default: "
                                f"full up to {FULL_ENERGY_UP_TO:.0e} disc-steps)"}
    # check() (ExternalAdapter): the effects' own declarations for YADE (reference_dem/effects/*.py,
    # SPEC.engines["yade"]), the stage options, the walls, all at once

    def wall_refusals(self, case) -> list[tuple[str, str]]:
        return yade_walls.refusals(case)

    def profile(self, precision: str = "double", timeout_s: float = 3600.0, energy: str = "auto", **_) -> Profile:
        from reference_dem.errors import CaseError
        from reference_dem.tables import unknown
        if precision not in PRECISIONS:
            raise CaseError("--engine-opt precision", precision, unknown("precision", precision, PRECISIONS))
        if energy not in ENERGY_MODES:           # before anything is written (run_one asks the profile first)
            raise CaseError("--engine-opt energy", energy, unknown("energy", energy, ENERGY_MODES))
        return Profile(PRECISIONS[precision], "install it with `apt-get install yade`", timeout_s=timeout_s)

    # -------------------------------------------------------------- template
    def write_input(self, case, engine_dir: Path, energy: str = "auto", **_) -> list[str]:
        (engine_dir / "script.py").write_text(script(case, energy))
        return ["-n", "-x", "script.py"]

    # -------------------------------------------------------------- reader
    def read_output(self, case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
        return read_yade(case, engine_dir, out_dir, meta)


def energy_mode(case, energy: str = "auto") -> str:
    """'full' or 'light': the energy account the script keeps (see adapters.yade_control)."""
    if energy not in ENERGY_MODES:
        from reference_dem.errors import CaseError
        from reference_dem.tables import unknown
        raise CaseError("--engine-opt energy", energy, unknown("energy", energy, ENERGY_MODES))
    if energy != "auto":
        return energy
    steps = sum(p.steps for p in plan_stages(case))
    return "full" if steps * case.particles.n <= FULL_ENERGY_UP_TO else "light"


def script(case, energy: str = "auto") -> str:
    """The YADE script for a case: deterministic text, one block per listed effect."""
    from reference_dem.engine import Simulation
    sim = Simulation(case, force_dt=True, history="reset")   # F(0) as the engine starts it (no history): v(-dt/2)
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
         f"NW = {nw}", "O.dt = DT",
         f"ENERGY = {energy_mode(case, energy)!r}   # the energy account (yade_control)", ""]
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
        phi_w = e["coulomb"].params["wall_phi_deg"]
        L += ["# coulomb: disc friction angle, and the wall's (0: frictionless, C4); the pairs' angles are set by",
              "# Ip2_ViscElMat_ViscElMat_ViscElPhys.frictAngle (a MatchMaker of the material ids), not min(phi1, phi2)",
              f"PHI = math.radians({_f(phi)})", f"PHI_W = math.radians({_f(phi_w)})"]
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
          f"density=RHO{roll.replace('MR', 'MR_W', 1)}, label='wall'))", ""]
    boxes = yade_walls.uses_boxes(case)
    ip2 = ("Ip2_ViscElMat_ViscElMat_ViscElPhys(frictAngle=MatchMaker(matches=((dmat, dmat, PHI), (dmat, wmat, PHI_W), "
           "(wmat, wmat, PHI_W))))" if "coulomb" in e else "Ip2_ViscElMat_ViscElMat_ViscElPhys()")
    if boxes:
        L += [BOX_HELPERS, *yade_walls.box_lines(case)]
    else:
        L += ["# walls (ids 0 .. NW-1): infinite, axis-aligned, moved kinematically", "WALLS = []"]
        for w in case.walls:
            axis, sense = _axis(w)
            L.append(f"WALLS.append(O.bodies.append(utils.wall(({_f(w.point[0])}, {_f(w.point[1])}, 0.0), "
                     f"axis={axis}, sense={sense}, material=wmat)))   # {w.name}")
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
            elif m.kind == "rotate":
                motions.append(f"('rotate', {_f(m.centre[0])}, {_f(m.centre[1])}, {_f(m.omega)})")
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
    L.append(control_text(boxes))
    L.append(BOX_MOTIONS if boxes else SERVO if has_servo else NO_SERVO)
    grav = "gravity=(0.0, -G_ACC, 0.0), " if "gravity" in e else ""
    # a box turning about its own position moves no bound's reference point, so the collider's stride would not
    # see it and would keep its old bound (a disc it sweeps into is missed): with rotating walls it runs every step
    stride = ", verletDist=0.0" if boxes and rotating_walls(case) else ""
    L += ["O.engines = [",
          "    ForceResetter(),",
          f"    InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_{'Box' if boxes else 'Wall'}_Aabb()]{stride}),",
          f"    InteractionLoop([Ig2_Sphere_Sphere_ScGeom(), Ig2_{'Box' if boxes else 'Wall'}_Sphere_ScGeom()],",
          f"                    [{ip2}], [Law2_ScGeom_ViscElPhys_Basic()]),",
          "    PyRunner(command='control()', iterPeriod=1, initRun=True),   # after the forces of step n, before Newton (C11)",
          f"    NewtonIntegrator({grav}damping=0.0),   # damping 0: the default 0.2 is not the model",
          "]",
          "start_stage(0)",
          "O.run(TOTAL_STEPS + 10, True)",
          "finish()", ""]
    return "\n".join(L)
