"""``crossdem compare``: run one case on several engines and judge, on the case's own content, whether they agree,
and explain every difference it finds.

Modules: ``judge`` (``compare``: the runs, every pair of the first engine against each other, the verdict),
``runs`` (running through ``adapters.run_into`` or reusing a finished run; the engine options; a batch of
independent runs through ``crossdem.executor``), ``trajectory``
(per-disc same-start divergence and its error budget: the classes), ``series`` (wall forces and positions,
energy terms, each engine's energy balance), ``events`` (per-collision restitution, tangential restitution,
rebound angle and spin of impact scenes), ``biaxial`` (the specimen curves, quantities and the ensemble of
packings), ``diagnosis`` (the reference rerun in the other engine's conventions), ``verification`` (the
contact-level suite, apart from the verdict), ``verdicts`` (a check, the case's verdict, exit codes),
``figures`` and ``page`` (the report).

Verdict: AGREE (every decisive check passes, at least one compares two engines), DIFFER (one fails), NOT
JUDGED (nothing decisive; also a case that would AGREE but lost a run). Exit status: 0 AGREE, 3 DIFFER, 4 NOT
JUDGED, 1 a run failed (the report is written with what could be judged, the lost pair's checks not judged),
2 bad input.
"""
from .biaxial import curve_rms, ensemble_test, judged_quantities
from .events import collision_events
from .judge import compare, pair_checks
from .runs import (Request, branch_results, compress_engine_output, engine_label, finished_runs, keep_read_snapshots,
                   rigid_limit_quantities, run_all, run_or_reuse, same_packing, same_run, submit)
from .trajectory import Budget, classify_divergence, divergence, trajectory
from .verdicts import EXIT_AGREE, EXIT_DISAGREE, EXIT_NOT_JUDGED, Verdict, overall
from .verification import verification, verification_cases
from reference_dem.quantities import COMPARED as QUANTITIES

__all__ = ["EXIT_AGREE", "EXIT_DISAGREE", "EXIT_NOT_JUDGED", "QUANTITIES", "Budget", "Request", "Verdict",
           "branch_results", "classify_divergence", "collision_events", "compare", "compress_engine_output",
           "curve_rms", "divergence", "engine_label", "ensemble_test", "finished_runs", "judged_quantities",
           "keep_read_snapshots", "overall", "pair_checks", "rigid_limit_quantities", "run_all", "run_or_reuse",
           "same_packing", "same_run", "submit", "trajectory", "verification", "verification_cases"]
