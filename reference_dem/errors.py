"""Errors of crossdem, one class per moment at which things can go wrong.

Every message names what was wrong, the value found and what was expected. No ``assert`` and
no bare ``Exception`` is used for user input.
"""


class CrossdemError(Exception):
    """Base class of every error this project raises on purpose."""


class CaseError(CrossdemError, ValueError):
    """Raised while loading a case: an unknown key, a missing parameter, an unphysical value.

    Carries ``key`` (dotted path in the case file), ``value`` and ``expected``.
    """

    def __init__(self, key: str, value, expected: str):
        self.key, self.value, self.expected = key, value, expected
        super().__init__(f"case key '{key}' = {value!r}: expected {expected}")


class TimeStepError(CrossdemError):
    """Raised before step 0 when the time step exceeds the estimated critical step (and no ``force``)."""

    def __init__(self, dt: float, dt_crit: float, detail: str):
        self.dt, self.dt_crit = dt, dt_crit
        super().__init__(
            f"time step dt = {dt:.6g} s exceeds the estimated critical step {dt_crit:.6g} s ({detail}); "
            f"lower time.dt or set time.force = true (CLI: --force) to run anyway")


class UnsupportedEffectError(CrossdemError):
    """Raised by an adapter before any file is written: the case needs an effect its engine cannot represent."""

    def __init__(self, engine: str, effect: str, reason: str):
        self.engine, self.effect = engine, effect
        super().__init__(f"engine '{engine}' cannot run effect '{effect}': {reason}")


class EngineMissingError(CrossdemError):
    """Raised before running: the engine's executable is not installed."""


class EngineFailedError(CrossdemError):
    """Raised during a run: the engine stopped with an error, a time-out or a numerical blow-up."""


class ResultError(CrossdemError):
    """Raised while reading results: a run directory that is missing, incomplete or malformed."""


class Interrupted(KeyboardInterrupt):
    """Raised by the command line on SIGTERM (and SIGINT; ``reference_dem.rundir.interrupts_raised``): a
    KeyboardInterrupt, so that every engine and command marks its run 'interrupted' as on Ctrl-C."""
