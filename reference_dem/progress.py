"""The progress protocol: what a running stage tells whoever watches it.

A listener is a ``Progress`` (or subclass) with three named callbacks, all optional to override:
``step(sim, stage, done, total)`` after each compiled chunk (``done`` of at most ``total`` steps
of the stage; ``sim`` has ``t`` and ``kinetic_energy()``), ``warn(message)`` for something the
user should read (a stage that ended on its duration), ``stage_done(sim, stage, reason)``. Every
engine loop calls these and nothing else, so a listener never needs ``hasattr``. ``Progress()``
itself is silent: the engines take it when nobody listens.
"""
from __future__ import annotations


class Progress:
    """Silent listener; subclass and override what you need."""

    def step(self, sim, stage, done: int, total: int) -> None:
        pass

    def warn(self, message: str) -> None:
        pass

    def stage_done(self, sim, stage, reason: str) -> None:
        pass


SILENT = Progress()
