"""``crossdem sweep``: what accuracy costs in time, per axis and engine, with a Pareto report.

One axis at a time is varied, the others held at the case's values:

| axis | what varies | how | error against |
|---|---|---|---|
| ``dt`` | time step of the branch | fractions of the guard's critical step up to it, and the case's dt x 2^-k, snapped to T/M (below) | the smallest dt |
| ``rate`` | platen speed of the branch (reported as inertial number) | the case's speed x factors; duration and output intervals scale with 1/factor, so every run samples the same strains | the slowest speed |
| ``count`` | number of discs (an ensemble of seeds at each) | the box, forces, energies scaled so the protocol stays the same (``scale_raw``) | the ensemble's own standard error |
| ``form`` | normal force total vs incremental (C8), reference only | whole protocol in one run, an ensemble of seeds (a saved state carries no normal-force history) | the total form (C8) |
| ``precision`` | YADE double / longdouble / float128 / mpfr150 | a short branch run (to ``precision_strain``) | mpfr150 |

The dt, rate and precision axes run the branch from one saved initial state, prepared once by the
reference engine at the case's dt (every engine starts from it, as in ``compare``), so what they
measure is the branch's error alone, not a different packing. The reference engine has float64 only.

Time grid: a dt is snapped to T/M (M integer), T = gcd(series_every, snapshot_every, check_every) x the
case's dt, and the output and check intervals in steps are scaled by M, so every dt samples the series
and the snapshots at the same times: the peak, the fabric at the peak and the end are then compared at
the same instants, and only the integration differs.

Error of a quantity q against the converged value q*: ``|q - q*| / max(|q*|, floor)``, floors 0.01 for the
strains (a strain near zero does not make a huge relative error) and for fabric_a_peak, none for the
stress ratio. "Within 1 %" means this error <= 0.01. Wall time: the run's ``meta.json`` wall_time_s (for
the count axis plus the member's own preparation).

Resumable: every point is its own run directory under ``OUT/points/<axis>/<engine>/<label>``; its result
``point.json`` is written (atomically) only after its run completed, and a point counts as finished only
if ``point.json`` matches the current plan and the run's ``meta.json`` says 'complete'. Anything else
(a run 'running', 'interrupted' or 'failed', a missing or stale result) is run again; a completed run
whose result was not yet written is read, not rerun.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

AXES = ("dt", "rate", "count", "form", "precision")
QUANTS = ["peak_stress_ratio", "eps1_at_peak", "eps_v_at_peak", "eps_v_end", "fabric_a_peak"]
FLOORS = {"peak_stress_ratio": 0.0, "eps1_at_peak": 0.01, "eps_v_at_peak": 0.01, "eps_v_end": 0.01,
          "fabric_a_peak": 0.01}
WITHIN = 0.01                                     # "within 1 % of converged"
PRECISIONS = ["double", "longdouble", "float128", "mpfr150"]      # lowest to highest
DEFAULT_DT_FACTORS = [2.0, 1.0, 0.5, 0.25, 0.125, 0.0625]         # x the case's dt (those <= dt_crit)
DEFAULT_RATE_FACTORS = [10.0, 5.0, 2.0, 1.0, 0.5, 0.25, 0.125, 0.0625]    # x the case's platen speed
DEFAULT_COUNTS = {46: 8, 368: 6, 2944: 3}                          # discs: seeds in the ensemble
DEFAULT_FORM_SEEDS = 8
DEFAULT_PRECISION_STRAIN = 0.02
FORMAT = "crossdem-sweep-1"


# ----------------------------------------------------------------------------- small helpers
def _jsonable(o):
    from reference_dem.results import _jsonable as j
    return j(o)


def _canon(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=_jsonable)


def _sha(obj) -> str:
    return hashlib.sha256(_canon(obj).encode()).hexdigest()[:16]


def atomic_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1, default=_jsonable))
    os.replace(tmp, path)


def atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _status(run_dir: Path) -> str | None:
    meta = _read_json(run_dir / "meta.json")
    return meta.get("status") if isinstance(meta, dict) else None


def rel_error(q: float, ref: float, quantity: str) -> float:
    """|q - ref| / max(|ref|, floor of the quantity)."""
    den = max(abs(ref), FLOORS.get(quantity, 0.0))
    if not (math.isfinite(q) and math.isfinite(ref)):
        return float("nan")
    return abs(q - ref) / den if den > 0 else (0.0 if q == ref else float("inf"))


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"host": platform.node(), "cpu": cpu, "cores": os.cpu_count(), "system": platform.platform(),
            "python": sys.version.split()[0]}
    try:
        import numba
        info["numba"] = numba.__version__
    except ImportError:                     # pragma: no cover
        pass
    try:
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:                         # pragma: no cover
        pass
    return info


# ----------------------------------------------------------------------------- case transformations
def scale_raw(raw: dict, n: int) -> dict:
    """The case's tables for n discs, the same protocol on a box scaled by s = sqrt(n / n0).

    Kept: radii, materials, contact model, dt (so the critical step), stress levels, strain rate and
    so inertial number, relative stop criteria. Scaled: the generation region and the wall points by s;
    wall target forces and force thresholds by s (the same stresses on an s times longer wall); kinetic
    energy thresholds by s^3 (the packing's potential energy, n s); prescribed wall speeds by s (the
    same strain rate); the main stages' duration limits by s (a taller fall and platen travel).
    Servo gains: a servo wall's loop gain, G x the sum over its contacts of (Cn + Kn dt), grows with its
    number of contacts, so with s; at G = 0.01 m/(s N) and s = 8 (2944 discs) a wall locks into a
    period-2 oscillation at +-v_max and never reaches its target. The main stages (consolidation: only
    the target matters) take G / s, the 46-disc loop gain. The branch's lateral servos must also follow
    a wall speed s times larger at the same strain rate, and a proportional law lags by v / (G F): G / s
    lets the lateral force lag by about 20 % at 2944 discs, so the branch takes G / sqrt(s), stable in
    the runs measured here with a lag of about 7 % (``lateral_force_error`` of the point results).
    Counts are split in the case's proportions. s = 1 returns the tables unchanged.
    """
    raw = copy.deepcopy(raw)
    gen = raw.get("particles", {}).get("generate")
    if gen is None:
        from reference_dem.errors import CaseError
        raise CaseError("particles.generate", None, "generated particles, to vary the particle count")
    counts = list(gen["counts"])
    n0 = sum(counts)
    if n == n0:
        return raw
    s = math.sqrt(n / n0)
    new = [int(round(c * n / n0)) for c in counts]
    new[int(np.argmax(new))] += n - sum(new)
    gen["counts"] = new
    gen["region"] = [v * s for v in gen["region"]]
    for w in raw.get("walls", []):
        w["point"] = [v * s for v in w["point"]]

    def stage(st: dict, main: bool, gain_exp: float):
        until = st.get("until", {})
        if "kinetic_energy_below" in until:
            until["kinetic_energy_below"] *= s ** 3
        if "wall_force_above" in until:
            until["wall_force_above"] = {k: v * s for k, v in until["wall_force_above"].items()}
        for m in st.get("walls", {}).values():
            if "target_force" in m:
                m["target_force"] *= s
            if "gain" in m:
                m["gain"] /= s ** gain_exp
            if m.get("motion") == "velocity" and "velocity" in m:
                m["velocity"] = [v * s for v in m["velocity"]]
        if main and "duration" in st:
            st["duration"] *= s

    for w in raw.get("walls", []):               # the walls' own (case-level) motions
        stage({"walls": {w["name"]: w}}, False, 1.0)
    for st in raw.get("stages", []):
        stage(st, True, 1.0)
    for b in raw.get("branches", []):
        for st in b.get("stages", []):
            stage(st, False, 0.5)
    raw["case"] = dict(raw.get("case", {}), name=f"{raw.get('case', {}).get('name', 'case')}_n{n}")
    return raw


def continuous_raw(raw: dict, branch: str) -> dict:
    """The main stages followed by the branch's stages in one run (the branch's ``set`` applied to the whole
    run): for the normal-force form, whose history a saved state cannot carry."""
    raw = copy.deepcopy(raw)
    from reference_dem.case import _flatten, apply_override
    b = next(x for x in raw.get("branches", []) if x.get("name") == branch)
    for st in raw["stages"]:
        st.pop("save_state", None)
    raw["stages"] = raw["stages"] + copy.deepcopy(b["stages"])
    for k, v in _flatten(b.get("set", {})).items():
        apply_override(raw, k, v)
    raw.pop("branches", None)
    raw.pop("compare", None)
    raw["case"] = dict(raw.get("case", {}), name=f"{raw['case']['name']}.{branch}.continuous")
    return raw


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


def snap_dt(raw: dict, dt: float) -> tuple[float, int]:
    """The largest T/M not above dt (M integer): (dt, M); T/M = the case's dt exactly when M = g."""
    g, T = time_unit(raw)
    M = max(1, math.ceil(T / dt * (1 - 1e-9)))
    return _grid_dt(raw, M), M


def _grid_dt(raw: dict, M: int) -> float:
    g, _ = time_unit(raw)
    return float(Fraction(float(raw["time"]["dt"])) * Fraction(g, M))


def timing_overrides(raw: dict, M: int, factor: float) -> dict:
    """Overrides of a (branch) case for dt = T/M and the platen speed x factor: output and check intervals
    in steps so that they keep their times (dt) and their strains (speed), durations / factor."""
    g, T = time_unit(raw)
    scale = Fraction(M, g) / Fraction(factor).limit_denominator(1 << 20)
    out = raw.get("output", {})

    def steps(n: int) -> int:
        return max(1, int(round(n * scale)))
    ov = {"time.dt": _grid_dt(raw, M), "output.series_every": steps(int(out.get("series_every", 100)))}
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


def apply(raw: dict, overrides: dict) -> dict:
    from reference_dem.case import apply_override
    raw = copy.deepcopy(raw)
    for k, v in overrides.items():
        apply_override(raw, k, v)
    return raw


# ----------------------------------------------------------------------------- measuring
def run_quantities(run, stage: str | None = None) -> dict:
    """``compare.branch_results`` of the last stage of a run (or ``stage``), for a whole-protocol run too: the
    run is cut as a branch run would be (its series from the row that ends the previous stage, the stage's
    start and so the strains' reference; its snapshots from the one that ends the previous stage, labelled
    as the stage's initial one), written to a temporary run directory and measured there, so that the
    quantities are the comparison's own."""
    import tempfile
    from .compare import branch_results
    ser, snaps = run.series, run.snapshots
    stage = stage or ser.stage.iloc[-1]
    rows = np.nonzero((ser.stage == stage).to_numpy())[0]
    ser = ser.iloc[max(int(rows[0]) - 1, 0):].reset_index(drop=True).copy()
    s_rows = np.nonzero((snaps.stage == stage).to_numpy())[0]
    snaps = snaps.iloc[max(int(s_rows[0]) - 1, 0):].reset_index(drop=True).copy()
    snaps["stage"] = snaps["stage"].astype(object)
    snaps.loc[0, "stage"] = stage
    ser["stage"] = ser["stage"].astype(object)
    if stage != "compression":                          # branch_results measures the stage of that name
        ser.loc[ser.stage == stage, "stage"] = "compression"
        snaps["stage"] = "compression"
    keep = set(snaps.snapshot) | {0}                    # snapshot 0: the radii of the mean diameter
    with tempfile.TemporaryDirectory(prefix="crossdem-cut-") as tmp:
        d = Path(tmp)
        (d / "meta.json").write_text(json.dumps(dict(run.meta, status="complete"), default=_jsonable))
        ser.to_csv(d / "series.csv", index=False)
        snaps.to_csv(d / "snapshots.csv", index=False)
        run.particles[run.particles.snapshot.isin(keep)].to_csv(d / "particles.csv", index=False)
        run.contacts[run.contacts.snapshot.isin(keep)].to_csv(d / "contacts.csv", index=False)
        return branch_results(d)


def _lateral_force_error(run) -> float:
    """Median relative deviation of the lateral walls' mean force from their servo target (compression)."""
    try:
        st = run.meta["case"]["stages"][-1]
        lat = (run.meta.get("specimen") or {}).get("lateral", ["left", "right"])
        tgt = [st["walls"][w]["target_force"] for w in lat if st["walls"].get(w, {}).get("motion") == "servo"]
        if not tgt:
            return float("nan")
        ser = run.series[run.series.stage == st["name"]]
        nrm = {w["name"]: w["normal"] for w in run.meta["walls"]}
        f = np.mean([-(ser[f"wall_{w}_fx"] * nrm[w][0] + ser[f"wall_{w}_fy"] * nrm[w][1]).to_numpy() for w in lat],
                    axis=0)
        return float(np.median(f / np.mean(tgt) - 1.0))
    except (KeyError, IndexError, ValueError):
        return float("nan")


# ----------------------------------------------------------------------------- the plan
@dataclass
class Prep:
    key: str
    raw: dict                    # the whole case (main stages + branches) of this packing

    def spec(self) -> dict:
        return {"kind": "prepare", "raw": self.raw}


@dataclass
class Point:
    axis: str
    engine: str
    label: str
    prep: str | None             # preparation key; None: a whole-protocol run (form axis)
    overrides: dict              # applied to the branch case (or the continuous case)
    setting: dict                # what is reported (dt, speed, count, seed, form, precision, ...)
    options: dict = field(default_factory=dict)    # engine options (precision)
    base: dict | None = None     # the continuous case's tables (form axis)

    @property
    def rel(self) -> str:
        return f"points/{self.axis}/{self.engine}/{self.label}"

    def spec(self, preps: dict) -> dict:
        return {"format": FORMAT, "axis": self.axis, "engine": self.engine, "label": self.label,
                "overrides": self.overrides, "options": self.options, "setting": self.setting,
                "prep": preps[self.prep].spec() if self.prep else None, "base": self.base}


@dataclass
class Plan:
    case_path: str
    case_name: str
    branch: str
    base_raw: dict
    dt_crit: float
    preps: dict
    points: list
    settings: dict

    def to_json(self) -> dict:
        return {"format": FORMAT, "case": self.case_path, "case_name": self.case_name, "branch": self.branch,
                "dt_crit": self.dt_crit, "settings": self.settings,
                "points": [{"axis": p.axis, "engine": p.engine, "label": p.label, "dir": p.rel} for p in self.points]}


def _fmt_g(x: float) -> str:
    return f"{x:.4g}".replace("+", "")


def parse_dt_values(text: str | None, dt_case: float, dt_crit: float) -> list[float]:
    """'1e-4,5e-5' (s) or fractions of the critical step '1crit,0.5crit'; default: dt_crit, dt_crit / 2 and the
    case's dt x 2, 1, 1/2, ..., 1/16 (those not above dt_crit)."""
    if not text:
        vals = [dt_crit, dt_crit / 2] + [dt_case * f for f in DEFAULT_DT_FACTORS]
        return [v for v in vals if v <= dt_crit * (1 + 1e-12)]
    out = []
    for item in text.split(","):
        item = item.strip()
        if item.endswith("crit"):
            out.append(float(item[:-4] or 1.0) * dt_crit)
        elif item:
            out.append(float(item))
    return out


def _floats(text: str | None) -> list[float] | None:
    return [float(x) for x in text.split(",") if x.strip()] if text else None


def parse_counts(text: str | None) -> dict[int, int]:
    """'46:8,368:6,2944:3' -> {count: seeds}; a count without ':k' gets 4 seeds."""
    if not text:
        return dict(DEFAULT_COUNTS)
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        n, _, k = item.partition(":")
        out[int(n)] = int(k) if k else 4
    return out


def make_plan(case_path, overrides=(), axes=AXES, engines=("reference",), branch: str | None = None,
              dt_values: str | None = None, rate_values: str | None = None, counts: str | None = None,
              count_engines=("reference",), form_seeds: int = DEFAULT_FORM_SEEDS, precisions=None,
              precision_strain: float = DEFAULT_PRECISION_STRAIN, rate_dt: float | None = None) -> Plan:
    """Every preparation and point of a sweep (nothing runs, nothing is written). Raises CaseError."""
    from reference_dem.case import branch_case, case_from_dict, load_case, state_of_case
    from reference_dem.errors import CaseError
    from reference_dem.timestep import critical_step
    case = load_case(case_path, list(overrides))
    if not case.branches:
        raise CaseError("branches", None, "a case with a saved initial state and branches (e.g. cases/biaxial46.toml)")
    if case.specimen is None:
        raise CaseError("specimen", None, "a [specimen] table: the sweep measures the biaxial quantities")
    bnames = [b.name for b in case.branches]
    branch = branch or bnames[0]
    if branch not in bnames:
        raise CaseError("--branch", branch, "one of " + ", ".join(bnames))
    for a in axes:
        if a not in AXES:
            raise CaseError("--axes", a, "some of " + ",".join(AXES))
    base_raw = json.loads(_canon(dict(case.raw)))
    base_raw["branches"] = [b for b in base_raw["branches"] if b["name"] == branch]
    base_raw.pop("compare", None)
    b = next(x for x in case.branches if x.name == branch)
    braw = json.loads(_canon(dict(branch_case(case, b, state_of_case(case)).raw)))    # the branch's own tables
    dt_case = case.dt
    dt_crit = critical_step(case)[0]
    gen = base_raw.get("particles", {}).get("generate")
    n0 = int(sum(gen["counts"])) if gen else case.particles.n
    seed0 = int(gen["seed"]) if gen else None

    def prep_key(n, seed):
        return f"n{n}_seed{seed}" if seed is not None else "case"
    preps: dict[str, Prep] = {}

    def prep(n=n0, seed=seed0) -> str:
        key = prep_key(n, seed)
        if key not in preps:
            raw = scale_raw(base_raw, n) if n != n0 else copy.deepcopy(base_raw)
            if seed is not None:
                raw["particles"]["generate"]["seed"] = seed
            preps[key] = Prep(key, raw)
        return key
    points: list[Point] = []
    v0 = platen_speed(braw)
    settings = {"axes": list(axes), "engines": list(engines), "dt_case": dt_case, "dt_crit": dt_crit,
                "platen_speed_case": v0, "time_unit_s": time_unit(braw)[1], "n_case": n0}
    if "dt" in axes:
        dts = sorted({snap_dt(braw, v) for v in parse_dt_values(dt_values, dt_case, dt_crit)}, reverse=True)
        for eng in engines:
            for dt, M in dts:
                points.append(Point("dt", eng, f"dt{_fmt_g(dt)}", prep(), timing_overrides(braw, M, 1.0),
                                    {"dt": dt, "dt_over_crit": dt / dt_crit, "steps_per_unit": M}))
        settings["dt_values"] = [d for d, _ in dts]
    if "rate" in axes:
        speeds = _floats(rate_values) or [v0 * f for f in DEFAULT_RATE_FACTORS]
        dt_r, M = snap_dt(braw, rate_dt or dt_case)
        for eng in engines:
            for v in sorted(set(speeds), reverse=True):
                points.append(Point("rate", eng, f"v{_fmt_g(v)}", prep(), timing_overrides(braw, M, v / v0),
                                    {"speed": v, "rate_factor": v / v0, "dt": dt_r}))
        settings.update(rate_speeds=sorted(set(speeds), reverse=True), rate_dt=dt_r)
    if "count" in axes:
        if gen is None:
            raise CaseError("--axes count", "count", "a case with generated particles (particles.generate)")
        cmap = parse_counts(counts)
        for eng in [e for e in engines if e in count_engines]:
            for n, k in sorted(cmap.items()):
                for seed in range(1, k + 1):
                    points.append(Point("count", eng, f"n{n}_seed{seed}", prep(n, seed), {},
                                        {"count": n, "seed": seed, "scale": math.sqrt(n / n0)}))
        settings["counts"] = {str(n): k for n, k in sorted(cmap.items())}
    if "form" in axes and "reference" in engines:
        craw = continuous_raw(base_raw, branch)
        seeds = list(range(1, form_seeds + 1)) if gen is not None else [None]
        for form in ("total", "incremental"):
            for seed in seeds:
                ov = {"effects.normal_spring.form": form}
                if seed is not None:
                    ov["particles.generate.seed"] = seed
                points.append(Point("form", "reference", f"{form}_seed{seed}", None, ov,
                                    {"form": form, "seed": seed}, base=craw))
        settings["form_seeds"] = seeds
    if "precision" in axes:
        for eng in engines:
            if eng != "yade":                 # the reference computes in float64 only; YADE has the builds
                continue
            ov = {f"stages.{braw['stages'][-1]['name']}.until.axial_strain_above": precision_strain}
            for p in precisions or PRECISIONS:
                points.append(Point("precision", eng, p, prep(), dict(ov), {"precision": p,
                                                                          "strain": precision_strain},
                                    options={"precision": p}))
        settings["precision_strain"] = precision_strain
    # validate every point's case now: bad input is reported before anything runs
    for p in points:
        raw = apply(p.base if p.base is not None else braw, p.overrides)
        case_from_dict(raw, source=case.source, validate_branches=False)
    for pr in preps.values():
        case_from_dict(pr.raw, source=case.source)
    return Plan(str(case_path), case.name, branch, base_raw, dt_crit, preps, points, settings)


# ----------------------------------------------------------------------------- running
def _prep_done(d: Path, spec: dict) -> bool:
    return (_status(d / "run") == "complete" and (d / "initial_state.json").exists()
            and _read_json(d / "spec.json") == json.loads(_canon(spec)))


def run_prep(plan: Plan, pr: Prep, out: Path, log, progress=None) -> Path:
    """The main stages of one packing, by the reference engine; returns the saved initial state's path."""
    from reference_dem.case import case_from_dict, dump_toml
    from reference_dem.engine import run_case
    d = out / "prepare" / pr.key
    spec = pr.spec()
    if _prep_done(d, spec):
        return d / "initial_state.json"
    (d / "initial_state.json").unlink(missing_ok=True)
    atomic_json(d / "spec.json", spec)
    case = case_from_dict(pr.raw, source=str(Path(plan.case_path).resolve()))
    log(f"  prepare {pr.key}: {case.particles.n} discs, main stages by the reference engine")
    run_case(case, d / "run", command=["crossdem", "sweep"], progress=progress, case_text=dump_toml(case.raw))
    saved = [st for st in case.stages if st.save_state][-1]
    tmp = d / "initial_state.json.tmp"
    shutil.copyfile(d / "run" / f"state_{saved.name}.json", tmp)
    os.replace(tmp, d / "initial_state.json")
    return d / "initial_state.json"


def _point_case(plan: Plan, p: Point, out: Path):
    from reference_dem.case import branch_case, case_from_dict, read_state
    src = str(Path(plan.case_path).resolve())
    if p.base is not None:
        return case_from_dict(apply(p.base, p.overrides), source=src, validate_branches=False)
    pr = plan.preps[p.prep]
    full = case_from_dict(pr.raw, source=src)
    state_path = (out / "prepare" / p.prep / "initial_state.json").resolve()
    b = next(x for x in full.branches if x.name == plan.branch)
    bc = branch_case(full, b, read_state(state_path), state_path=state_path)
    return case_from_dict(apply(json.loads(_canon(dict(bc.raw))), p.overrides), source=src,
                          validate_branches=False)


def point_result(plan: Plan, p: Point, out: Path, spec: dict) -> dict:
    """Read a completed point run into its result (quantities, inertial number, wall time)."""
    from reference_dem.results import load_run
    d = out / p.rel
    run = load_run(d)
    if p.base is None:
        from .compare import branch_results
        r = branch_results(d)
    else:
        r = run_quantities(run)
    meta = run.meta
    wall = float(meta.get("wall_time_s", float("nan")))
    prep_wall = 0.0
    prep_reason = ""
    if p.prep:
        pm = _read_json(out / "prepare" / p.prep / "run" / "meta.json") or {}
        prep_wall = run_time(pm)
        saved = [st["name"] for st in pm.get("case", {}).get("stages", []) if st.get("save_state")]
        prep_reason = next((st["reason"] for st in pm.get("stages", []) if saved and st["name"] == saved[-1]), "")
    warnings = []
    if prep_reason == "duration":
        warnings.append(f"the preparation's stage {saved[-1]} ended at its duration limit, not its criteria: the "
                        "initial state is not the protocol's")
    for st in meta.get("stages", []) or []:           # (the reference's stage log; YADE's meta has none)
        if st.get("reason") == "duration":
            warnings.append(f"stage {st['name']} ended at its duration limit, not its criteria")
    inertial = r["spec"].inertial_number.to_numpy(dtype=float)
    inertial = inertial[np.isfinite(inertial)]
    en = meta.get("energy", {}) or {}
    return {"format": FORMAT, "status": "complete", "spec_sha": _sha(spec), "axis": p.axis, "engine": p.engine,
            "label": p.label, "setting": p.setting, "q": r["q"],
            "inertial_number": float(np.median(inertial)) if inertial.size else float("nan"),
            "lateral_force_error": _lateral_force_error(run),
            "wall_time_s": run_time(meta), "meta_wall_time_s": wall, "prep_wall_time_s": prep_wall,
            "steps": int(meta.get("steps", 0)),
            "step_time_us": float(meta.get("step_time_us", float("nan"))), "dt": float(meta.get("dt", float("nan"))),
            "dt_crit": float(meta.get("dt_crit", float("nan"))), "n_particles": int(meta.get("n_particles", 0)),
            "energy_balance_rel": float(en.get("balance_error_rel", float("nan"))),
            "load_average_1min": _load(), "warnings": warnings,
            "engine_version": (meta.get("engine") or {}).get("version"),
            "executable": (meta.get("engine") or {}).get("executable"), "finished": meta.get("finished")}


def _load() -> float:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:                     # pragma: no cover
        return float("nan")


def run_time(meta: dict) -> float:
    """The wall time a run costs: for the reference, the sum of its stages' wall times (stepping and output;
    ``meta.json`` wall_time_s adds the set-up and, the first time a kernel is met, its numba compilation,
    several seconds that a second run does not pay); for an external engine wall_time_s, the whole process
    with its start-up."""
    st = meta.get("stages")
    if (meta.get("engine") or {}).get("name") == "reference" and st:
        return float(sum(x.get("wall_time_s", 0.0) for x in st))
    return float(meta.get("wall_time_s", float("nan")))


def point_done(plan: Plan, p: Point, out: Path) -> dict | None:
    """The point's result if it is finished (result matches the plan and the run is 'complete'), else None."""
    d = out / p.rel
    res = _read_json(d / "point.json")
    spec = p.spec(plan.preps)
    if p.prep and not _prep_done(out / "prepare" / p.prep, plan.preps[p.prep].spec()):
        return None
    if isinstance(res, dict) and res.get("spec_sha") == _sha(spec) and _status(d) == "complete":
        return res
    return None


class _RunProgress:
    """Relays the engine's progress to the sweep's callback (and a line on stderr every few seconds)."""

    def __init__(self, label, callback=None, quiet=False, every=3.0):
        self.label, self.callback, self.quiet, self.every = label, callback, quiet, every
        self.t0 = self.last = time.perf_counter()

    def __call__(self, sim, stage, done, total):
        if self.callback is not None:
            self.callback({"event": "step", "point": self.label, "stage": stage.name, "done": done, "total": total})
        now = time.perf_counter()
        if not self.quiet and now - self.last > self.every:
            self.last = now
            sys.stderr.write(f"\r    {self.label} [{stage.name}] {100.0 * done / max(total, 1):5.1f} % of the "
                             f"duration limit, {now - self.t0:6.1f} s ")
            sys.stderr.flush()

    def stage_done(self, sim, stage, reason):
        if not self.quiet and time.perf_counter() - self.t0 > self.every:
            sys.stderr.write("\n")


def execute_point(plan: Plan, p: Point, out: Path, progress=None, force_dt: bool = False) -> dict:
    """Run one point (its preparation must be done) and write its result; returns the result, or a
    record with status 'failed' / 'refused' (nothing written but the run directory's own meta)."""
    from adapters import get_adapter
    from reference_dem.case import dump_toml
    from reference_dem.errors import CrossdemError, TimeStepError, UnsupportedEffectError
    from reference_dem.timestep import critical_step
    d = out / p.rel
    spec = p.spec(plan.preps)
    (d / "point.json").unlink(missing_ok=True)          # a stale result never outlives a new run
    same_spec = _read_json(d / "spec.json") == json.loads(_canon(spec))
    d.mkdir(parents=True, exist_ok=True)
    atomic_json(d / "spec.json", spec)
    fail = {"format": FORMAT, "axis": p.axis, "engine": p.engine, "label": p.label, "setting": p.setting}
    try:
        case = _point_case(plan, p, out)
        adapter = get_adapter(p.engine)
        adapter.check(case)
        dtc = critical_step(case)[0]
        if case.dt > dtc and not force_dt:
            raise TimeStepError(case.dt, dtc, "the sweep runs no point above the estimated critical step")
    except (UnsupportedEffectError, TimeStepError, CrossdemError) as e:
        return dict(fail, status="refused", error=str(e))
    if same_spec and _status(d) == "complete" and _same_case(d, case):
        pass                                              # the run completed, only its result was not written
    else:
        try:
            kw = dict(command=["crossdem", "sweep"], case_text=dump_toml(case.raw), force_dt=force_dt)
            if p.engine == "reference":
                kw["progress"] = progress
            adapter.run(case, d, **kw, **p.options)
        except CrossdemError as e:
            return dict(fail, status="failed", error=str(e).splitlines()[0][:300])
    res = point_result(plan, p, out, spec)
    atomic_json(d / "point.json", res)
    return res


def _same_case(d: Path, case) -> bool:
    meta = _read_json(d / "meta.json") or {}
    return json.loads(_canon(dict(case.raw))) == json.loads(_canon(meta.get("case", {})))


def run_sweep(plan: Plan, out: Path, log=print, callback=None, quiet: bool = False, force_dt: bool = False) -> list:
    """Run (or reuse) every preparation and point; returns the points' results in plan order.
    ``callback(event)`` gets {'event': 'point', ...} before each point and {'event': 'done', ...} after; an
    exception it raises (e.g. KeyboardInterrupt) stops the sweep, leaving every finished point reusable."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_json(out / "sweep.json", plan.to_json())
    n = len(plan.points)
    done = {i: r for i, p in enumerate(plan.points) if (r := point_done(plan, p, out)) is not None}
    log(f"sweep {plan.case_name}.{plan.branch}: {n} points ({len(done)} already finished), "
        f"axes {', '.join(plan.settings['axes'])}; results in {out}")
    results: list = [None] * n
    for i, r in done.items():
        results[i] = r
    t0 = time.perf_counter()
    ran = 0
    preps_ok: dict[str, bool] = {}
    for i, p in enumerate(plan.points):
        if results[i] is not None:
            continue
        if callback is not None:
            callback({"event": "point", "index": i, "total": n, "axis": p.axis, "engine": p.engine,
                      "label": p.label})
        prog = _RunProgress(f"{p.axis}/{p.engine}/{p.label}", callback, quiet)
        if p.prep and p.prep not in preps_ok:
            from reference_dem.errors import CrossdemError
            try:
                run_prep(plan, plan.preps[p.prep], out, log, progress=prog)
                preps_ok[p.prep] = True
            except CrossdemError as e:
                preps_ok[p.prep] = False
                log(f"  prepare {p.prep}: FAILED: {str(e).splitlines()[0]}")
        if p.prep and not preps_ok[p.prep]:
            res = {"format": FORMAT, "axis": p.axis, "engine": p.engine, "label": p.label, "setting": p.setting,
                   "status": "failed", "error": f"preparation {p.prep} failed"}
        else:
            res = execute_point(plan, p, out, progress=prog, force_dt=force_dt)
        ran += 1
        results[i] = res
        el = time.perf_counter() - t0
        left = sum(r is None for r in results)
        msg = f"{res.get('wall_time_s', float('nan')):.2f} s" if res["status"] == "complete" else \
            f"{res['status'].upper()}: {res.get('error', '')[:160]}"
        log(f"[{n - left}/{n}] {p.axis} {p.engine} {p.label}: {msg}  ({el:.0f} s elapsed, {left} to go)")
        if callback is not None:
            callback({"event": "done", "index": i, "total": n, "axis": p.axis, "engine": p.engine,
                      "label": p.label, "status": res["status"]})
    log(f"sweep: {ran} point(s) run, {n - ran} reused")
    return results


# ----------------------------------------------------------------------------- analysis
def pareto(costs, errors) -> list[bool]:
    """Non-dominated points: no other point is at most as costly and at most as wrong, better in one."""
    c = np.asarray(costs, float)
    e = np.asarray(errors, float)
    ok = np.isfinite(c) & np.isfinite(e)
    front = []
    for i in range(len(c)):
        if not ok[i]:
            front.append(False)
            continue
        dom = ok & (c <= c[i]) & (e <= e[i]) & ((c < c[i]) | (e < e[i]))
        front.append(not bool(dom.any()))
    return front


def observed_order(h, err, h0: float) -> tuple[float, float]:
    """Fit |q(h) - q(h0)| = C (h^p - h0^p) (the converged run h0 has an error of its own): (p, C)."""
    h, err = np.asarray(h, float), np.asarray(err, float)
    sel = np.isfinite(err) & (err > 0) & (h > h0)
    if sel.sum() < 2:
        return float("nan"), float("nan")
    h, le = h[sel] / h0, np.log(err[sel])
    best = (float("inf"), float("nan"), float("nan"))
    for p in np.arange(0.2, 4.001, 0.01):
        base = np.log(h ** p - 1.0)
        lc = float(np.mean(le - base))
        r = float(np.sum((le - base - lc) ** 2))
        if r < best[0]:
            best = (r, float(p), math.exp(lc) / h0 ** p)
    return best[1], best[2]


def analyse(plan: Plan, results: list) -> dict:
    """Rows (one per point, with errors), per-axis recommendations, orders, ensemble statistics."""
    import pandas as pd
    rows = []
    for p, r in zip(plan.points, results):
        row = {"axis": p.axis, "engine": p.engine, "label": p.label, "status": r["status"] if r else "not run"}
        row.update({k: v for k, v in p.setting.items()})
        if r and r["status"] == "complete":
            for k in ("wall_time_s", "meta_wall_time_s", "prep_wall_time_s", "steps", "step_time_us", "dt", "dt_crit",
                      "n_particles",
                      "inertial_number", "lateral_force_error", "energy_balance_rel", "executable",
                      "load_average_1min"):
                row[k] = r.get(k)
            row["warnings"] = "; ".join(r.get("warnings", []))
            for q, v in r["q"].items():
                row[q] = v
        elif r:
            row["error_message"] = r.get("error", "")
        rows.append(row)
    df = pd.DataFrame(rows)
    for q in QUANTS:
        if q not in df:
            df[q] = np.nan
        df[f"err_{q}"] = np.nan
    if "wall_time_s" not in df:
        df["wall_time_s"] = np.nan
    df["converged"] = False
    for q in QUANTS:
        df[f"pareto_{q}"] = False
    df["cost_s"] = df["wall_time_s"]
    recs, orders, ensembles = [], [], []
    ok = df.status == "complete"
    for (axis, eng), g in df[ok].groupby(["axis", "engine"], sort=False):
        if axis == "count":
            continue
        if axis == "dt":
            ref = g["dt"].idxmin()
        elif axis == "rate":
            ref = g.speed.idxmin()
        elif axis == "precision":
            ref = max(g.index, key=lambda i: PRECISIONS.index(g.precision[i]) if g.precision[i] in PRECISIONS else -1)
        else:
            ref = None
        if axis == "form":
            _form_stats(df, g, ensembles)
            continue
        df.loc[ref, "converged"] = True
        for q in QUANTS:
            df.loc[g.index, f"err_{q}"] = [rel_error(df[q][i], df[q][ref], q) for i in g.index]
    if "count" in set(df.axis):
        _count_stats(df, ensembles)
    # recommendations and Pareto fronts per axis, engine, quantity
    for (axis, eng), g in df[ok].groupby(["axis", "engine"], sort=False):
        if axis in ("count", "form"):
            continue
        for q in QUANTS:
            e = df.loc[g.index, f"err_{q}"]
            front = pareto(g.cost_s, e)
            df.loc[g.index, f"pareto_{q}"] = front
            within = g.loc[_converged_prefix(g, e)]
            best = within.cost_s.idxmin() if len(within) else None
            recs.append({"axis": axis, "engine": eng, "quantity": q,
                         "recommended": df.label[best] if best is not None else "none within 1 %",
                         "setting": _setting_text(df.loc[best]) if best is not None else "",
                         "error": float(e[best]) if best is not None else float("nan"),
                         "wall_time_s": float(df.cost_s[best]) if best is not None else float("nan"),
                         "converged": df.label[g.index[g.converged.to_numpy()]].iloc[0] if g.converged.any() else "",
                         "converged_wall_time_s": float(g.cost_s[g.converged].iloc[0]) if g.converged.any()
                         else float("nan")})
            if axis == "dt":
                h0 = float(g["dt"].min())
                sel = g["dt"] <= plan.settings["dt_case"] * (1 + 1e-9)
                p_, c_ = observed_order(g["dt"][sel], e[sel], h0)
                if not (np.nanmax(e[sel].to_numpy(float), initial=0.0) > 1e-9):
                    p_ = c_ = float("nan")          # identical to round-off (e.g. a peak on the same sample)
                orders.append({"engine": eng, "quantity": q, "order": p_, "C": c_, "dt_min": h0,
                               "fit_range": f"dt <= {plan.settings['dt_case']:g} s"})
    for e in ensembles:
        if e["axis"] == "count":
            recs.extend(e.pop("recs", []))
        elif e["axis"] == "form":
            same = abs(e["rel_difference"]) <= WITHIN or not e["significant"]
            recs.append({"axis": "form", "engine": "reference", "quantity": e["quantity"],
                         "recommended": "either" if same else "total",
                         "setting": (f"incremental - total = {100 * e['rel_difference']:+.2g} % +- "
                                     f"{100 * e['rel_se_difference']:.2g} % (SE, {e['n']} seeds)"
                                     + ("" if same else "; the total form (C8) has no first-contact offset")),
                         "error": abs(e["rel_difference"]), "wall_time_s": e["wall_time_total_s"],
                         "converged": "total", "converged_wall_time_s": e["wall_time_total_s"]})
    return {"df": df, "recs": recs, "orders": orders, "ensembles": ensembles}


def _fineness(g) -> list:
    """The points of one axis from the most converged (smallest dt, slowest, highest precision) outwards."""
    if g.axis.iloc[0] == "dt":
        return list(g["dt"].sort_values(kind="stable").index)
    if g.axis.iloc[0] == "rate":
        return list(g["speed"].sort_values(kind="stable").index)
    rank = {p: k for k, p in enumerate(PRECISIONS)}
    return sorted(g.index, key=lambda i: -rank.get(g.precision[i], -1))


def _converged_prefix(g, e) -> list:
    """The points within 1 % that have only points within 1 % between them and the converged run: a
    coarse setting that lands within 1 % by chance, beyond one that does not, is not recommended."""
    keep = []
    for i in _fineness(g):
        if not (e[i] <= WITHIN):
            break
        keep.append(i)
    return keep


def _setting_text(row) -> str:
    a = row.axis
    if a == "dt":
        return f"dt = {row['dt']:.4g} s ({row['dt_over_crit']:.3f} dt_crit)"
    if a == "rate":
        return f"platen {row.speed:.4g} m/s, I = {row.inertial_number:.2e}"
    if a == "precision":
        return f"{row.precision}"
    return row.label


def _form_stats(df, g, ensembles):
    """Incremental vs total form: per quantity the mean over the seeds, the paired difference and its SE."""
    tot = g[g.form == "total"].set_index("seed")
    inc = g[g.form == "incremental"].set_index("seed")
    seeds = sorted(set(tot.index) & set(inc.index), key=lambda x: (x is None, x))
    for q in QUANTS:
        a = tot.loc[seeds, q].to_numpy(float)
        b = inc.loc[seeds, q].to_numpy(float)
        d = b - a
        n = len(d)
        mt = float(np.mean(a)) if n else float("nan")
        scale = max(abs(mt), FLOORS[q])
        se_d = float(np.std(d, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
        se_t = float(np.std(a, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
        ensembles.append({"axis": "form", "engine": "reference", "quantity": q, "n": n, "mean_total": mt,
                          "mean_incremental": float(np.mean(b)) if n else float("nan"),
                          "rel_difference": float(np.mean(d)) / scale if n else float("nan"),
                          "rel_se_difference": se_d / scale, "rel_se_total": se_t / scale,
                          "significant": bool(abs(np.mean(d)) > 2 * se_d) if n > 1 else None,
                          "us_per_step_total": float(tot.loc[seeds, "step_time_us"].mean()) if n else float("nan"),
                          "us_per_step_incremental": float(inc.loc[seeds, "step_time_us"].mean()) if n
                          else float("nan"),
                          "wall_time_total_s": float(tot.loc[seeds, "wall_time_s"].mean()) if n else float("nan"),
                          "wall_time_incremental_s": float(inc.loc[seeds, "wall_time_s"].mean()) if n
                          else float("nan")})
        for s in seeds:
            i = g.index[(g.form == "incremental") & (g.seed == s)][0]
            df.loc[i, f"err_{q}"] = rel_error(inc[q][s], tot[q][s], q)
        df.loc[g.index[g.form == "total"], f"err_{q}"] = 0.0


def _count_stats(df, ensembles):
    """Per engine and count: mean, spread (s.d. between seeds), standard error; the spread's power law in N;
    how many seeds (and how much wall time) an SE of 1 % takes."""
    ok = (df.status == "complete") & (df.axis == "count")
    for eng, g in df[ok].groupby("engine", sort=False):
        g = g.copy()
        df.loc[g.index, "cost_s"] = g.wall_time_s + g.prep_wall_time_s
        g["cost_s"] = g.wall_time_s + g.prep_wall_time_s
        recs = []
        for q in QUANTS:
            stats = []
            for n_, h in g.groupby("count"):
                x = h[q].to_numpy(float)
                k = len(x)
                mean = float(np.mean(x))
                sd = float(np.std(x, ddof=1)) if k > 1 else float("nan")
                scale = max(abs(mean), FLOORS[q])
                stats.append({"count": int(n_), "k": k, "mean": mean, "sd": sd, "se": sd / math.sqrt(k),
                              "rel_sd": sd / scale, "rel_se": sd / math.sqrt(k) / scale,
                              "cost_s": float(h.cost_s.mean()),
                              "lateral_force_error": float(h.lateral_force_error.astype(float).median())})
                df.loc[h.index, f"err_{q}"] = sd / math.sqrt(k) / scale
            good = [s for s in stats if math.isfinite(s["rel_sd"]) and s["rel_sd"] > 0]
            slope = float("nan")
            if len(good) >= 2:
                slope = float(np.polyfit(np.log([s["count"] for s in good]), np.log([s["rel_sd"] for s in good]), 1)[0])
            for s in stats:
                s["seeds_for_1pct"] = math.ceil((s["rel_sd"] / WITHIN) ** 2) if math.isfinite(s["rel_sd"]) else None
                s["ensemble_cost_for_1pct_s"] = (s["seeds_for_1pct"] * s["cost_s"] if s["seeds_for_1pct"]
                                                 else float("nan"))
            nmax = max(stats, key=lambda s: s["count"]) if stats else None
            for s in stats:      # size effect: the mean's shift from the largest count, against the two SEs
                s["shift_from_largest"] = ((s["mean"] - nmax["mean"]) / max(abs(nmax["mean"]), FLOORS[q])
                                           if nmax else float("nan"))
            ensembles.append({"axis": "count", "engine": eng, "quantity": q, "stats": stats, "sd_slope": slope})
            one = [s for s in stats if math.isfinite(s["rel_sd"]) and s["rel_sd"] <= WITHIN]
            cheapest = min(stats, key=lambda s: s["ensemble_cost_for_1pct_s"]
                           if math.isfinite(s["ensemble_cost_for_1pct_s"]) else float("inf")) if stats else None
            rec = {"axis": "count", "engine": eng, "quantity": q,
                   "recommended": (f"n{min(one, key=lambda s: s['cost_s'])['count']}" if one else "none within 1 %"),
                   "setting": "", "error": float("nan"), "wall_time_s": float("nan"), "converged": "",
                   "converged_wall_time_s": float("nan")}
            if one:
                best = min(one, key=lambda s: s["cost_s"])
                rec.update(setting=f"one run of {best['count']} discs: spread {100 * best['rel_sd']:.2g} %",
                           error=best["rel_sd"], wall_time_s=best["cost_s"])
            elif cheapest and cheapest["seeds_for_1pct"]:
                rec.update(setting=f"an ensemble: {cheapest['seeds_for_1pct']} seeds of {cheapest['count']} discs "
                                   f"give SE 1 % (one run: spread {100 * cheapest['rel_sd']:.2g} %)",
                           error=WITHIN, wall_time_s=cheapest["ensemble_cost_for_1pct_s"])
            recs.append(rec)
        ensembles[-1]["recs"] = recs


# ----------------------------------------------------------------------------- report
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


COLORS = {"reference": "k", "yade": "tab:red", "liggghts": "tab:blue", "pymunk": "tab:green"}
XLABEL = {"dt": ("dt (s)", "dt"), "rate": ("inertial number I (median over the compression)", "inertial_number"),
          "precision": ("precision", "precision"), "form": ("", ""), "count": ("discs", "count")}


def _save(fig, path: Path):
    plt = _plt()
    tmp = path.with_name(path.stem + f".tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)


def _quiet(fn):
    """Figures: matplotlib's layout and log-axis warnings are not results."""
    import functools
    import warnings

    @functools.wraps(fn)
    def wrapper(*a, **k):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn(*a, **k)
    return wrapper


@_quiet
def fig_axis(df, axis: str, path: Path, orders=None):
    """Top: error against wall time (log-log), Pareto front marked, 1 % line; bottom: error against the
    axis variable. A zero error (the converged run) is drawn at the bottom edge as a triangle."""
    plt = _plt()
    g = df[(df.axis == axis) & (df.status == "complete")]
    fig, axs = plt.subplots(2, len(QUANTS), figsize=(3.3 * len(QUANTS), 6.4), squeeze=False)
    for k, q in enumerate(QUANTS):
        a1, a2 = axs[0][k], axs[1][k]
        errs = g[f"err_{q}"].to_numpy(float)
        pos = errs[np.isfinite(errs) & (errs > 0)]
        floor = 10 ** math.floor(math.log10(pos.min())) / 10 if pos.size else 1e-6
        for eng, h in g.groupby("engine", sort=False):
            c = COLORS.get(eng, None)
            e = h[f"err_{q}"].to_numpy(float)
            shown = np.where(e > 0, e, floor)
            x = h.cost_s.to_numpy(float)
            o = np.argsort(x)
            a1.plot(x[o], shown[o], ".", color=c, alpha=0.5)
            for xi, yi, lab in zip(x, shown, h.label):
                a1.annotate(lab.lstrip("dtv"), (xi, yi), fontsize=5, color="0.35", xytext=(2, 2),
                            textcoords="offset points")
            zero = e == 0
            a1.plot(x[zero], shown[zero], "v", color=c, ms=7, label=f"{eng} converged" if zero.any() else None)
            col = f"pareto_{q}"
            if col in h:
                fr = h[col].fillna(False).to_numpy(bool)
                fo = np.argsort(x[fr])
                a1.plot(x[fr][fo], shown[fr][fo], "-o", color=c, mfc="none", ms=8, lw=1, label=f"{eng} Pareto front")
            xv = XLABEL[axis][1]
            if xv in h and axis in ("dt", "rate"):
                xs = h[xv].to_numpy(float)
                oo = np.argsort(xs)
                a2.plot(xs[oo], shown[oo], "o-", color=c, label=eng)
                a2.plot(xs[zero], shown[zero], "v", color=c, ms=7)
                a2.set_xscale("log")
            elif axis == "precision":
                a2.bar([f"{p}\n{eng}" for p in h.precision], shown, color=c, alpha=0.6)
                a2.tick_params(axis="x", labelsize=6)
        a1.axhline(WITHIN, color="0.5", ls="--", lw=0.8)
        a2.axhline(WITHIN, color="0.5", ls="--", lw=0.8)
        for a in (a1, a2):
            a.set_yscale("log")
        a1.set_xscale("log")
        from matplotlib.ticker import LogFormatterSciNotation, NullFormatter
        a1.xaxis.set_minor_formatter(NullFormatter())
        a1.xaxis.set_major_formatter(LogFormatterSciNotation())
        a1.set_title(q, fontsize=9)
        a1.set_xlabel("wall time (s)", fontsize=8)
        a2.set_xlabel(XLABEL[axis][0], fontsize=8)
        if k == 0:
            a1.set_ylabel("relative error vs converged", fontsize=8)
            a2.set_ylabel("relative error", fontsize=8)
            a1.legend(fontsize=6)
        if orders and axis == "dt":
            txt = ", ".join(f"{o['engine']}: p = {o['order']:.2f}" for o in orders if o["quantity"] == q
                            and math.isfinite(o["order"]))
            if txt:
                a2.set_title(txt, fontsize=7)
    fig.suptitle(f"sweep over {axis}: error against wall time (dashed: 1 %; triangles: the converged run, "
                 f"zero error, drawn at the bottom)", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


@_quiet
def fig_count(ensembles, path: Path):
    plt = _plt()
    ens = [e for e in ensembles if e["axis"] == "count"]
    fig, axs = plt.subplots(2, len(QUANTS), figsize=(3.3 * len(QUANTS), 6.4), squeeze=False)
    for k, q in enumerate(QUANTS):
        for e in [x for x in ens if x["quantity"] == q]:
            c = COLORS.get(e["engine"])
            st = e["stats"]
            n = np.array([s["count"] for s in st], float)
            sd = np.array([s["rel_sd"] for s in st], float)
            se = np.array([s["rel_se"] for s in st], float)
            cost = np.array([s["cost_s"] for s in st], float)
            axs[0][k].plot(cost, sd, "o-", color=c, label=f"{e['engine']}: one run (s.d.)")
            axs[0][k].plot(cost, se, "s--", color=c, mfc="none", label=f"{e['engine']}: ensemble SE")
            front = pareto(cost, sd)
            axs[0][k].plot(cost[front], sd[front], "o", mfc="none", mec="tab:orange", ms=11)
            mean = np.array([s["mean"] for s in st], float)
            sea = np.array([s["se"] for s in st], float)
            axs[1][k].errorbar(n, mean, yerr=np.nan_to_num(2 * sea), fmt="o-", color=c, capsize=3,
                               label=f"{e['engine']} (slope of s.d. {e['sd_slope']:.2f})")
        axs[0][k].axhline(WITHIN, color="0.5", ls="--", lw=0.8)
        for a in (axs[0][k],):
            a.set_xscale("log")
            a.set_yscale("log")
        axs[1][k].set_xscale("log")
        axs[0][k].set_title(q, fontsize=9)
        axs[0][k].set_xlabel("wall time per member (s)", fontsize=8)
        axs[1][k].set_xlabel("discs", fontsize=8)
        axs[1][k].set_ylabel("mean +- 2 SE", fontsize=8)
        axs[1][k].legend(fontsize=6)
        if k == 0:
            axs[0][k].set_ylabel("relative statistical error", fontsize=8)
            axs[0][k].legend(fontsize=6)
    fig.suptitle("particle count: the spread between packings (one run) and the ensemble's standard error; "
                 "orange circles: Pareto front of one run", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


@_quiet
def fig_form(df, path: Path):
    plt = _plt()
    g = df[(df.axis == "form") & (df.status == "complete")]
    fig, axs = plt.subplots(1, len(QUANTS), figsize=(3.3 * len(QUANTS), 3.4), squeeze=False)
    for k, q in enumerate(QUANTS):
        for j, form in enumerate(("total", "incremental")):
            h = g[g.form == form]
            axs[0][k].plot(np.full(len(h), j) + np.linspace(-0.1, 0.1, len(h)), h[q], "o", alpha=0.7)
            if len(h):
                axs[0][k].errorbar([j + 0.25], [h[q].mean()], yerr=[2 * h[q].std(ddof=1) / math.sqrt(len(h))
                                                                   if len(h) > 1 else 0], fmt="ks", capsize=3)
        axs[0][k].set_xticks([0, 1], ["total", "incremental"])
        axs[0][k].set_title(q, fontsize=9)
    fig.suptitle("normal-force form: every seed, and the mean +- 2 SE", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def _f(x, fmt=".3g") -> str:
    if x is None:
        return ""
    if isinstance(x, (float, np.floating)):
        if not math.isfinite(x):
            return ""
        return format(int(round(float(x))), fmt) if fmt == "d" else format(float(x), fmt)
    return str(x)


def write_report(plan: Plan, results: list, out: Path, mach: dict | None = None) -> dict:
    """sweep.csv, recommendations.csv, sweep.md and one PNG per axis."""
    import pandas as pd
    an = analyse(plan, results)
    df = an["df"]
    mach = mach or machine()
    tmp = out / f"sweep.csv.tmp{os.getpid()}"
    df.to_csv(tmp, index=False)
    os.replace(tmp, out / "sweep.csv")
    rec = pd.DataFrame(an["recs"])
    tmp = out / f"recommendations.csv.tmp{os.getpid()}"
    rec.to_csv(tmp, index=False)
    os.replace(tmp, out / "recommendations.csv")
    figs = []
    axes_present = [a for a in AXES if a in set(df[df.status == "complete"].axis)] if len(df) else []
    for a in axes_present:
        name = f"sweep_{a}.png"
        if a == "count":
            fig_count(an["ensembles"], out / name)
        elif a == "form":
            fig_form(df, out / name)
        else:
            fig_axis(df, a, out / name, an["orders"])
        figs.append(name)
    md = _markdown(plan, df, an, mach, figs)
    atomic_text(out / "sweep.md", md)
    return {"df": df, "analysis": an, "figures": figs}


def _markdown(plan: Plan, df, an, mach, figs) -> str:
    s = plan.settings
    L = [f"# What accuracy costs in time: {plan.case_name}, branch {plan.branch}", "",
         f"Machine: {mach.get('cpu')} ({mach.get('cores')} cores), {mach.get('system')}, host {mach.get('host')}, "
         f"Python {mach.get('python')}, numba {mach.get('numba', '?')}; load average at the report "
         f"{mach.get('load_average')}. Wall times are measured, one run at a time, from each run's `meta.json`: "
         "for the reference the sum of its stages' wall times (stepping and output; `meta_wall_time_s` in "
         "sweep.csv adds the set-up and the one-off numba compilation of a kernel not met before), for YADE the "
         "whole process with its start-up (about half a second).", "",
         f"Case dt = {s['dt_case']:g} s, estimated critical step dt_crit = {s['dt_crit']:.4g} s "
         f"(`reference_dem.timestep.critical_step`), platen speed {s['platen_speed_case']:g} m/s, "
         f"{s['n_case']} discs. Error of q against the converged q*: |q - q*| / max(|q*|, floor) (floor 0.01 for "
         "strains and fabric_a_peak); \"within 1 %\": error <= 0.01. The dt, rate and precision axes run the "
         "branch from one saved initial state (prepared once by the reference at the case's dt), so their error "
         "is the branch's alone.", ""]
    present = set(df.axis) if len(df) else set()
    for a in s["axes"]:
        if a not in present:
            why = {"precision": "the reference engine computes in float64 only (no float32 path) and no engine with "
                                "precision builds (yade) is in --engines",
                   "form": "the normal-force form is the reference engine's option only, and it is not in --engines",
                   "count": "no engine of --count-engines is in --engines"}.get(a, "no point")
            L += [f"Axis {a}: no points: {why}.", ""]
    warned = (df[df["warnings"].apply(lambda x: isinstance(x, str) and x != "")] if "warnings" in df
              else df.iloc[0:0])
    if len(warned):
        L += [f"**{len(warned)} point(s) completed with a warning** (their values are in the tables; judge them "
              "with it):", "", "| axis | engine | point | warning |", "|---|---|---|---|"]
        for _, r in warned.iterrows():
            L.append(f"| {r.axis} | {r.engine} | {r.label} | {r.warnings} |")
        L.append("")
    n_bad = int((df.status != "complete").sum()) if len(df) else 0
    if n_bad:
        L += [f"**{n_bad} point(s) did not complete** (refused above the critical step, failed, or not run):", "",
              "| axis | engine | point | status | why |", "|---|---|---|---|---|"]
        for _, r in df[df.status != "complete"].iterrows():
            L.append(f"| {r.axis} | {r.engine} | {r.label} | {r.status} | {str(r.get('error_message', ''))[:150]} |")
        L.append("")
    if an["recs"]:
        L += ["## Recommendation: the cheapest setting within 1 % of converged", "",
              "(on the dt, rate and precision axes, only among the settings that have every finer setting within "
              "1 % too, so that a coarse point landing near the converged value by chance is not recommended)", "",
              "| axis | engine | quantity | cheapest within 1 % | setting | its error | wall time (s) | "
              "converged run | its wall time (s) |", "|---|---|---|---|---|---|---|---|---|"]
        for r in an["recs"]:
            L.append(f"| {r['axis']} | {r['engine']} | {r['quantity']} | {r['recommended']} | {r['setting']} | "
                     f"{_f(r['error'])} | {_f(r['wall_time_s'])} | {r['converged']} | "
                     f"{_f(r['converged_wall_time_s'])} |")
        L.append("")
        spread = {e["quantity"]: st for e in an["ensembles"] if e["axis"] == "count" and e["engine"] == "reference"
                  for st in e["stats"] if st["count"] == s["n_case"]}
        if spread:
            L += [f"For scale, the spread between packings of {s['n_case']} discs (one run, relative s.d. over "
                  f"{next(iter(spread.values()))['k']} seeds): " + ", ".join(
                      f"{q} {_f(100 * st['rel_sd'], '.2g')} %" for q, st in spread.items()) + ". A single-packing "
                  "error below this is below the statistical error of the result itself.", ""]
    for axis in AXES:
        g = df[df.axis == axis] if len(df) else df
        if not len(g):
            continue
        L += [f"## Axis: {axis}", ""]
        if axis == "dt":
            L += ["Time step of the branch, snapped to T/M so that all runs sample the same times "
                  f"(T = {s['time_unit_s']:g} s). Error against the smallest dt of the same engine.", ""]
            if an["orders"]:
                L += ["Observed order p, fit of |q(dt) - q(dt_min)| = C (dt^p - dt_min^p) over dt <= the case's dt:",
                      "", "| engine | " + " | ".join(QUANTS) + " |", "|---|" + "---|" * len(QUANTS)]
                for eng in dict.fromkeys(o["engine"] for o in an["orders"]):
                    L.append(f"| {eng} | " + " | ".join(_f(o["order"], ".2f") for o in an["orders"]
                                                      if o["engine"] == eng) + " |")
                L.append("")
            cols = ["dt", "dt_over_crit"]
        elif axis == "rate":
            L += [f"Platen speed of the branch at dt = {s.get('rate_dt', s['dt_case']):g} s; durations and output "
                  "intervals scale with 1/speed, so every run samples the same strains. Error against the slowest "
                  "speed of the same engine.", ""]
            cols = ["speed", "inertial_number"]
        elif axis == "precision":
            L += [f"YADE builds on a short branch run (to {100 * s.get('precision_strain', 0):g} % axial strain). "
                  "Error against mpfr150. An error of 0 means identical in the common result format, which "
                  "stores float64 values: a difference below about 1e-16 relative cannot show. The reference "
                  "engine computes in float64 only (no float32 path; adding one means compiling its kernels for "
                  "float32 arrays inside reference_dem).", ""]
            cols = ["precision"]
        elif axis == "form":
            L += ["Whole protocol (deposition to the end of compression) in one run per seed, since a saved state "
                  "carries no normal-force history: an incremental branch from a saved state would start with "
                  "zero normal forces on the state's overlaps. Total (C8) vs incremental (eq. 1), paired by seed; "
                  "a difference is significant if |mean| > 2 SE of the paired differences.", "",
                  "| quantity | n | mean total | mean incremental | rel. difference | its SE | significant | "
                  "wall time total / incremental (s) | us per step total / incremental |",
                  "|---|---|---|---|---|---|---|---|---|"]
            for e in [x for x in an["ensembles"] if x["axis"] == "form"]:
                L.append(f"| {e['quantity']} | {e['n']} | {_f(e['mean_total'], '.4g')} | "
                         f"{_f(e['mean_incremental'], '.4g')} | {_f(e['rel_difference'])} | "
                         f"{_f(e['rel_se_difference'])} | {e['significant']} | {_f(e['wall_time_total_s'])} / "
                         f"{_f(e['wall_time_incremental_s'])} | {_f(e['us_per_step_total'])} / "
                         f"{_f(e['us_per_step_incremental'])} |")
            L.append("")
            cols = ["form", "seed"]
        else:
            L += ["The same protocol with more discs (`crossdem.sweep.scale_raw`: box x s = sqrt(n/46), forces x s, "
                  "kinetic-energy thresholds x s^3, prescribed wall speeds x s, servo gains / s in the preparation and "
                  "/ sqrt(s) in the branch: see its docstring), each member "
                  "with its own packing (seed) and preparation. Error: the spread (s.d. between seeds) of one run and "
                  "the ensemble's standard error SE = s.d./sqrt(k), relative to the mean. Wall time per member: "
                  "preparation + branch. 'slope': d log(s.d.) / d log(n) (-0.5 if the spread falls as 1/sqrt(n)).",
                  "", "| engine | quantity | discs | k | mean | s.d. | SE | rel. s.d. | rel. SE | shift of the mean "
                  "from the largest | wall time per member (s) | seeds for SE 1 % | their wall time (s) | "
                  "lateral force vs target (median) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
            for e in [x for x in an["ensembles"] if x["axis"] == "count"]:
                for st in e["stats"]:
                    L.append(f"| {e['engine']} | {e['quantity']} | {st['count']} | {st['k']} | "
                             f"{_f(st['mean'], '.4g')} | "
                             f"{_f(st['sd'])} | {_f(st['se'])} | {_f(st['rel_sd'])} | {_f(st['rel_se'])} | "
                             f"{_f(st['shift_from_largest'])} | {_f(st['cost_s'])} | {_f(st['seeds_for_1pct'])} | "
                             f"{_f(st['ensemble_cost_for_1pct_s'])} | {_f(st['lateral_force_error'], '+.2%')} |")
            L += ["", "Slope of the spread against n: " + "; ".join(
                f"{e['engine']} {e['quantity']} {_f(e['sd_slope'], '.2f')}"
                for e in an["ensembles"] if e["axis"] == "count"), ""]
            cols = ["count", "seed"]
        L += ["| engine | point | " + " | ".join(cols) + " | wall time (s) | steps | " + " | ".join(QUANTS)
              + " | " + " | ".join(f"err {q}" for q in QUANTS) + " |",
              "|---|---|" + "---|" * (len(cols) + 2 + 2 * len(QUANTS))]
        for _, r in g.iterrows():
            if r.status != "complete":
                continue
            L.append(f"| {r.engine} | {r.label}{' (converged)' if r.converged else ''} | "
                     + " | ".join(_f(r.get(c), ".4g") for c in cols)
                     + f" | {_f(r.wall_time_s)} | {_f(r.get('steps'), 'd')} | "
                     + " | ".join(_f(r[q], ".5g") for q in QUANTS) + " | "
                     + " | ".join(_f(r[f"err_{q}"], ".2g") for q in QUANTS) + " |")
        L.append("")
    L += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    L += ["Files: `sweep.csv` (one row per point: settings, status, wall time, quantities, errors, Pareto flags), "
          "`recommendations.csv`, `points/<axis>/<engine>/<point>/` (each run in the common result format, with "
          "`point.json` once it completed), `prepare/<packing>/` (the shared preparations).", ""]
    return "\n".join(L)


# ----------------------------------------------------------------------------- the whole sweep
def sweep(case_path, out, overrides=(), log=print, callback=None, quiet=False, force_dt=False, **plan_options) -> dict:
    plan = make_plan(case_path, overrides, **plan_options)
    out = Path(out)
    results = run_sweep(plan, out, log=log, callback=callback, quiet=quiet, force_dt=force_dt)
    rep = write_report(plan, results, out)
    log(f"report: {out / 'sweep.md'}, {out / 'sweep.csv'}, {', '.join(rep['figures'])}")
    return {"plan": plan, "results": results, **rep}


# ----------------------------------------------------------------------------- command line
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
                    "again. Exit status 0: done; 1: some point failed; 2: bad input; 130: interrupted.",
        epilog="Example: crossdem sweep cases/biaxial46.toml --out reports/sweep --axes dt,rate "
               "--values-dt 1crit,1e-4,5e-5,2.5e-5")
    sw.add_argument("case", help="a biaxial case with branches, e.g. cases/biaxial46.toml")
    sw.add_argument("--out", required=True, help="sweep directory (finished points in it are reused)")
    sw.add_argument("--axes", default=",".join(AXES), help=f"comma-separated, some of {','.join(AXES)} (default: all)")
    sw.add_argument("--engines", default=None,
                    help="comma-separated (default: reference, and yade if installed); the form axis runs on the "
                         "reference only, the precision axis on yade only")
    sw.add_argument("--branch", default=None, help="the branch to run (default: the case's first)")
    sw.add_argument("--values-dt", default=None,
                    help="time steps in s or as fractions of the critical step, e.g. 1crit,0.5crit,1e-4 (default: "
                         "dt_crit, dt_crit/2 and the case's dt x 2, 1, 1/2, ..., 1/16 up to dt_crit); snapped to "
                         "T/M")
    sw.add_argument("--values-rate", default=None,
                    help="platen speeds in m/s (default: the case's speed x 10, 5, 2, 1, 1/2, ..., 1/16)")
    sw.add_argument("--rate-dt", type=float, default=None, help="the dt of the rate axis (default: the case's)")
    sw.add_argument("--values-count", default=None,
                    help="disc counts and their number of seeds, e.g. 46:8,368:6,2944:3 (the default)")
    sw.add_argument("--count-engines", default="reference",
                    help="engines of the count axis (default: reference)")
    sw.add_argument("--form-seeds", type=int, default=DEFAULT_FORM_SEEDS,
                    help=f"seeds of the normal-force-form ensemble (default {DEFAULT_FORM_SEEDS})")
    sw.add_argument("--precisions", default=",".join(PRECISIONS),
                    help=f"YADE builds, lowest to highest (default: {','.join(PRECISIONS)})")
    sw.add_argument("--precision-strain", type=float, default=DEFAULT_PRECISION_STRAIN,
                    help=f"axial strain the short precision runs stop at (default {DEFAULT_PRECISION_STRAIN})")
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a case value for the whole sweep")
    sw.add_argument("--force", action="store_true", help="also run points above the estimated critical step")
    sw.add_argument("--quiet", action="store_true", help="no in-run progress line")


def cli_sweep(args) -> int:
    from adapters import ENGINES, get_adapter
    from reference_dem.errors import CaseError, CrossdemError, EngineMissingError, UnsupportedEffectError
    engines = [e.strip() for e in (args.engines or ("reference,yade" if shutil.which("yade") else "reference"))
               .split(",") if e.strip()]
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    try:
        for e in engines:
            if e not in ENGINES:
                raise CaseError("--engines", e, "one of " + ", ".join(sorted(ENGINES)))
            if e != "reference":
                ad = get_adapter(e)
                if e == "yade" and "precision" in axes:
                    for p in precisions:
                        ad.profile(precision=p).which()
                else:
                    ad.profile().which()
        plan = make_plan(args.case, args.overrides, axes=axes, engines=engines, branch=args.branch,
                         dt_values=args.values_dt, rate_values=args.values_rate, counts=args.values_count,
                         count_engines=[e.strip() for e in args.count_engines.split(",")],
                         form_seeds=args.form_seeds, precisions=precisions, precision_strain=args.precision_strain,
                         rate_dt=args.rate_dt)
        for e in engines:               # the engine must take the case (the form axis is the reference's only)
            from reference_dem.case import load_case
            get_adapter(e).check(load_case(args.case, args.overrides))
    except (CaseError, UnsupportedEffectError, EngineMissingError, ValueError) as e:
        sys.stderr.write(f"crossdem: error: {e}\n")
        return 2
    out = Path(args.out)
    try:
        results = run_sweep(plan, out, quiet=args.quiet, force_dt=args.force)
        rep = write_report(plan, results, out)
    except KeyboardInterrupt:
        sys.stderr.write(f"\ncrossdem: interrupted; finished points in {out} are kept, unfinished ones will run "
                         "again: rerun the same command to resume\n")
        return 130
    except CrossdemError as e:
        sys.stderr.write(f"crossdem: error: {e}\n")
        return 1
    recs = [r for r in rep["analysis"]["recs"]]
    for r in recs:
        print(f"{r['axis']:9s} {r['engine']:9s} {r['quantity']:18s} {r['recommended']:>16s}  {r['setting']}")
    print(f"report: {out / 'sweep.md'}")
    return 1 if any(r["status"] == "failed" for r in results) else 0
