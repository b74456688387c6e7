"""The energy account of a LIGGGHTS run, in every series row: the reference's ENERGY_COLUMNS with the
reference's definitions (``reference_dem.engine.Simulation.energies``).

| column | how |
|---|---|
| e_kin_trans, e_kin_rot | the deck's per-atom 1/2 m v^2, 1/4 m r^2 w^2 (whole-step v), `compute reduce sum` |
| e_spring_n, e_spring_t | `pair/gran/local` and `wall/gran/local` (overlap, shear history) dumped at every series row: 1/2 Kn delta^2, 1/2 Kt abs(shear)^2 (LIGGGHTS' elastic shear force is Kt shear); one row per pair (MPI duplicates dropped) and per disc and wall (the deepest triangle) |
| w_gravity | g (sum m y(0) - sum m y), sum m y from `compute reduce` |
| w_walls | summed in the deck every step as the reference books it: -F_w(n) . v_w(n) dt with the whole-step wall velocity v_w(n) = (p_w(n+1) - p_w(n-1)) / 2 dt (the first step's p_w(-1) is the deck's start one step back, so v_w(0) is the reference's mean of the wall's own and its first stage's velocity), from `fix ave/time` windows of 2 (force, point) and 3 (point) steps and a running `fix ave/time` |
| d_dashpot, d_slip, d_break | LIGGGHTS 3.8.0 reports no dissipation (its `computeDissipatedEnergy` books forces, not energies, and its wall part is a stub: src/fix_calculate_energy_wall.h): NaN where the effect is in the case, 0 where it is not (no dashpots: nothing dissipated by them; no coulomb or rolling resistance: no slip; no tangential spring: no spring energy left when a contact opens, the normal spring being of the total form) |
| e_balance_error | E - E0 - W_gravity - W_walls + D; NaN when a dissipation term is NaN |

A blow-up creates energy: ``created`` = E - E0 - W (> 0 beyond round-off and the dissipation's sign) is what
``reference_dem.completion`` can judge even where D is NaN, since D >= 0.
"""
from __future__ import annotations

import numpy as np

from . import walls as meshes
from .strict import check_frames, read_dump

PAIR_DUMP = "lig_epairs.dump"       # c_pp: tag_i tag_j shear(3) delta at every series row
WALL_DUMP = "lig_ewalls.dump"       # c_pw: mesh tag shear(3) delta at every series row
PAIR_COLUMNS = "c_pp[1] c_pp[2] c_pp[4] c_pp[5] c_pp[6] c_pp[7]"
WALL_COLUMNS = "c_pw[1] c_pw[3] c_pw[4] c_pw[5] c_pw[6] c_pw[7]"
SOURCE = ("LIGGGHTS deck: kinetic energies from compute reduce (whole-step v); spring energies 1/2 Kn delta^2, "
          "1/2 Kt |shear|^2 from pair/gran/local and wall/gran/local dumped at every series row; gravity work "
          "g (sum m y0 - sum m y); wall work -F_w(n).(p_w(n+1)-p_w(n-1))/2 summed every step in the deck; no "
          "dissipation is reported by LIGGGHTS 3.8.0 (NaN where the case dissipates)")


def series_extra(case) -> tuple[list[str], list[str]]:
    """(title columns, row values) the deck adds to lig_series.csv: sum m y and the cumulative wall work."""
    return ["sum_my", "w_walls_cum"], ["${summy}", "${wwork}"]


def deck_lines(case, every_step: bool) -> tuple[list[str], list[str]]:
    """(definitions, commands at a series row) of the energy outputs. ``every_step``: series_every = 1, the
    dumps are ``dump`` commands at every step instead of commands at the row."""
    nw = len(case.walls)
    L = ["# energy account (adapters/liggghts/energy.py): sum m y for the gravity work; the work of the walls on",
         "# the discs as the reference books it, -F_w(n-1).(p_w(n)-p_w(n-2))/2 at step n (force times whole-step",
         "# velocity), from windows of 2 (force, point) and 3 (point) steps: F(n-1) = 2 mean2(F) - F(n),",
         "# p(n-2) = 3 mean3(p) - 2 mean2(p)",
         "variable summy equal c_red[5]"]
    if nw:
        L.append("fix ewin all ave/time 1 1 1 " + " ".join(f"f_w{k}[1] f_w{k}[2] f_w{k}[7] f_w{k}[8]" for k in range(nw))
                 + " ave window 2")
        L.append("fix ewin3 all ave/time 1 1 1 " + " ".join(f"f_w{k}[7] f_w{k}[8]" for k in range(nw))
                 + " ave window 3")
        terms = []
        turning = [k for k, w in enumerate(case.walls) if meshes.rotating(case, w)]
        for k in range(nw):
            if k in turning:        # a rotating wall's work is its torque's (below): its point turns with it
                continue
            fx, fy, ax, ay = (f"f_ewin[{4 * k + i}]" for i in (1, 2, 3, 4))
            bx, by = f"f_ewin3[{2 * k + 1}]", f"f_ewin3[{2 * k + 2}]"
            terms.append(f"v_em{k}*((2*{fx}-f_w{k}[1])*(f_w{k}[7]-3*{bx}+2*{ax})"
                         f"+(2*{fy}-f_w{k}[2])*(f_w{k}[8]-3*{by}+2*{ay}))")
        dwall = f"-0.5*({'+'.join(terms)})" if terms else "0.0"
        if turning:
            # -T_c(n) omega(n) dt: the torque about the centre of the previous step (window of 2) and the whole-step
            # omega (the mean of the two steps' omega around it), the reference's -(F.v_w(Q)) summed over contacts
            L.append("fix erot all ave/time 1 1 1 " + " ".join(f"v_w{k}tq v_w{k}om" for k in turning)
                     + " ave window 2")
            rot = [f"v_em{k}*(2*f_erot[{2 * j + 1}]-v_w{k}tq)*f_erot[{2 * j + 2}]" for j, k in enumerate(turning)]
            dwall += f"-{case.dt!r}*({'+'.join(rot)})"
        L += [f"variable dwall equal {dwall}",
              "fix esum all ave/time 1 1 1 v_dwall ave running",
              "# the running mean over the steps 0..step of LIGGGHTS (sampled from its step 0 on) times their count",
              "variable wwork equal f_esum*(step+1)"] + stage_lines(case, case.stages[0])
    else:
        L.append("variable wwork equal 0.0")
    fmt = "'%.0f %.0f " + " ".join(["%.10g"] * 4) + "'"      # ids; shear and overlap to 1e-10
    pair_cols, wall_cols = PAIR_COLUMNS, WALL_COLUMNS
    cmds = []
    if every_step:
        L += [f"dump epairs all local 1 {PAIR_DUMP} {pair_cols}", f"dump_modify epairs format {fmt}"]
        if nw:
            L += [f"dump ewalls all local 1 {WALL_DUMP} {wall_cols}", f"dump_modify ewalls format {fmt}"]
    else:
        cmds.append(f"write_dump all local {PAIR_DUMP} {pair_cols} modify append yes format {fmt}")
        if nw:
            cmds.append(f"write_dump all local {WALL_DUMP} {wall_cols} modify append yes format {fmt}")
    return L, cmds


def stage_lines(case, stage) -> list[str]:
    """At a stage's start: em_k = 1 for each wall the stage moves (velocity or servo), 0 for a fixed one. The
    reference books the work of the walls it moves only, so a wall that stops loses the half step of its
    last whole-step velocity there; em_k does the same. (Defined after dwall, which reads them by name: a
    redefined variable moves to the end of LIGGGHTS' table and must not shift one a fix holds.)"""
    return [f"variable em{k} equal {0 if stage.walls[w.name].kind == 'fixed' else 1}"
            for k, w in enumerate(case.walls)]


def start_credit(case, ser: dict) -> float:
    """The reference's start credit (``Simulation._start_half_step``): the first step books F_w(0) over a whole
    step with the walls' own velocity; only its half after t = 0 belongs to the run."""
    return (sum(0.5 * case.dt * (ser[f"w{k}_fx"][0] * w.motion.velocity[0] + ser[f"w{k}_fy"][0] * w.motion.velocity[1])
                for k, w in enumerate(case.walls) if w.motion.kind == "velocity")
            + sum(0.5 * case.dt * ser[f"w{k}_tq"][0] * w.motion.omega
                  for k, w in enumerate(case.walls) if w.motion.kind == "rotate" and meshes.rotating(case, w)))


def _by_step(path, steps):
    """The dump's frames at the series steps (a ``dump`` also writes one at its set-up, step 0 of LIGGGHTS:
    frames at steps that are no series row are dropped; the last of one step is kept)."""
    frames = {}
    cols = (PAIR_COLUMNS if path.name == PAIR_DUMP else WALL_COLUMNS).split()
    for f in read_dump(path, cols):
        frames[f[0]] = f
    want = set(int(s) + 1 for s in steps)
    check_frames(path, [frames[k] for k in sorted(frames) if k in want], steps, "series rows")
    return [frames[int(s) + 1][2] for s in steps]


def spring_energies(case, engine_dir, steps, P) -> tuple[np.ndarray, np.ndarray]:
    """(e_spring_n, e_spring_t) at each series row from the energy dumps."""
    d = engine_dir
    en, et = np.zeros(len(steps)), np.zeros(len(steps))
    pairs = _by_step(d / PAIR_DUMP, steps)
    walls = _by_step(d / WALL_DUMP, steps) if case.walls else [np.zeros((0, 6))] * len(steps)
    for k, (a, w) in enumerate(zip(pairs, walls)):
        a = a[a[:, 5] > 0.0]
        lo, hi = np.minimum(a[:, 0], a[:, 1]), np.maximum(a[:, 0], a[:, 1])
        _, first = np.unique(lo * (2.0 ** 31) + hi, return_index=True)      # MPI: a pair listed by two ranks
        a = a[first]
        w = w[w[:, 5] > 0.0]
        order = np.lexsort((-w[:, 5], w[:, 0], w[:, 1]))                      # the deepest per disc and wall
        w = w[order]
        keep = np.ones(len(w), bool)
        keep[1:] = (w[1:, 0] != w[:-1, 0]) | (w[1:, 1] != w[:-1, 1])
        w = w[keep]
        en[k] = 0.5 * P["kn"] * (np.sum(a[:, 5] ** 2) + np.sum(w[:, 5] ** 2))
        if P["rot"]:
            et[k] = 0.5 * P["kt"] * np.sum(a[:, 2:5] ** 2)
        if P["wall_tang"]:
            et[k] += 0.5 * P["kt"] * np.sum(w[:, 2:5] ** 2)
    return en, et


def account(case, engine_dir, ser: dict, P, w_extra=None) -> tuple[dict, dict]:
    """({column: array over the series rows}, meta['energy']) from the series columns ``ser`` (name -> array);
    ``w_extra``: wall work the reference adds when it reads the account (rotating walls' last half step)."""
    steps = ser["step"].astype(np.int64)
    e_n, e_t = spring_energies(case, engine_dir, steps, P)
    g = case.param("gravity", "g") if case.has("gravity") else 0.0
    nan = float("nan")
    cols = {"e_kin_trans": ser["e_kin_trans"], "e_kin_rot": ser["e_kin_rot"], "e_spring_n": e_n, "e_spring_t": e_t,
            "w_gravity": g * (ser["sum_my"][0] - ser["sum_my"]),
            "w_walls": ser["w_walls_cum"] - ser["w_walls_cum"][0] + start_credit(case, ser)}
    if w_extra is not None:
        cols["w_walls"] = cols["w_walls"] + w_extra
    n = len(steps)
    cols["d_dashpot"] = np.full(n, nan if case.has("dashpots") else 0.0)
    cols["d_slip"] = np.full(n, nan if case.has("coulomb") or case.has("rolling_resistance") else 0.0)
    cols["d_break"] = np.full(n, nan if case.has("tangential_spring") else 0.0)
    e = cols["e_kin_trans"] + cols["e_kin_rot"] + e_n + e_t
    w = cols["w_gravity"] + cols["w_walls"]
    created = e - e[0] - w
    cols["e_balance_error"] = created + cols["d_dashpot"] + cols["d_slip"] + cols["d_break"]
    # the reference's energy_scale at the last row: the largest of |E0|, |E|, |W_gravity|, |W_walls|, D
    d_end = float(cols["d_dashpot"][-1] + cols["d_slip"][-1] + cols["d_break"][-1]) if n else 0.0
    scale = max(abs(e[0]), abs(e[-1]), abs(cols["w_gravity"][-1]), abs(cols["w_walls"][-1]),
                d_end if np.isfinite(d_end) else 0.0, 1e-300) if n else 1e-300
    err = float(cols["e_balance_error"][-1]) if n else nan
    terms = [c for c, v in cols.items() if c != "e_balance_error" and not np.isnan(v).any()]
    meta = {"balance_error_J": err, "balance_error_rel": err / scale, "terms": terms, "source": SOURCE,
            "created_max_J": float(np.max(created)) if n else nan, "scale_J": scale}
    return cols, meta
