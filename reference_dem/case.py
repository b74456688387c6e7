"""The case model: one TOML file, loaded once into frozen, validated values.

``load_case(path, overrides)`` is the only entry point. Unknown keys, missing parameters and
unphysical values raise ``CaseError`` naming the dotted key, the value and what was expected.
Names (case, branch, stage, wall) follow ``reference_dem.names``; values whose derived masses,
inertias, kinetic energy or critical step are zero, infinite or NaN are refused
(``reference_dem.estimate.check_scales``); the placement check is a cell grid (``packing``).
Units are SI throughout. Geometry (walls: planes and segments, ``walls``), interaction (``effects``) and motion (a
wall's ``motion``) are kept apart. Sign conventions: y points up, gravity acts along -y; a
wall's ``normal`` is a unit vector pointing into the domain (towards the discs).
"""
from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .effects import EFFECTS, Param
from .errors import CaseError
from .estimate import check_masses, check_scales
from .names import check_name
from .restart import (STATE_FORMAT, STATE_FORMATS, apply_state_walls, packing_state, read_state, state_history,
                      state_keeps, state_of_case)
from .stages import Branch, Stage, WallMotion, parse_stages
from .tables import Table as _Table, check_number, unknown
from .walls import Wall, parse_walls

__all__ = ["Wall", "WallMotion", "Particles", "Effect", "Case", "COMPARE_DEFAULTS", "load_case", "case_from_dict",
           "branch_case", "dump_toml", "parse_override", "apply_override", "STATE_FORMAT", "STATE_FORMATS",
           "read_state", "state_history", "state_keeps", "state_of_case", "packing_state", "CaseError"]


# ----------------------------------------------------------------------------- values
@dataclass(frozen=True)
class Particles:
    x: np.ndarray
    y: np.ndarray
    r: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    omega: np.ndarray
    overlap_tolerance: float
    generator: Mapping | None = None

    @property
    def n(self) -> int:
        return len(self.r)


@dataclass(frozen=True)
class Effect:
    name: str
    params: Mapping[str, Any]


@dataclass(frozen=True)
class Case:
    name: str
    description: str
    thickness: float
    density: float
    particles: Particles
    walls: tuple[Wall, ...]
    effects: Mapping[str, Effect]
    dt: float
    force_dt: bool
    skin: float
    series_every: int
    snapshot_every: int
    stages: tuple[Stage, ...]
    specimen: Mapping[str, tuple[str, str]] | None = None     # {'axial': (bottom, top), 'lateral': (left, right)}
    compare: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType(dict(COMPARE_DEFAULTS, seeds=())))
    branches: tuple["Branch", ...] = ()
    source: str = ""
    raw: Mapping = field(default_factory=dict, repr=False)
    snapshot_times: tuple[float, ...] = ()     # [output] snapshot_times (s from the run's start), sorted

    def has(self, effect: str) -> bool:
        return effect in self.effects

    def param(self, effect: str, name: str):
        return self.effects[effect].params[name]

    def mass(self) -> np.ndarray:
        """C1: m = rho * pi * R^2 * t."""
        return self.density * math.pi * self.particles.r ** 2 * self.thickness

    def inertia(self) -> np.ndarray:
        """C1: I = m R^2 / 2 (solid disc)."""
        return 0.5 * self.mass() * self.particles.r ** 2


# [compare]: tolerances of the cross-engine comparison (crossdem compare), with their defaults. Which
# quantity reads which key is declared in reference_dem.quantities (Quantity.key); the other keys are
# the curve, energy, divergence, ensemble and verification checks of crossdem.compare.
COMPARE_DEFAULTS = {
    "peak_ratio_rtol": 0.05,          # relative difference of the peak stress ratio
    "eps1_at_peak_atol": 0.02,        # axial strain at peak
    "eps_v_atol": 0.005,              # volumetric strain at peak and at the end
    "ratio_rms_atol": 0.05,           # RMS difference of sigma1/sigma3 (eps1) over a range
    "eps_v_rms_atol": 0.002,          # RMS difference of eps_v (eps1) over a range
    "coordination_atol": 0.2,
    "fabric_a_atol": 0.05,            # fabric and force anisotropies
    "fabric_theta_atol_deg": 15.0,
    "dilatancy_rate_atol": 0.1,       # -d eps_v/d eps1 over the last two thirds of the compression
    "energy_balance_rel": 0.01,       # |balance error| / energy scale, engines that report it
    "event_atol": 1.0e-3,             # collision events: e_n, e_t, rebound angle / 90 deg, spin r / |v|
    "divergence_onset": 0.01,         # distance / r_min that marks the onset of chaotic divergence
    "ensemble_k": 2.0,                # engines differ if |mean_A - mean_B| > k * sqrt(s_A^2/n_A + s_B^2/n_B)
    "verification_rtol": 1.0e-3,      # contact-level cases against the analytic answers
}
COMPARE_LISTS = {"seeds": []}         # ensemble of initial packings (particles.generate.seed values)
# the tables of a case file (case_from_dict reads each one that is present)
TABLES = ("case", "geometry", "material", "walls", "particles", "effects", "time", "neighbours", "output", "stages",
          "specimen", "compare", "branches")

# ----------------------------------------------------------------------------- reading helpers
def _readonly(a) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    a.setflags(write=False)
    return a


# ----------------------------------------------------------------------------- sections
def _effects(t: _Table) -> dict[str, Effect]:
    out = {}
    for name in list(t.data):
        if name not in EFFECTS:
            t.taken.add(name)
            raise CaseError(t.key(name), t.data[name], unknown("effect name", name, EFFECTS))
        spec = EFFECTS[name]
        et = t.table(name, known=spec.params)
        params = {}
        for pname, p in spec.params.items():
            key = et.key(pname)
            if p.choices is not None:
                params[pname] = et.string(pname, p.default, p.choices)
            else:
                params[pname] = check_number(key, et.raw(pname, p.default), p)
        et.done()
        out[name] = Effect(name, MappingProxyType(params))
    for name in out:
        for req in EFFECTS[name].requires:
            if req not in out:
                raise CaseError(f"effects.{name}", "listed", f"effect '{req}' listed too (it is required by '{name}')")
    if "normal_spring" not in out:
        raise CaseError("effects.normal_spring", None, "a normal_spring effect (every scene needs a contact law)")
    return out


def _particles(t: _Table, density: float, walls, base_dir: Path | None = None, thickness: float = 1.0) -> Particles:
    tol = t.number("overlap_tolerance", 0.0, lo=0.0, hi=0.5, unit="(fraction of the smaller radius)")
    has_list, has_gen, has_pack = t.has("list"), t.has("generate"), t.has("packing")
    if has_list + has_gen + has_pack != 1:
        raise CaseError(t.key("list"), None, "exactly one of particles.list, particles.generate, particles.packing")
    generator = None
    check_pairs = True
    if has_pack:
        state = read_state(t.raw("packing"), t.key("packing"), base_dir)
        arrays = {c: np.asarray(state["particles"][c], dtype=float) for c in ("x", "y", "r", "vx", "vy", "omega")}
        generator = MappingProxyType({"packing": str(t.raw("packing"))})
        check_pairs = False      # a saved state carries the overlaps of its contacts
    elif has_list:
        items = t.raw("list")
        if not isinstance(items, list) or not items:
            raise CaseError(t.key("list"), items, "a non-empty array of {x, y, r[, vx, vy, omega]} tables")
        arrays = _list_arrays(items)
        cols = {c: [] for c in ("x", "y", "r", "vx", "vy", "omega")}
        for k, item in enumerate(items if arrays is None else ()):     # the per-item reader names what is wrong
            pt = _Table(item, t.key(f"list[{k}]"), _LIST_COLUMNS)
            cols["x"].append(pt.number("x"))
            cols["y"].append(pt.number("y"))
            cols["r"].append(pt.number("r", lo=0.0, lo_open=True, unit="m"))
            cols["vx"].append(pt.number("vx", 0.0))
            cols["vy"].append(pt.number("vy", 0.0))
            cols["omega"].append(pt.number("omega", 0.0))
            pt.done()
        if arrays is None:
            arrays = {c: np.array(v) for c, v in cols.items()}
    else:
        from .packing import generate_assembly
        g = t.table("generate", known=("radii", "counts", "seed", "region", "gap"))
        radii = g.raw("radii")
        counts = g.raw("counts")
        if not isinstance(radii, list) or not radii:
            raise CaseError(g.key("radii"), radii, "a non-empty list of radii in m")
        for k, r in enumerate(radii):
            check_number(g.key(f"radii[{k}]"), r, Param(lo=0.0, lo_open=True, unit="m"))
        if not isinstance(counts, list) or len(counts) != len(radii) or not all(
                isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts) or sum(counts) == 0:
            raise CaseError(g.key("counts"), counts, f"a list of {len(radii)} non-negative integers, not all zero")
        seed = g.integer("seed")
        region = g.vector("region", n=4)
        if region[2] <= region[0] or region[3] <= region[1]:
            raise CaseError(g.key("region"), list(region), "[xmin, ymin, xmax, ymax] with xmax > xmin and ymax > ymin")
        gap = g.number("gap", 0.0, lo=0.0, unit="(fraction of the smaller radius)")
        g.done()
        generator = MappingProxyType({"radii": tuple(radii), "counts": tuple(counts), "seed": seed,
                                      "region": region, "gap": gap})
        x, y, r = generate_assembly([float(r) for r in radii], counts, seed, region, gap, key=g.key("region"))
        z = np.zeros_like(r)
        arrays = {"x": x, "y": y, "r": r, "vx": z, "vy": z, "omega": z}
    t.done()
    p = Particles(*(_readonly(arrays[c]) for c in ("x", "y", "r", "vx", "vy", "omega")), tol, generator)
    check_masses(p.r, density, thickness, t.key("generate.radii") if has_gen else t.key("list") if has_list
                 else t.key("packing"))
    _check_placement(p, walls, tol if check_pairs else 0.5, check_pairs)
    return p


_LIST_COLUMNS = ("x", "y", "r", "vx", "vy", "omega")
_LIST_KEYS = frozenset(_LIST_COLUMNS)


def _list_arrays(items) -> dict | None:
    """particles.list read at once (a few us per disc, for the lists of 10^6 discs a branch's state gives) when
    every item is a table of numbers among x, y, r, vx, vy, omega with x, y, r given, all finite, r > 0: the
    arrays; otherwise None, and the per-item reader raises the error it names."""
    for it in items:
        if (type(it) is not dict or not it.keys() <= _LIST_KEYS or "x" not in it or "y" not in it or "r" not in it
                or not all(type(v) is float or type(v) is int for v in it.values())):
            return None
    try:
        arrays = {c: np.array([it.get(c, 0.0) for it in items], dtype=float) for c in _LIST_COLUMNS}
    except OverflowError:
        return None
    if not all(np.isfinite(a).all() for a in arrays.values()) or not (arrays["r"] > 0).all():
        return None
    return arrays


def _check_placement(p: Particles, walls, tol: float, check_pairs: bool = True):
    """Discs inside every wall; no disc-disc or disc-wall overlap beyond tol * (smaller radius): a cell grid,
    O(N) (packing.check_placement)."""
    from .packing import check_placement
    check_placement(p.x, p.y, p.r, walls, tol, check_pairs)


# ----------------------------------------------------------------------------- overrides
def parse_override(text: str) -> tuple[str, Any]:
    """'key.path=value' -> (path, value); the value is read as TOML (number, bool, string, list)."""
    if "=" not in text:
        raise CaseError(text, text, "an override of the form key.path=value")
    key, value = text.split("=", 1)
    key = key.strip()
    try:
        v = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        v = value.strip()
    return key, v


def apply_override(data: dict, key: str, value) -> None:
    """Set a dotted key in the raw case; list items named by 'name' (walls, stages) are addressed by it."""
    parts = key.split(".")
    node = data
    for k, part in enumerate(parts[:-1]):
        nxt = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, list):
            nxt = next((item for item in node if isinstance(item, dict) and item.get("name") == part), None)
            if nxt is None:
                kind = {"walls": "wall", "stages": "stage", "branches": "branch"}.get(parts[k - 1] if k else "", "item")
                names = [item.get("name") for item in node if isinstance(item, dict) and "name" in item]
                raise CaseError(".".join(parts[:k + 1]), part, unknown(f"{kind} name", part, names))
        elif nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, (dict, list)):
            raise CaseError(".".join(parts[:k + 1]), nxt, f"a table to set '{parts[-1]}' in (it holds a value)")
        node = nxt
    if isinstance(node, list):
        raise CaseError(key, value, "a key inside a named item (e.g. walls.top.motion)")
    node[parts[-1]] = value


# ----------------------------------------------------------------------------- entry point
def load_case(path, overrides: list[str] | tuple[str, ...] = ()) -> Case:
    """Read, override and validate one case file. Raises CaseError; writes nothing."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CaseError("case file", str(path), f"a readable file ({e.strerror})") from None
    try:
        text = data.decode("utf-8-sig")      # a byte-order mark is UTF-8 too
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise CaseError("case file", str(path), f"UTF-8 text (TOML): byte {data[e.start]:#04x} at offset {e.start} "
                        f"(line {line}) is not UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError("case file", str(path), f"valid TOML ({e})") from None
    for ov in overrides:
        apply_override(data, *parse_override(ov))
    return case_from_dict(data, source=str(path))


def case_from_dict(data: dict, source: str = "", validate_branches: bool = True) -> Case:
    raw = copy.deepcopy(data)
    base_dir = Path(source).parent if source else None
    top = _Table(data, "", TABLES)
    ct = top.table("case")
    name = check_name("case", ct.key("name"), ct.string("name"))
    description = ct.string("description", "")
    ct.done()
    gt = top.table("geometry")
    thickness = gt.number("thickness", lo=0.0, lo_open=True, unit="m (C1: disc thickness)")
    gt.done()
    mt = top.table("material")
    density = mt.number("density", lo=0.0, lo_open=True, unit="kg/m^3")
    mt.done()
    walls = parse_walls(top.raw("walls", []))
    particles = _particles(top.table("particles"), density, walls, base_dir, thickness)
    effects = _effects(top.table("effects"))
    tt = top.table("time")
    dt = tt.number("dt", lo=0.0, lo_open=True, unit="s")
    force_dt = tt.boolean("force", False)
    tt.done()
    nt = top.table("neighbours", {})
    skin = nt.number("skin", 0.5 * float(particles.r.min()), lo=0.0, lo_open=True, unit="m")
    nt.done()
    ot = top.table("output", {})
    series_every = ot.integer("series_every", 100, lo=1)
    snapshot_every = ot.integer("snapshot_every", 0, lo=0)
    snapshot_times = ot.raw("snapshot_times", [])
    ot.done()
    stages = parse_stages(top.raw("stages"), walls, dt)
    for k, st in enumerate(stages):
        check_name("stage", f"stages[{k}].name", st.name)
        if any(other.name == st.name for other in stages[:k]):
            raise CaseError(f"stages[{k}].name", st.name, "a stage name not used before")
    snapshot_times = _snapshot_times(ot.key("snapshot_times"), snapshot_times, snapshot_every, stages, dt)
    if particles.generator is not None and "packing" in particles.generator and \
            effects["normal_spring"].params["form"] == "incremental" and \
            not state_keeps(read_state(particles.generator["packing"], base_dir=base_dir), "FN"):
        raise CaseError("effects.normal_spring.form", "incremental",
                        "'total' for a case that starts from this saved state: it carries no normal-force "
                        "history (only a state the reference saved in an incremental-spring run does), so the "
                        "incremental spring would start at zero force on the existing overlaps")
    specimen = None
    if top.has("specimen"):
        sp = top.table("specimen")
        names = {w.name for w in walls}
        specimen = {}
        for k in ("axial", "lateral"):
            v = sp.raw(k)
            bad = [x for x in v if x not in names] if isinstance(v, list) else []
            if isinstance(v, list) and len(v) == 2 and bad and isinstance(bad[0], str):
                raise CaseError(sp.key(k), v, "two wall names [first, second]: "
                                + unknown("wall name", bad[0], sorted(names)))
            if not isinstance(v, list) or len(v) != 2 or bad:
                raise CaseError(sp.key(k), v, "two wall names [first, second] from " + ", ".join(sorted(names)))
            specimen[k] = tuple(v)
        sp.done()
        specimen = MappingProxyType(specimen)
    for st in stages:
        if "axial_strain_above" in st.until and specimen is None:
            raise CaseError(f"stages.{st.name}.until.axial_strain_above", st.until["axial_strain_above"],
                            "a [specimen] table naming the axial walls")
    ct2 = top.table("compare", {})
    compare = {k: ct2.number(k, v, lo=0.0) for k, v in COMPARE_DEFAULTS.items()}
    seeds = ct2.raw("seeds", [])
    if not isinstance(seeds, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in seeds):
        raise CaseError(ct2.key("seeds"), seeds, "a list of integer seeds for particles.generate.seed")
    if seeds and not (isinstance(raw.get("particles"), dict) and "generate" in raw["particles"]):
        raise CaseError(ct2.key("seeds"), seeds, "a case whose particles are generated (particles.generate)")
    compare["seeds"] = tuple(seeds)
    ct2.done()
    branches = []
    for k, item in enumerate(top.raw("branches", [])):
        bt = _Table(item, f"branches[{k}]")
        bname = check_name("branch", bt.key("name"), bt.string("name"))
        ov = bt.raw("set", {})
        if not isinstance(ov, dict):
            raise CaseError(bt.key("set"), ov, "a table of dotted keys and values")
        ov = _flatten(ov)            # {"effects": {"coulomb": {"phi_deg": 15}}} == {"effects.coulomb.phi_deg": 15}
        bstages = bt.raw("stages")
        bt.done()
        branches.append(Branch(bname, MappingProxyType(dict(ov)), tuple(bstages) if isinstance(bstages, list)
                               else bstages))
    if branches and not any(st.save_state for st in stages):
        raise CaseError("branches", [b.name for b in branches], "a main stage with save_state = true to start from")
    top.done()
    case = Case(name, description, thickness, density, particles, walls, MappingProxyType(effects), dt, force_dt,
                skin, series_every, snapshot_every, stages, specimen, MappingProxyType(compare), tuple(branches),
                source, MappingProxyType(raw), snapshot_times)
    check_scales(case)            # masses, inertias, kinetic energy, critical step: finite and positive
    if validate_branches:
        for b in case.branches:    # bad input in a branch is reported now, before anything runs
            branch_case(case, b, state_of_case(case))
    return case


def _snapshot_times(key: str, times, snapshot_every: int, stages, dt: float) -> tuple[float, ...]:
    """[output] snapshot_times: times in s from the start of the run (for a branch: of the branch run, the
    shared state), an alternative to snapshot_every; each is taken at the nearest step. Sorted, distinct
    steps, after step 0 (the initial snapshot is always written) and within the longest the run can last
    (the sum of its stages' durations)."""
    if times == []:
        return ()
    total = sum(st.duration for st in stages)
    if not isinstance(times, list) or not all(isinstance(t, (int, float)) and not isinstance(t, bool)
                                              and math.isfinite(t) for t in times):
        raise CaseError(key, times, "a list of times in s from the start of the run")
    if snapshot_every:
        raise CaseError(key, times, f"either snapshot_times or snapshot_every (here {snapshot_every}), not both: "
                        "set snapshot_every = 0")
    steps = [round(t / dt) for t in times]
    if any(b <= a for a, b in zip(steps, steps[1:])):
        raise CaseError(key, times, f"times in increasing order, at least one step (dt = {dt:g} s) apart")
    if steps[0] < 1 or times[-1] > total * (1 + 1e-12):
        raise CaseError(key, times, f"times within the run: after its start (t >= dt / 2 = {dt / 2:g} s) and "
                        f"at most the sum of its stages' durations ({total:g} s)")
    return tuple(float(t) for t in times)


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


# ----------------------------------------------------------------------------- branches
def branch_case(case: Case, branch: Branch, state: dict, state_path: str | None = None) -> Case:
    """The case a branch runs: the main case's tables, particles and walls from the state, the branch's
    overrides and stages. Errors name the branch."""
    raw = copy.deepcopy(dict(case.raw))
    raw.pop("branches", None)
    raw.pop("compare", None)             # comparison settings belong to the whole case
    raw["case"] = dict(raw.get("case", {}), name=f"{case.name}.{branch.name}")
    if state_path is not None:
        raw["particles"] = {"packing": str(state_path)}
    else:
        raw["particles"] = {"list": [dict(zip(("x", "y", "r", "vx", "vy", "omega"), row))
                                     for row in zip(*(state["particles"][c]
                                                      for c in ("x", "y", "r", "vx", "vy", "omega")))],
                            "overlap_tolerance": 0.49}
    apply_state_walls(raw.get("walls", []), state)
    raw["stages"] = copy.deepcopy(list(branch.stages)) if isinstance(branch.stages, tuple) else branch.stages
    for k, v in branch.overrides.items():
        apply_override(raw, k, v)
    try:
        return case_from_dict(raw, source=case.source, validate_branches=False)
    except CaseError as e:
        raise CaseError(f"branches.{branch.name}: {e.key}", e.value, e.expected) from None


# ----------------------------------------------------------------------------- writing
def dump_toml(data: Mapping) -> str:
    """The raw case as TOML text (tables, arrays of tables, inline scalars/lists); reads back equal."""
    import json
    lines: list[str] = []

    def scalar(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)      # JSON string escapes are valid TOML basic strings
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, Mapping):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v)} to TOML")

    def is_table_array(v) -> bool:
        return isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v)

    def emit(table: Mapping, prefix: str):
        subs = []
        for k, v in table.items():
            if isinstance(v, Mapping) or (is_table_array(v) and prefix.count(".") < 0):
                subs.append((k, v))
            elif is_table_array(v) and k in ("walls", "stages") and not prefix:
                subs.append((k, v))
            else:
                lines.append(f"{k} = {scalar(v)}")
        for k, v in subs:
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, Mapping):
                lines.append("")
                lines.append(f"[{name}]")
                emit(v, name)
            else:
                for item in v:
                    lines.append("")
                    lines.append(f"[[{name}]]")
                    emit(item, name)

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"
