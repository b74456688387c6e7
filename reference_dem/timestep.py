"""Time-step guard: an estimate of the critical step of the leapfrog scheme for the scene.

For one contact mode of stiffness k, effective mass m_e and Rayleigh damping (c = beta k), the
lagged-dashpot leapfrog of C10 is stable for dt < (2/w) (sqrt(1 + z^2) - z), w = sqrt(k/m_e),
z = beta w / 2 (from the characteristic polynomial of the scheme; z = 0 gives 2/w, the paper's
``dt < 2 sqrt(M/Kn)`` with M the effective mass). The modes are those the listed effects declare
(``stiffness_modes`` of an effect module, each for the lightest bodies): the normal spring's
disc-disc (m_e = m1 m2/(m1 + m2)) and disc-wall (m_e = m) modes, the tangential spring's modes with
rotation (m_e = m_pair/3 for discs, I = m R^2/2); the dashpots give beta; coulomb, cohesion, gravity
and rolling resistance (a constant torque) add no stiffness.
A disc held by several contacts vibrates faster than one pair. For a scene that can pack (three
discs or more, or a disc with two walls or more) every stiffness is multiplied by the packing
factor PACKING = 3: the highest mode of a triangular (close-packed) lattice of equal discs with
normal springs k has w^2 = 6 k/m, three times the 2 k/m of a single pair (at the M point of the
Brillouin zone four of the six neighbours move in antiphase). Measured on the 46-disc biaxial
test (crossdem sweep, tests/test_stability.py) the true limit is about 0.6 of the single-contact
estimate, i.e. 1/sqrt(3). A packing with more than six contacts on a disc can still be faster.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import TimeStepError


def _damped(k: float, m_e: float, beta: float) -> float:
    w = math.sqrt(k / m_e)
    z = 0.5 * beta * w
    return 2.0 / w * (math.sqrt(1.0 + z * z) - z)


PACKING = 3.0


def critical_step(case) -> tuple[float, str]:
    """(dt_crit, which mode sets it)."""
    from .assemble import plan
    from .effects import MODULES
    m = np.sort(case.mass())
    packs = case.particles.n >= 3 or len(case.walls) >= 2
    c = PACKING if packs else 1.0
    beta = case.param("dashpots", "beta") if case.has("dashpots") else 0.0
    pl = plan(case)
    modes = []
    for name, _ in pl.active:
        stiffness_modes = getattr(MODULES[name], "stiffness_modes", None)
        if stiffness_modes is not None:
            modes += stiffness_modes(case, m, pl.wall_tangential)
    if not modes:
        return math.inf, "no contact possible"
    best = min(((_damped(c * k, me, beta), name) for name, k, me in modes), key=lambda t: t[0])
    where = f", x{c:g} stiffness for a packing" if packs else ""
    return best[0], f"{best[1]} mode of the lightest bodies{where}, beta = {beta:g} s"


def check_time_step(case, force: bool = False) -> float:
    """Return dt_crit; raise TimeStepError if case.dt exceeds it and neither the case nor the caller forces."""
    dt_crit, detail = critical_step(case)
    if case.dt > dt_crit and not (force or case.force_dt):
        raise TimeStepError(case.dt, dt_crit, detail)
    return dt_crit
