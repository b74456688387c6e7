"""The sweep and the stability suite through the one executor (crossdem.executor, issue 17): the same run
directories and the same reports with --jobs 1, --jobs 2 and a dask LocalCluster (wall times aside: they are
each run's own, measured beside whatever else ran), and a run that fails or is lost is reported with its case
and engine while the rest goes on, exit status 1."""
import csv
import io
import json
import re
import time
from pathlib import Path

import pytest

from crossdem import stability as S
from crossdem import sweep as sw
from crossdem.cli import main
from tests.helpers import require

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "biaxial46.toml"
SUITE = ROOT / "cases" / "hard"
SHORT = "branches.phi30.stages.compression.until.axial_strain_above=0.005"
# a dask LocalCluster whose default HTTP port is taken (another cluster on this machine) warns and moves on
PORT_TAKEN = pytest.mark.filterwarnings("ignore:Port \\d+ is already in use:UserWarning",
                                        "ignore::ResourceWarning", "ignore::pytest.PytestUnraisableExceptionWarning")
RUNS = (("j1", ["--jobs", "1"]), ("j2", ["--jobs", "2"]), ("lc", ["--jobs", "2", "--scheduler", "local"]))
# the columns that are wall times or follow from them (the cost of accuracy: also the pareto_* flags), or the
# machine's state
TIME_COLUMNS = {"wall_time_s", "meta_wall_time_s", "prep_wall_time_s", "step_time_us", "cost_s",
                "load_average_1min", "converged_wall_time_s", "wall_s"}


def masked_csv(path: Path, out: Path) -> list[dict]:
    """A CSV's rows with the time columns blank and ``out`` written as <out> (run directories, messages)."""
    rows = list(csv.DictReader(io.StringIO(path.read_text().replace(str(out.resolve()), "<out>")
                                           .replace(str(out), "<out>"))))
    for r in rows:
        for k in r:
            if k in TIME_COLUMNS or k.startswith("pareto_"):
                r[k] = ""
        if "figures" in r:                          # (stability: a forced run's own wall time among the figures)
            r["figures"] = re.sub(r'"forced_wall_s": [0-9.e+-]+', '"forced_wall_s": 0', r["figures"])
    return rows


def masked_md(path: Path, out: Path) -> list[str]:
    """A report's lines with the cells of its time columns blank (a table's header names them), the machine's
    line (how times were measured) and the sweep's recommendations (the cheapest setting within 1 %: a cost
    figure) left out, ``out`` written as <out>."""
    lines, timed, in_table, skipping = [], set(), False, False
    text = path.read_text().replace(str(out.resolve()), "<out>").replace(str(out), "<out>")
    for line in re.sub(r"forced_wall_s = [0-9.e+-]+", "forced_wall_s = 0", text).splitlines():
        if line.startswith("## "):
            skipping = line.startswith("## Recommendation")       # (the cheapest setting: a cost figure)
        if skipping or line.startswith("Machine:") or line.startswith("Cell: outcome"):
            continue
        if line.startswith("|"):
            cells = line.split("|")
            if not in_table:
                timed = {i for i, c in enumerate(cells) if "time" in c}
            else:
                line = "|".join("" if i in timed else c for i, c in enumerate(cells))
        in_table = line.startswith("|")
        lines.append(line)
    return lines


def run_csvs(out: Path) -> dict:
    """{relative path: bytes} of every CSV (and saved state) of every run under ``out``, engine logs aside."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.relative_to(out).parts[0] in ("points", "prepare", "runs")
            and (p.suffix in (".csv", ".gz") or p.name.startswith("state_") or p.name == "initial_state.json")
            and "/engine/" not in f"/{p.relative_to(out)}"}


def assert_same_runs(a: Path, b: Path) -> None:
    fa, fb = run_csvs(a), run_csvs(b)
    assert sorted(fa) == sorted(fb) and len(fa) >= 4
    assert [k for k in fa if fa[k] != fb[k]] == []


# ----------------------------------------------------------------------------- the sweep
@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """Two axes of two points each on the branch cut at 0.5 % axial strain, once per way of running."""
    base = tmp_path_factory.mktemp("sweep_executor")
    outs, codes, walls = {}, {}, {}
    for name, extra in RUNS:
        out = base / name
        t0 = time.perf_counter()
        codes[name] = main(["sweep", str(CASE), "--out", str(out), "--axes", "dt,rate", "--engines", "reference",
                            "--values-dt", "1e-4,5e-5", "--values-rate", "0.02,0.01", "--set", SHORT, "--quiet"]
                           + extra)
        walls[name] = time.perf_counter() - t0
        outs[name] = out
    print("sweep wall times (s):", {k: round(v, 1) for k, v in walls.items()})
    return outs, codes


@PORT_TAKEN
def test_a_sweep_is_the_same_with_one_job_two_jobs_and_a_local_cluster(sweeps):
    outs, codes = sweeps
    assert codes == {"j1": 0, "j2": 0, "lc": 0}
    a = outs["j1"]
    rows = masked_csv(a / "sweep.csv", a)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"complete"}
    for name in ("j2", "lc"):
        b = outs[name]
        assert masked_csv(a / "sweep.csv", a) == masked_csv(b / "sweep.csv", b), name
        keep = ("axis", "engine", "quantity", "converged")              # the rest: the cheapest, a cost figure
        assert [{k: r[k] for k in keep} for r in masked_csv(a / "recommendations.csv", a)] == \
            [{k: r[k] for k in keep} for r in masked_csv(b / "recommendations.csv", b)], name
        assert masked_md(a / "sweep.md", a) == masked_md(b / "sweep.md", b), name
        assert_same_runs(a, b)
    # each point's time is its own run's (meta.json), and the report says how many ran at once
    for name in ("j1", "j2"):
        for pj in (outs[name] / "points").rglob("point.json"):
            res = json.loads(pj.read_text())
            meta = json.loads((pj.parent / "meta.json").read_text())
            assert res["meta_wall_time_s"] == meta["wall_time_s"] and res["jobs"] == int(name[1])
    assert "one run at a time" in (a / "sweep.md").read_text()
    assert "with up to 2 runs at once on" in (outs["j2"] / "sweep.md").read_text()
    assert "on the 2 workers of a dask LocalCluster" in (outs["lc"] / "sweep.md").read_text()


@PORT_TAKEN
def test_a_finished_sweep_runs_nothing_again_whatever_the_jobs(sweeps):
    out = sweeps[0]["j2"]
    seen = []
    rep = sw.sweep(CASE, out, [SHORT], log=seen.append, quiet=True, jobs=2, axes=("dt", "rate"),
                   engines=("reference",), dt_values="1e-4,5e-5", rate_values="0.02,0.01")
    assert "sweep: 0 point(s) run, 4 reused" in seen and len(rep["results"]) == 4


class Broken(sw.Axis):
    """An axis whose second point asks the engine for an option it does not have: that run fails in its worker."""
    name = "broken"
    options = {}
    xlabel, xquantity = "skin (m)", "skin"
    columns = ("skin",)

    def points(self, base, engines, **_) -> list:
        return [base.point(self.name, "reference", "ok", base.prep(), {"neighbours.skin": 0.003}, {"skin": 0.003}),
                base.point(self.name, "reference", "bad", base.prep(), {"neighbours.skin": 0.002}, {"skin": 0.002},
                           options={"no_such_option": 1})]

    def fineness(self, g) -> list:
        return list(g["skin"].sort_values(kind="stable").index)


def test_a_failed_point_is_named_the_rest_goes_on_and_the_exit_is_1(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sw.axes, "ALL", sw.axes.ALL + (Broken(),))
    out = tmp_path / "broken"
    code = main(["sweep", str(CASE), "--out", str(out), "--axes", "broken", "--engines", "reference", "--set", SHORT,
                 "--quiet", "--jobs", "2"])
    assert code == 1
    rows = {r["label"]: r for r in csv.DictReader(io.StringIO((out / "sweep.csv").read_text()))}
    assert rows["ok"]["status"] == "complete" and rows["bad"]["status"] == "failed"
    assert "no_such_option" in rows["bad"]["error_message"]
    md = (out / "sweep.md").read_text()
    assert "| broken | reference | bad | failed |" in md
    assert (out / "points" / "broken" / "reference" / "ok" / "point.json").exists()


def test_jobs_below_one_is_bad_input(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["sweep", str(CASE), "--out", str(out), "--axes", "dt", "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err and not out.exists()
    assert main(["stability", "--out", str(out), "--suite", str(SUITE), "--engines", "reference", "--cases", "05b",
                 "--jobs", "0"]) == 2
    assert not out.exists()


# ----------------------------------------------------------------------------- the stability suite
@pytest.fixture(scope="module")
def suites(tmp_path_factory):
    """Two hard cases (01b: refused, then forced to blow up; 05b: stable) on the reference and YADE (quick)."""
    require("yade")
    base = tmp_path_factory.mktemp("stability_executor")
    cases = S.suite_cases(SUITE, "01b,05b")
    outs = {}
    # (names of one length: a message is cut at a length, the run directory's path in it)
    for name, jobs, scheduler in (("j1", 1, None), ("j2", 2, None), ("lc", 2, "local")):
        outs[name] = base / name
        S.run_suite(outs[name], cases, ["reference", "yade"], quiet=True, jobs=jobs, scheduler=scheduler,
                    max_stage_steps=20_000)
    return outs


@PORT_TAKEN
def test_the_stability_suite_is_the_same_with_one_job_two_jobs_and_a_local_cluster(suites):
    a = suites["j1"]
    rows = masked_csv(a / "stability.csv", a)
    assert [(r["case"], r["engine"]) for r in rows] == [("01b_dt_1p1_crit", "reference"), ("01b_dt_1p1_crit", "yade"),
                                                        ("05b_disc_impact_4x", "reference"),
                                                        ("05b_disc_impact_4x", "yade")]
    assert rows[0]["outcome"] == "refused" and rows[0]["passed"] == "True"
    for name in ("j2", "lc"):
        b = suites[name]
        assert masked_csv(a / "stability.csv", a) == masked_csv(b / "stability.csv", b), name
        assert masked_md(a / "stability.md", a) == masked_md(b / "stability.md", b), name
        assert_same_runs(a, b)
    assert "Times (s): measured" not in (a / "stability.md").read_text()
    assert "with up to 2 runs at once" in (suites["j2"] / "stability.md").read_text()
    # a cell's time is its own runs' (meta.json) and its judging: never less than its run's own
    meta = json.loads((suites["j2"] / "runs" / "05b_disc_impact_4x" / "yade" / "run" / "meta.json").read_text())
    cell = next(r for r in csv.DictReader(io.StringIO((suites["j2"] / "stability.csv").read_text()))
                if r["case"] == "05b_disc_impact_4x" and r["engine"] == "yade")
    assert float(cell["wall_s"]) >= meta["wall_time_s"] - 1e-3


def test_a_lost_stability_run_is_named_and_the_exit_is_1(tmp_path, monkeypatch):
    """The executor loses YADE's run of a cell (its worker died): the cell says so with its case and engine, the
    other cells are judged, and the exit status is 1 although an external engine's finding alone would not be."""
    require("yade")
    import crossdem.executor
    real = crossdem.executor.make_executor

    class Losing:
        def __init__(self, jobs=1, scheduler=None):
            self.inner = real(jobs, scheduler)

        def __enter__(self):
            self.inner.__enter__()
            return self

        def __exit__(self, *exc):
            return self.inner.__exit__(*exc)

        @property
        def where(self):
            return self.inner.where

        def run(self, tasks, progress=None):
            lost = [t for t in tasks if t.engine == "yade"]
            done = iter(self.inner.run([t for t in tasks if t not in lost], progress))
            return [crossdem.executor.Outcome(t, "lost", f"{t.describe()}: its worker died", None) if t in lost
                    else next(done) for t in tasks]

    monkeypatch.setattr(crossdem.executor, "make_executor", Losing)
    verdicts = S.run_suite(tmp_path / "st", S.suite_cases(SUITE, "05b,08a"), ["reference", "yade"], quiet=True,
                           jobs=1, max_stage_steps=20_000)
    v = {(x.case, x.engine): x for x in verdicts}
    lost = v[("05b_disc_impact_4x", "yade")]
    assert lost.outcome == "failed" and lost.figures["task_status"] == "lost"
    assert "stability/05b_disc_impact_4x/yade/run: yade on case '05b_disc_impact_4x'" in lost.summary
    assert v[("05b_disc_impact_4x", "reference")].outcome == "stable"
    assert v[("08a_overlap_beyond_tolerance", "yade")].outcome == "refused"
    assert S.exit_status(verdicts) == 1
    assert S.exit_status([x for x in verdicts if x is not lost]) == 0
    assert not (tmp_path / "st" / "runs" / "05b_disc_impact_4x" / "yade" / "run" / "meta.json").exists()
