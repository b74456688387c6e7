"""Progress on a terminal, one implementation for every engine and every command.

``RunLine`` (a ``reference_dem.progress.Progress``) is the line of one run: stage, step done/total,
simulated time, elapsed time and an estimate of what is left in the stage, redrawn in place at most
every ``every`` seconds of its clock (injectable, so tests need no sleeping). The reference feeds it
after each compiled chunk; YADE and LIGGGHTS feed it through ``adapters.external.ProgressRelay``
from the progress lines their generated inputs print. ``Batch`` counts the runs of a batch command
(compare, sweep, stability, bench): ``[3/12] yade phi30 ... 41 s elapsed, ~2 min left``, and gives
each run its ``RunLine``. Nothing is written when the stream is not a terminal or when quiet.
"""
from __future__ import annotations

import sys
import threading
import time

from reference_dem.progress import Progress


def is_terminal(stream) -> bool:
    """Whether ``stream`` is a terminal (an object without ``isatty``, or a closed one, is not)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def duration(seconds: float) -> str:
    """A duration for people: '41 s', '2 min 05 s', '1 h 03 min' ('?' when unknown)."""
    if not seconds == seconds or seconds < 0 or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class RunLine(Progress):
    """One run's progress line on ``stream`` (default stderr).

    ``quiet`` or a stream that is not a terminal: nothing at all (warnings too, unless ``warn_always``:
    the ``crossdem run`` command always shows a stage that ended on its duration). ``prefix`` starts
    every line (a batch indents its runs)."""

    def __init__(self, stream=None, quiet: bool = False, every: float = 1.0, clock=time.monotonic,
                 prefix: str = "", warn_always: bool = False):
        self.stream = sys.stderr if stream is None else stream
        self.on = not quiet and is_terminal(self.stream)
        self.warn_always = warn_always
        self.every, self.clock, self.prefix = every, clock, prefix
        self.t0 = self.since = clock()          # the run's start; the current stage's start
        self.shown: float | None = None         # when the line was last drawn
        self.mark: tuple[float, int] | None = None   # (time, done) when the stage was first heard of
        self.open = False                       # a line drawn without its newline
        self.width = 0

    # ------------------------------------------------------------------ the protocol
    def step(self, sim, stage, done: int, total: int) -> None:
        if not self.on:
            return
        now = self.clock()
        if self.mark is None:       # the rate is measured from here: a first chunk's compilation is not in it
            self.mark = (now, done)
        if self.shown is not None and now - self.shown < self.every:
            return
        self.shown = now
        self._draw(self.line(sim, stage, done, total, now))

    def warn(self, message: str) -> None:
        if self.on or self.warn_always:
            self.close()
            self._write(f"crossdem: warning: {message}\n")

    def stage_done(self, sim, stage, reason: str) -> None:
        now = self.clock()
        if self.on:
            self._draw(f"{self.prefix}[{stage.name}] ended at t = {sim.t:.5g} s after {reason} "
                       f"({duration(now - self.since)})")
            self.close()
        self.since = self.shown = now
        self.mark = None

    # ------------------------------------------------------------------ the text
    def line(self, sim, stage, done: int, total: int, now: float) -> str:
        """The progress line: stage, steps, simulated time, kinetic energy (where the engine gives it),
        elapsed time, what is left of the stage (an upper bound when the stage has stop criteria)."""
        pct = 100.0 * done / max(total, 1)
        ke = sim.kinetic_energy()                  # NaN where the engine does not stream it
        text = (f"{self.prefix}[{stage.name}] step {done}/{total} ({pct:5.1f} %)  t = {sim.t:.5g} s  "
                + (f"KE = {ke:.3e} J  " if ke == ke else "") + f"{duration(now - self.t0)} elapsed")
        if self.mark is not None and self.mark[1] < done < total:
            left = (now - self.mark[0]) / (done - self.mark[1]) * (total - done)
            text += f", {'at most ' if stage.until else ''}~{duration(left)} left in the stage"
        return text

    def _draw(self, text: str) -> None:
        pad = max(self.width - len(text), 0)
        self.width = len(text)
        self._write("\r" + text + " " * pad)
        self.open = True

    def close(self) -> None:
        """End a line drawn without its newline (a run that stopped between two stage ends)."""
        if self.open:
            self._write("\n")
            self.open = False
            self.width = 0

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()


class Batch:
    """The runs of a batch command, counted: ``start(label)`` begins the next one (a line with its number,
    the elapsed time and an estimate of what is left: the mean time of the runs that ran, times the runs
    to go) and returns its ``Item``, the run's ``RunLine``; ``item.finish()`` (or leaving ``with``) ends it.
    ``skip()`` counts a run that needs no running (reused). Thread-safe for the counting (the stability
    suite runs external cells on threads; give those ``live=False``)."""

    def __init__(self, total: int, stream=None, quiet: bool = False, every: float = 1.0, clock=time.monotonic):
        self.total = int(total)
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet
        self.on = not quiet and is_terminal(self.stream)
        self.every, self.clock = every, clock
        self.t0 = clock()
        self.started = 0            # runs begun or skipped
        self.durations: list[float] = []
        self.finished = 0           # runs finished or skipped
        self.lock = threading.Lock()

    def counter(self, index: int | None = None) -> str:
        return f"[{self.started if index is None else index}/{self.total}]"

    def timing(self, now: float | None = None) -> str:
        """'41 s elapsed, ~2 min left' ('~... left' only once a run has finished)."""
        now = self.clock() if now is None else now
        text = f"{duration(now - self.t0)} elapsed"
        if self.durations:
            to_go = max(self.total - self.finished, 0)
            text += f", ~{duration(sum(self.durations) / len(self.durations) * to_go)} left"
        return text

    def start(self, label: str, live: bool = True) -> "Item":
        with self.lock:
            self.started += 1
            self.total = max(self.total, self.started)
            index = self.started
            if self.on:
                self.stream.write(f"{self.counter(index)} {label} ... {self.timing()}\n")
                self.stream.flush()
        return Item(self, label, index, live)

    def skip(self, label: str = "") -> None:
        with self.lock:
            self.started += 1
            self.finished += 1
            self.total = max(self.total, self.started)

    def _finish(self, item: "Item") -> None:
        with self.lock:
            self.durations.append(self.clock() - item.t0)
            self.finished += 1


class Item(RunLine):
    """One run of a ``Batch``: its progress line (indented) and its place in the count."""

    def __init__(self, batch: Batch, label: str, index: int, live: bool = True):
        super().__init__(batch.stream, quiet=not (batch.on and live), every=batch.every, clock=batch.clock,
                         prefix="    ")
        self.batch, self.label, self.index = batch, label, index
        self.done = False

    def finish(self) -> None:
        if not self.done:
            self.done = True
            self.close()
            self.batch._finish(self)

    def __enter__(self) -> "Item":
        return self

    def __exit__(self, *exc) -> None:
        self.finish()
