"""Run directories: one writer at a time, written beside and swapped in whole, interrupts as exceptions.

``run_in(out, body, command)`` is how a run (a case with its branches) gets a directory
(``adapters.run_into`` calls it with the adapter's ``run``):

1. ``check_out(out)``: ``out`` must be a directory or creatable beside writable siblings; a file, a
   read-only mount or an uncreatable parent is a CaseError (exit 2) before anything runs;
2. the lock ``OUT.lock`` beside ``out`` (``RunLock``): ``fcntl.flock``, held for the whole run, holding
   the writer's pid, host, start time and command. A second writer is refused with ``RunLockedError``
   naming the live one (exit 2: nothing ran). The kernel drops a flock when its process dies, so the
   lock of a killed run is stale by construction: the next run takes it over (and says so);
3. leftovers of a killed run beside ``out`` (``.OUT.tmp<pid>``, ``.OUT.tmp<pid>.old``) are removed (a
   previous directory left aside mid-swap is put back first);
4. ``body(staging)`` writes the run into a fresh staging directory ``.OUT.tmp<pid>`` beside ``out``;
5. at its end, complete, failed or interrupted, any run directory in it whose ``meta.json`` still says
   'running' is marked 'failed' / 'interrupted' with a one-line reason (``settle``), the staging paths
   recorded in ``meta.json`` and ``case.toml`` files are rewritten to the final ones (``fix_paths``),
   temporary files of this process are dropped, and the staging directory takes the place of ``out``
   whole (``swap``: one ``renameat2(RENAME_EXCHANGE)`` where the kernel has it, else two renames), so
   nothing of an older run survives beside a newer one and a reader never sees a mixture. If a
   ``meta.json`` cannot be written (a full disk), nothing is swapped in: the staging directory is removed,
   ``out`` stays as it was, and the error says so.

An OSError while writing (ENOSPC, EFBIG, EIO) becomes an EngineFailedError with a one-line reason.
Interrupts: ``interrupts_raised()`` (the command line) makes SIGINT and SIGTERM raise
``reference_dem.errors.Interrupted`` in the main thread and sets a flag that engine threads poll
(``raise_if_interrupted``); ``deferred_signals()`` holds them off while a run is settled and swapped.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import signal
import socket
import threading
import time
from pathlib import Path

from .errors import CaseError, CrossdemError, EngineFailedError, Interrupted
from .fileio import atomic_json, atomic_text

LOCK_SUFFIX = ".lock"
SIGNALS = (signal.SIGINT, signal.SIGTERM)
_INTERRUPT = threading.Event()


class RunLockedError(CrossdemError):
    """Raised before anything runs: another live run holds the run directory's lock."""


# ----------------------------------------------------------------------------- where a run may go
def check_out(out, option: str = "--out", create: bool = False) -> Path:
    """``out`` as an absolute path once a run can be written there: an existing directory or a new name in a
    directory this process can write (with ``create``, its missing parents are made). CaseError otherwise."""
    path = Path(out).expanduser()
    try:
        path = path.resolve()
    except (OSError, RuntimeError) as e:
        raise CaseError(option, str(out), f"a directory path that can be resolved ({e})") from None
    if path.exists() and not path.is_dir():
        raise CaseError(option, str(out), "a directory: it is an existing file")
    if path.parent == path:
        raise CaseError(option, str(out), "a directory other than the file-system root")
    ancestor = path.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise CaseError(option, str(out), f"a directory: {ancestor} is an existing file")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise CaseError(option, str(out), f"a place this process can write ({ancestor} is "
                        f"{'on a read-only file system' if _read_only(ancestor) else 'not writable'})")
    if create:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise CaseError(option, str(out), f"a directory that can be created ({_why(e)})") from None
    return path


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _why(e: OSError) -> str:
    """An OSError in one line: its message and the file."""
    text = e.strerror or str(e)
    return f"{text}: {e.filename}" if getattr(e, "filename", None) else text


# ----------------------------------------------------------------------------- the lock
def lock_path(out: Path) -> Path:
    return out.with_name(out.name + LOCK_SUFFIX)


class RunLock:
    """``OUT.lock``: an flock held while a run writes ``OUT``; ``stale``: what a killed run left in it (or None)."""

    def __init__(self, out: Path, command=None):
        self.out, self.path, self.command = Path(out), lock_path(Path(out)), command
        self.fd: int | None = None
        self.stale: dict | None = None

    def acquire(self) -> "RunLock":
        import fcntl
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise CaseError("--out", str(self.out), f"a place this process can write (the lock "
                                f"{self.path}: {_why(e)})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = _read_lock(fd)
                os.close(fd)
                if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise CaseError("--out", str(self.out), f"a directory that can be locked ({_why(e)})") from None
                raise RunLockedError(f"{self.out} is being written by another run ({describe(holder)}; lock "
                                     f"{self.path}): wait for it to end or choose another --out") from None
            try:                            # the holder that just let go may have removed the file: lock again
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self.stale = _read_lock(fd) or None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "command": list(self.command) if self.command else None}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except OSError as e:
            os.close(fd)
            raise CaseError("--out", str(self.out), f"a place this process can write ({_why(e)})") from None
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)            # while still held: a waiting writer sees it gone and locks anew
        os.close(self.fd)
        self.fd = None


def _read_lock(fd: int) -> dict:
    try:
        data = json.loads(os.pread(fd, 1 << 16, 0) or b"{}")
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def describe(holder: dict | None) -> str:
    """A lock's writer in words: pid, host, start time, command."""
    if not holder:
        return "a writer that has not said who it is yet"
    cmd = holder.get("command")
    return (f"pid {holder.get('pid')} on {holder.get('host')}, started {holder.get('started')}"
            + (f": {' '.join(map(str, cmd))}" if cmd else ""))


# ----------------------------------------------------------------------------- staging and swap
def staging_path(out: Path) -> Path:
    return out.with_name(f".{out.name}.tmp{os.getpid()}")


def _leftovers(out: Path) -> list[Path]:
    pat = re.compile(rf"^\.{re.escape(out.name)}\.tmp\d+(\.old)?$")
    return sorted(p for p in out.parent.iterdir() if pat.match(p.name)) if out.parent.is_dir() else []


def recover(out: Path) -> None:
    """Under the lock: put back a previous directory left aside by a swap that was killed half-way, drop the
    staging directories of killed runs."""
    for p in _leftovers(out):
        if p.name.endswith(".old") and not out.exists():
            os.replace(p, out)
        else:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux renameat2 RENAME_EXCHANGE); False where unavailable."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    return fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def swap(staging: Path, out: Path) -> None:
    """``staging`` becomes ``out``; what was ``out`` goes (a reader sees the one or the other, whole)."""
    if out.exists() and _exchange(staging, out):
        shutil.rmtree(staging, ignore_errors=True)          # (now the previous directory)
        return
    old = out.with_name(staging.name + ".old")
    if out.exists() or out.is_symlink():
        os.replace(out, old)
    os.replace(staging, out)
    if old.exists():
        shutil.rmtree(old, ignore_errors=True)


def run_dirs(root: Path):
    """The run directories under ``root`` (those with a meta.json), ``root`` first; engine/ and vtk/ skipped."""
    for d, subdirs, files in os.walk(root):
        subdirs[:] = sorted(s for s in subdirs if s not in ("engine", "vtk"))
        if "meta.json" in files:
            yield Path(d)


def settle(root: Path, status: str, reason: str) -> list[Path]:
    """Mark every run under ``root`` still 'running' as ``status`` with ``reason``; OSError if a meta cannot be
    written. Returns the directories marked."""
    marked = []
    for d in run_dirs(root):
        try:
            meta = json.loads((d / "meta.json").read_text())
        except ValueError:
            meta = {"status": "running", "error": "meta.json was unreadable"}
        if not isinstance(meta, dict) or meta.get("status") not in ("running", None):
            continue
        meta.update(status=status, error=reason, finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        atomic_json(d / "meta.json", meta, indent=2)
        marked.append(d)
    return marked


def _replace_strings(o, old: str, new: str):
    if isinstance(o, str):
        return o.replace(old, new)
    if isinstance(o, list):
        return [_replace_strings(x, old, new) for x in o]
    if isinstance(o, dict):
        return {k: _replace_strings(v, old, new) for k, v in o.items()}
    return o


def fix_paths(root: Path, final: Path) -> None:
    """Paths into ``root`` recorded in its runs (a branch's packing: the shared state file; an engine's cwd)
    rewritten to where ``root`` goes, ``final``: in every ``meta.json`` and ``case.toml`` (and the manifest
    entry of a rewritten file, ``meta['files']``)."""
    old, new = str(root), str(final)
    for d in run_dirs(root):
        try:
            meta = json.loads((d / "meta.json").read_text())
        except ValueError:
            continue
        changed = []
        case = d / "case.toml"
        if case.is_file():
            text = case.read_text()
            if old in text:
                atomic_text(case, text.replace(old, new))
                changed.append(case)
        fixed = _replace_strings(meta, old, new)
        for path in changed:
            _refresh_manifest(fixed, path)
        if fixed != meta:
            atomic_json(d / "meta.json", fixed, indent=2)


def _refresh_manifest(meta: dict, path: Path) -> None:
    """The size and sha256 of a rewritten file in the run's manifest (``meta['files']``), where it has one."""
    import hashlib
    files = meta.get("files")
    entries = ([files.get(path.name)] if isinstance(files, dict) else
               [e for e in files if isinstance(e, dict) and path.name in (e.get("name"), e.get("path"))]
               if isinstance(files, list) else [])
    data = path.read_bytes()
    for e in entries:
        if isinstance(e, dict):
            for key in ("bytes", "size"):
                if key in e:
                    e[key] = len(data)
            if "sha256" in e:
                e["sha256"] = hashlib.sha256(data).hexdigest()


def clean_temps(root: Path) -> None:
    """Drop the half-written temporary files (``NAME.tmp<pid>``, ``NAME.tmp``) a failed write left in ``root``."""
    pat = re.compile(r"\.tmp\d*$")
    for d, subdirs, files in os.walk(root):
        subdirs[:] = [s for s in subdirs if s != "engine"]       # (the engine's own files are its own)
        for f in files:
            if pat.search(f):
                with contextlib.suppress(OSError):
                    os.unlink(os.path.join(d, f))


# ----------------------------------------------------------------------------- the run
def reason_of(e: BaseException) -> tuple[str, str]:
    """(status, one-line reason) of a run that ended with ``e``."""
    if isinstance(e, KeyboardInterrupt):
        how = str(e) or "SIGINT"
        return "interrupted", f"interrupted ({how})"
    if isinstance(e, OSError):
        return "failed", f"writing the run failed: {_why(e)}"
    text = str(e).strip().splitlines()
    line = text[0] if text else ""
    return "failed", line if isinstance(e, CrossdemError) else f"{type(e).__name__}: {line}"


def run_in(out, body, command=None, then=None, warn=None):
    """Run ``body(staging)`` (it writes the run, returns its result) into ``out`` under the lock, and swap the
    staging directory in at its end whatever the end. ``then(staging, result)`` (optional) writes more into
    the run (reports) before the swap; ``warn(text)`` hears of a stale lock taken over. Returns ``body``'s
    result; an OSError while writing is raised as EngineFailedError (one line)."""
    out = check_out(out, create=True)
    raise_if_interrupted()
    lock = RunLock(out, command).acquire()
    try:
        if lock.stale and warn is not None:
            warn(f"{out}: taking over the lock of a run that is gone ({describe(lock.stale)})")
        recover(out)
        staging = staging_path(out)
        try:
            staging.mkdir()
        except OSError as e:
            raise CaseError("--out", str(out), f"a place this process can write ({_why(e)})") from None
        try:
            result = body(staging)
            if then is not None:
                then(staging, result)
        except BaseException as e:              # noqa: BLE001  (every end is settled, then raised again)
            _finish(staging, out, e)
            if isinstance(e, OSError):
                raise EngineFailedError(reason_of(e)[1].replace(str(staging), str(out))) from None
            e.args = tuple(a.replace(str(staging), str(out)) if isinstance(a, str) else a for a in e.args)
            raise
        _finish(staging, out, None)
        return result
    finally:
        lock.release()


def _finish(staging: Path, out: Path, e: BaseException | None) -> None:
    status, reason = reason_of(e) if e is not None else ("failed", "the run ended without saying how")
    with deferred_signals():
        if e is not None and not any(files for _, _, files in os.walk(staging)):
            shutil.rmtree(staging, ignore_errors=True)      # refused or failed before writing: out as it was
            return
        try:
            settle(staging, status, reason)
            fix_paths(staging, out)
        except OSError as err:
            shutil.rmtree(staging, ignore_errors=True)
            raise EngineFailedError(f"{reason}; and the run's meta.json could not be written ({_why(err)}): "
                                    f"nothing was swapped in, {out} is as it was") from None
        clean_temps(staging)
        try:
            swap(staging, out)
        except OSError as err:
            raise EngineFailedError(f"{reason if e is not None else 'the run ended'}; its directory {staging} could "
                                    f"not take the place of {out} ({_why(err)})") from None


def describe_runs(out) -> str:
    """The runs in ``out`` and their status in words ('runs/x: prepare complete, phi30 failed'), for messages."""
    out = Path(out)
    found = []
    for d in run_dirs(out) if out.is_dir() else []:
        try:
            st = json.loads((d / "meta.json").read_text()).get("status")
        except (OSError, ValueError, AttributeError):
            st = "unreadable"
        found.append(f"{'the run' if d == out else d.relative_to(out).as_posix()} {st}")
    return f"{out}: " + ", ".join(found) if found else f"no run in {out}"


# ----------------------------------------------------------------------------- interrupts
def interrupt_requested() -> bool:
    return _INTERRUPT.is_set()


def raise_if_interrupted() -> None:
    """Raise Interrupted if SIGINT or SIGTERM came (threads other than the main one poll this)."""
    if _INTERRUPT.is_set():
        raise Interrupted("interrupted")


_deferring = threading.local()


def _handler(signum, frame):
    _INTERRUPT.set()
    pending = getattr(_deferring, "pending", None)
    if pending is not None:
        pending.append(signum)
        return
    raise Interrupted(signal.Signals(signum).name)


@contextlib.contextmanager
def interrupts_raised():
    """While inside (main thread only): SIGINT and SIGTERM raise Interrupted('SIGINT' / 'SIGTERM') and set
    the flag that ``raise_if_interrupted`` polls; the previous handlers come back at the end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _INTERRUPT.clear()


@contextlib.contextmanager
def deferred_signals():
    """SIGINT and SIGTERM held off while inside (main thread only), then handled as they would have been."""
    if threading.current_thread() is not threading.main_thread() or getattr(_deferring, "pending", None) is not None:
        yield
        return
    pending: list[int] = []
    _deferring.pending = pending

    def hold(signum, frame):            # (the flag is set, if at all, by the handler it is given to at the end)
        pending.append(signum)
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    for s, h in previous.items():
        if h is not _handler:               # (ours already defers)
            signal.signal(s, hold)
    try:
        yield
    finally:
        _deferring.pending = None
        for s, h in previous.items():
            signal.signal(s, h)
        for s in dict.fromkeys(pending):
            h = previous[s]
            if callable(h):
                h(s, None)
            elif h == signal.SIG_DFL:
                signal.raise_signal(s)
