"""The sweep's time grid: a dt snapped to T/M and the output and check intervals scaled with it.

T = gcd(series_every, snapshot_every, check_every) x the case's dt. A dt of T/M (M integer) with every
interval in steps scaled by M / g samples the series, the snapshots and the stop criteria at the same
times for every dt, so runs at different dt are compared at the same instants. A platen speed x factor
divides the durations and the intervals by the factor, so every speed samples the same strains.
"""
from __future__ import annotations

import math
from fractions import Fraction


def time_unit(raw: dict) -> tuple[int, float]:
    """(g, T): g = gcd of the output and check intervals in steps of the (branch) case, T = g dt."""
    g = int(raw.get("output", {}).get("series_every", 100))
    snap = int(raw.get("output", {}).get("snapshot_every", 0))
    if snap:
        g = math.gcd(g, snap)
    for st in raw["stages"]:
        if st.get("until"):
            g = math.gcd(g, int(st.get("check_every", 1)))
    return g, g * float(raw["time"]["dt"])


def grid_dt(raw: dict, M: int) -> float:
    """T/M exactly (as the nearest float)."""
    g, _ = time_unit(raw)
    return float(Fraction(float(raw["time"]["dt"])) * Fraction(g, M))


def snap_dt(raw: dict, dt: float) -> tuple[float, int]:
    """The largest T/M not above dt (M integer): (dt, M); T/M = the case's dt exactly when M = g."""
    g, T = time_unit(raw)
    M = max(1, math.ceil(T / dt * (1 - 1e-9)))
    return grid_dt(raw, M), M


def timing_overrides(raw: dict, M: int, factor: float) -> dict:
    """Overrides of a (branch) case for dt = T/M and the platen speed x factor: output and check intervals
    in steps so that they keep their times (dt) and their strains (speed), durations / factor."""
    g, T = time_unit(raw)
    scale = Fraction(M, g) / Fraction(factor).limit_denominator(1 << 20)
    out = raw.get("output", {})

    def steps(n: int) -> int:
        return max(1, int(round(n * scale)))
    ov = {"time.dt": grid_dt(raw, M), "output.series_every": steps(int(out.get("series_every", 100)))}
    if int(out.get("snapshot_every", 0)):
        ov["output.snapshot_every"] = steps(int(out["snapshot_every"]))
    for st in raw["stages"]:
        name = st["name"]
        if st.get("until"):
            ov[f"stages.{name}.check_every"] = steps(int(st.get("check_every", 1)))
        if factor != 1.0:
            ov[f"stages.{name}.duration"] = float(st["duration"]) / factor
            for wname, m in st.get("walls", {}).items():
                if m.get("motion") == "velocity":
                    ov[f"stages.{name}.walls.{wname}.velocity"] = [v * factor for v in m["velocity"]]
    return ov


def platen_speed(raw: dict) -> float:
    """The speed of the first prescribed-velocity wall of the (branch) stages."""
    for st in raw["stages"]:
        for m in st.get("walls", {}).values():
            if m.get("motion") == "velocity":
                return float(math.hypot(*m["velocity"]))
    return float("nan")
