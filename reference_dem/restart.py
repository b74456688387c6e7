"""What a saved state holds beyond positions and whole-step velocities, and how a run starts from it.

``history_table(sim)`` is the ``history`` table of a state file (``case.STATE_FORMAT``
crossdem-state-2) written by the reference: everything its step carries from one step to the next,
as repr floats (exact through JSON):

- ``discs``: the leapfrog's half-step velocities v(n-1/2), omega(n-1/2) (the particles table of the
  state holds the whole-step ones, for any engine), the rotation angle theta, the force F(n), torque
  and the dashpot shares of F(n) that the next kick books (``fdamp``, ``tdamp``), and the effects'
  per-disc arrays (``effects.ARRAYS``, e.g. rolling resistance's torque);
- ``pairs`` / ``wall_pairs``: every contact-history row (the effects' ``H_*`` columns by name:
  tangential spring, incremental normal force, the last force and overlap) that is not all +0.0,
  disc pairs sorted by (i, j), disc-wall pairs by (i, wall);
- ``walls``: velocity v_w(n-1/2), the previous step's velocity (the wall work uses their mean), the
  force of the discs on the wall and its dashpot share (what the servo law and the wall work read);
- ``account``: the energy accumulators, the initial energy e0 and the heights y0 that gravity's work
  is counted from; ``step`` and ``t`` are the state's own.

``start(sim, state, mode)`` starts a ``Simulation`` from such a state:

- ``keep``: the physics continues exactly (the arrays above), the run's clock and energy account start
  afresh (step 0, t = 0, theta = 0, gravity's work from the present heights; the first kick's half step
  before t = 0 is credited back, as in the whole-step start);
- ``continue``: the clock and the account continue too (a restart): a stopped and restarted run writes
  the same bytes as an uninterrupted one (``tests/test_restart.py``). Needs the state's time step.

The contact list is rebuilt from the positions; the force loop visits pairs in (i, j) order whatever
the list's history (``neighbours.build_verlet`` keeps rows sorted), and pairs not in contact are
skipped before they add anything, so the list's rebuild schedule does not change a single bit.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import conventions, effects
from .errors import CaseError
from .walls import wall_table

# ----------------------------------------------------------------------------- state files
# crossdem-state-2: what crossdem-state-1 held (particles x, y, r and whole-step vx, vy, omega; walls name,
# point, normal), plus, when the reference wrote it, a "history" table with all the reference needs to continue
# exactly (reference_dem.engine, Simulation.state). A -1 file, or a -2 file without "history" (written from an
# external engine's snapshot), is read as a state without history. Each wall entry holds its "shape" (a file
# without it: a plane), a segment's "end", and, for a wall that rotates, "angle" (rad since t = 0); a rotated
# wall's point, end and normal are its present ones.
STATE_FORMAT = "crossdem-state-2"
STATE_FORMATS = ("crossdem-state-1", STATE_FORMAT)


def state_of_case(case) -> dict:
    """The case's own initial particles and walls, in the state-file layout."""
    p = case.particles
    return {"format": STATE_FORMAT,
            "particles": {c: getattr(p, c).tolist() for c in ("x", "y", "r", "vx", "vy", "omega")},
            "walls": [wall_table(w) for w in case.walls]}


def read_state(path, key: str = "particles.packing", base_dir: Path | None = None) -> dict:
    """Read a state (packing) file written by a run: particles and wall positions."""
    import json
    pth = Path(path)
    if base_dir is not None and not pth.is_absolute() and not pth.exists():
        pth = base_dir / pth
    try:
        state = json.loads(pth.read_text())
    except (OSError, ValueError) as e:
        raise CaseError(key, str(path), f"a readable state file ({e})") from None
    if state.get("format") not in STATE_FORMATS:
        raise CaseError(key, str(path), "a state file of format " + " or ".join(f"'{f}'" for f in STATE_FORMATS))
    return state


def state_history(state: dict) -> dict | None:
    """The contact history and integrator state of a state file (the reference's ``history`` table), or None:
    a crossdem-state-1 file or one written from another engine's snapshot carries none."""
    if state.get("format") == STATE_FORMAT and isinstance(state.get("history"), dict):
        return state["history"]
    return None


def state_keeps(state: dict, column: str) -> bool:
    """Whether a state holds the history column ``column`` (e.g. 'FN', 'FT') as its run's step kept it."""
    hist = state_history(state)
    return hist is not None and column in hist.get("kept", ())


def packing_state(case) -> dict | None:
    """The state file a case's particles come from (``[particles] packing``), read again; None otherwise."""
    gen = case.particles.generator
    if gen is None or "packing" not in gen:
        return None
    return read_state(gen["packing"], base_dir=Path(case.source).parent if case.source else None)


def apply_state_walls(raw_walls: list, state: dict) -> None:
    """The walls of a raw case (its ``[[walls]]`` tables, changed in place) where the state has them: a plane's
    point; a segment's ends and normal (a rotated segment has turned)."""
    saved = {w["name"]: w for w in state["walls"]}
    for w in raw_walls:
        s = saved.get(w.get("name"))
        if s is None:
            continue
        if w.get("shape", "plane") == "segment":
            if "end" in s:
                w["ends"] = [list(s["point"]), list(s["end"])]
                w["normal"] = list(s["normal"])
            elif "ends" in w:             # a state with the point only (an external engine's): the segment shifted
                (ax, ay), (bx, by) = w["ends"]
                dx, dy = s["point"][0] - ax, s["point"][1] - ay
                w["ends"] = [list(s["point"]), [bx + dx, by + dy]]
        else:
            w["point"] = list(s["point"])


# ----------------------------------------------------------------------------- history
HISTORY_MODES = ("keep", "reset", "continue")
# the hist columns by name, in index order (H_OUT_FN, H_OUT_FT, H_OUT_OV, H_FN, H_FT, ...), then the columns
# some engine conventions add (reference_dem.conventions.HIST) in a run that has them
_INDEX = {**{k: v for k, v in effects.INDEX.items() if k.startswith("H_")}, **conventions.HIST}
COLUMNS = tuple(sorted((k[2:] for k in _INDEX), key=lambda c: _INDEX["H_" + c]))
ACCUMULATORS = tuple(sorted((k[2:] for k in effects.INDEX if k.startswith("A_")),
                            key=lambda c: effects.INDEX["A_" + c]))


def check_history(case, history: str) -> None:
    """Refuse (CaseError, before anything runs) an unknown mode, or a reset of an incremental normal spring in a
    case that starts from a state or has branches (it would start at zero force on the existing overlaps)."""
    if history not in HISTORY_MODES:
        raise CaseError("--engine-opt history", history, "'keep', 'reset' or 'continue'")
    from_state = case.particles.generator is not None and "packing" in case.particles.generator
    if history == "reset" and (from_state or case.branches) and \
            case.param("normal_spring", "form") == "incremental":
        raise CaseError("--engine-opt history", history, "'keep' or 'continue' for an incremental normal spring "
                        "from a saved state (reset would start it at zero force on the existing overlaps)")


def saved_history(sim, history: str) -> dict | None:
    """The state's history table if this run starts from it; sets ``sim.history`` (what the run does: None when
    it does not start from a state, 'reset' when the state carries no history) and ``sim.history_source``."""
    check_history(sim.case, history)
    state = packing_state(sim.case)
    sim.history_source = str(sim.case.particles.generator["packing"]) if state is not None else None
    saved = state_history(state) if state is not None else None
    if state is None:
        sim.history = None
    elif saved is None:
        if history == "continue":
            raise CaseError("particles.packing", sim.history_source, "a state with the reference's history "
                            "(crossdem-state-2 written by the reference) to continue (history = continue)")
        sim.history = "reset"                   # a crossdem-state-1 file or another engine's: nothing to keep
    else:
        sim.history = history
    return saved if sim.history in ("keep", "continue") else None


def _rows(hist: np.ndarray) -> np.ndarray:
    """Indices of the rows that are not all +0.0 (bitwise, so that a -0.0 is kept as it is)."""
    return np.nonzero(np.any(hist.view(np.int64) != 0, axis=1))[0]


def kept_columns(plan) -> list[str]:
    """The history columns the step's effects carry from step to step (their ``SPEC.hist``)."""
    out = [c for name, _ in plan.active for c in effects.MODULES[name].SPEC.hist
           if not (name == "normal_spring" and plan.normal_form == "total")]    # FN: the incremental form's
    return out + [c for name in getattr(plan, "conventions", ()) for c in conventions.CONVENTIONS[name].hist]


def history_table(sim) -> dict:
    """The ``history`` table of the state at step n (see the module text)."""
    m = int(sim.start[-1])
    h = _rows(sim.hist[:m])
    wh = _rows(sim.whist)
    nw = max(sim.nw, 1)
    names = [w.name for w in sim.case.walls]
    discs = {"vx": sim.vel[:, 0], "vy": sim.vel[:, 1], "omega": sim.omega, "theta": sim.theta,
             "fx": sim.force[:, 0], "fy": sim.force[:, 1], "torque": sim.torque,
             "fdamp_x": sim.fdamp[:, 0], "fdamp_y": sim.fdamp[:, 1], "tdamp": sim.tdamp,
             **{a: getattr(sim, a) for a in effects.ARRAYS}}
    return {
        "engine": "reference", "dt": sim.case.dt, "step": sim.step, "t": sim.t,
        "velocities": "discs.vx, vy, omega: half-step v(n-1/2) of the leapfrog (particles: whole-step v(n))",
        "columns": list(COLUMNS[:sim.hist.shape[1]]), "kept": kept_columns(sim.plan),
        "conventions": list(getattr(sim, "conventions", ())),
        "pairs": {"i": sim.pair_i[:m][h].tolist(), "j": sim.nbr[:m][h].tolist(), "rows": sim.hist[:m][h].tolist()},
        "wall_pairs": {"i": (wh // nw).tolist(), "wall": [names[k] for k in (wh % nw)],
                       "rows": sim.whist[wh].tolist()},
        "discs": {k: np.asarray(v, dtype=np.float64).tolist() for k, v in discs.items()},
        "walls": [{"name": name, "velocity": sim.wvel[k].tolist(), "velocity_prev": sim.wvel_prev[k].tolist(),
                   "force": sim.wforce[k].tolist(), "damp": sim.wdamp[k].tolist(),
                   **(_rotation(sim, k) if name in sim.rotating else {})} for k, name in enumerate(names)],
        "account": {"acc": {a: float(sim.acc[effects.INDEX["A_" + a]]) for a in ACCUMULATORS},
                    "e0": sim.e0, "y0": sim.y0.tolist()},
    }


def _rotation(sim, k: int) -> dict:
    """A rotating wall's step state: omega(n+1/2), omega(n-1/2), the torque of F(n) about the centre and its
    dashpot share (what the next step's wall work reads)."""
    return {"omega": float(sim.womega[k, 0]), "omega_prev": float(sim.womega[k, 1]), "torque": float(sim.wtorque[k]),
            "tdamp": float(sim.wtdamp[k]), "roll": float(sim.wroll[k])}


def _columns(saved_cols, rows, width: int) -> np.ndarray:
    """Saved history rows in this run's column order (a column the state lacks is 0, one this run lacks dropped)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, len(saved_cols))
    out = np.zeros((rows.shape[0], width))
    for k, c in enumerate(saved_cols):
        if "H_" + c in _INDEX and _INDEX["H_" + c] < width:
            out[:, _INDEX["H_" + c]] = rows[:, k]
    return out


def _check(sim, hist: dict, source: str) -> None:
    d = hist["discs"]
    if len(d["vx"]) != sim.n:
        raise CaseError("particles.packing", source, f"a state whose history has {sim.n} discs, not {len(d['vx'])}")


def restore_physics(sim, hist: dict, source: str) -> None:
    """Half-step velocities, F(n) and its shares, contact histories, wall velocities and forces from the state;
    the contact list has been built from the positions. With another time step than the state's, the half-step
    velocities are v(n) - a(n) dt/2 from the state's whole-step ones (the rest is independent of dt)."""
    _check(sim, hist, source)
    d = hist["discs"]
    sim.force[:, 0], sim.force[:, 1] = d["fx"], d["fy"]
    sim.torque[:] = d["torque"]
    sim.fdamp[:, 0], sim.fdamp[:, 1] = d["fdamp_x"], d["fdamp_y"]
    sim.tdamp[:] = d["tdamp"]
    for a in effects.ARRAYS:
        getattr(sim, a)[:] = d.get(a, 0.0)
    if hist["dt"] == sim.case.dt:
        sim.vel[:, 0], sim.vel[:, 1] = d["vx"], d["vy"]
        sim.omega[:] = d["omega"]
    else:                                  # the case's (whole-step) velocities, half a new step back
        dt, g = sim.case.dt, sim.p[effects.INDEX["P_G"]]
        sim.vel[:, 0] -= 0.5 * dt * sim.force[:, 0] * sim.inv_m
        sim.vel[:, 1] -= 0.5 * dt * (sim.force[:, 1] * sim.inv_m - g)
        if sim.plan.rotation:
            sim.omega -= 0.5 * dt * sim.torque * sim.inv_I
    # disc pairs: the rebuilt list holds every pair within r_i + r_j + skin, each contact among them
    m = int(sim.start[-1])
    n = sim.n
    have = sim.pair_i[:m] * n + sim.nbr[:m]          # sorted: rows by i, j sorted within a row
    pairs = hist["pairs"]
    want = np.asarray(pairs["i"], dtype=np.int64) * n + np.asarray(pairs["j"], dtype=np.int64)
    at = np.searchsorted(have, want)
    bad = (at >= m) | (have[np.minimum(at, m - 1)] != want) if m else np.ones(want.shape, bool)
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise CaseError("particles.packing", source, f"a state whose contacts are pairs of touching discs "
                        f"(pair ({pairs['i'][k]}, {pairs['j'][k]}) is not within reach)")
    sim.hist[at] = _columns(hist["columns"], pairs["rows"], sim.hist.shape[1])
    names = [w.name for w in sim.case.walls]
    wp = hist["wall_pairs"]
    rows = _columns(hist["columns"], wp["rows"], sim.whist.shape[1])
    for k, (i, wname) in enumerate(zip(wp["i"], wp["wall"])):
        if wname in names:
            sim.whist[int(i) * sim.nw + names.index(wname)] = rows[k]
    for w in hist["walls"]:
        if w["name"] in names:
            k = names.index(w["name"])
            sim.wvel[k], sim.wvel_prev[k] = w["velocity"], w["velocity_prev"]
            sim.wforce[k], sim.wdamp[k] = w["force"], w["damp"]
            if "omega" in w:
                sim.womega[k] = w["omega"], w["omega_prev"]
                sim.wtorque[k], sim.wtdamp[k], sim.wroll[k] = w["torque"], w["tdamp"], w.get("roll", 0.0)


def start_account(sim) -> None:
    """A fresh energy account at the present step: as the whole-step start books it, the first kick's dissipated
    power and wall work over the half step before t = 0 are credited back."""
    dt, g = sim.case.dt, sim.p[effects.INDEX["P_G"]]
    sim.acc[:] = 0.0
    for name, _ in sim.plan.active:
        credit = getattr(effects.MODULES[name], "start_credit", None)
        if credit is not None:
            acc = next(iter(effects.MODULES[name].SPEC.acc))
            sim.acc[effects.INDEX["A_" + acc]] += credit(sim, dt, g)
    sim.acc[effects.INDEX["A_WALLWORK"]] += 0.5 * dt * float(np.sum(sim.wforce[sim.moving] * sim.wvel[sim.moving]))
    if sim.rotors.size:
        sim.acc[effects.INDEX["A_WALLWORK"]] += 0.5 * dt * float(sim.wtorque[sim.rotors] @ sim.womega[sim.rotors, 0])


def restore_clock(sim, hist: dict, source: str) -> None:
    """``continue``: the step, time, rotation angles and the energy account of the run that saved the state."""
    if hist["dt"] != sim.case.dt:
        raise CaseError("time.dt", sim.case.dt, f"the state's time step {hist['dt']!r} s to continue its run "
                        f"(history = continue; {source})")
    sim.step, sim.t = int(hist["step"]), float(hist["t"])
    sim.theta[:] = hist["discs"]["theta"]
    acc = hist["account"]["acc"]
    sim.acc[:] = 0.0
    for a, v in acc.items():
        if "A_" + a in effects.INDEX:
            sim.acc[effects.INDEX["A_" + a]] = v
    sim.y0[:] = hist["account"]["y0"]
    state = packing_state(sim.case)
    angles = {w["name"]: w["angle"] for w in state["walls"] if "angle" in w} if state is not None else {}
    for k, w in enumerate(sim.case.walls):
        sim.wangle[k] = angles.get(w.name, 0.0)
