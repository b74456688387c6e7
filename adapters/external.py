"""What every external engine adapter shares: the profile (the only code that starts a process),
the run orchestration (template -> profile -> reader -> common result format) and its error
contract.

A run directory of an external engine holds the common result files plus ``engine/`` with the
generated input, the engine's raw output, ``stdout.txt`` and ``stderr.txt``. ``meta.json`` is
'running' while the engine runs and becomes 'complete' only after the reader succeeded; any
failure marks it 'failed' with the command, exit code and stderr tail.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from reference_dem.errors import EngineFailedError, EngineMissingError, ResultError, UnsupportedEffectError
from reference_dem.fileio import atomic_json

from .base import Adapter


@dataclass
class Profile:
    """How to start one engine: executable, prefix (e.g. mpirun), arguments, time limit."""
    executable: str
    install_hint: str
    prefix: list[str] = field(default_factory=list)
    env: dict = field(default_factory=dict)
    timeout_s: float = 3600.0

    def which(self) -> str:
        path = shutil.which(self.executable)
        if path is None:
            raise EngineMissingError(f"executable '{self.executable}' not found on PATH: {self.install_hint}")
        return path

    def version(self, args=("--version",)) -> str:
        exe = self.which()
        try:
            p = subprocess.run([exe, *args], capture_output=True, text=True, timeout=60,
                               stdin=subprocess.DEVNULL, env={**os.environ, **self.env})
        except subprocess.TimeoutExpired:
            return "unknown (version query timed out)"
        text = (p.stdout + p.stderr).strip().splitlines()
        return text[0].strip() if text else "unknown"

    def run(self, args: list[str], cwd: Path) -> dict:
        """Run in ``cwd``; stdout/stderr to files there. Raises EngineFailedError on exit != 0 or time-out."""
        cmd = [*self.prefix, self.which(), *args]
        t0 = time.perf_counter()
        with open(cwd / "stdout.txt", "w") as out, open(cwd / "stderr.txt", "w") as err:
            try:
                p = subprocess.run(cmd, cwd=cwd, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                   timeout=self.timeout_s, env={**os.environ, **self.env})
                code = p.returncode
            except subprocess.TimeoutExpired:
                code = None
        wall = time.perf_counter() - t0
        info = {"command": cmd, "cwd": str(cwd), "exit_code": code, "wall_time_s": wall}
        if code != 0:
            why = f"timed out after {self.timeout_s:g} s" if code is None else f"exit code {code}"
            raise EngineFailedError(f"{self.executable} {why}; command: {' '.join(cmd)}; run directory: {cwd}; "
                                    f"stderr tail:\n{tail(cwd / 'stderr.txt')}\nstdout tail:\n{tail(cwd / 'stdout.txt')}")
        return info


def fmt(x: float) -> str:
    """A float in generated input: repr, so that it reads back bit for bit."""
    return repr(float(x))


def wall_axis(wall, engine: str, why: str) -> tuple[int, int]:
    """(axis, sense) of an axis-aligned wall; any other wall is refused for ``engine`` with ``why``."""
    nx, ny = wall.normal
    for axis, comp in ((0, nx), (1, ny)):
        if abs(abs(comp) - 1.0) < 1e-12:
            return axis, (1 if comp > 0 else -1)
    raise UnsupportedEffectError(engine, f"wall '{wall.name}'", f"{why}; normal {list(wall.normal)} is not")


def tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(none)"


class ExternalAdapter(Adapter):
    """Template + profile + reader. Subclasses provide ``profile()``, ``write_input(case, dir)`` (returns the
    engine's arguments), ``read_output(case, dir, writer_factory)``."""

    prepare_with_reference = True      # branches start from the state the reference prepared
    # stage options (reference_dem.stages.STAGE_OPTIONS) the engine cannot honour -> why; check() refuses them
    unsupported_stage_options: dict[str, str] = {}

    def stage_refusals(self, case) -> list[tuple[str, str]]:
        """The engine's own refusals of stage settings (values an option takes): (what, why) pairs."""
        return []

    def check(self, case) -> None:
        """Effects (Adapter.check), then every stage option the engine cannot honour, all named at once."""
        from reference_dem.stages import check_stage_options
        super().check(case)
        check_stage_options(self.name, case, self.unsupported_stage_options, self.stage_refusals(case))

    def profile(self, **options) -> Profile:
        raise NotImplementedError

    def write_input(self, case, engine_dir: Path, **options) -> list[str]:
        raise NotImplementedError

    def read_output(self, case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
        raise NotImplementedError

    # -------------------------------------------------------------- one run
    def run_one(self, case, out_dir, command=None, case_text=None, **options) -> dict:
        from reference_dem.case import dump_toml
        from reference_dem.timestep import critical_step
        self.check(case)
        prof = self.profile(**options)
        prof.which()                                     # EngineMissingError before anything is written
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "meta.json").unlink(missing_ok=True)
        engine_dir = out / "engine"
        if engine_dir.exists():
            shutil.rmtree(engine_dir)
        engine_dir.mkdir()
        meta = {"case_name": case.name, "case_file": case.source, "case": case.raw,
                "engine": {"name": self.name, "version": prof.version(), "executable": prof.executable},
                "command": command, "dt": case.dt, "dt_crit": critical_step(case)[0],
                "n_particles": case.particles.n, "thickness": case.thickness, "density": case.density,
                "walls": [{"name": w.name, "point": w.point, "normal": w.normal} for w in case.walls],
                "effects": {k: dict(v.params) for k, v in case.effects.items()},
                "velocity_convention": "whole-step",
                "specimen": dict(case.specimen) if case.specimen else None,
                "solid_area": float(sum(3.141592653589793 * r * r for r in case.particles.r)),
                "status": "running"}
        _write_meta(out, meta)
        try:
            args = self.write_input(case, engine_dir, **options)
            (out / "case.toml").write_text(case_text if case_text is not None else dump_toml(case.raw))
            info = prof.run(args, engine_dir)
            meta["engine_run"] = info
            meta = self.read_output(case, engine_dir, out, meta)
            for st in case.stages:          # save_state: the state at the stage's end, from its snapshot
                if st.save_state:
                    atomic_json(out / f"state_{st.name}.json", state_from_run(out, st.name), indent=None)
        except (EngineFailedError, ResultError, OSError) as e:
            meta.update(status="failed", error=str(e))
            _write_meta(out, meta)
            raise EngineFailedError(str(e)) from e
        return meta

    # -------------------------------------------------------------- a case (with branches)
    def run(self, case, out_dir, force_dt: bool = False, progress=None, command=None, case_text=None,
            protocol: str = "reference", **options) -> dict:
        """``protocol = 'reference'`` (default): the preparation stages run on the reference and every branch
        on this engine from the shared saved state; ``'engine'``: the preparation runs on this engine too."""
        from reference_dem.case import CaseError, branch_case, case_from_dict, dump_toml, read_state
        from reference_dem.engine import run_case
        self.check(case)
        out = Path(out_dir)
        if not case.branches:
            return {case.name: self.run_one(case, out, command, case_text, **options)}
        metas = {}
        saved = [st for st in case.stages if st.save_state][-1]
        state_path = out / "initial_state.json"
        if protocol == "reference":
            metas["prepare"] = run_case(case, out / "prepare", command, force_dt, progress, case_text)
            shutil.copyfile(out / "prepare" / f"state_{saved.name}.json", state_path)
        elif protocol == "engine":
            raw = {k: v for k, v in dict(case.raw).items() if k not in ("branches", "compare")}
            prep = case_from_dict(json.loads(json.dumps(raw, default=list)), source=case.source)
            metas["prepare"] = self.run_one(prep, out / "prepare", command, dump_toml(prep.raw), **options)
            state = state_from_run(out / "prepare", saved.name)
            tmp = out / "initial_state.json.tmp"
            tmp.write_text(json.dumps(state))
            os.replace(tmp, state_path)
        else:
            raise CaseError("--engine-opt protocol", protocol, "'reference' or 'engine'")
        state = read_state(state_path)
        for b in case.branches:
            bc = branch_case(case, b, state, state_path=state_path.resolve())
            metas[b.name] = self.run_one(bc, out / b.name, command, dump_toml(bc.raw), **options)
        return metas


def _write_meta(out: Path, meta: dict) -> None:
    atomic_json(out / "meta.json", meta)


def state_from_run(run_dir: Path, stage: str) -> dict:
    """A state file (reference_dem.case.STATE_FORMAT) from the snapshot that ends ``stage`` in a finished run."""
    from reference_dem.case import STATE_FORMAT
    from reference_dem.results import load_run
    run = load_run(run_dir)
    snaps = run.snapshots[run.snapshots.label == f"end of {stage}"]
    if snaps.empty:
        raise ResultError(f"{run_dir}: no snapshot at the end of stage '{stage}'")
    k, step = int(snaps.snapshot.iloc[-1]), int(snaps.step.iloc[-1])
    parts, _ = run.snapshot(k)
    row = run.series[run.series.step == step].iloc[-1]
    return {"format": STATE_FORMAT, "case": run.meta.get("case_name"), "stage": stage, "step": step,
            "t": float(snaps.t.iloc[-1]), "engine": run.meta.get("engine", {}).get("name"),
            "particles": {c: parts[c].astype(float).tolist() for c in ("x", "y", "r", "vx", "vy", "omega")},
            "walls": [{"name": w["name"], "point": [float(row[f"wall_{w['name']}_x"]), float(row[f"wall_{w['name']}_y"])],
                       "normal": list(w["normal"])} for w in run.meta["walls"]]}
