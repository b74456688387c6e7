"""crossdem warm: after it, a first run of the case compiles nothing (issue 18, the first run).

The first test compiles a small case's kernels in empty caches (a few seconds: two step kernels and the fixed
kernels) and then runs the case in a fresh process that counts numba's compile events. About 15 s in all."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from crossdem.cli import main
from crossdem.warm import shipped_cases, warm_case
from reference_dem.assemble import compile_step, load_step, plan, stage_plans, step_source
from reference_dem.case import load_case

ROOT = Path(__file__).resolve().parent.parent

# two discs on a floor; the branch moves the floor (a plan of its own: wall motion), the main stage does not
CASE = """
[case]
name = "warm_probe"
[geometry]
thickness = 0.01
[material]
density = 2650.0
[particles]
list = [{ x = 0.0, y = 0.0101, r = 0.010, vx = 0.1 }, { x = 0.0202, y = 0.0101, r = 0.010, vx = -0.1 }]
[[walls]]
name = "floor"
point = [0.0, 0.0]
normal = [0.0, 1.0]
[effects.normal_spring]
kn = 1.0e4
[effects.dashpots]
beta = 5.0e-4
[time]
dt = 1.0e-4
[output]
series_every = 10
snapshot_every = 0
[[stages]]
name = "settle"
duration = 0.002
save_state = true
[[branches]]
name = "lift"
set = { "effects.dashpots.beta" = 1.0e-4 }
[[branches.stages]]
name = "push"
duration = 0.002
walls.floor = { motion = "velocity", velocity = [0.0, 0.01] }
"""

# a fresh process: run the case's protocol (the main stages, then the branch), print the numba compilations
COUNT = """
import json, sys
from numba.core import event
names = []
class Count(event.Listener):
    def on_start(self, ev):
        names.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Count())
from reference_dem.case import load_case
from reference_dem.engine import run_protocol
metas = run_protocol(load_case(sys.argv[1]), sys.argv[2])
print(json.dumps({"status": sorted({m["status"] for m in metas.values()}), "compiled": names}))
"""


def _env(tmp_path: Path) -> dict:
    return {**os.environ, "CROSSDEM_CACHE": str(tmp_path / "cache"), "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
            "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_after_warm_a_first_run_compiles_nothing(tmp_path):
    case_file = tmp_path / "warm_probe.toml"
    case_file.write_text(CASE)
    env = _env(tmp_path)
    cold = subprocess.run([sys.executable, "-c", COUNT, str(case_file), str(tmp_path / "cold")], env={
        **env, "CROSSDEM_CACHE": str(tmp_path / "c0"), "NUMBA_CACHE_DIR": str(tmp_path / "n0")},
        capture_output=True, text=True, check=True, cwd=ROOT)
    first = json.loads(cold.stdout.splitlines()[-1])
    assert first["status"] == ["complete"]
    assert {"run_chunk", "forces", "contacts", "build_verlet"} <= set(first["compiled"])
    p = subprocess.run([sys.executable, "-m", "crossdem.cli", "warm", str(case_file)], env=env, capture_output=True,
                       text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "warm_probe.toml: 4 stage plans, 2 step kernels" in p.stdout
    # the kernel directory holds one step module per distinct plan: the case's own walls, 'settle', 'lift/push'
    case = load_case(case_file)
    sources = {step_source(pl) for pl in [plan(case), *stage_plans(case).values()]}
    assert len(sources) == 2 and len(list((tmp_path / "cache" / "kernels").glob("step_*.py"))) == 2
    r = subprocess.run([sys.executable, "-c", COUNT, str(case_file), str(tmp_path / "run")], env=env,
                       capture_output=True, text=True, check=True, cwd=ROOT)
    got = json.loads(r.stdout.splitlines()[-1])
    assert got == {"status": ["complete"], "compiled": []}
    assert {d.name for d in (tmp_path / "run").iterdir() if d.is_dir()} == {"prepare", "lift"}


def test_a_case_the_loader_refuses_is_reported_not_failed():
    w = warm_case(ROOT / "cases" / "hard" / "08a_overlap_beyond_tolerance.toml")
    assert w.status == "refused" and w.plans == 0 and "overlap" in w.note


def test_shipped_cases_are_the_cases_and_the_hard_cases():
    got = shipped_cases(ROOT)
    names = {p.relative_to(ROOT).as_posix() for p in got}
    assert "cases/biaxial46.toml" in names and "cases/hard/11_nan_detection.toml" in names
    assert got == sorted(got) and all(p.suffix == ".toml" for p in got)


def test_cli_warm_names_a_missing_case_file_and_a_bad_convention(tmp_path, capsys):
    assert main(["warm", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml not found" in capsys.readouterr().err
    assert main(["warm", str(ROOT / "cases" / "two_disc_impact.toml"), "--conventions", "bogus"]) == 2
    err = capsys.readouterr().err
    assert "--conventions" in err and "bogus" in err


def test_load_step_keys_the_file_by_text_and_prefix(tmp_path, monkeypatch):
    monkeypatch.setenv("CROSSDEM_CACHE", str(tmp_path))
    pl = plan(load_case(ROOT / "cases" / "two_disc_impact.toml"))
    mod = compile_step(pl)
    assert load_step(step_source(pl), pl) is mod and mod.SOURCE == step_source(pl) and mod.PLAN == pl
    other = load_step(step_source(pl), pl, prefix="probe")
    assert other is not mod and Path(other.__file__).name.startswith("probe_")
    assert Path(other.__file__).name[len("probe_"):] == Path(mod.__file__).name[len("step_"):]
