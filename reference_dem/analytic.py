"""Closed-form answers for the contact-level verification cases (verification-benchmarks.md 1.3).

``normal_impact(m_star, kn, cn, v0, clip)`` gives restitution and contact duration of the linear
spring-dashpot head-on impact: with tension allowed, e = exp(-pi z / sqrt(1 - z^2)) and the
duration pi / wd; with the tension clip of C9 the force Kn d + Cn d' reaches zero at t* while the
overlap d > 0, after which the bodies part at d'(t*): e = -d'(t*)/v0, duration t* + d(t*)/(-d'(t*)).
``resting_overlap(m, g, kn)`` = m g / Kn.
"""
from __future__ import annotations

import math


def normal_impact(m_star: float, kn: float, cn: float, v0: float, clip: bool = True) -> tuple[float, float]:
    w0 = math.sqrt(kn / m_star)
    z = cn / (2.0 * math.sqrt(kn * m_star))
    if z >= 1.0:
        raise ValueError(f"damping ratio {z:.3g} >= 1: no rebound")
    wd = w0 * math.sqrt(1.0 - z * z)
    if not clip or cn == 0.0:
        return math.exp(-math.pi * z / math.sqrt(1.0 - z * z)), math.pi / wd

    def d(t):
        return v0 / wd * math.exp(-z * w0 * t) * math.sin(wd * t)

    def rate(t):
        return v0 / wd * math.exp(-z * w0 * t) * (wd * math.cos(wd * t) - z * w0 * math.sin(wd * t))

    lo, hi = 0.0, math.pi / wd                        # kn d + cn d' goes from cn v0 > 0 to < 0: bisect
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if kn * d(mid) + cn * rate(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    t_star = 0.5 * (lo + hi)
    return -rate(t_star) / v0, t_star + d(t_star) / (-rate(t_star))


def resting_overlap(m: float, g: float, kn: float) -> float:
    return m * g / kn
