"""``compare``: run one case on several engines and judge every pair (the first engine against each other)."""
from __future__ import annotations

from pathlib import Path

from reference_dem.errors import ResultError

from ..progress import Batch
from . import biaxial, diagnosis, events, scenes, series, trajectory
from .figures import fig_chains, fig_divergence, fig_ensemble, fig_fabric, fig_overlay
from .page import summary_lines, write_page, write_tables
from .runs import (Request, branch_results, compress_engine_output, declared_options, keep_read_snapshots,
                   rigid_limit_quantities, same_packing, submit)
from .verdicts import EXIT_CODES, EXIT_FAILED, Verdict, overall
from .verification import verification, verification_cases, verification_requests


def _kn(case) -> float:
    return float(case.param("normal_spring", "kn")) if case.has("normal_spring") else 0.0


def _g(case) -> float:
    return float(case.param("gravity", "g")) if case.has("gravity") else 0.0


def pair_checks(case, name: str, run_a, run_b, eng: str, tol: dict, res=None):
    """(verdicts, divergence info, trajectory) of one run of the reference (``run_a``) against ``eng``'s."""
    ref = run_a.meta.get("engine", {}).get("name", "reference")
    pair = f"{ref}/{eng}"
    rigid = rigid_limit_quantities(eng)
    decisive = rigid is None
    r_min = float(run_a.particles.r.min())
    tr = trajectory.trajectory(run_a, run_b)
    budget = trajectory.budget_of(run_a, r_min, _g(case))
    info = trajectory.classify(tr, budget, tol["divergence_onset"])
    info["budget"] = budget.text(info["k_class"])
    info["budget_obj"] = budget
    out = []
    if info["class"] == "undetermined" or not info["moves"]:
        out.append(Verdict("divergence", name, "same-start divergence", pair, "no motion to compare",
                           float("nan"), float("nan"), None,
                           "no shared snapshot after the start" if info["class"] == "undetermined"
                           else "nothing moves in the reference run: no trajectory to judge"))
    else:
        k = info["k_class"]             # the snapshot that decides the class (the worst up to the onset)
        lim = (float(budget.rounding(k)) + budget.integrator) / r_min
        dep = info["departure"]
        later = (f", {info['class']} from t = {info['t_class']:.4g} s ({info['d_class']:.2e} r_min)"
                 if info["k_class"] != info["k_first"] else "")
        out.append(Verdict(
            "divergence", name, "same-start divergence", pair,
            f"identical at all {int((tr['k'] > 0).sum())} shared snapshots after the start"
            if info["class"] == "identical" else
            f"first difference {info['first']:.2e} r_min at t = {info['t_first']:.4g} s (disc {info['disc']})"
            f"{later}, onset t = {info['onset_t']:.3g} s", info["d_class"], lim,
            (info["class"] in trajectory.FAITHFUL) if decisive else None,
            f"{info['class']}; {info['budget']}"
            + (f"; first disc out of the rounding budget: {dep['disc']} at t = {dep['t']:.4g} s" if dep else "")
            + ("" if decisive else "; rigid limit: another contact law, so not judged")))
    onset = info["onset_t"] if info["onset_t"] == info["onset_t"] else float("inf")
    out += series.wall_checks(run_a, run_b, pair, name, budget, _kn(case), onset, decisive, info)   # to R(k) + D
    out += series.energy_checks(run_a, run_b, pair, name, tol, onset, decisive, eng)
    out += events.event_checks(run_a, run_b, pair, name, tol, decisive, eng, onset,
                               case.has("tangential_spring") or case.has("rolling_resistance"))
    out += scenes.scene_checks(case, name, run_a, run_b, pair, tol, not decisive)   # scenes (incline, hopper ...)
    if res is not None:
        out += biaxial.same_start_checks(res[0], res[1], onset, pair, name, tol, rigid)
    return out, info, tr


def history_note(case, out: Path) -> str:
    """What the history reset changes on the reference (``crossdem.history.reset_effect``, measured once per case
    text: ``out/effect.json``), one line."""
    import json
    from reference_dem.case import dump_toml
    from reference_dem.fileio import atomic_text, read_json
    try:
        from ..history import reset_effect
    except ImportError:
        return "what the history reset changes: crossdem.history is not available"
    saved = read_json(out / "effect.json") if (out / "effect.json").exists() else None
    if isinstance(saved, dict) and saved.get("case") == dump_toml(case.raw):
        effect = saved["effect"]
    else:
        effect = reset_effect(case, out)
        atomic_text(out / "effect.json", json.dumps({"case": dump_toml(case.raw), "effect": effect}, default=str))
    parts = []
    for b, d in (effect.get("branches") or {}).items():
        parts.append(f"{b}: " + ", ".join(f"{q} {d['keep'][q]:.4g} with history, {d['reset'][q]:.4g} reset"
                                          for q in d.get("keep", {}) if isinstance(d["keep"][q], (int, float))))
    return "what the history reset changes on the reference (crossdem.history): " + ("; ".join(parts) or "nothing")


def _cases(case, engines, engine_overrides):
    from ..api import with_overrides
    return {e: with_overrides(case, list(engine_overrides.get(e, ()))) if engine_overrides and engine_overrides.get(e)
            else case for e in engines}


def lost_rows(pair: str, names, errors: list[str]) -> list[Verdict]:
    """The rows of a pair that lost a run: not judged, naming what failed."""
    return [Verdict("run", n, "run failed", pair, "", float("nan"), float("nan"), None,
                    "not judged: " + "; ".join(errors)) for n in names]


def compare(case, engines: list[str], out: Path, overrides=(), log=print, cases_dir="cases", quiet: bool = False,
            engine_overrides: dict | None = None, jobs: int | None = 1, scheduler: str | None = None
            ) -> tuple[int, list[Verdict]]:
    """Run (or reuse) and judge; ``cases_dir`` holds the verification cases; ``quiet``: no progress lines;
    ``engine_overrides``: {engine: ["key=value", ...]} applied to that engine's case only (a deliberate
    difference, for tests). The runs go through ``crossdem.executor`` as batches of independent runs: the
    main runs, the ensemble's and the verification suite's, then the diagnosis reruns; ``jobs``: runs at once
    on this machine (1: one after the other, in this process; None: one per core), ``scheduler``: a
    dask.distributed scheduler's address, or 'local'. Returns (exit status: 0 AGREE, 3 DIFFER, 4 NOT JUDGED,
    1 a run failed (the report says which, and what could be judged); the verdicts)."""
    from ..executor import make_executor
    verification_cases(cases_dir, case)        # a missing verification case: refused before anything is written
    with make_executor(jobs, scheduler) as executor:
        return _compare(case, engines, Path(out), overrides, log, cases_dir, quiet, engine_overrides or {}, executor)


def _compare(case, engines, out: Path, overrides, log, cases_dir, quiet, engine_overrides, executor):
    from reference_dem.case import dump_toml, load_case
    from reference_dem.results import load_run
    tol = dict(case.compare)
    out.mkdir(parents=True, exist_ok=True)
    external = [e for e in engines[1:] if e != "reference" and rigid_limit_quantities(e) is None]
    ref_options = declared_options("reference", {"history": "reset"}) if external else {}
    options = {e: (ref_options if e == "reference" else {}) for e in engines}
    cases = _cases(case, engines, engine_overrides)
    names = [b.name for b in case.branches] if case.branches else [case.name]
    log(f"compare {case.name}: engines {', '.join(engines)}")
    seeds = list(case.compare["seeds"])
    seed_cases = {s: load_case(case.source, list(overrides) + [f"particles.generate.seed={s}"]) for s in seeds}
    own = {s for s, cs in seed_cases.items() if same_packing(cs, case)}
    checked = [e for e in engines if rigid_limit_quantities(e) is None]
    ver_requests = verification_requests(checked, out, cases_dir, case)      # (impact, floor, Chung & Ooi Test 4)
    batch = Batch(len(engines) * (1 + len(seeds) - len(own)) + len(ver_requests), quiet=quiet)
    # the first batch: every run that depends on no other's result
    main = {e: Request(f"compare/runs/{e}", cases[e], e, out / "runs" / e, options[e]) for e in engines}
    ensemble = case.specimen is not None and len(seeds) >= 2
    # a seed whose case text is every engine's main case is the main runs' own packing: taken from them
    from_main = {s for s in own if all(dump_toml(seed_cases[s].raw) == dump_toml(cases[e].raw) for e in engines)}
    members = {(s, e): Request(f"compare/seed{s}/{e}", _cases(seed_cases[s], [e], engine_overrides)[e], e,
                               out / "ensemble" / f"seed{s}" / e, options[e])
               for s in (seeds if ensemble else []) if s not in from_main for e in engines}
    status = submit(list(main.values()) + list(members.values()) + ver_requests, executor, log, batch)
    lost = {k: err for k, err in status.items() if err}
    live = [e for e in engines if not status[main[e].key]]
    dirs = {e: main[e].dirs() for e in engines}
    runs = {n: {e: load_run(dirs[e][n]) for e in live} for n in names}
    for n in names:
        for e in live:
            compress_engine_output(dirs[e][n])
    results = {}
    if case.specimen is not None:
        try:
            results = {n: {e: branch_results(dirs[e][n]) for e in live} for n in names}
        except ResultError as err:
            log(f"  no specimen quantities: {err}")
    ref = engines[0]
    verdicts: list[Verdict] = []
    notes = []
    if ref_options and case.branches:
        notes.append(f"the reference ran with history={ref_options['history']} (its branches start without contact "
                     f"history, as {', '.join(external)} do)")
    elif external and case.branches:
        notes.append("the reference ran with today's branch start (no contact history kept: what history=reset "
                     "gives; the option is not available in this version)")
    per_pair, div_info, div_curves, budgets = {}, {}, {}, {}
    judged = [e for e in engines[1:] if ref in live and e in live]
    for n in names:
        for e in engines[1:]:
            if e not in judged:
                verdicts += lost_rows(f"{ref}/{e}", [n], [lost[main[x].key] for x in (ref, e) if x not in live])
                continue
            res = (results[n][ref], results[n][e]) if results else None
            rows, info, tr = pair_checks(cases[ref], n, runs[n][ref], runs[n][e], e, tol, res)
            per_pair[(n, e)] = (rows, info, tr)
            div_info[(n, e)] = info
            div_curves[f"{ref}-{e} {n}"] = (tr["t"], tr["d"])
            b = info["budget_obj"]
            budgets[f"{ref}-{e} {n}"] = (tr["t"], b.rounding(tr["k"]) + b.integrator)
            verdicts += rows
        for e in live:
            verdicts.append(series.balance_check(runs[n][e], e, n, tol))
    # diagnosis: a pair beyond rounding or with a failed decisive check, rerun in the other engine's conventions
    # (the second batch: the reruns of every such pair at once)
    reruns = {}
    for e in judged:
        failed = {n: per_pair[(n, e)] for n in names if any(v.passed is False for v in per_pair[(n, e)][0])
                  or per_pair[(n, e)][1]["class"] in ("discretisation", "mismatch")}
        if not failed or e not in external or ref != "reference":
            continue
        conv, why = diagnosis.conventions_of(e, cases[ref])
        if conv is None:
            for n, (rows, info, _) in failed.items():
                diagnosis.unexplained(rows, why)
                info["diagnosis"] = f"unexplained ({why})"
            continue
        reruns[e] = (failed, conv, diagnosis.rerun_requests(cases[ref], e, out / "runs" / e, list(failed), out, conv,
                                                            ref_options))
    status2 = submit([r for _, _, rq in reruns.values() for r in rq.values()], executor, log, batch)
    lost.update({k: err for k, err in status2.items() if err})
    for e, (failed, conv, requests) in reruns.items():
        for n, (rows, info, _) in failed.items():
            err = status2[requests[n].key]
            if err:
                diagnosis.unexplained(rows, f"the rerun in {'+'.join(conv)} failed: {err}")
                info["diagnosis"] = f"rerun in {'+'.join(conv)} failed"
                continue
            again, info2, tr2 = pair_checks(cases[ref], n, load_run(requests[n].out), runs[n][e], e, tol)
            info2["residual"] = diagnosis.residual(tr2, info["k_class"]) / float(runs[n][ref].particles.r.min())
            diagnosis.explain(rows, {(v.kind, v.quantity): v for v in again}, info, info2, conv,
                              float(runs[n][ref].particles.r.min()), info["budget_obj"])
            info["diagnosis"] = (f"rerun in {'+'.join(conv)}: residual {info2['residual']:.2e} r_min, class "
                                 f"{info2['class']}")
    # history: what the reset changes on the reference (crossdem.history, where available)
    if ref_options and case.branches:
        notes.append(history_note(case, out / "history"))
    # ensemble: the members of a pair that lost one are not judged
    ens = {n: {e: [] for e in engines} for n in names}
    if results and len(seeds) >= 2:
        for s in seeds:
            if s in from_main:
                log(f"  seed {s}: the main runs in {out / 'runs'} (the same case text)")
            for e in live:
                if s in from_main:
                    for n in names:
                        ens[n][e].append(results[n][e])
                elif not status[members[(s, e)].key]:
                    d = members[(s, e)].dirs()
                    for n in names:
                        ens[n][e].append(keep_read_snapshots(d[n], branch_results(d[n])))
        for n in names:
            for e in judged:
                errors = [lost[members[(s, x)].key] for s in seeds if s not in from_main for x in (ref, e)
                          if status[members[(s, x)].key]]
                verdicts += (lost_rows(f"{ref}/{e}", [n], errors) if errors else
                             biaxial.ensemble_checks(ens[n][ref], ens[n][e], f"{ref}/{e}", n, tol,
                                                     rigid_limit_quantities(e)))
    # the verification suite: its own section, with the case's material parameters, not in the verdict
    ver = verification(checked, out, log, cases_dir, batch, case, status=status)
    figs = []
    for n in (names if results else []):
        for fname, fn in ((f"overlay_fig3_{n}.png", fig_overlay), (f"overlay_fig5_{n}.png", fig_fabric),
                          (f"force_chains_{n}.png", fig_chains)):
            fn(results[n], n, out / fname)
            figs.append(fname)
        if len(seeds) >= 2:
            fig_ensemble({e: v for e, v in ens[n].items() if len(v) == len(seeds)}, n, out / f"ensemble_{n}.png")
            figs.append(f"ensemble_{n}.png")
    if any(len(t) for t, _ in div_curves.values()):
        r_min = float(case.particles.r.min())
        fig_divergence(div_curves, r_min, out / "divergence.png", budgets)
        figs.insert(0, "divergence.png")
    verdict, passed, n_dec = overall(verdicts)
    if lost:
        verdict = "NOT JUDGED" if verdict == "AGREE" else verdict      # never AGREE with a run lost
        notes.append(f"{len(lost)} run{'s' if len(lost) > 1 else ''} failed (their checks are not judged): "
                     + "; ".join(lost.values()))
    lines = summary_lines(case, engines, verdict, passed, n_dec, notes, div_info)
    write_tables(verdicts, ver, out)
    write_page(case, engines, verdicts, figs, tol, verdict, (passed, n_dec), out, results, ver, lines)
    log(f"verdict: {verdict} ({passed}/{n_dec} decisive checks pass); report {out / 'report.html'}")
    if lost:
        for err in lost.values():
            log(f"  run failed: {err}")
        return EXIT_FAILED, verdicts
    if verdict == "NOT JUDGED":
        log("  no decisive check compares two engines on this case (see the report)")
    return EXIT_CODES[verdict], verdicts
