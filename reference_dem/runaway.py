"""Blow-ups of the reference engine, caught at every series row while it runs (``Simulation.check_runaway``).

Three checks of the energy account ``Simulation.energies()``, each raising EngineFailedError with one line
that names the step and the disc with the largest kinetic energy (a non-finite one first):

1. a non-finite term (a disc with vx = 1e307 has e_kin = inf and a NaN balance error at step 0);
2. the account's error above everything the run was given (initial energy, work of gravity and walls,
   all dissipation) plus a floor, the spring energy of an overlap of 1 % of r_min on every disc (so
   that the onset error of the first contacts in a scene that starts at rest is not taken for one);
3. energy created beyond the completion contract's bound (``completion.energy_problem``, the same bound
   ``completion.verify`` applies to the written series of every engine): E - E_0 - W_gravity - W_walls,
   the balance error E - E_0 - W + D, each dissipation term >= -tol, tol = BOUND_REL x the running
   maximum of ``Simulation.energy_scale`` + the same floor. It catches what check 2 lets through: the
   two-disc impact forced at dt = 1e-3 gains 4 x its energy with a dashpot "dissipating" -3e-3 J, which
   check 2 counts as energy given.
"""
from __future__ import annotations

import numpy as np

from . import assemble as asm
from . import completion
from .errors import EngineFailedError

TERMS = ("e_kin_trans", "e_kin_rot", "e_spring_n", "e_spring_t", "w_gravity", "w_walls", "d_dashpot", "d_slip",
         "d_break", "e_total")


def hottest_disc(sim) -> tuple[int, float]:
    """The disc with the largest kinetic energy (a non-finite one first) and that energy."""
    v, w = sim.whole_step_velocity()
    with np.errstate(over="ignore", invalid="ignore"):
        ke = 0.5 * sim.mass * np.sum(v * v, axis=1) + 0.5 * sim.inertia * w * w
    ke = np.where(np.isnan(ke), np.inf, ke)
    k = int(np.argmax(ke))
    return k, float(ke[k])


def floor(sim) -> float:
    """The spring energy of an overlap of completion.FLOOR_OVERLAP x r_min on every disc."""
    return 0.5 * sim.p[asm.P_KN] * (completion.FLOOR_OVERLAP * float(sim.rad.min())) ** 2 * sim.n


def check(sim, e: dict) -> None:
    """The three checks of the module's docstring on the account ``e`` at the engine's step."""
    err = e.get("e_balance_error", 0.0)
    bad = [c for c in TERMS if not np.isfinite(e[c])] + ([] if np.isfinite(err) else ["e_balance_error"])
    if bad:
        k, ke = hottest_disc(sim)
        v, w = sim.whole_step_velocity()
        raise EngineFailedError(
            f"non-finite energy at step {sim.step} (t = {sim.t:.6g} s): {bad[0]} = {float(e.get(bad[0], err))!r}; disc {k} "
            f"carries {ke:.3g} J of kinetic energy (v = ({v[k, 0]:.3g}, {v[k, 1]:.3g}) m/s, omega = {w[k]:.3g} "
            "rad/s): the run blew up")
    given = (abs(sim.e0) + abs(e["w_gravity"]) + abs(e["w_walls"]) + abs(e["d_dashpot"]) + abs(e["d_slip"])
             + abs(e["d_break"]))
    low = floor(sim)
    if abs(err) > sim.RUNAWAY * given + low:
        k, ke = hottest_disc(sim)
        raise EngineFailedError(
            f"energy runaway at step {sim.step} (t = {sim.t:.6g} s): the energy account's error {err:.3g} J exceeds "
            f"all the energy the run was given ({given:.3g} J); disc {k} carries {ke:.3g} J of kinetic energy: the "
            "integration is unstable, the run blew up (lower time.dt)")
    scale = max(getattr(sim, "energy_scale_max", 0.0), sim.energy_scale(e))
    sim.energy_scale_max = scale
    created = e["e_total"] - sim.e0 - e["w_gravity"] - e["w_walls"]
    found = completion.energy_problem(created, err, {c: e[c] for c in ("d_dashpot", "d_slip", "d_break")}, scale, low)
    if found is not None:
        what, amount, tol = found
        k, ke = hottest_disc(sim)
        raise EngineFailedError(
            f"energy runaway at step {sim.step} (t = {sim.t:.6g} s): {what} = {amount:.3g} J exceeds the bound "
            f"{tol:.3g} J ({completion.BOUND_REL:g} x the run's energy scale {scale:.3g} J + floor {low:.3g} J); "
            f"disc {k} carries {ke:.3g} J of kinetic energy: the integration is unstable, the run blew up "
            "(lower time.dt)")
