"""The ``crossdem`` command line.

    crossdem run CASE [--engine reference] [--out DIR] [--set key=value ...] [--force]
    crossdem check CASE [--set key=value ...]
    crossdem bench [--out DIR]
    crossdem sweep CASE --out DIR [--axes dt,rate,count,form,precision] [--engines reference,yade]
    crossdem stability --out DIR [--engines reference,yade,liggghts] [--cases PATTERN,...]
    crossdem stiffness CASE --out DIR [--factors 1,10,100] [--seeds 1,2,3,4]
    crossdem reports [--out reports] [--work runs/reports] [--only compare,sweep,stability,bench] [--quiet]

Exit status: 0 done, 1 the run failed (engine error, blow-up), 2 bad input (nothing written).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from reference_dem.errors import (CaseError, CrossdemError, EngineMissingError, TimeStepError,
                                  UnsupportedEffectError)
from reference_dem.progress import Progress as StageProgress

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class Progress(StageProgress):
    """One line on stderr, refreshed at most every `every` seconds."""

    def __init__(self, every: float = 1.0, stream=None, quiet: bool = False):
        self.every, self.stream, self.quiet = every, stream or sys.stderr, quiet
        self.last = 0.0
        self.t0 = time.perf_counter()

    def step(self, sim, stage, done, total):
        now = time.perf_counter()
        if self.quiet or (now - self.last < self.every and done < total):
            return
        self.last = now
        ke = sim.kinetic_energy()
        self.stream.write(f"\r[{stage.name}] step {done}/{total} ({100.0 * done / max(total, 1):5.1f} %)  "
                          f"t = {sim.t:.4f} s  KE = {ke:.3e} J  {now - self.t0:7.1f} s elapsed ")
        self.stream.flush()

    def warn(self, msg):
        self.stream.write(f"\ncrossdem: warning: {msg}\n")
        self.stream.flush()

    def stage_done(self, sim, stage, reason):
        if not self.quiet:
            self.stream.write(f"\n[{stage.name}] ended at t = {sim.t:.4f} s after {reason}\n")
            self.stream.flush()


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
    r.add_argument("--force", action="store_true", help="run even if dt exceeds the estimated critical step")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    c = sub.add_parser("check", help="validate a case file and print what its step computes")
    c.add_argument("case")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--show-step", nargs="?", const="", default=None, metavar="STAGE",
                   help="print the generated step module of STAGE ('stage' or 'branch/stage'; default: the first)")
    cp = sub.add_parser("compare", help="run a case on several engines and judge whether they agree",
                        description="Runs CASE on each engine (reusing finished runs of the same case and engine "
                                    "version), compares them and writes report.html, report.md, verdicts.csv. "
                                    "Exit status 0: the engines agree within the case's [compare] tolerances; "
                                    "3: they differ; 2: bad input or an engine is missing.")
    cp.add_argument("case")
    cp.add_argument("--engines", default="reference,yade,liggghts",
                    help="comma-separated, the first is the reference of the pairs (default: reference,yade,liggghts)")
    cp.add_argument("--out", default=None, help="report directory (default: runs/compare/<case name>; the report of record: crossdem reports)")
    cp.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    cp.add_argument("--seeds", default=None, help="ensemble seeds, e.g. 1,2,3,4 (default: the case's [compare] seeds)")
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
    st = sub.add_parser("stability", help="run the hard cases (cases/hard) on every engine: stable / refused / failed",
                        description="Run every hard case on every engine and write stability.csv, .md, .json, .png "
                                    "to --out. Exit 1 only if the reference fails a criterion.")
    st.add_argument("--out", required=True, help="report directory")
    st.add_argument("--suite", default="cases/hard", help="directory of the hard cases (default: cases/hard)")
    st.add_argument("--engines", default=None, help="comma-separated (default: every engine of adapters.ENGINES)")
    st.add_argument("--cases", default=None, help="comma-separated parts of case file names (default: all)")
    st.add_argument("--quiet", action="store_true", help="no progress lines")
    st.add_argument("--jobs", type=int, default=1, help="external engines' cells run on this many threads")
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
    from .sweep import add_parser as _add_sweep_parser
    _add_sweep_parser(sub)
    from .records import add_parser as add_reports_parser
    add_reports_parser(sub)
    return ap


def _error(msg: str) -> None:
    sys.stderr.write(f"crossdem: error: {msg}\n")


def cmd_run(args) -> int:
    from adapters import get_adapter
    from reference_dem.case import dump_toml, load_case
    try:
        case = load_case(args.case, args.overrides)
        adapter = get_adapter(args.engine)
        adapter.check(case)
        from reference_dem.timestep import check_time_step
        check_time_step(case, args.force)        # the guard, for every engine, before any file is written
    except (CaseError, TimeStepError, UnsupportedEffectError) as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("runs") / case.name
    try:
        opts = _engine_options(args.engine_opts)
        if args.engine != "reference":
            adapter.profile(**opts).which()        # missing executable: said before anything is written
    except (CaseError, EngineMissingError) as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    try:
        metas = adapter.run(case, out, force_dt=args.force, progress=Progress(quiet=args.quiet),
                            command=["crossdem"] + sys.argv[1:], case_text=dump_toml(case.raw), **opts)
    except KeyboardInterrupt:
        _error(f"interrupted; the run in {out} is marked 'interrupted'")
        return 130
    except CrossdemError as e:
        _error(f"{e} (the run in {out} is marked 'failed')")
        return EXIT_FAILED
    for name, meta in metas.items():
        en = meta.get("energy", {})
        print(f"{name}: {meta['steps']} steps, t = {meta['t_end']:.6g} s, wall time {meta['wall_time_s']:.2f} s "
              f"({meta['step_time_us']:.2f} us/step), energy balance error {en.get('balance_error_rel', 0):.2e} "
              f"(relative)")
    if case.branches:
        from .report import biaxial_report
        biaxial_report(case, out, metas)
    print(f"results in {out}")
    return EXIT_OK


def _engine_options(items) -> dict:
    opts = {}
    for it in items:
        if "=" not in it:
            raise CaseError("--engine-opt", it, "KEY=VALUE")
        k, v = it.split("=", 1)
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
    if args.show_step is not None:
        from reference_dem.assemble import stage_plans, step_source
        plans = stage_plans(case)
        name = args.show_step or next(iter(plans))
        if name not in plans:
            _error(f"--show-step {name!r}: no such stage; stages: " + ", ".join(plans))
            return EXIT_BAD_INPUT
        print(f"# step of stage '{name}':")
        print(step_source(plans[name]), end="")
    return EXIT_OK


def cmd_compare(args) -> int:
    from adapters import ENGINES, get_adapter
    from reference_dem.case import load_case
    from .compare import compare, verification_cases
    overrides = list(args.overrides)
    if args.seeds:
        overrides.append(f"compare.seeds=[{args.seeds}]")
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    try:
        case = load_case(args.case, overrides)
        verification_cases()
        for e in engines:
            adapter = get_adapter(e)
            adapter.check(case)
            if e != "reference":
                adapter.profile().which()
    except (CaseError, UnsupportedEffectError, EngineMissingError) as e:
        _error(f"{e} (engines known: {', '.join(sorted(ENGINES))})")
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else Path("runs") / "compare" / case.name
    try:
        code, _ = compare(case, engines, out, overrides)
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
              dense_case=None if args.no_dense else Path(args.dense_case))
    return EXIT_OK


def cmd_stability(args) -> int:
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
    verdicts = run_suite(Path(args.out), cases, engines, quiet=args.quiet, jobs=max(args.jobs, 1),
                         max_stage_steps=100_000 if args.quick else None)
    print((Path(args.out) / "stability.md").read_text().split("## Details")[0].rstrip())
    print(f"results in {args.out}")
    return exit_status(verdicts)


def cmd_stiffness(args) -> int:
    from .stiffness import stiffness_study
    try:
        factors = [float(x) for x in args.factors.split(",") if x.strip()]
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()] if args.seeds else None
    except ValueError:
        _error(f"--factors '{args.factors}' / --seeds '{args.seeds}': comma-separated numbers")
        return EXIT_BAD_INPUT
    try:
        stiffness_study(args.case, Path(args.out), factors, seeds, args.overrides, force=args.force)
    except (CaseError, UnsupportedEffectError, EngineMissingError) as e:
        _error(str(e))
        return EXIT_BAD_INPUT
    except CrossdemError as e:
        _error(str(e))
        return EXIT_FAILED
    print((Path(args.out) / "stiffness.md").read_text())
    return EXIT_OK


def cmd_sweep(args) -> int:
    from .sweep import cli_sweep
    return cli_sweep(args)


def cmd_reports(args) -> int:
    from .records import cli_reports
    return cli_reports(args)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    return {"reports": cmd_reports, "run": cmd_run, "check": cmd_check, "bench": cmd_bench, "compare": cmd_compare,
            "stability": cmd_stability, "stiffness": cmd_stiffness, "sweep": cmd_sweep}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
