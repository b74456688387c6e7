"""Reading a TOML table of a case: every key taken is remembered, leftovers are unknown keys, and bad
values raise ``CaseError`` naming the dotted key, the value and what was expected.

``unknown(kind, name, valid)`` is the one wording of an unknown name (a key, an effect, a wall, a
stage, an engine, an engine option): the closest valid names (difflib) and all of them. A required
key that is missing while the table holds a close unknown key is reported as that unknown key (a
typo ``k_t`` is "unknown key 'k_t': did you mean 'kt'?", not "kt missing").
"""
from __future__ import annotations

import difflib
import math
from typing import Any, Iterable

from .effects import REQUIRED, Param
from .errors import CaseError


def unknown(kind: str, name, valid: Iterable) -> str:
    """The expectation for an unknown ``name`` of a ``kind`` (key, effect name, wall, stage, engine, ...):
    'a known KIND (unknown KIND 'name': did you mean 'X'? valid: a, b, c)', the closest by difflib."""
    valid = [str(v) for v in valid]
    folded = {v.lower(): v for v in valid}           # a wrong case (nP for np) is a near miss too
    close = [folded[c] for c in difflib.get_close_matches(str(name).lower(), list(folded), n=2, cutoff=0.6)]
    hint = f"did you mean {' or '.join(repr(c) for c in close)}? " if close else ""
    return f"a known {kind} (unknown {kind} {str(name)!r}: {hint}valid: {', '.join(valid) or '(none)'})"


class Table:
    """A TOML table being read: every key taken is remembered, leftovers are unknown keys. ``known``: the
    keys the table may hold, where the reader knows them up front (they complete the list of valid keys
    in the messages)."""

    def __init__(self, data: Any, path: str, known: Iterable[str] = ()):
        if not isinstance(data, dict):
            raise CaseError(path, data, "a table")
        self.data, self.path, self.taken, self.known = data, path, set(), set(known)

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def has(self, k: str) -> bool:
        return k in self.data

    def valid_keys(self) -> list[str]:
        return sorted(self.taken | self.known)

    def missing(self, k: str, expected: str = "a value (missing key)"):
        """Raise for the missing key ``k``: as the unknown key it is most likely misspelt as, if the table holds
        a close one that nobody reads, otherwise as missing."""
        self.taken.add(k)
        strays = [x for x in self.data if x not in self.taken and x not in self.known]
        typo = difflib.get_close_matches(k, strays, n=1, cutoff=0.6)
        if typo:
            raise CaseError(self.key(typo[0]), self.data[typo[0]], unknown("key", typo[0], self.valid_keys()))
        raise CaseError(self.key(k), None, expected)

    def raw(self, k: str, default=REQUIRED):
        self.taken.add(k)
        if k not in self.data:
            if default is REQUIRED:
                self.missing(k)
            return default
        return self.data[k]

    def number(self, k, default=REQUIRED, lo=None, hi=None, lo_open=False, hi_closed=False, unit=""):
        v = self.raw(k, default)
        return check_number(self.key(k), v, Param(lo=lo, hi=hi, lo_open=lo_open, hi_closed=hi_closed, unit=unit))

    def integer(self, k, default=REQUIRED, lo=0):
        v = self.raw(k, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise CaseError(self.key(k), v, f"an integer >= {lo}")
        return v

    def string(self, k, default=REQUIRED, choices=None):
        v = self.raw(k, default)
        if isinstance(v, str) and choices and v not in choices:
            raise CaseError(self.key(k), v, unknown("value", v, choices))
        if not isinstance(v, str):
            raise CaseError(self.key(k), v, "one of " + ", ".join(map(repr, choices)) if choices else "a string")
        return v

    def boolean(self, k, default=REQUIRED):
        v = self.raw(k, default)
        if not isinstance(v, bool):
            raise CaseError(self.key(k), v, "true or false")
        return v

    def vector(self, k, default=REQUIRED, n=2):
        v = self.raw(k, default)
        if (not isinstance(v, list) or len(v) != n
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v)):
            raise CaseError(self.key(k), v, f"a list of {n} finite numbers")
        return tuple(float(c) for c in v)

    def table(self, k, default=REQUIRED, known: Iterable[str] = ()) -> "Table":
        return Table(self.raw(k, default), self.key(k), known)

    def done(self):
        extra = sorted(set(self.data) - self.taken)
        if extra:
            raise CaseError(self.key(extra[0]), self.data[extra[0]], unknown("key", extra[0], self.valid_keys()))


def check_number(key: str, v, p: Param) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CaseError(key, v, p.expectation())
    v = float(v)
    if p.lo is not None and (v < p.lo or (p.lo_open and v == p.lo)):
        raise CaseError(key, v, p.expectation())
    if p.hi is not None and (v > p.hi or (not p.hi_closed and v == p.hi)):
        raise CaseError(key, v, p.expectation())
    return v
