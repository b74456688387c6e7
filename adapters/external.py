"""What every external engine adapter shares: the profile (the only code that starts a process),
the run orchestration (template -> profile -> reader -> common result format) and its error
contract.

A run directory of an external engine holds the common result files plus ``engine/`` with the
generated input, the engine's raw output, ``stdout.txt`` and ``stderr.txt``. ``meta.json`` is
'running' while the engine runs and becomes 'complete' only after the reader succeeded; any
failure marks it 'failed' with the command, exit code and stderr tail (an interrupt: 'interrupted').
The engine runs in its own session under a small guard process (``GUARD``: it asks the kernel for a
parent-death signal, prctl PR_SET_PDEATHSIG, and then kills the whole session), so that no engine process
outlives the harness, not even when the harness is SIGKILLed; the session is killed whole (``kill_group``)
on time-out, interrupt (SIGINT, SIGTERM: ``reference_dem.rundir``), any error and the engine's own exit.
Its stdout is read as it runs, and the progress lines of the generated input (``PROGRESS_TAG``) feed the
run's progress. Version queries are cut at ``Profile.version_timeout_s`` and remembered per executable
(path, inode, mtime, size).
"""
from __future__ import annotations

import json
import os
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from reference_dem.errors import EngineFailedError, EngineMissingError, ResultError, UnsupportedEffectError
from reference_dem.fileio import atomic_json
from reference_dem.rundir import raise_if_interrupted

from .base import Adapter


# The guard an engine runs under: PR_SET_PDEATHSIG (SIGTERM when the harness thread that started it dies,
# SIGKILL of the harness included), then the engine forked into the guard's own session; on SIGTERM the whole
# session is SIGKILLed (a launcher's children, MPI ranks in groups of their own). The guard exits as the engine
# did (killed by a signal: by the same signal).
GUARD = """\
import ctypes, os, signal, sys
def stop(*_):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    for p in os.listdir("/proc"):     # the session, not only the group: MPI ranks get groups of their own
        try:
            if p.isdigit() and int(p) != os.getpid() and \\
                    int(open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[3]) == os.getpid():
                os.kill(int(p), signal.SIGKILL)
        except (OSError, ValueError, IndexError):
            pass
    os.killpg(0, signal.SIGKILL)
signal.signal(signal.SIGTERM, stop)
ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)
if os.getppid() != int(sys.argv[1]):
    stop()
pid = os.fork()
if pid == 0:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        os.execvp(sys.argv[2], sys.argv[2:])
    except OSError as e:
        sys.stderr.write(f"crossdem guard: cannot start {sys.argv[2]}: {e}\\n")
        os._exit(127)
code = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
if code < 0:
    try:
        signal.signal(-code, signal.SIG_DFL)
    except (OSError, ValueError):
        pass
    os.kill(os.getpid(), -code)
    sys.exit(128 - code)
sys.exit(code)
"""


def guarded(cmd: list[str]) -> list[str]:
    """``cmd`` under ``GUARD`` (Linux; elsewhere ``cmd`` itself); started in a new session (Popen's
    ``start_new_session``), the whole session is SIGKILLed when the harness dies."""
    if not sys.platform.startswith("linux") or not sys.executable:
        return list(cmd)
    return [sys.executable, "-I", "-S", "-c", GUARD, str(os.getpid()), *cmd]


def parent_death_signal(sig: int = signal.SIGTERM):
    """A Popen ``preexec_fn`` (Linux; None elsewhere) that has the child get ``sig`` when this process dies
    (prctl PR_SET_PDEATHSIG), for a child that must stay in the caller's process group (Ctrl-C reaches both)
    and can handle ``sig`` itself (a crossdem command: its runs end 'interrupted'). Only from a process with
    no other threads (``preexec_fn``); engines run under ``guarded`` instead."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    prctl, parent = ctypes.CDLL(None, use_errno=True).prctl, os.getpid()

    def preexec():
        prctl(1, int(sig), 0, 0, 0)
        if os.getppid() != parent:      # the parent died before the request: as if it had died after
            os.kill(os.getpid(), int(sig))
    return preexec


_VERSIONS: dict[tuple, str] = {}
_VERSIONS_LOCK = threading.Lock()


@dataclass
class Profile:
    """How to start one engine: executable, prefix (e.g. mpirun), arguments, time limit."""
    executable: str
    install_hint: str
    prefix: list[str] = field(default_factory=list)
    env: dict = field(default_factory=dict)
    timeout_s: float = 3600.0
    version_timeout_s: float = 15.0     # the version query's time limit (it never hangs a caller)

    def which(self) -> str:
        path = shutil.which(self.executable)
        if path is None:
            raise EngineMissingError(f"executable '{self.executable}' not found on PATH: {self.install_hint}")
        return path

    def version(self, args=("--version",)) -> str:
        """The first line the engine prints for ``args``, within ``version_timeout_s``; remembered for this
        executable (path, inode, mtime, size) and arguments, so a slow or hung query costs once per process."""
        exe = self.which()
        try:
            st = os.stat(exe)
            key = (exe, st.st_ino, st.st_mtime_ns, st.st_size, tuple(args), tuple(sorted(self.env.items())))
        except OSError:
            key = None
        with _VERSIONS_LOCK:
            if key in _VERSIONS:
                return _VERSIONS[key]
        proc = subprocess.Popen(guarded([exe, *args]), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env={**os.environ, **self.env}, start_new_session=True)
        try:
            out, _ = proc.communicate(timeout=self.version_timeout_s)
            text = out.decode(errors="replace").strip().splitlines()
            found = text[0].strip() if text else "unknown"
        except subprocess.TimeoutExpired:
            found = f"unknown (version query timed out after {self.version_timeout_s:g} s)"
        finally:
            kill_group(proc)
            if proc.stdout is not None:
                proc.stdout.close()
        if key is not None:
            with _VERSIONS_LOCK:
                _VERSIONS[key] = found
        return found

    def run(self, args: list[str], cwd: Path, on_line=None) -> dict:
        """Run in ``cwd``; stdout/stderr to files there, stdout read as it comes (``on_line(text)`` for each of
        its lines). The engine runs under ``GUARD`` in its own process group (session): on time-out, on
        KeyboardInterrupt (SIGINT, SIGTERM; in a thread other than the main one, the interrupt flag of
        ``reference_dem.rundir``) or any other exception here, and once the engine itself has exited, the
        whole group is killed; if the harness dies the guard kills it. So no engine process (MPI ranks, a
        launcher's children) outlives the harness. Raises EngineFailedError on exit != 0 or time-out."""
        cmd = [*self.prefix, self.which(), *args]
        t0 = time.perf_counter()
        with open(cwd / "stdout.txt", "wb") as out, open(cwd / "stderr.txt", "w") as err:
            proc = subprocess.Popen(guarded(cmd), cwd=cwd, stdout=subprocess.PIPE, stderr=err,
                                    stdin=subprocess.DEVNULL, env={**os.environ, **self.env}, start_new_session=True)
            try:
                code = _pump(proc, out, on_line, t0 + self.timeout_s)
            finally:
                kill_group(proc)
        wall = time.perf_counter() - t0
        info = {"command": cmd, "cwd": str(cwd), "exit_code": code, "wall_time_s": wall}
        if code != 0:
            why = f"timed out after {self.timeout_s:g} s" if code is None else f"exit code {code}"
            raise EngineFailedError(f"{self.executable} {why}; command: {' '.join(cmd)}; run directory: {cwd}; "
                                    f"stderr tail:\n{tail(cwd / 'stderr.txt')}\nstdout tail:\n{tail(cwd / 'stdout.txt')}")
        return info


def _pump(proc: subprocess.Popen, out, on_line, deadline: float) -> int | None:
    """Copy the engine's stdout to ``out`` byte for byte as it comes, give each complete line to ``on_line``
    (a listener that raises is dropped, the run goes on); returns the exit code, None past ``deadline``."""
    fd = proc.stdout.fileno()
    pending = b""
    try:
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], min(left, 1.0))
            raise_if_interrupted()                  # SIGINT / SIGTERM seen by the main thread
            if not ready:
                if proc.poll() is not None:         # exited, but something of its group holds stdout open
                    kill_group(proc)
                continue
            data = os.read(fd, 1 << 16)
            if not data:                            # end of stdout: the engine (and its group) closed it
                break
            out.write(data)
            out.flush()                             # stdout.txt as current as the engine's own output
            if on_line is not None:
                *lines, pending = (pending + data).split(b"\n")
                pending = pending[-(1 << 16):]      # (a line that never ends is not a progress line)
                for ln in lines:
                    try:
                        on_line(ln.decode(errors="replace"))
                    except Exception:               # noqa: BLE001  (a broken display never stops a run)
                        on_line = None
                        break
        try:
            return proc.wait(timeout=max(deadline - time.perf_counter(), 0.0))
        except subprocess.TimeoutExpired:
            return None
    finally:
        proc.stdout.close()


def session_members(sid: int) -> list[int]:
    """The processes of session ``sid`` (Linux /proc; empty elsewhere): a process group and the groups its
    members made (mpirun gives each rank its own)."""
    found = []
    try:
        pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return found
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if int(f.read().rsplit(")", 1)[1].split()[3]) == sid:
                    found.append(pid)
        except (OSError, ValueError, IndexError):
            continue
    return found


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the process group of ``proc`` (started with ``start_new_session``), every other process of its
    session, and reap ``proc``."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    for pid in session_members(proc.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:           # pragma: no cover  (SIGKILL cannot be ignored)
        pass


def fmt(x: float) -> str:
    """A float in generated input: repr, so that it reads back bit for bit."""
    return repr(float(x))


def axis_of(wall) -> tuple[int, int] | None:
    """(axis, sense) of an axis-aligned wall, None for any other."""
    nx, ny = wall.normal
    for axis, comp in ((0, nx), (1, ny)):
        if abs(abs(comp) - 1.0) < 1e-12:
            return axis, (1 if comp > 0 else -1)
    return None


def off_axis(walls, why: str) -> list[tuple[str, str]]:
    """(what, why) for every wall that is not axis-aligned, in the words of ``wall_axis``."""
    return [(f"wall '{w.name}'", f"{why}; normal {list(w.normal)} is not") for w in walls if axis_of(w) is None]


def wall_axis(wall, engine: str, why: str) -> tuple[int, int]:
    """(axis, sense) of an axis-aligned wall; any other wall is refused for ``engine`` with ``why``."""
    found = axis_of(wall)
    if found is None:
        raise UnsupportedEffectError(engine, *off_axis([wall], why)[0])
    return found


# The generated inputs print "crossdem-progress K DONE TOTAL STEP" while stage K runs (DONE of at most TOTAL
# steps, at run step STEP) and "crossdem-progress K DONE TOTAL STEP MET" at its end (MET 1: criteria met).
PROGRESS_TAG = "crossdem-progress"


def progress_fields(line: str) -> tuple[int, int, int, int, bool | None] | None:
    """(stage index, done, total, step, met) of a progress line (met None while the stage runs); None for
    any other line (the echo of the command that prints it included)."""
    parts = line.split()
    if len(parts) not in (5, 6) or parts[0] != PROGRESS_TAG:
        return None
    try:
        nums = [int(float(x)) for x in parts[1:]]
    except ValueError:
        return None
    return nums[0], nums[1], nums[2], nums[3], (None if len(nums) == 4 else bool(nums[4]))


class EngineClock:
    """What a progress listener reads of an external engine's run: its simulated time (the kinetic energy is
    not streamed: NaN)."""

    def __init__(self, t: float):
        self.t = t

    def kinetic_energy(self) -> float:
        return float("nan")


class ProgressRelay:
    """An engine's progress lines as ``reference_dem.progress.Progress`` calls: ``step`` for each line,
    at a stage's end the reference's warning (duration reached, criteria not met, on_timeout = warn) and
    ``stage_done`` with the reference's reason (none for on_timeout = fail: the reader fails the run)."""

    def __init__(self, case, progress):
        from reference_dem.stages import plan_stages
        self.plans, self.dt, self.progress = plan_stages(case), case.dt, progress

    def __call__(self, line: str) -> None:
        f = progress_fields(line)
        if f is None or not 0 <= f[0] < len(self.plans):
            return
        k, done, total, step, met = f
        plan, sim = self.plans[k], EngineClock(step * self.dt)
        self.progress.step(sim, plan.stage, done, total)
        if met is None:
            return
        if not met and plan.checks:
            if plan.fails_on_timeout:
                return
            self.progress.warn(plan.timeout_message())
        self.progress.stage_done(sim, plan.stage, plan.met_reason() if met else plan.timeout_reason())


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
    engine_options = {"protocol": "'reference' (default: the preparation stages of a case with branches run on "
                                  "the reference) or 'engine' (they run on this engine too)",
                      "timeout_s": "the engine's time limit in s (default 3600)"}

    def stage_refusals(self, case) -> list[tuple[str, str]]:
        """The engine's own refusals of stage settings (values an option takes): (what, why) pairs."""
        return []

    def wall_refusals(self, case) -> list[tuple[str, str]]:
        """The engine's own refusals of walls (e.g. their orientation): (what, why) pairs."""
        return []

    def own_refusals(self, case) -> list[tuple[str, str]]:
        """What the adapter refuses beyond the effects' declarations: effects outside ``supported_effects``, the
        stage options it cannot honour (``unsupported_stage_options``, ``stage_refusals``), its walls."""
        from reference_dem.stages import stage_option_refusals
        return (super().refusals(case)
                + stage_option_refusals(self.name, case, self.unsupported_stage_options, self.stage_refusals(case))
                + self.wall_refusals(case))

    def refusals(self, case) -> list[tuple[str, str]]:
        """Every (what, why) for which the engine cannot run the case: the effects' declarations for this engine
        (reference_dem/effects/*.py, SPEC.engines), then the adapter's own; empty: it accepts the case."""
        from reference_dem import effects
        return effects.refusals(case, self.name) + self.own_refusals(case)

    def check(self, case) -> None:
        """Every reason of ``refusals`` in one UnsupportedEffectError, before anything is written."""
        from reference_dem import effects
        effects.check_engine(case, self.name, self.own_refusals(case))

    def profile(self, **options) -> Profile:
        raise NotImplementedError

    def write_input(self, case, engine_dir: Path, **options) -> list[str]:
        raise NotImplementedError

    def read_output(self, case, engine_dir: Path, out_dir: Path, meta: dict) -> dict:
        raise NotImplementedError

    # -------------------------------------------------------------- one run
    def run_one(self, case, out_dir, command=None, case_text=None, progress=None, **options) -> dict:
        """One run of the engine (no branches); ``progress`` (a reference_dem.progress.Progress) is fed from
        the engine's own progress lines as it runs."""
        from reference_dem.case import dump_toml
        from reference_dem.timestep import critical_step
        self.check(case)
        prof = self.profile(**options)
        prof.which()                                     # EngineMissingError before anything is written
        out = Path(out_dir)         # (a fresh staging directory under adapters.run_into; called directly, a
        out.mkdir(parents=True, exist_ok=True)        # previous run here goes: its meta first, then the rest)
        (out / "meta.json").unlink(missing_ok=True)
        for stale in out.glob("state_*.json"):
            stale.unlink()
        engine_dir = out / "engine"
        if engine_dir.exists():
            shutil.rmtree(engine_dir)
        engine_dir.mkdir()
        meta = {"case_name": case.name, "case_file": case.source, "case": case.raw,
                "engine": {"name": self.name, "version": prof.version(), "executable": prof.executable},
                "command": command, "dt": case.dt, "dt_crit": critical_step(case)[0],
                "n_particles": case.particles.n, "thickness": case.thickness, "density": case.density,
                "walls": _meta_walls(case),
                "effects": {k: dict(v.params) for k, v in case.effects.items()},
                "velocity_convention": "whole-step",
                "specimen": dict(case.specimen) if case.specimen else None,
                "solid_area": float(sum(3.141592653589793 * r * r for r in case.particles.r)),
                **({"history": "reset"} if _from_state(case) else {}),    # see ExternalAdapter.run
                "status": "running"}
        try:
            _write_meta(out, meta)
            args = self.write_input(case, engine_dir, **options)
            (out / "case.toml").write_text(case_text if case_text is not None else dump_toml(case.raw))
            info = prof.run(args, engine_dir, None if progress is None else ProgressRelay(case, progress))
            meta["engine_run"] = info
            meta = self.read_output(case, engine_dir, out, meta)
            for st in case.stages:          # save_state: the state at the stage's end, from its snapshot
                if st.save_state:
                    atomic_json(out / f"state_{st.name}.json", state_from_run(out, st.name), indent=None)
        except (EngineFailedError, ResultError, OSError) as e:
            _end_meta(out, meta, "failed", str(e))
            raise EngineFailedError(str(e)) from e
        except KeyboardInterrupt:           # the engine's process group is gone (Profile.run)
            _end_meta(out, meta, "interrupted", "interrupted")
            raise
        except Exception as e:              # noqa: BLE001  anything unexpected: never leave 'running'
            _end_meta(out, meta, "failed", f"{type(e).__name__}: {e}")
            raise
        return meta

    # -------------------------------------------------------------- a case (with branches)
    def run(self, case, out_dir, force_dt: bool = False, progress=None, command=None, case_text=None,
            protocol: str = "reference", **options) -> dict:
        """``protocol = 'reference'`` (default): the preparation stages run on the reference and every branch
        on this engine from the shared saved state; ``'engine'``: the preparation runs on this engine too.

        A run from a saved state (each branch, a ``[particles] packing`` case) starts with the contact history
        reset: positions, whole-step velocities and wall points only, no tangential springs; its meta says
        ``history: 'reset'``, and a reference run compared with it must start the same way (reference engine
        option ``history = reset``). Why no engine takes the reference's history (``reference_dem.restart``):
        LIGGGHTS keeps a pair's shear history in its contact-history fix, filled only by its own contacts or by
        ``read_restart`` of a binary restart file that LIGGGHTS itself wrote; no input command sets it per pair.
        YADE could in principle: ``utils.createInteraction(i, j)`` makes the interaction and
        ``phys.shearForce`` is writable (set on an existing ViscElPhys contact, YADE 2023.02a's law carries it
        on), but the law zeroes the shear force of a fresh interaction (pkg/dem/ViscoelasticPM.cpp,
        ``computeForceTorqueViscEl``: ``if (I->isFresh(scene)) shearForce = 0``), so a created one loses it in
        its first step; back-dating ``iterMadeReal`` left the interaction without any force in that step in our
        probe. It would need that solved, the scalar history turned into YADE's global 3D vector, and the same
        for disc-wall contacts: not done. pymunk (rigid) has no springs to carry."""
        from reference_dem.case import CaseError, branch_case, case_from_dict, dump_toml, read_state
        from reference_dem.engine import run_case
        self.check(case)
        out = Path(out_dir)
        if not case.branches:
            return {case.name: self.run_one(case, out, command, case_text, progress=progress, **options)}
        metas = {}
        saved = [st for st in case.stages if st.save_state][-1]
        state_path = out / "initial_state.json"
        if protocol == "reference":
            metas["prepare"] = run_case(case, out / "prepare", command, force_dt, progress, case_text)
            shutil.copyfile(out / "prepare" / f"state_{saved.name}.json", state_path)
        elif protocol == "engine":
            raw = {k: v for k, v in dict(case.raw).items() if k not in ("branches", "compare")}
            prep = case_from_dict(json.loads(json.dumps(raw, default=list)), source=case.source)
            metas["prepare"] = self.run_one(prep, out / "prepare", command, dump_toml(prep.raw), progress=progress,
                                            **options)
            state = state_from_run(out / "prepare", saved.name)
            tmp = out / "initial_state.json.tmp"
            tmp.write_text(json.dumps(state))
            os.replace(tmp, state_path)
        else:
            raise CaseError("--engine-opt protocol", protocol, "'reference' or 'engine'")
        state = read_state(state_path)
        for b in case.branches:
            bc = branch_case(case, b, state, state_path=state_path.resolve())
            metas[b.name] = self.run_one(bc, out / b.name, command, dump_toml(bc.raw), progress=progress, **options)
        return metas


def _from_state(case) -> bool:
    """Whether a case starts from a saved state (a branch, a ``[particles] packing`` case)."""
    gen = case.particles.generator
    return gen is not None and "packing" in gen


def _write_meta(out: Path, meta: dict) -> None:
    atomic_json(out / "meta.json", meta)


def _end_meta(out: Path, meta: dict, status: str, error: str) -> None:
    """Mark the run ``status`` with ``error``. When the reader had already ended it (``RunWriter.finish``
    found problems: ``problems``, ``energy``, ``completion``), its meta is kept and only completed."""
    try:
        disk = json.loads((out / "meta.json").read_text())
    except (OSError, ValueError):
        disk = {}
    if disk.get("status") in ("failed", "interrupted"):
        meta = {**meta, **disk}
    meta.update(status=status if disk.get("status") != "failed" else "failed")
    meta.setdefault("error", error)
    try:
        _write_meta(out, meta)
    except OSError:                         # a full disk: the staging directory is not swapped in (rundir)
        pass


def _meta_walls(case) -> list[dict]:
    """meta.walls as the reference writes it: a plane's name, point, normal; a segment's ``walls.wall_table``
    entry (shape, end), with ``rotates: true`` where it rotates in some stage (what resultfiles reads)."""
    from reference_dem.stages import rotating_walls
    from reference_dem.walls import wall_table
    rot = rotating_walls(case)
    return [{"name": w.name, "point": w.point, "normal": w.normal} if w.shape == "plane" else
            dict(wall_table(w), **({"rotates": True} if w.name in rot else {})) for w in case.walls]


def walls_at(walls: list, row, start) -> list[dict]:
    """The walls of a run (``meta.walls``: their geometry at the run's start) at the series row ``row``, as
    state-file entries (``reference_dem.walls.wall_table``'s layout: name, shape, point, normal, a segment's
    end; ``angle`` for a wall with a ``wall_<w>_angle`` column). ``start`` is the run's first series row.

    The point is the row's. A segment moves rigidly: its end and normal turn by the angle it turned since the
    start (``wall_<w>_angle`` of ``row`` minus that of ``start``; ``walls.turn`` about the first point), and
    the end is carried by the point's displacement; a segment that does not turn is only carried. A plane's
    normal is meta's (planes do not turn)."""
    from reference_dem.walls import turn
    out = []
    for w in walls:
        name, shape = w["name"], w.get("shape", "plane")
        point = [float(row[f"wall_{name}_x"]), float(row[f"wall_{name}_y"])]
        entry = {"name": name, "shape": shape, "point": point, "normal": [float(c) for c in w["normal"]]}
        angle = f"wall_{name}_angle"
        turned = float(row[angle]) - float(start[angle]) if angle in row.index else 0.0
        if shape == "segment":
            if w.get("end") is None:
                raise ResultError(f"meta.json: segment wall '{name}' has no 'end' (its second end point)")
            a0, b0 = [float(c) for c in w["point"]], [float(c) for c in w["end"]]
            if turned != 0.0:
                b0 = list(turn(b0, a0, turned))
                entry["normal"] = list(turn(entry["normal"], (0.0, 0.0), turned))
            entry["end"] = [b0[0] + (point[0] - a0[0]), b0[1] + (point[1] - a0[1])]
        if angle in row.index:
            entry["angle"] = float(row[angle])
        out.append(entry)
    return out


def state_from_run(run_dir: Path, stage: str) -> dict:
    """A state file (reference_dem.case.STATE_FORMAT) from the snapshot that ends ``stage`` in a finished run:
    its particles (whole-step velocities) and every wall as ``walls_at`` gives it at that step (a segment's end
    and normal where the engine left them, the angle of a rotating wall), the entries the reference writes."""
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
            "walls": walls_at(run.meta["walls"], row, run.series.iloc[0])}
