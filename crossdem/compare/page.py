"""The comparison's report: verdicts.csv, verification.csv, report.md and report.html."""
from __future__ import annotations

import html
from pathlib import Path

from reference_dem.fileio import atomic_text

from . import trajectory
from .runs import engine_label, rigid_limit_quantities

STATUS = {True: "agree", False: "DIFFER", None: "info"}


def write_tables(verdicts, ver, out: Path):
    import pandas as pd
    cols = ["kind", "branch", "quantity", "engines", "values", "difference", "tolerance", "passed", "note"]
    atomic_text(out / "verdicts.csv", pd.DataFrame([v.__dict__ for v in verdicts], columns=cols).to_csv(index=False))
    vcols = ["case", "quantity", "engine", "value", "exact", "rel_error", "tolerance", "passed", "note", "parameters"]
    atomic_text(out / "verification.csv", pd.DataFrame(ver, columns=vcols).to_csv(index=False))


def _fmt(x):
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def summary_lines(case, engines, verdict: str, passed: int, n: int, notes: list[str], div_info: dict) -> list[str]:
    """The report's opening lines (plain text): the verdict, the conditions of the runs, the divergence classes."""
    lines = [f"verdict: {verdict} ({passed}/{n} decisive checks pass; the verification suite is reported "
             f"apart and does not count)", f"engines: {', '.join(engines)}; pairs against {engines[0]}"]
    lines += notes
    lines.append(f"divergence error budget: {trajectory.FORMULA}")
    for (b, e), i in div_info.items():
        dep = i.get("departure")
        lines.append(f"{b}, {engines[0]} vs {e}: {i['class']} (first difference {i['first']:.2e} r_min at "
                     f"t = {i['t_first']:.4g} s, disc {i['disc']}; {i.get('budget', '')}; onset of divergence at "
                     f"t = {i['onset_t']:.3g} s"
                     + (f"; first disc out of the rounding budget: {dep['disc']} at t = {dep['t']:.4g} s" if dep else "")
                     + (f"; {i['diagnosis']}" if i.get("diagnosis") else "") + ")")
    return lines


def write_page(case, engines, verdicts, figs, tol, verdict: str, counts, out: Path, results, ver, lines):
    passed, n = counts
    rows = "\n".join(
        f"<tr class='{STATUS[v.passed]}'><td>{html.escape(v.kind)}</td><td>{html.escape(v.branch)}</td>"
        f"<td>{html.escape(v.quantity)}</td><td>{html.escape(v.engines)}</td><td>{html.escape(v.values)}</td>"
        f"<td>{_fmt(v.difference)}</td><td>{_fmt(v.tolerance)}</td><td>{STATUS[v.passed]}</td>"
        f"<td>{html.escape(v.note)}</td></tr>" for v in verdicts)
    ver_rows = "\n".join(
        f"<tr class='{STATUS[r['passed']]}'><td>{html.escape(r['case'])}</td><td>{html.escape(r['quantity'])}</td>"
        f"<td>{html.escape(r['engine'])}</td><td>{_fmt(r['value'])}</td><td>{_fmt(r['exact'])}</td>"
        f"<td>{_fmt(r['rel_error'])}</td><td>{_fmt(r['tolerance'])}</td><td>{STATUS[r['passed']]}</td>"
        f"<td>{html.escape(r.get('note', ''))}</td></tr>" for r in ver)
    tol_rows = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in tol.items())
    summary_rows = []
    from .biaxial import judged_quantities
    qs = judged_quantities(None)
    for b, res in results.items():
        for eng, r in res.items():
            rigid = rigid_limit_quantities(eng)
            summary_rows.append(f"<tr><td>{b}</td><td>{html.escape(engine_label(eng))}</td>" + "".join(
                f"<td>{r['q'][q]:.4g}</td>" if rigid is None or q in rigid else "<td>n/a (stiffness)</td>"
                for q in qs) + "</tr>")
    specimen = (f"<h2>Peak and fabric, one packing</h2><table><tr><th>branch</th><th>engine</th>"
                f"{''.join(f'<th>{q}</th>' for q in qs)}</tr>{''.join(summary_rows)}</table>") if results else ""
    imgs = "\n".join(f"<figure><img src='{f}' alt='{f}'><figcaption>{f}</figcaption></figure>" for f in figs)
    items = "".join(f"<li>{html.escape(x)}</li>" for x in lines)
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>crossdem compare: {html.escape(case.name)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1200px}} table{{border-collapse:collapse;font-size:12px}}
td,th{{border:1px solid #ccc;padding:2px 6px}} tr.DIFFER td{{background:#fdd}} tr.agree td{{background:#efe}}
tr.info td{{color:#666}} figure{{display:inline-block;margin:8px}} img{{max-width:560px}}</style></head>
<body>
<h1>{html.escape(case.name)}: {verdict}</h1>
<ul>{items}</ul>
<p>Decisive checks, each on the case's own runs: same-start trajectory divergence against the error budget
(diagnosed in the other engine's conventions when it is exceeded), wall forces and positions and energy terms
before the onset of divergence, collision events (restitution, tangential restitution, rebound angle, spin),
and for a specimen the curves before the onset and the ensemble test (|mean difference| &le; k x standard
error, k = {tol['ensemble_k']}). Checks that cannot fail (the quantities of the shared start state) are left
out; a case with no decisive check is NOT JUDGED.</p>
{specimen}
<h2>Figures</h2>{imgs}
<h2>Verdicts</h2>
<table><tr><th>kind</th><th>branch / run</th><th>quantity</th><th>engines</th><th>values</th><th>difference</th>
<th>tolerance</th><th>verdict</th><th>note</th></tr>{rows}</table>
<h2>Verification suite (apart: not in the verdict)</h2>
<table><tr><th>case</th><th>quantity</th><th>engine</th><th>value</th><th>exact</th><th>relative error</th>
<th>tolerance</th><th>result</th><th>note</th></tr>{ver_rows}</table>
<h2>Tolerances (case file [compare])</h2><table>{tol_rows}</table>
<script>
window.addEventListener('load', function () {{
  var imgs = document.images, ok = 0, bad = 0;
  for (var i = 0; i < imgs.length; i++) {{ if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; else bad++; }}
  document.body.setAttribute('data-images-ok', ok); document.body.setAttribute('data-images-broken', bad);
}});
</script>
</body></html>
"""
    atomic_text(out / "report.html", page)
    md = [f"# {case.name}: {verdict}", ""] + [f"- {x}" for x in lines] + [
        "", "| kind | branch | quantity | engines | values | difference | tolerance | verdict | note |",
        "|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {v.kind} | {v.branch} | {v.quantity} | {v.engines} | {v.values} | {_fmt(v.difference)} | "
           f"{_fmt(v.tolerance)} | {STATUS[v.passed]} | {v.note} |" for v in verdicts]
    md += ["", "## Verification suite (not in the verdict)", "",
           "| case | quantity | engine | value | exact | relative error | tolerance | result |",
           "|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['case']} | {r['quantity']} | {r['engine']} | {_fmt(r['value'])} | {_fmt(r['exact'])} | "
           f"{_fmt(r['rel_error'])} | {_fmt(r['tolerance'])} | {STATUS[r['passed']]} |" for r in ver]
    atomic_text(out / "report.md", "\n".join(md) + "\n")
