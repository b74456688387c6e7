"""The embedded reference engine behind the adapter contract (no subprocess: it runs in-process)."""
from __future__ import annotations

from reference_dem import __version__
from reference_dem.effects import EFFECTS
from reference_dem.engine import run_protocol
from reference_dem.restart import check_history

from .base import Adapter


class ReferenceProfile:
    """The reference runs in-process: always present; its version is reference_dem's (as in meta.json)."""
    executable = "in-process"

    def which(self) -> str:
        return "in-process"

    def version(self, *_) -> str:
        return __version__


class ReferenceAdapter(Adapter):
    name = "reference"
    supported_effects = frozenset(EFFECTS)
    model = True                        # the model itself: every effect, stage option and value
    engine_options = {"conventions": "engine conventions to reproduce (reference_dem.conventions): 'yade', "
                                     "'liggghts', 'none' (default: the model) or names separated by commas",
                      "history": "how a run from a saved state starts (branches, [particles] packing): 'keep' "
                                 "(default: the state's contact history and exact leapfrog state, a fresh clock "
                                 "and energy account), 'continue' (the clock and account too: a restart, "
                                 "byte-identical to an uninterrupted run) or 'reset' (whole-step velocities, no "
                                 "history: what the external engines start from)",
                      "threads": "threads of the threaded kernel (N >= 10^4 discs; 1 to the cores numba sees; "
                                 "default CROSSDEM_THREADS, else every core): the results do not depend on it; "
                                 "meta.engine.threads"}

    def profile(self, threads=None, **_) -> ReferenceProfile:
        check_threads(threads)          # (crossdem run, api.engine_ready: refused before anything is written)
        return ReferenceProfile()

    def run(self, case, out_dir, force_dt: bool = False, progress=None, command=None, case_text=None,
            **options) -> dict:
        """Run the case (and its branches); returns {run name: meta}."""
        self.check(case)
        from reference_dem.conventions import resolve
        conventions = resolve(options.pop("conventions", None))     # CaseError (exit 2) before anything runs
        history = options.pop("history", "keep")
        check_history(case, history)                                 # CaseError (exit 2) before anything runs
        threads = check_threads(options.pop("threads", None))       # CaseError (exit 2) before anything runs
        return run_protocol(case, out_dir, command=command, force_dt=force_dt, progress=progress,
                            case_text=case_text, history=history, threads=threads,
                            **({"conventions": conventions} if conventions else {}))


def check_threads(value) -> int | None:
    """The engine option ``threads`` as a whole number from 1 to the cores numba sees (None: not given);
    otherwise a CaseError, whatever the case's size (a small case runs the serial kernel on one thread)."""
    if value is None:
        return None
    import numba
    from reference_dem.errors import CaseError
    most = numba.config.NUMBA_NUM_THREADS
    text = str(value).strip()
    if isinstance(value, bool) or not text.isdigit() or not 1 <= int(text) <= most:
        raise CaseError("--engine-opt threads", value, f"a whole number of threads from 1 to {most} (the cores "
                        "numba sees)")
    return int(text)
