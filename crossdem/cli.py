"""The ``crossdem`` command line.

    crossdem run CASE [--engine reference] [--out DIR] [--set key=value ...] [--force] [--quiet]
    crossdem check CASE [--set key=value ...] [--engine E] [--show-step [STAGE]] [--force]
    crossdem engines [--json]
    crossdem compare CASE [--engines reference,yade,liggghts] [--out DIR] [--set key=value ...] [--seeds 1,2]
                     [--jobs N] [--scheduler ADDRESS|local] [--quiet]
    crossdem verify [--cases cases/verify] [--out runs/verify] [--engines reference,yade,liggghts,pymunk]
                    [--jobs N] [--quiet]
    crossdem bench [--out DIR] [--quiet]
    crossdem warm [CASE ...] [--conventions SPEC]
    crossdem sweep CASE --out DIR [--axes dt,rate,count,form,precision] [--engines reference,yade] [--jobs N]
                   [--scheduler ADDRESS|local]
    crossdem stability --out DIR [--engines reference,yade,liggghts] [--cases PATTERN,...] [--quiet] [--jobs N]
                       [--scheduler ADDRESS|local]
    crossdem stiffness CASE --out DIR [--factors 1,10,100] [--seeds 1,2,3,4] [--jobs N] [--scheduler ADDRESS|local]
    crossdem vtk RUN_DIR [...] [--pvpython-script FILE] [--incomplete]
    crossdem reports [--out reports] [--work runs/reports] [--only compare,sweep,stability,verify,bench] [--quiet]

Exit status: 0 done, 1 the run failed (engine error, blow-up, a full disk), 2 bad input or a refusal (nothing
written: a bad --out, a run directory locked by a live run), 130 interrupted (SIGINT or SIGTERM: the runs are
marked 'interrupted').
Progress (crossdem.progress) goes to stderr when it is a terminal, for every engine; --quiet: none.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from reference_dem.errors import (CaseError, CrossdemError, EngineMissingError, TimeStepError,
                                  UnsupportedEffectError)

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="crossdem",
        description="Cross-validation harness for DEM codes. Runs a case file (cases/*.toml) on an engine and "
                    "writes a run directory in the common result format (meta.json, series.csv, "
                    "particles.csv, contacts.csv).",
        epilog="Example: crossdem run cases/two_disc_impact.toml --out runs/impact")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a case on one engine",
                       description="Run every stage of CASE and write the results to --out.")
    r.add_argument("case", help="case file (TOML), e.g. cases/two_disc_impact.toml")
    r.add_argument("--engine", default="reference", help="engine to run on (default: reference)")
    r.add_argument("--out", help="run directory (default: runs/<case name>)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a case value, e.g. --set time.dt=5e-5 --set effects.coulomb.phi_deg=15 "
                        "(walls and stages by name: --set walls.top.target_force=10)")
    r.add_argument("--engine-opt", dest="engine_opts", action="append", default=[], metavar="KEY=VALUE",
                   help="engine option: precision=float128 (yade: double, longdouble, float128, mpfr150); np=2 "
                        "(liggghts under MPI); protocol=engine (run the preparation stages on the engine too, "
                        "default: on the reference); timeout_s=600")
    r.add_argument("--force", action="store_true",
                   help="run even if dt exceeds the estimated critical step, and even if the up-front estimate of "
                        "output or time exceeds its limit (default 20 GB, 24 h; raise them with the environment "
                        "variables CROSSDEM_MAX_OUTPUT_GB, CROSSDEM_MAX_HOURS; crossdem check prints the estimate)")
    r.add_argument("--quiet", action="store_true", help="no progress line (none either when stderr is not a terminal)")
    c = sub.add_parser("check", help="validate a case file and print what its step computes")
    c.add_argument("case")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--show-step", nargs="?", const="", default=None, metavar="STAGE",
                   help="print the generated step module of STAGE ('stage' or 'branch/stage'; default: the first)")
    c.add_argument("--engine", default=None,
                   help="also say whether this engine accepts the case, with every reason if not (exit 2); the "
                        "estimate of time is this engine's (default: the reference's)")
    c.add_argument("--force", action="store_true",
                   help="exit 0 even if the estimate exceeds its limit (as crossdem run --force would run it)")
    en = sub.add_parser("engines", help="every engine: version, installed, and what it supports",
                        description="A table of every engine (adapters.ENGINES): version, whether it is installed "
                                    "here, the effects it maps or refuses (from the effects' declarations), wall "
                                    "geometry and motions, stage options, precisions, MPI, engine options.")
    en.add_argument("--json", action="store_true", help="the same facts as JSON")
    cp = sub.add_parser("compare", help="run a case on several engines and judge whether they agree",
                        description="Runs CASE on each engine (reusing finished runs of the same case and engine "
                                    "version), judges every pair on the case's own runs and writes report.html, "
                                    "report.md, verdicts.csv, verification.csv. Exit status 0: AGREE (every "
                                    "decisive check passes); 3: DIFFER; 4: NOT JUDGED (no decisive check compares "
                                    "two engines on this case); 1: a run failed; 2: bad input or an engine is "
                                    "missing.")
    cp.add_argument("case")
    cp.add_argument("--engines", default="reference,yade,liggghts",
                    help="comma-separated, the first is the reference of the pairs (default: reference,yade,liggghts)")
    cp.add_argument("--out", default=None, help="report directory (default: runs/compare/<case name>; the report of record: crossdem reports)")
    cp.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    cp.add_argument("--seeds", default=None, help="ensemble seeds, e.g. 1,2,3,4 (default: the case's [compare] seeds)")
    cp.add_argument("--quiet", action="store_true", help="no progress lines (none either when stderr is not a terminal)")
    cp.add_argument("--jobs", type=int, default=None, metavar="N",
                    help="independent runs at once on this machine (default: the number of cores; 1: one after "
                         "the other in this process, as before)")
    cp.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                    help="send the runs to a running dask.distributed scheduler (tcp://host:port), or 'local': "
                         "start a LocalCluster of --jobs workers")
    b = sub.add_parser("bench", help="time per step of the reference engine (writes a report)")
    b.add_argument("--out", default="runs/bench", help="report directory (default: runs/bench; the report of record: crossdem reports)")
    b.add_argument("--steps", type=int, default=20000, help="timed steps per configuration")
    b.add_argument("--engines", default="reference,yade,liggghts", help="engines to time beside the reference")
    b.add_argument("--sizes", default="1000,10000,100000", help="disc counts of the scaling section")
    b.add_argument("--no-dense", action="store_true",
                   help="skip section 4, the biaxial protocol at 10,000 discs (its preparation takes ~100 s)")
    b.add_argument("--case", default="cases/biaxial46.toml",
                   help="the 46-disc compression case of sections 1-2 (default: cases/biaxial46.toml)")
    b.add_argument("--dense-case", default="cases/biaxial10k.toml",
                   help="the case of section 4 (default: cases/biaxial10k.toml)")
    b.add_argument("--quiet", action="store_true", help="no progress lines (none either when stderr is not a terminal)")
    b.add_argument("--targets", default="full", choices=("full", "quick", "none"),
                   help="issue 18's measurements: first runs, a new combination's compile, threads, 10^6 discs "
                        "(full, default; quick: one small case, no 10^6; none)")
    wm = sub.add_parser("warm", help="compile every kernel the shipped cases need (once per machine; setup.sh runs it)",
                        description="Compile (into the kernel cache and numba's cache) the generated step of every "
                                    "stage plan of each CASE, and the fixed kernels, so that a first run loads them.")
    wm.add_argument("cases", nargs="*", metavar="CASE",
                    help="case files (default: the shipped ones, cases/*.toml and cases/hard/*.toml of the current "
                         "directory)")
    wm.add_argument("--conventions", default="none", metavar="SPEC",
                    help="also the steps in these engine conventions (yade, liggghts, name1,name2; default none)")
    st = sub.add_parser("stability", help="run the hard cases (cases/hard) on every engine: stable / refused / failed",
                        description="Run every hard case on every engine and write stability.csv, .md, .json, .png "
                                    "to --out. Exit 1 only if the reference fails a criterion, a check breaks or a "
                                    "run was lost (its worker died or refused it); 2: bad input.")
    st.add_argument("--out", required=True, help="report directory")
    st.add_argument("--suite", default="cases/hard", help="directory of the hard cases (default: cases/hard)")
    st.add_argument("--engines", default=None, help="comma-separated (default: every engine of adapters.ENGINES)")
    st.add_argument("--cases", default=None, help="comma-separated parts of case file names (default: all)")
    st.add_argument("--quiet", action="store_true", help="no progress lines")
    st.add_argument("--jobs", type=int, default=None, metavar="N",
                    help="the cells' runs at once on this machine (default: the number of cores; 1: one after the "
                         "other in this process, as before); a cell's time is its own runs'")
    st.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                    help="send the runs to a running dask.distributed scheduler (tcp://host:port), or 'local': "
                         "start a LocalCluster of --jobs workers")
    st.add_argument("--quick", action="store_true",
                    help="external engines: fixed-duration stages capped at 1e5 steps (said in the table)")
    sf = sub.add_parser("stiffness", help="reference runs at Kn x 1, 10, 100 against pymunk's rigid limit",
                        description="Run CASE on the reference with Kn, Kt x each factor (dashpot coefficients held, "
                                    "dt scaled by the critical-step guard) and on pymunk (rigid contacts); write "
                                    "stiffness.csv, stiffness.md and stiffness.png to --out.")
    sf.add_argument("case")
    sf.add_argument("--out", required=True, help="report directory (finished runs under it are reused)")
    sf.add_argument("--factors", default="1,10,100", help="stiffness factors (default 1,10,100; above 100: --force)")
    sf.add_argument("--seeds", default=None, help="packing seeds (default: the case's [compare] seeds)")
    sf.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    sf.add_argument("--force", action="store_true", help="allow factors above 100")
    sf.add_argument("--jobs", type=int, default=None, metavar="N",
                    help="independent runs at once on this machine (default: the number of cores; 1: one after "
                         "the other in this process, as before)")
    sf.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                    help="send the runs to a running dask.distributed scheduler (tcp://host:port), or 'local': "
                         "start a LocalCluster of --jobs workers")
    from .sweep import add_parser as _add_sweep_parser
    _add_sweep_parser(sub)
    from .records import add_parser as add_reports_parser
    add_reports_parser(sub)
    vt = sub.add_parser("vtk", help="(re)write the ParaView files of run directories: vtk/*.vtu and run.pvd",
                        description="Write vtk/{discs,contacts,walls}_NNNN.vtu and run.pvd (open it in ParaView) "
                                    "for each RUN_DIR from its result files; crossdem run does this for every run.")
    vt.add_argument("runs", nargs="*", metavar="RUN_DIR",
                    help="a run directory, or the --out of a case with branches (then each of its runs)")
    vt.add_argument("--pvpython-script", metavar="FILE",
                    help="write the pvpython script that renders a run.pvd as the paper's Fig. 4 (discs coloured "
                         "by speed, force chains as tubes scaled by fn)")
    vt.add_argument("--incomplete", action="store_true", help="also runs that did not complete (failed, interrupted)")
    vf = sub.add_parser("verify", help="the Chung & Ooi (2011) impact benchmarks, posed for discs, on every engine",
                        description="Runs every case of --cases (Chung & Ooi 2011 Tests 1-4 posed in 2D for discs) on "
                                    "each engine that accepts it (reusing finished runs), judges Test 4 against the "
                                    "published e_t and the disc formulas, Tests 1-3 against the linear closed forms, "
                                    "prints the table and writes verify.md, verify.csv and test1..4.png to --out. "
                                    "Exit status 0: every judged value passes; 3: one fails; 4: nothing judged (every "
                                    "engine refused); 1: a run failed; 2: bad input or an engine is missing.")
    vf.add_argument("--cases", default="cases/verify", help="the benchmark cases and published/ (default: cases/verify, "
                                                            "relative to the working directory)")
    vf.add_argument("--out", default="runs/verify", help="table, figures and runs (default: runs/verify)")
    vf.add_argument("--engines", default="reference,yade,liggghts,pymunk",
                    help="comma-separated (default: reference,yade,liggghts,pymunk; an engine refusing a case is a "
                         "REFUSED row naming why)")
    vf.add_argument("--jobs", type=int, default=None, metavar="N",
                    help="independent runs at once on this machine (default: the number of cores; 1: in this process)")
    vf.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def _error(msg: str) -> None:
    sys.stderr.write(f"crossdem: error: {msg}\n")


def cmd_run(args) -> int:
    from reference_dem.case import dump_toml, load_case
    from .api import engine_ready
    try:
        case = load_case(args.case, args.overrides)
        opts = _engine_options(args.engine_opts)
        # engine options, refusals, the time-step guard, the executable: before any file is written
        adapter = engine_ready(case, args.engine, opts, args.force)
    except (CaseError, TimeStepError, UnsupportedEffectError, EngineMissingError) as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("runs") / case.name
    from reference_dem.rundir import RunLockedError, check_out, describe_runs
    try:
        check_out(out)                    # a file, a read-only place, an uncreatable parent: before anything runs
    except CaseError as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    import contextlib
    import io
    from adapters import run_into
    from .paraview import write_run
    from .progress import RunLine
    from .report import biaxial_report, reports_biaxial
    progress = RunLine(quiet=args.quiet, warn_always=True)       # on a terminal only; warnings always
    written, report = [], io.StringIO()

    def then(staging, metas):             # the ParaView files and the report go into the run before its swap
        for run_dir in ([staging / name for name in metas] if case.branches else [staging]):
            w = write_run(run_dir)
            written.append((w, out / w.pvd.relative_to(staging)))
        if reports_biaxial(case):
            with contextlib.redirect_stdout(report):
                biaxial_report(case, staging, metas)
    try:
        metas = run_into(adapter, case, out, then=then, force_dt=args.force, progress=progress,
                         command=["crossdem"] + sys.argv[1:], case_text=dump_toml(case.raw), **opts)
    except KeyboardInterrupt as e:
        progress.close()
        _error(f"interrupted ({e or 'SIGINT'}); {describe_runs(out)}")
        return 130
    except RunLockedError as e:           # another live run writes there: nothing run, nothing touched
        progress.close()
        _error(str(e))
        return EXIT_BAD_INPUT
    except (CaseError, TimeStepError, UnsupportedEffectError, EngineMissingError) as e:
        progress.close()                  # refused (a refusal before writing leaves the directory as it was)
        where = describe_runs(out)
        _error(str(e) + ("" if where.startswith("no run in") else f" ({where})"))
        return EXIT_BAD_INPUT
    except CrossdemError as e:
        progress.close()
        _error(f"{str(e).strip()} ({describe_runs(out)})")
        return EXIT_FAILED
    for name, meta in metas.items():
        en = meta.get("energy", {})
        print(f"{name}: {meta['steps']} steps, t = {meta['t_end']:.6g} s, wall time {meta['wall_time_s']:.2f} s "
              f"({meta['step_time_us']:.2f} us/step), energy balance error {en.get('balance_error_rel', 0):.2e} "
              f"(relative)")
    for w, pvd in written:
        print(_vtk_line(w, pvd))
    print(report.getvalue(), end="")
    print(f"results in {out}")
    return EXIT_OK


def _vtk_line(written, pvd=None) -> str:
    return (f"ParaView: {pvd if pvd is not None else written.pvd} ({written.snapshots} snapshots, "
            f"{written.bytes / 1e6:.2f} MB)")


def cmd_vtk(args) -> int:
    from .paraview import run_directories, write_run
    if not args.runs and not args.pvpython_script:
        _error("vtk: give a RUN_DIR or --pvpython-script FILE")
        return EXIT_BAD_INPUT
    for path in args.runs:
        dirs = run_directories(path)
        if not dirs:
            _error(f"vtk: {path}: not a run directory (no meta.json in it or in its subdirectories)")
            return EXIT_BAD_INPUT
        for run_dir in dirs:
            try:
                print(_vtk_line(write_run(run_dir, allow_incomplete=args.incomplete)))
            except CrossdemError as e:
                _error(f"vtk: {e}")
                return EXIT_BAD_INPUT
    if args.pvpython_script:
        from .paraview_state import write_script
        script = write_script(args.pvpython_script)
        print(f"pvpython script {script}; run: pvpython --force-offscreen-rendering {script} RUN_DIR/run.pvd "
              f"--png fig4.png")
    return EXIT_OK


def _engine_options(items) -> dict:
    """--engine-opt KEY=VALUE items as a dict (names are checked against the engine's by api.engine_ready, which
    names the closest valid one); a key given twice is an error."""
    opts = {}
    for it in items:
        if "=" not in it or not it.split("=", 1)[0].strip():
            raise CaseError("--engine-opt", it, "KEY=VALUE (crossdem engines lists each engine's options)")
        k, v = it.split("=", 1)
        k = k.strip()
        if k in opts:
            raise CaseError(f"--engine-opt {k}", v, f"one value of '{k}' (given twice: {opts[k]!r} and {v!r})")
        try:
            opts[k] = float(v) if k.endswith("_s") else v
        except ValueError:
            raise CaseError(f"--engine-opt {k}", v, "a number of seconds") from None
    return opts


def cmd_check(args) -> int:
    from reference_dem.assemble import plan
    from reference_dem.case import load_case
    from reference_dem.timestep import check_time_step, critical_step
    try:
        case = load_case(args.case, args.overrides)
    except CaseError as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    dt_crit, detail = critical_step(case)
    try:
        check_time_step(case)
    except TimeStepError as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    print(f"case '{case.name}': {case.particles.n} discs, {len(case.walls)} walls, {len(case.stages)} stage(s)")
    print("step computes: " + "; ".join(plan(case).effects()))
    print(f"dt = {case.dt:g} s, estimated critical step {dt_crit:.4g} s ({detail}): ratio {case.dt / dt_crit:.3f}")
    from reference_dem.estimate import COST, check_estimate, estimate
    engine = args.engine if args.engine in COST else "reference"
    print(estimate(case, engine).text())
    try:
        check_estimate(case, engine, getattr(args, "force", False))
    except CaseError as e:
        _error(str(e).replace("run refused before anything is written", "crossdem run would refuse it"))
        return EXIT_BAD_INPUT
    if args.show_step is not None:
        from reference_dem.assemble import stage_plans, step_source
        plans = stage_plans(case)
        name = args.show_step or next(iter(plans))
        if name not in plans:
            from reference_dem.tables import unknown
            _error(f"--show-step {name!r}: expected " + unknown("stage", name, plans))
            return EXIT_BAD_INPUT
        print(f"# step of stage '{name}':")
        print(step_source(plans[name]), end="")
    if args.engine is not None:
        return _check_engine(case, args.engine)
    return EXIT_OK


def _check_engine(case, engine: str) -> int:
    """Whether ``engine`` accepts the case: exit 0, or every reason, one a line, and exit 2."""
    from adapters import get_adapter
    from reference_dem.errors import CrossdemError
    try:
        adapter = get_adapter(engine)
    except CaseError as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    reasons = adapter.refusals(case)
    try:
        adapter.profile().which()
        where = ""
    except CrossdemError as e:
        where = f" (not installed here: {e})"
    if not reasons:
        print(f"engine '{engine}' accepts the case{where}")
        return EXIT_OK
    print(f"engine '{engine}' refuses the case, {len(reasons)} reason{'s' if len(reasons) > 1 else ''}{where}:")
    for what, why in reasons:
        print(f"  {what}: {why}")
    return EXIT_BAD_INPUT


def cmd_engines(args) -> int:
    import json
    from adapters import ENGINES, capabilities
    caps = [capabilities(name) for name in ENGINES]
    print(json.dumps(caps, indent=2) if args.json else _engines_text(caps))
    return EXIT_OK


def _engines_text(caps) -> str:
    """The engines table: versions, an effects matrix, then each engine's refusals and other facts."""
    names = [c["engine"] for c in caps]
    w = max(len(n) for n in names) + 2
    lines = [f"{'engine':<{w}}{'installed':<11}version"]
    lines += [f"{c['engine']:<{w}}{'yes' if c['installed'] else 'no':<11}{c['version']}" for c in caps]
    effects = list(caps[0]["effects"])
    we = max(len(e) for e in effects) + 2
    word = {"mapped": "yes", "partly": "partly", "refused": "no"}
    lines += ["", f"{'effect':<{we}}" + "".join(f"{n:<{w}}" for n in names)]
    lines += [f"{e:<{we}}" + "".join(f"{word[c['effects'][e]['status']]:<{w}}" for c in caps) for e in effects]
    lines.append("(yes: mapped; partly: some settings refused, listed below; no: refused)")
    for c in caps:
        lines += ["", f"{c['engine']}: {c['version']}"]
        refused = [r for e in c["effects"].values() for r in e["refused"]]
        if refused:
            lines.append("  refused settings (the effects' declarations):")
            lines += [f"    {what}: {why}" for what, why in refused]
        motions = c["walls"]["motions"]
        no = [m for m, ok in motions.items() if ok is not True]
        lines.append(f"  walls: {c['walls']['geometry']}; motions {', '.join(m for m in motions if m not in no)}"
                     + (f"; not {', '.join(no)}" if no else ""))
        stage_no = {o: why for o, why in c["stage_options"].items() if why is not True}
        lines.append(f"  stage options: all {len(c['stage_options'])} honoured" if not stage_no else
                     f"  stage options: all {len(c['stage_options'])} but "
                     + "; ".join(f"{o} ({why})" for o, why in stage_no.items()))
        lines.append("  precisions: " + ", ".join(
            p + " (" + ", ".join(([v["executable"]] if v["executable"] else [])
                                 + ([] if v["installed"] else ["not installed"])) + ")"
            if v["executable"] or not v["installed"] else p for p, v in c["precisions"].items()))
        if c["rigid_limit"]:
            lines.append("  rigid-contact limit: specimen cases, compared on " + ", ".join(c["rigid_limit"])
                         + "; and the example scenes (cases/incline_*, slope30_*, hopper, drum), compared on their "
                           "rows that do not depend on the stiffness; no other case")
        mpi = c["mpi"]
        lines.append("  MPI: no" if mpi is None else f"  MPI: --engine-opt {mpi['option']}=N ({mpi['launcher']} "
                     + ("installed" if mpi["launcher_installed"] else "not installed") + ")")
        lines.append("  engine options (--engine-opt NAME=VALUE):" + ("" if c["engine_options"] else " none"))
        lines += [f"    {k}: {v}" for k, v in c["engine_options"].items()]
    return "\n".join(lines)


def cmd_compare(args) -> int:
    import os
    from adapters import ENGINES, get_adapter
    from reference_dem.case import load_case
    from .compare import compare, verification_cases
    overrides = list(args.overrides)
    if args.seeds:
        overrides.append(f"compare.seeds=[{args.seeds}]")
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    try:
        case = load_case(args.case, overrides)
        verification_cases(case=case)              # with the case's material parameters: refused here if bad
        for e in engines:
            adapter = get_adapter(e)
            adapter.check(case)
            if e != "reference":
                adapter.profile().which()
    except (CaseError, UnsupportedEffectError, EngineMissingError) as e:
        _error(f"{e} (engines known: {', '.join(sorted(ENGINES))})")
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("runs") / "compare" / case.name
    if args.jobs is not None and args.jobs < 1:
        _error(f"--jobs {args.jobs}: a whole number of runs at once >= 1")
        return EXIT_BAD_INPUT
    try:
        code, _ = compare(case, engines, out, overrides, quiet=args.quiet, jobs=args.jobs or os.cpu_count() or 1,
                          scheduler=args.scheduler)
    except CaseError as e:                          # a bad --scheduler address: before anything is written
        _error(str(e))
        return EXIT_BAD_INPUT
    except CrossdemError as e:
        _error(str(e))
        return EXIT_FAILED
    return code


def cmd_bench(args) -> int:
    from .bench import run_bench
    for path, option in ((args.case, "--case"), (None if args.no_dense else args.dense_case, "--dense-case")):
        if path is not None and not Path(path).is_file():
            _error(f"case file '{path}' not found (relative to {Path.cwd()}): run from the repository root or "
                   f"pass {option} FILE")
            return EXIT_BAD_INPUT
    run_bench(Path(args.out), Path(args.case), steps=args.steps, engines=[e for e in args.engines.split(",") if e],
              sizes=[int(n) for n in args.sizes.split(",") if n],
              dense_case=None if args.no_dense else Path(args.dense_case), quiet=args.quiet, issue18=args.targets)
    return EXIT_OK


def cmd_warm(args) -> int:
    from reference_dem.conventions import resolve
    from .warm import shipped_cases, warm
    paths = [Path(c) for c in args.cases] or shipped_cases()
    missing = [str(p) for p in paths if not p.is_file()]
    if missing or not paths:
        _error(f"case file(s) {', '.join(missing)} not found" if missing else
               f"no shipped case files (cases/*.toml) in {Path.cwd()}: run from the repository root or name them")
        return EXIT_BAD_INPUT
    try:
        conventions = resolve(args.conventions, key="--conventions")
    except CaseError as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    done = warm(paths, conventions)
    return EXIT_FAILED if any(w.status == "failed" for w in done) else EXIT_OK


def cmd_stability(args) -> int:
    import os
    from adapters import ENGINES
    from .stability import exit_status, run_suite, suite_cases
    engines = [e for e in (args.engines or ",".join(ENGINES)).split(",") if e]
    unknown = [e for e in engines if e not in ENGINES]
    if not Path(args.suite).is_dir():
        _error(f"hard-case directory '{args.suite}' not found (relative to {Path.cwd()}): run from the repository "
               "root or pass --suite DIR")
        return EXIT_BAD_INPUT
    cases = suite_cases(Path(args.suite), args.cases)
    if unknown or not cases:
        _error(f"unknown engine(s) {', '.join(unknown)}: one of {', '.join(ENGINES)}" if unknown
               else f"no hard case in '{args.suite}' matches '{args.cases}'")
        return EXIT_BAD_INPUT
    if args.jobs is not None and args.jobs < 1:
        _error(f"--jobs {args.jobs}: a whole number of runs at once >= 1")
        return EXIT_BAD_INPUT
    try:
        verdicts = run_suite(Path(args.out), cases, engines, quiet=args.quiet, jobs=args.jobs or os.cpu_count() or 1,
                             max_stage_steps=100_000 if args.quick else None, scheduler=args.scheduler)
    except CaseError as e:                          # a bad --scheduler address: before anything is run
        _error(str(e))
        return EXIT_BAD_INPUT
    print((Path(args.out) / "stability.md").read_text().split("## Details")[0].rstrip())
    print(f"results in {args.out}")
    return exit_status(verdicts)


def cmd_stiffness(args) -> int:
    import os
    from .stiffness import stiffness_study
    try:
        factors = [float(x) for x in args.factors.split(",") if x.strip()]
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()] if args.seeds else None
    except ValueError:
        _error(f"--factors '{args.factors}' / --seeds '{args.seeds}': comma-separated numbers")
        return EXIT_BAD_INPUT
    if args.jobs is not None and args.jobs < 1:
        _error(f"--jobs {args.jobs}: a whole number of runs at once >= 1")
        return EXIT_BAD_INPUT
    try:
        df = stiffness_study(args.case, Path(args.out), factors, seeds, args.overrides, force=args.force,
                             jobs=args.jobs or os.cpu_count() or 1, scheduler=args.scheduler)
    except (CaseError, UnsupportedEffectError, EngineMissingError) as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    except CrossdemError as e:
        _error(str(e))
        return EXIT_FAILED
    print((Path(args.out) / "stiffness.md").read_text())
    for why in df.attrs.get("failed", {}).values():
        _error(f"run failed: {why}")
    return EXIT_FAILED if df.attrs.get("failed") else EXIT_OK


def cmd_sweep(args) -> int:
    from .sweep import cli_sweep
    return cli_sweep(args)


def cmd_reports(args) -> int:
    from .records import cli_reports
    return cli_reports(args)


def cmd_verify(args) -> int:
    import os
    from adapters import ENGINES, get_adapter
    from .verify import load_cases, published, verify
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    try:
        published(args.cases)
        load_cases(args.cases)
        for e in engines:
            adapter = get_adapter(e)
            if e != "reference" and hasattr(adapter, "profile"):
                adapter.profile().which()
        if args.jobs is not None and args.jobs < 1:
            raise CaseError("--jobs", args.jobs, "a whole number of runs at once >= 1")
    except (CaseError, EngineMissingError) as e:
        _error(f"{e} (engines known: {', '.join(sorted(ENGINES))})")
        return EXIT_BAD_INPUT
    try:
        code, rows = verify(engines, Path(args.out), args.cases, jobs=args.jobs or os.cpu_count() or 1,
                            log=(lambda *a: None) if args.quiet else print, quiet=args.quiet)
    except CrossdemError as e:
        _error(str(e))
        return EXIT_FAILED
    print((Path(args.out) / "verify.md").read_text(), end="")
    print(f"written: {Path(args.out) / 'verify.md'}, verify.csv, test*.png")
    return code


def main(argv=None) -> int:
    """Parse and run one command. SIGINT and SIGTERM raise ``reference_dem.errors.Interrupted`` while it runs
    (``reference_dem.rundir.interrupts_raised``): every run it writes is marked 'interrupted', no engine
    process is left, and the command exits 130 with one line (no traceback)."""
    from reference_dem.rundir import interrupts_raised
    args = _parser().parse_args(argv)
    command = {"reports": cmd_reports, "run": cmd_run, "check": cmd_check, "bench": cmd_bench,
               "compare": cmd_compare, "stability": cmd_stability, "stiffness": cmd_stiffness, "sweep": cmd_sweep,
               "vtk": cmd_vtk, "engines": cmd_engines, "warm": cmd_warm, "verify": cmd_verify}[args.command]
    with interrupts_raised():
        try:
            return command(args)
        except KeyboardInterrupt as e:
            _error(f"{args.command}: interrupted ({e or 'SIGINT'}); the runs it was writing are marked "
                   "'interrupted'")
            return 130


if __name__ == "__main__":
    sys.exit(main())
