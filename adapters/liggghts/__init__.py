"""LIGGGHTS-PUBLIC 3.8.0 (Debian package ``liggghts``): template, profile and reader.

Template (pure text, no subprocess): a case becomes one deterministic input deck ``in.deck``, a
data file ``discs.data`` and one STL mesh per wall (in strips). Profile: ``liggghts -echo screen
-in in.deck`` serially or under ``mpirun -np N`` (``--engine-opt np=N``; across machines also
``--engine-opt hostfile=FILE``: ``mpirun --hostfile FILE``), unbuffered. Mapping (the
same table is in ARCHITECTURE.md; facts from ../shared/docs/notes/engines-yade-liggghts.md and
the LIGGGHTS-PUBLIC sources):

| case | LIGGGHTS |
|---|---|
| 2D discs (C1) | `dimension 2`, `boundary f f p`, `fix enforce2d`; `read_data` with density rho t (LIGGGHTS' 2D mass is pi r^2 density); `fix nve/sphere` uses I = m r^2 / 2 in 2D |
| normal_spring (total, clip) | `pair_style gran model hooke/stiffness tangential history absolute_damping on limitForce on`, `kn` per type pair (1 disc, 2 wall) |
| normal_spring tension = allow | `limitForce off` (only without coulomb: LIGGGHTS' cap uses abs(Fn)) |
| tangential_spring (lever contact_point) | `kt` per type pair; LIGGGHTS' lever is R - overlap/2 for pairs and walls |
| dashpots | `gamman_abs = beta Kn`, `gammat_abs = beta Kt` (tangential dashpot only while sticking, as C9) |
| coulomb | `coefficientFriction` tan(phi) disc-disc, tan(wall_phi) disc-wall |
| gravity | `fix gravity g vector 0 -1 0`, only if listed |
| rolling_resistance (CDT) | `rolling_friction cdt`, `coefficientRollingFriction` mu_r disc-disc, wall_mu_r disc-wall (|Fn| = Kn delta, R_eff = R1 R2/(R1+R2), walls R - overlap/2) |
| walls (planes at any angle, segments; walls.py) | STL strips along z: an axis-aligned plane spans the fixed box (today's meshes), a tilted plane is clipped to the box shrunk by its travel, a segment runs from end to end (a disc beyond an end touches the end edge at the end point); `fix mesh/surface/stress`, all in one `fix wall/gran` |
| fixed / velocity walls | `fix move/mesh linear/variable` (a segment in any direction, a plane along its normal), velocities from index-style lists advanced by `next` per stage |
| rotating segments | `fix move/mesh rotate/variable origin c axis 0 0 1 omega v_om` (omega from an index-style list per stage); reference point on the end farther from the centre (it turns with the mesh): A(t), the angle and the torque about the centre f_w[6] + (p_ref - c) x F from it |
| servo wall (C11) | `fix mesh/surface/stress/servo`, axis = wall normal, target_val F_t, vel_max v_max, kp = G F_t / v_max (LIGGGHTS: v = vel_max kp (F_t - abs(F))/F_t) |
| velocity / rest stage of a servo wall | the same servo with target 2^996 and kp = abs(v) / vel_max (exact); at rest kp 0 |
| stages, stop criteria | generated from `reference_dem.stages.plan_stages`: `run N pre no post no` in chunks up to the next check, snapshot or series row; equal-style variables and `if ... jump`; `lig_stages.csv` logs each end (reason 1: criteria met); on_timeout = fail jumps past the later stages and the reader fails the run |
| start (C10) | one step early, from x(-dt) = x(0) - dt v(-dt/2): LIGGGHTS' first step lands on x(0) and evaluates F(0) exactly as the reference |

Refused before any file is written: cohesion, incremental normal spring, tension 'allow' with a
slip law, lever 'radius' with a tangential spring, a tangential spring without a slip law when
the normal force can be clipped to zero (LIGGGHTS caps at mu abs(Fn) even for a huge mu),
infinite planes that move along themselves (meshes must stay inside the box), a wall that rotates and translates
(or is a servo), several rotation centres on one wall, a servo wall's velocity stage off its normal,
a servo target that changes during the run (LIGGGHTS' gain is relative to the target), several
servo v_max on one wall or a faster velocity stage (vel_max is read at set-up only), wall speeds
of skin / (2 dt) or more.

Differences that remain (measured in tests/test_liggghts.py): LIGGGHTS projects the shear
displacement onto the new tangent plane where the reference turns it exactly (O(dtheta^2) per
step); after a stage change a servo-mesh wall follows its new motion one step late (LIGGGHTS
computes a servo's velocity at the end of a step, before the stage check); the rotation angle
theta is not integrated (NaN); LIGGGHTS reports no dissipation, so d_dashpot, d_slip, d_break (and the
balance error) are NaN where the case dissipates (energy.py: every other term of the reference's account is
in every series row).

Reader: LIGGGHTS' own output (rows printed at the chunk ends, ``write_dump`` snapshots) into the
common format. The local computes recompute forces at the end of the step with the whole-step
velocities, so the reader rebuilds each contact force as LIGGGHTS applied it: the overlap and the
shear history as dumped, the half-step velocities v(n-1/2) = v(n) - dt f(n) / 2m of both bodies,
the wall's velocity in that step (fixed walls 0, moved walls their stage velocity, servo walls
from a two-step window of their position). It is strict (strict.py): every raw file whole, every row parsed
and finite, every stage, series row, snapshot and dump frame where the schedule of ``plan_stages`` puts it,
every disc in every particle frame, and the done marker ``lig_done.txt`` holding what the deck wrote at its
end (tag, step, time, atoms, stage); anything else is a ResultError naming the file and what is wrong.
"""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

from reference_dem.errors import CaseError, EngineMissingError

from ..external import ExternalAdapter, Profile
from . import walls as meshes
from .deck import HUGE_TARGET, deck, start_state
from .walls import STRIP_DIAMETERS
from .reader import VERSION_PREFIX, read_liggghts

__all__ = ["HUGE_TARGET", "STRIP_DIAMETERS", "LiggghtsAdapter", "LiggghtsProfile", "deck", "read_liggghts",
           "start_state"]


# ----------------------------------------------------------------------------- profile
class LiggghtsProfile(Profile):
    """``liggghts`` serially, or under ``mpirun -np N``; output unbuffered (an MPI abort swallows buffered text)."""

    def __init__(self, np_ranks: int = 1, timeout_s: float = 3600.0, hostfile: str | None = None):
        prefix, env = [], {}
        self.np, self.hostfile = np_ranks, hostfile
        if np_ranks > 1 or hostfile:
            prefix = ["mpirun", "-np", str(np_ranks)]
            if hostfile:                    # the ranks spread over the machines it names (slots each)
                prefix[1:1] = ["--hostfile", hostfile]
            if hasattr(os, "geteuid") and os.geteuid() == 0:
                prefix.insert(1, "--allow-run-as-root")
            if np_ranks > (os.cpu_count() or 1):
                prefix.insert(1, "--oversubscribe")
            env = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
                   "OMPI_MCA_btl_vader_single_copy_mechanism": "none"}
        if shutil.which("stdbuf"):
            prefix += ["stdbuf", "-o0", "-e0"]
        super().__init__("liggghts", "install it with `apt-get install liggghts`", prefix=prefix, env=env,
                         timeout_s=timeout_s)

    def which(self) -> str:
        path = super().which()
        if (self.np > 1 or self.hostfile) and shutil.which("mpirun") is None:
            raise EngineMissingError("executable 'mpirun' not found on PATH (needed for np > 1 and hostfile): "
                                     "install it with "
                                     "`apt-get install openmpi-bin`")
        return path

    def version(self, args=("-log", "none", "-h")) -> str:
        text = Profile.version(self, args)          # -log none: no log.liggghts in the caller's directory
        return text if text.startswith(VERSION_PREFIX) else f"unknown ({text[:80]})"


# ----------------------------------------------------------------------------- adapter
class LiggghtsAdapter(ExternalAdapter):
    name = "liggghts"
    supported_effects = frozenset({"gravity", "normal_spring", "tangential_spring", "dashpots", "coulomb",
                                   "rolling_resistance"})
    unsupported_stage_options = {
        "walls.servo.target_scale": "LIGGGHTS' servo gain is relative to its target (v = vel_max kp (F_t - |F|)/F_t), "
                                    "so a target that changes during the run cannot keep the gain G of C11"}
    wall_geometry = ("planes at any angle (STL strips clipped to the box, moving along their normal) and segments "
                     "(strips from end to end), fixed, moving in any direction, servo along the normal, rotating")
    engine_options = {**ExternalAdapter.engine_options, "np": "MPI ranks: mpirun -np N (default 1: serial)",
                      "hostfile": "an MPI hostfile (lines 'HOST slots=K'): mpirun --hostfile FILE -np N spreads the "
                                  "ranks over those machines (each needs liggghts at the same path)"}
    mpi = ("np", "mpirun")

    def _branch_cases(self, case):
        """The cases LIGGGHTS runs of a case with branches: each branch (the main stages are the reference's,
        ExternalAdapter.run); None for a case it runs whole."""
        if not (case.branches and self.prepare_with_reference):
            return None
        from reference_dem.case import branch_case, state_of_case
        return {b.name: branch_case(case, b, state_of_case(case)) for b in case.branches}

    def refusals(self, case) -> list[tuple[str, str]]:
        """Every reason of ``ExternalAdapter.refusals``, for each branch of a case with branches (the branches
        that share a reason are named together)."""
        branches = self._branch_cases(case)
        if branches is None:
            return super().refusals(case)
        where: dict[tuple[str, str], list[str]] = {}
        for name, bc in branches.items():
            for reason in self.refusals(bc):
                where.setdefault(reason, []).append(name)
        return [(f"{what} (branch {', '.join(names)})", why) for (what, why), names in where.items()]

    check_options = ("protocol",)      # engine options check() needs (api.engine_ready passes them)

    def check(self, case, protocol: str = "reference") -> None:
        # the effects' own declarations for LIGGGHTS (reference_dem/effects/*.py, SPEC.engines["liggghts"]), the
        # stage options, the walls, all at once (ExternalAdapter.check), for each case LIGGGHTS runs: each branch,
        # and with protocol = 'engine' the preparation stages too (refused here, before anything is written)
        branches = self._branch_cases(case)
        runs = list(branches.values()) if branches is not None else [case]
        if branches is not None and protocol == "engine":
            import json
            from reference_dem.case import case_from_dict
            raw = {k: v for k, v in dict(case.raw).items() if k not in ("branches", "compare")}
            runs.insert(0, case_from_dict(json.loads(json.dumps(raw, default=list)), source=case.source))
        for bc in runs:
            super().check(bc)

    def run(self, case, out_dir, protocol: str = "reference", **options) -> dict:
        self.check(case, protocol)          # the preparation of protocol = 'engine' included, before any file
        return super().run(case, out_dir, protocol=protocol, **options)

    def wall_refusals(self, case) -> list[tuple[str, str]]:
        return meshes.refusals(case)

    def stage_refusals(self, case) -> list[tuple[str, str]]:
        """Wall motions LIGGGHTS' meshes cannot follow, every one of them (ExternalAdapter.check names all)."""
        out = []
        vlim = case.skin / (2.0 * case.dt)
        for w in case.walls:
            servo = [st.walls[w.name] for st in case.stages if st.walls[w.name].kind == "servo"]
            if servo:
                vmaxes = {m.v_max for m in servo}
                if len(vmaxes) > 1:
                    out.append((f"wall '{w.name}' servo v_max {sorted(vmaxes)}",
                                "LIGGGHTS reads a servo's vel_max only at set-up: all servo stages of a wall need the "
                                "same v_max"))
                for st in case.stages:
                    m = st.walls[w.name]
                    if m.kind == "velocity" and math.hypot(*m.velocity) > servo[0].v_max:
                        out.append((f"wall '{w.name}' velocity {list(m.velocity)} in stage '{st.name}'",
                                    f"a servo wall moves at most at its servo v_max {servo[0].v_max:g} m/s in "
                                    "LIGGGHTS"))
        for st in case.stages:
            for w in case.walls:
                speed = meshes.speed(w, st.walls[w.name])      # planes moving along themselves: wall_refusals
                if speed >= vlim:
                    out.append((f"wall '{w.name}' speed {speed:g} m/s in stage '{st.name}'",
                                f"LIGGGHTS needs wall speeds below skin/(2 dt) = {vlim:g} m/s (raise neighbours.skin)"))
        return out

    def profile(self, np: int | str = 1, timeout_s: float = 3600.0, hostfile: str | None = None, **_) -> Profile:
        try:
            n = int(np)
        except (TypeError, ValueError):
            raise CaseError("--engine-opt np", np, "a whole number of MPI ranks >= 1") from None
        if n < 1 or float(np) != n:
            raise CaseError("--engine-opt np", np, "a whole number of MPI ranks >= 1")
        if hostfile is not None:        # absolute: the engine runs in its own directory
            path = Path(str(hostfile)).expanduser()
            if not path.is_file():
                raise CaseError("--engine-opt hostfile", hostfile, "an existing MPI hostfile (lines 'HOST slots=K')")
            hostfile = str(path.resolve())
        return LiggghtsProfile(n, timeout_s=float(timeout_s), hostfile=hostfile)

    # -------------------------------------------------------------- template
    def write_input(self, case, engine_dir: Path, **_) -> list[str]:
        for name, text in deck(case).items():
            (engine_dir / name).write_text(text)
        return ["-echo", "screen", "-in", "in.deck", "-log", "log.liggghts"]

    # -------------------------------------------------------------- reader
    def read_output(self, case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
        return read_liggghts(case, engine_dir, out_dir, meta)

