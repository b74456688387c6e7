"""``crossdem sweep``: the whole sweep as a function (``sweep``) and as a subcommand (``add_parser``,
``cli_sweep``); each axis adds its own options (``Axis.add_arguments``)."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

from . import axes as registry
from .execution import run_sweep
from .plan import make_plan
from .report import write_report


def sweep(case_path, out, overrides=(), log=print, callback=None, quiet=False, force_dt=False, jobs=1,
          scheduler=None, **plan_options) -> dict:
    """Plan, run (resuming) and report a sweep: {'plan', 'results', 'df', 'analysis', 'figures'}. ``jobs`` runs
    at once on this machine (1: one after the other, in this process), or on the workers of ``scheduler``
    (an address, or 'local': a LocalCluster), through ``crossdem.executor``."""
    plan = make_plan(case_path, overrides, **plan_options)
    out = Path(out)
    results = run_sweep(plan, out, log=log, callback=callback, quiet=quiet, force_dt=force_dt, jobs=jobs,
                        scheduler=scheduler)
    rep = write_report(plan, results, out)
    log(f"report: {out / 'sweep.md'}, {out / 'sweep.csv'}, {', '.join(rep['figures'])}")
    return {"plan": plan, "results": results, **rep}


def add_parser(sub) -> None:
    """The ``crossdem sweep`` subcommand (called by crossdem.cli)."""
    sw = sub.add_parser(
        "sweep", help="what accuracy costs in time: sweep dt, loading rate, particle count, normal-force form, "
                      "precision; Pareto report",
        description="Vary one setting at a time (time step, platen speed, disc count with an ensemble of seeds, "
                    "normal-force form, YADE precision) on the branch of a biaxial case, measure the comparison's "
                    "quantities against the converged run of the same engine and the wall time, and write "
                    "sweep.md, sweep.csv, recommendations.csv and sweep_<axis>.png to --out. Interrupt at any time "
                    "(Ctrl-C) and rerun the same command to resume: finished points are reused, unfinished ones run "
                    "again. The runs go through one executor: --jobs N at once on this machine, or the workers of "
                    "--scheduler. Exit status 0: done; 1: some point failed (or its worker was lost); 2: bad input; "
                    "130: interrupted.",
        epilog="Example: crossdem sweep cases/biaxial46.toml --out runs/sweep --axes dt,rate "
               "--values-dt 1crit,1e-4,5e-5,2.5e-5")
    sw.add_argument("case", help="a biaxial case with branches, e.g. cases/biaxial46.toml")
    sw.add_argument("--out", required=True, help="sweep directory (finished points in it are reused)")
    names = ",".join(registry.names())
    sw.add_argument("--axes", default=names, help=f"comma-separated, some of {names} (default: all)")
    sw.add_argument("--engines", default=None,
                    help="comma-separated (default: reference, and yade if installed); the form axis runs on the "
                         "reference only, the precision axis on yade only")
    sw.add_argument("--branch", default=None, help="the branch to run (default: the case's first)")
    for ax in registry.ALL:
        ax.add_arguments(sw)
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a case value for the whole sweep")
    sw.add_argument("--force", action="store_true", help="also run points above the estimated critical step")
    sw.add_argument("--quiet", action="store_true", help="no in-run progress line")
    add_batch_arguments(sw)


def add_batch_arguments(parser) -> None:
    """--jobs and --scheduler: how a batch command's independent runs are run (``crossdem.executor``)."""
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="runs at once on this machine (default: its number of cores; 1: one after the other, "
                             "in this process, as before); the wall time reported per run is that run's own")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                        help="send the runs to a running dask.distributed scheduler (e.g. tcp://host:8786), or "
                             "'local': start a LocalCluster of --jobs workers")


def batch_options(args) -> dict:
    """{'jobs', 'scheduler'} from the parsed --jobs and --scheduler (jobs: at least 1)."""
    import os
    from reference_dem.errors import CaseError
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise CaseError("--jobs", jobs, "a number of runs at once, 1 or more")
    return {"jobs": int(jobs), "scheduler": args.scheduler or None}


def cli_sweep(args) -> int:
    from adapters import ENGINES, get_adapter
    from reference_dem.case import load_case
    from reference_dem.errors import CaseError, CrossdemError, EngineMissingError, UnsupportedEffectError
    engines = [e.strip() for e in (args.engines or ("reference,yade" if shutil.which("yade") else "reference"))
               .split(",") if e.strip()]
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    options = {k: v for ax in registry.ALL for k, v in ax.plan_options(args).items()}
    try:
        for e in engines:
            if e not in ENGINES:
                raise CaseError("--engines", e, "one of " + ", ".join(sorted(ENGINES)))
            if e != "reference":        # the executables the axes need (e.g. YADE's precision builds)
                ad = get_adapter(e)
                profiles = [o for a in axes if a in registry.names() for o in registry.get(a).profiles(e, options)]
                for o in profiles or [{}]:
                    ad.profile(**o).which()
        batch = batch_options(args)
        plan = make_plan(args.case, args.overrides, axes=axes, engines=engines, branch=args.branch, **options)
        for e in engines:               # the engine must take the case (the form axis is the reference's only)
            get_adapter(e).check(load_case(args.case, args.overrides))
        from ..executor import make_executor
        executor = make_executor(**batch)           # a bad --scheduler: refused before anything is written
    except (CaseError, UnsupportedEffectError, EngineMissingError, ValueError) as e:
        sys.stderr.write(f"crossdem: error: {e}\n")
        return 2
    out = Path(args.out)
    try:
        with executor:
            results = run_sweep(plan, out, quiet=args.quiet, force_dt=args.force, executor=executor, **batch)
        rep = write_report(plan, results, out)
    except KeyboardInterrupt:
        sys.stderr.write(f"\ncrossdem: interrupted; finished points in {out} are kept, unfinished ones will run "
                         "again: rerun the same command to resume\n")
        return 130
    except CrossdemError as e:
        sys.stderr.write(f"crossdem: error: {e}\n")
        return 1
    for r in rep["analysis"]["recs"]:
        print(f"{r['axis']:9s} {r['engine']:9s} {r['quantity']:18s} {r['recommended']:>16s}  {r['setting']}")
    print(f"report: {out / 'sweep.md'}")
    return 1 if any(r["status"] == "failed" for r in results) else 0
