"""``crossdem sweep``: what accuracy costs in time, per axis and engine, with a Pareto report.

One axis at a time is varied, the others held at the case's values:

| axis | what varies | how | error against |
|---|---|---|---|
| ``dt`` | time step of the branch | fractions of the guard's critical step up to it, and the case's dt x 2^-k, snapped to T/M (``timegrid``) | the smallest dt |
| ``rate`` | platen speed of the branch (reported as inertial number) | the case's speed x factors; duration and output intervals scale with 1/factor, so every run samples the same strains | the slowest speed |
| ``count`` | number of discs (an ensemble of seeds at each) | the box, forces, energies scaled so the protocol stays the same (``scale_raw``) | the ensemble's own standard error |
| ``form`` | normal force total vs incremental (C8), reference only | whole protocol in one run, an ensemble of seeds (a saved state carries no normal-force history) | the total form (C8) |
| ``precision`` | YADE double / longdouble / float128 / mpfr150 | a short branch run (to ``precision_strain``) | mpfr150 |

The dt, rate and precision axes run the branch from one saved initial state, prepared once by the
reference engine at the case's dt (every engine starts from it, as in ``compare``), so what they
measure is the branch's error alone, not a different packing. Wall time: the run's ``meta.json``
(``execution.run_time``; for the count axis plus the member's own preparation).

Modules, in the order a sweep uses them: ``axes`` (one ``Axis`` class per axis: options, points,
analysis, figure, report section), ``timegrid`` (dt on T/M), ``plan`` (``make_plan``: the points),
``execution`` (resumable runs), ``analysis`` (quantities, errors, Pareto front, observed order),
``figures``, ``markdown``, ``report`` (``write_report``: the files), ``cli`` (``sweep``, the subcommand).
"""
from .analysis import WITHIN, measure_point, observed_order, pareto
from . import axes
from .axes import Axis, continuous_raw, scale_raw
from .cli import add_parser, cli_sweep, sweep
from .execution import execute_point, point_done, run_sweep
from .plan import Plan, Point, Prep, make_plan
from .report import analyse, machine, write_report
from .timegrid import snap_dt, time_unit, timing_overrides

__all__ = ["Axis", "Plan", "Point", "Prep", "WITHIN", "add_parser",
           "analyse", "axes", "cli_sweep", "continuous_raw", "execute_point", "machine", "make_plan", "measure_point",
           "observed_order", "pareto", "point_done", "run_sweep", "scale_raw", "snap_dt", "sweep",
           "time_unit", "timing_overrides", "write_report"]
