"""The rate axis: the branch's platen speed (reported as inertial number); error against the slowest."""
from __future__ import annotations

from ..timegrid import snap_dt, timing_overrides
from .base import Axis, number_label


def parse_floats(text: str | None) -> list[float] | None:
    return [float(x) for x in text.split(",") if x.strip()] if text else None


class Rate(Axis):
    """Platen speed of the branch: the case's speed x factors; durations and output intervals scale with
    1/factor, so every run samples the same strains. Converged: the slowest speed (at the axis's dt)."""
    name = "rate"
    FACTORS = [10.0, 5.0, 2.0, 1.0, 0.5, 0.25, 0.125, 0.0625]    # x the case's platen speed
    options = {"rate_values": None, "rate_dt": None}
    xlabel, xquantity = "inertial number I (median over the compression)", "inertial_number"
    columns = ("speed", "inertial_number")

    def add_arguments(self, parser) -> None:
        parser.add_argument("--values-rate", default=None,
                            help="platen speeds in m/s (default: the case's speed x 10, 5, 2, 1, 1/2, ..., 1/16)")
        parser.add_argument("--rate-dt", type=float, default=None, help="the dt of the rate axis (default: the case's)")

    def plan_options(self, args) -> dict:
        return {"rate_values": args.values_rate, "rate_dt": args.rate_dt}

    def points(self, base, engines, rate_values=None, rate_dt=None) -> list:
        braw = base.branch_raw
        v0 = base.settings["platen_speed_case"]
        speeds = sorted(set(parse_floats(rate_values) or [v0 * f for f in self.FACTORS]), reverse=True)
        dt_r, M = snap_dt(braw, rate_dt or base.dt_case)
        pts = [base.point(self.name, eng, f"v{number_label(v)}", base.prep(), timing_overrides(braw, M, v / v0),
                          {"speed": v, "rate_factor": v / v0, "dt": dt_r})
               for eng in engines for v in speeds]
        base.settings.update(rate_speeds=speeds, rate_dt=dt_r)
        return pts

    def fineness(self, g) -> list:
        return list(g["speed"].sort_values(kind="stable").index)

    def setting_text(self, row) -> str:
        return f"platen {row.speed:.4g} m/s, I = {row.inertial_number:.2e}"

    def short_label(self, label: str) -> str:
        return label.removeprefix("v")

    def describe(self, plan, an) -> list[str]:
        s = plan.settings
        return [f"Platen speed of the branch at dt = {s.get('rate_dt', s['dt_case']):g} s; durations and output "
                "intervals scale with 1/speed, so every run samples the same strains. Error against the slowest "
                "speed of the same engine.", ""]
