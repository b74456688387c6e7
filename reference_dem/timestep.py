"""Time-step guard: an estimate of the critical step of the leapfrog scheme for the scene.

For one contact mode of stiffness k, effective mass m_e and Rayleigh damping (c = beta k), the
lagged-dashpot leapfrog of C10 is stable for dt < (2/w) (sqrt(1 + z^2) - z), w = sqrt(k/m_e),
z = beta w / 2 (from the characteristic polynomial of the scheme; z = 0 gives 2/w, the paper's
``dt < 2 sqrt(M/Kn)`` with M the effective mass). Modes checked, each for the lightest bodies:
disc-disc normal (m_e = m1 m2/(m1 + m2)), disc-wall normal (m_e = m), and, when a tangential
spring is listed, the tangential modes with rotation (m_e = m_pair/3 for discs, I = m R^2/2).
This is a single-contact estimate: a disc held by several contacts has a higher frequency, so
it is an upper bound on the safe step, not a guarantee.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import TimeStepError


def _damped(k: float, m_e: float, beta: float) -> float:
    w = math.sqrt(k / m_e)
    z = 0.5 * beta * w
    return 2.0 / w * (math.sqrt(1.0 + z * z) - z)


def critical_step(case) -> tuple[float, str]:
    """(dt_crit, which mode sets it)."""
    m = np.sort(case.mass())
    kn = case.param("normal_spring", "kn")
    beta = case.param("dashpots", "beta") if case.has("dashpots") else 0.0
    modes = []
    if len(m) >= 2:
        modes.append(("disc-disc normal", kn, m[0] * m[1] / (m[0] + m[1])))
    if case.walls:
        modes.append(("disc-wall normal", kn, m[0]))
    if case.has("tangential_spring"):
        kt = case.param("tangential_spring", "kt")
        if len(m) >= 2:
            modes.append(("disc-disc tangential", kt, m[0] * m[1] / (m[0] + m[1]) / 3.0))
        from .assemble import plan
        if case.walls and plan(case).wall_tangential:
            modes.append(("disc-wall tangential", kt, m[0] / 3.0))
    if not modes:
        return math.inf, "no contact possible"
    best = min(((_damped(k, me, beta), name) for name, k, me in modes), key=lambda t: t[0])
    return best[0], f"{best[1]} mode of the lightest bodies, beta = {beta:g} s"


def check_time_step(case, force: bool = False) -> float:
    """Return dt_crit; raise TimeStepError if case.dt exceeds it and neither the case nor the caller forces."""
    dt_crit, detail = critical_step(case)
    if case.dt > dt_crit and not (force or case.force_dt):
        raise TimeStepError(case.dt, dt_crit, detail)
    return dt_crit
