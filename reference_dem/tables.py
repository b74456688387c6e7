"""Reading a TOML table of a case: every key taken is remembered, leftovers are unknown keys, and bad
values raise ``CaseError`` naming the dotted key, the value and what was expected."""
from __future__ import annotations

import math
from typing import Any

from .effects import REQUIRED, Param
from .errors import CaseError


class Table:
    """A TOML table being read: every key taken is remembered, leftovers are unknown keys."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise CaseError(path, data, "a table")
        self.data, self.path, self.taken = data, path, set()

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def has(self, k: str) -> bool:
        return k in self.data

    def raw(self, k: str, default=REQUIRED):
        self.taken.add(k)
        if k not in self.data:
            if default is REQUIRED:
                raise CaseError(self.key(k), None, "a value (missing key)")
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
        if not isinstance(v, str) or (choices and v not in choices):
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

    def table(self, k, default=REQUIRED) -> "Table":
        return Table(self.raw(k, default), self.key(k))

    def done(self):
        extra = sorted(set(self.data) - self.taken)
        if extra:
            raise CaseError(self.key(extra[0]), self.data[extra[0]],
                            "no such key here; known keys: " + ", ".join(sorted(self.taken)))


def check_number(key: str, v, p: Param) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CaseError(key, v, p.expectation())
    v = float(v)
    if p.lo is not None and (v < p.lo or (p.lo_open and v == p.lo)):
        raise CaseError(key, v, p.expectation())
    if p.hi is not None and (v > p.hi or (not p.hi_closed and v == p.hi)):
        raise CaseError(key, v, p.expectation())
    return v
