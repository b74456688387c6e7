"""The plan of a sweep: every preparation and point, made by the axes from the case; nothing runs here.

A ``Prep`` is one packing's main stages (run by the reference engine), shared by the points that start
from its saved state; a ``Point`` is one run: axis, engine, label, overrides of the branch case (or of a
whole-protocol case, ``base``), what is reported (``setting``) and engine options. ``make_plan`` hands
each selected axis a ``Base`` (the case, its tables, dt, critical step, the packings) and collects the
points the axis makes; every point's case is validated before anything runs.
"""
from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field

from reference_dem.case import apply_override, branch_case, case_from_dict, load_case, state_of_case
from reference_dem.errors import CaseError
from reference_dem.fileio import jsonable
from reference_dem.timestep import critical_step

from . import axes as registry
from .timegrid import platen_speed, time_unit

FORMAT = "crossdem-sweep-1"


def canon(obj) -> str:
    """The canonical JSON text of a plan object (sorted keys): what a point's identity is hashed from."""
    return json.dumps(obj, sort_keys=True, default=jsonable)


def sha(obj) -> str:
    return hashlib.sha256(canon(obj).encode()).hexdigest()[:16]


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """A copy of the case's tables with the dotted-key overrides set."""
    raw = copy.deepcopy(raw)
    for k, v in overrides.items():
        apply_override(raw, k, v)
    return raw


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


@dataclass
class Base:
    """What an axis makes its points from: the case (with the sweep's overrides), the whole case's tables
    for the one branch swept (``raw``), the branch case's own tables (``branch_raw``: stages, output, dt
    of the branch run), the critical step, the plan's settings (an axis adds its own) and the packings."""
    case: object
    branch: object               # the case's Branch swept
    raw: dict
    branch_raw: dict
    dt_crit: float
    settings: dict
    preps: dict = field(default_factory=dict)

    @property
    def dt_case(self) -> float:
        return self.case.dt

    @property
    def generate(self) -> dict | None:
        """The case's ``particles.generate`` table (None: an explicit particle list)."""
        return self.raw.get("particles", {}).get("generate")

    @property
    def n0(self) -> int:
        gen = self.generate
        return int(sum(gen["counts"])) if gen else self.case.particles.n

    def prep(self, n: int | None = None, seed: int | None = None, scale=None) -> str:
        """The key of the packing of n discs (default: the case's) with that seed (default: the case's),
        made once; ``scale(raw, n)`` gives the case's tables for another n (the count axis)."""
        gen = self.generate
        n = self.n0 if n is None else n
        seed = (int(gen["seed"]) if gen else None) if seed is None else seed
        key = f"n{n}_seed{seed}" if seed is not None else "case"
        if key not in self.preps:
            if n != self.n0 and scale is None:
                raise ValueError(f"a packing of {n} discs (the case has {self.n0}) needs scale(raw, n)")
            raw = scale(self.raw, n) if n != self.n0 else copy.deepcopy(self.raw)
            if seed is not None:
                raw["particles"]["generate"]["seed"] = seed
            self.preps[key] = Prep(key, raw)
        return key

    @staticmethod
    def point(axis: str, engine: str, label: str, prep: str | None, overrides: dict, setting: dict,
              options: dict | None = None, base: dict | None = None) -> Point:
        return Point(axis, engine, label, prep, overrides, setting, dict(options or {}), base)


def make_plan(case_path, overrides=(), axes=None, engines=("reference",), branch: str | None = None,
              **options) -> Plan:
    """Every preparation and point of a sweep (nothing runs, nothing is written). Raises CaseError.

    ``axes``: names of registered axes (default: all); ``options`` are the axes' own (each axis's
    ``options``, with their defaults): dt_values, rate_values, rate_dt, counts, count_engines, form_seeds,
    precisions, precision_strain."""
    known = registry.options()
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise TypeError(f"make_plan() got unexpected keyword argument(s) {', '.join(unknown)}; the axes' "
                        f"options are {', '.join(known)}")
    axes = registry.names() if axes is None else tuple(axes)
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
        if a not in registry.names():
            raise CaseError("--axes", a, "some of " + ",".join(registry.names()))
    base_raw = json.loads(canon(dict(case.raw)))
    base_raw["branches"] = [b for b in base_raw["branches"] if b["name"] == branch]
    base_raw.pop("compare", None)
    b = next(x for x in case.branches if x.name == branch)
    braw = json.loads(canon(dict(branch_case(case, b, state_of_case(case)).raw)))    # the branch's own tables
    dt_crit = critical_step(case)[0]
    base = Base(case, b, base_raw, braw, dt_crit, {})
    base.settings.update(axes=list(axes), engines=list(engines), dt_case=case.dt, dt_crit=dt_crit,
                         platen_speed_case=platen_speed(braw), time_unit_s=time_unit(braw)[1], n_case=base.n0)
    points: list[Point] = []
    for ax in registry.ALL:                         # the registry's order, whatever the order of --axes
        if ax.name in axes:
            points += ax.points(base, list(engines), **{k: options.get(k, v) for k, v in ax.options.items()})
    # validate every point's case now: bad input is reported before anything runs
    for p in points:
        raw = apply_overrides(p.base if p.base is not None else braw, p.overrides)
        case_from_dict(raw, source=case.source, validate_branches=False)
    for pr in base.preps.values():
        case_from_dict(pr.raw, source=case.source)
    return Plan(str(case_path), case.name, branch, base_raw, dt_crit, base.preps, points, base.settings)
