"""Engines behind one contract: a case in, a run directory in the common result format out.

``ENGINES`` maps an engine name to its adapter class. Each adapter declares the effects it can
represent; ``check(case)`` refuses the others before anything is written, ``refusals(case)`` lists
every reason. ``capabilities(name)`` is what an engine offers (``crossdem engines``), read from the
declarations only: the effects' ``SPEC.engines`` (evaluated on small probe cases, so that the
option-level refusals are the declared ones), ``unsupported_stage_options``, and the adapter's
``wall_geometry``, ``engine_options``, ``precisions`` and ``mpi``. ``run_into(engine, case, out)`` is the one
way a command runs a case into a run directory (lock, staging directory, swap: ``reference_dem.rundir``).
"""
from __future__ import annotations

import itertools
import shutil

from .base import Adapter
from .reference import ReferenceAdapter
from .rigid import PymunkAdapter
from .liggghts import LiggghtsAdapter
from .yade import YadeAdapter

ENGINES: dict[str, type[Adapter]] = {"reference": ReferenceAdapter, "yade": YadeAdapter,
                                     "liggghts": LiggghtsAdapter, "pymunk": PymunkAdapter}

VERSION_TIMEOUT_S = 20.0      # the version query of `crossdem engines` (an engine that hangs is reported so)


def get_adapter(name: str) -> Adapter:
    if name not in ENGINES:
        from reference_dem.errors import CaseError
        from reference_dem.tables import unknown
        raise CaseError("--engine", name, unknown("engine", name, ENGINES))
    return ENGINES[name]()


def run_into(engine, case, out, *, then=None, command=None, progress=None, **kw) -> dict:
    """Run ``case`` (with its branches) on ``engine`` (a name of ``ENGINES`` or an adapter) into the run
    directory ``out``: the one way every command does it. Under ``out``'s lock (a second writer is refused,
    ``reference_dem.rundir.RunLockedError``), into a staging directory beside it that replaces ``out`` whole
    at the end, complete, failed or interrupted (``reference_dem.rundir.run_in``). ``kw``: the adapter's
    ``run`` keywords (force_dt, case_text, engine options); ``then(staging, metas)``: more files into the run
    before the swap (reports). Returns {run name: meta}."""
    from reference_dem.estimate import check_estimate
    from reference_dem.rundir import run_in
    adapter = get_adapter(engine) if isinstance(engine, str) else engine
    # the engine options among kw (the rest are run's own keywords): known names, and the estimate, before
    # anything is written, for every caller (api.engine_ready makes the same checks for crossdem run)
    check_engine_options(adapter.name, {k: v for k, v in kw.items() if k not in ("force_dt", "case_text")})
    check_estimate(case, adapter.name, kw.get("force_dt", False))
    warn = getattr(progress, "warn", None)
    return run_in(out, lambda staging: adapter.run(case, staging, command=command, progress=progress, **kw),
                  command=command, then=then, warn=warn)


def check_engine_options(name: str, options: dict) -> dict:
    """``options`` if every name is one of the engine's declared ``engine_options``; otherwise a CaseError naming
    the unknown one, the closest and all valid names. The values of the options every external engine shares
    are checked here (``protocol``: 'reference' or 'engine', also for a case without branches, where it changes
    nothing; ``timeout_s``: a positive number of seconds); the others by the engine's profile."""
    import math
    from reference_dem.errors import CaseError
    from reference_dem.tables import unknown
    valid = get_adapter(name).engine_options
    for k, v in options.items():
        if k not in valid:
            raise CaseError(f"--engine-opt {k}", v, unknown(f"{name} engine option", k, valid))
    if "protocol" in options and options["protocol"] not in ("reference", "engine"):
        raise CaseError("--engine-opt protocol", options["protocol"], unknown("protocol", options["protocol"],
                                                                              ("reference", "engine")))
    if "timeout_s" in options:
        try:
            t = float(options["timeout_s"])
        except (TypeError, ValueError):
            t = math.nan
        if not (t > 0 and math.isfinite(t)):
            raise CaseError("--engine-opt timeout_s", options["timeout_s"], "a positive number of seconds")
    return options


# ----------------------------------------------------------------------------- capabilities
def _value(p) -> float:
    """A valid value of a numeric parameter (Param), for the probe cases."""
    lo = 0.0 if p.lo is None else p.lo
    return lo + (1.0 if p.hi is None else min(1.0, 0.5 * (p.hi - lo)))


def _variants(spec) -> list[dict]:
    """The settings of one effect's table the probes try: every combination of its choices and of its optional
    zero-default numbers at zero or not (required numbers at a valid value)."""
    from reference_dem.effects import REQUIRED
    axes = []
    for pname, p in spec.params.items():
        if p.choices is not None:
            axes.append([(pname, p.default)] + [(pname, c) for c in p.choices if c != p.default])
        elif p.default is REQUIRED:
            axes.append([(pname, _value(p))])
        elif p.default == 0.0:
            axes.append([(pname, 0.0), (pname, _value(p))])
        else:
            axes.append([(pname, p.default)])
    return [dict(combo) for combo in itertools.product(*axes)]      # the first: the defaults


def _probe_cases():
    """Small cases (two discs in a box) that use each effect table in each of its variants, alone (with what it
    requires) and beside all the others, and beside all others but one."""
    from reference_dem.case import case_from_dict
    from reference_dem.effects import EFFECTS

    def needs(name):                      # the effect, what it requires, and a contact law (every case has one)
        out = {name, "normal_spring"}
        for r in EFFECTS[name].requires:
            out |= needs(r)
        return out
    defaults = {n: _variants(s)[0] for n, s in EFFECTS.items()}
    contexts = [set(EFFECTS)] + [set(EFFECTS) - {x} for x in EFFECTS
                                 if x != "normal_spring" and not any(x in EFFECTS[y].requires for y in EFFECTS)]
    walls = [{"name": n, "point": pt, "normal": nrm} for n, pt, nrm in
             (("bottom", [0.0, 0.0], [0.0, 1.0]), ("top", [0.0, 1.0], [0.0, -1.0]),
              ("left", [0.0, 0.0], [1.0, 0.0]), ("right", [1.0, 0.0], [-1.0, 0.0]))]
    for name, spec in EFFECTS.items():
        for ctx in [needs(name)] + [c for c in contexts if needs(name) <= c]:
            for variant in _variants(spec):
                tables = {n: dict(defaults[n]) for n in ctx}
                tables[name] = variant
                yield case_from_dict({
                    "case": {"name": "probe"}, "geometry": {"thickness": 0.01}, "material": {"density": 1000.0},
                    "walls": walls, "effects": tables, "time": {"dt": 1e-6},
                    "particles": {"list": [{"x": 0.3, "y": 0.5, "r": 0.1}, {"x": 0.6, "y": 0.5, "r": 0.1}]},
                    "stages": [{"name": "probe", "duration": 1e-5}]})


def effect_support(engine: str) -> dict[str, dict]:
    """Every effect of reference_dem.effects.MODULES for ``engine``: {status: 'mapped' (every probe runs) /
    'partly' (some settings are refused) / 'refused' (none runs), how: the declared mapping, refused: [(key,
    why), ...] the declaration's refusals over the probe cases}."""
    from reference_dem import effects
    adapter = ENGINES[engine]
    out = {}
    for name, m in effects.MODULES.items():
        decl = m.SPEC.engines.get(engine)
        if adapter.model:
            out[name] = {"status": "mapped", "how": f"the model itself ({m.SPEC.source})", "refused": []}
        elif decl is None:
            out[name] = {"status": "refused", "how": "", "refused": [(name, f"no mapping of '{name}' is declared "
                                                                           f"for {engine}")]}
        else:
            out[name] = {"status": None, "how": decl.how, "refused": [], "runs": 0, "probes": 0}
    for case in _probe_cases():
        for name in effects.in_step(case):
            row = out[name]
            if row["status"] is not None:
                continue
            reasons = effects.MODULES[name].SPEC.engines[engine].refusals(case)
            row["probes"] += 1
            row["runs"] += not reasons
            row["refused"] += [r for r in reasons if r not in row["refused"]]
    for row in out.values():
        if row["status"] is None:
            runs, probes = row.pop("runs"), row.pop("probes")
            row["status"] = "refused" if runs == 0 else ("mapped" if runs == probes else "partly")
    return out


def _version(adapter) -> tuple[bool, str, str]:
    """(installed, version or why not, executable) of an engine, the version query within VERSION_TIMEOUT_S."""
    from reference_dem.errors import CrossdemError
    try:
        prof = adapter.profile()
        exe = prof.which()
        if hasattr(prof, "version_timeout_s"):
            prof.version_timeout_s = VERSION_TIMEOUT_S
        return True, prof.version(), exe
    except CrossdemError as e:
        return False, f"not installed: {e}", ""


def capabilities(name: str) -> dict:
    """What engine ``name`` offers, from the declarations: installed, version, effects (``effect_support``),
    walls (geometry, motions), stage options (honoured: true, or why not), precisions (their executables and
    whether they are installed here), MPI (option, launcher, installed), engine options, the rigid limit."""
    from reference_dem.effects import WALL_MOTIONS
    from reference_dem.stages import STAGE_OPTIONS
    adapter = get_adapter(name)
    installed, version, exe = _version(adapter)
    unsupported = getattr(adapter, "unsupported_stage_options", {})
    stage = {opt: unsupported.get(opt, True) for opt in STAGE_OPTIONS}
    motions = {m: stage[f"walls.{m}"] for m in WALL_MOTIONS}
    motions["servo.target_scale"] = stage["walls.servo.target_scale"]
    precisions = {p: {"executable": x, "installed": (shutil.which(x) is not None) if x else installed}
                  for p, x in adapter.precisions.items()}      # x None: the engine's own executable
    mpi = None
    if adapter.mpi is not None:
        option, launcher = adapter.mpi
        mpi = {"option": option, "launcher": launcher, "launcher_installed": shutil.which(launcher) is not None}
    return {"engine": name, "installed": installed, "version": version, "executable": exe,
            "effects": effect_support(name), "walls": {"geometry": adapter.wall_geometry, "motions": motions},
            "stage_options": stage, "precisions": precisions, "mpi": mpi,
            "engine_options": dict(adapter.engine_options),
            # a rigid-contact engine (pymunk): specimen cases only, compared on the stiffness-independent quantities
            "rigid_limit": list(adapter.rigid_independent) if getattr(adapter, "rigid_limit", False) else None}
