"""The stability checks, one ``Check`` subclass per hard case, by theme; importing this package
registers them all in ``CHECKS`` (case name -> class).

To add a hard case: write ``cases/hard/<name>.toml`` (its description ends with 'Pass: ...'; a
comment names its check) and one ``Check`` subclass with that ``name`` in the module of its theme
(or a new module imported here)."""
from .base import CHECKS, Check, Judge
from . import blowup, energy, impact, inputs, packing  # noqa: F401  (importing each registers its checks)

__all__ = ["CHECKS", "Check", "Judge"]
