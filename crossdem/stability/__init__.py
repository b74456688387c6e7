"""Hard cases (``cases/hard/*.toml``): which engine stays numerically stable where.

``crossdem stability --out DIR [--suite cases/hard] [--engines reference,yade,liggghts]`` runs every
hard case on every engine and writes ``DIR/stability.csv``, ``.md``, ``.json`` and ``.png``: one cell
per case and engine,

- ``stable``: it ran and the case's pass criterion holds;
- ``refused``: refused before anything ran, with the reason (the time-step guard, an effect the
  engine cannot represent, bad input);
- ``failed``: the engine stopped (blow-up detected, crash) or it finished but the criterion does
  not hold (then the cell says the run was written as 'complete' all the same), with the figures;
- ``missing``: the engine is not installed.

Each case file states its criterion in its description; each criterion is one ``Check`` subclass
(``checks/``), registered in ``CHECKS[<case name>]``. A cell's ``passed`` says whether the engine met
the criterion (None: the engine did not run the case, e.g. an effect it cannot represent). The
checks read the common result format only (``diagnostics``), so every engine is judged alike; the
reference gets extra checks that need its state arrays (replay step by step, injected NaN).

The harness applies the time-step guard to every engine (it is the harness's guard, not the
engine's). An external engine's instability is a finding recorded in the table, not a failure of
the command: the exit status of ``crossdem stability`` is 1 only when the reference fails a
criterion. The engine columns come from ``adapters.ENGINES`` at run time.

Modules: ``verdict`` (Verdict, Attempt), ``context`` (running one case on one engine),
``diagnostics`` (measurements on the common format), ``checks`` (one class per case, by theme),
``suite`` (the case directory, the run of every cell), ``table`` (csv / json / md / png).
"""
from .checks import CHECKS, Check, Judge
from .context import Context, StepProgress, memory_cap
from .diagnostics import (balance, box_clearance, centre_inside, ended_by_criteria, kinetic, nonfinite_data,
                          overlaps, snapshot_energy, stage_steps, wall_geometry, wall_points)
from .suite import case_name, description, exit_status, run_one, run_suite, suite_cases
from .table import write_table
from .verdict import Attempt, Verdict, parse_failure, short

__all__ = ["Attempt", "CHECKS", "Check", "Context", "Judge", "StepProgress", "Verdict", "balance", "box_clearance",
           "case_name", "centre_inside", "description", "ended_by_criteria", "exit_status", "kinetic", "memory_cap",
           "nonfinite_data", "overlaps", "parse_failure", "run_one", "run_suite", "short", "snapshot_energy",
           "stage_steps", "suite_cases", "wall_geometry", "wall_points", "write_table"]
