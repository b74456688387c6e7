"""The names a case gives: what each may hold, checked at load (refused, never rewritten).

A case name becomes a directory (``runs/<case name>``, ``runs/compare/<case name>``) and, joined with a
branch name (``<case>.<branch>``), a run's name; a branch name is a directory inside the run's ``--out``;
a stage name is part of file names (``state_<stage>.json``) and of CSV cells; a wall name is part of
LIGGGHTS file names and commands (``wall_<k>_<name>.stl``), YADE script lines and series columns
(``wall_<name>_fx``). Walls, stages and branches are addressed by name in ``--set`` keys
(``walls.top.velocity``), so their names hold no dot. Names are refused rather than sanitised, so that
the directory, the file and the key a user sees are the names in the case file:

- case: ``CASE_NAME``, letters, digits, ``_``, ``-`` and ``.``, starting with a letter or a digit, at most
  200 characters, no ``..``: a single directory name, never an absolute path, never outside ``runs/``;
- branch, stage: ``PART_NAME``, letters, digits, ``_`` and ``-``, starting with a letter, a digit or ``_``,
  at most 64 characters;
- wall: ``WALL_NAME``, letters, digits and ``_``, starting with a letter or ``_``, at most 64 characters (an
  identifier in every engine's input).
"""
from __future__ import annotations

import re

from .errors import CaseError

CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,199}")
PART_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]{0,63}")
WALL_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")

RULES = {
    "case": (CASE_NAME, "letters, digits, '_', '-' and '.', starting with a letter or digit, at most 200 "
                        "characters, no '..' (it becomes the directory runs/<name>)"),
    "branch": (PART_NAME, "letters, digits, '_' and '-', starting with a letter, digit or '_', at most 64 "
                          "characters (it becomes a directory of the run)"),
    "stage": (PART_NAME, "letters, digits, '_' and '-', starting with a letter, digit or '_', at most 64 "
                         "characters (it becomes part of file names, e.g. state_<stage>.json)"),
    "wall": (WALL_NAME, "letters, digits and '_', starting with a letter or '_', at most 64 characters (it "
                        "becomes part of the engines' input files and commands)"),
}


def check_name(kind: str, key: str, name) -> str:
    """``name`` if it is a valid name of a ``kind`` (case, branch, stage, wall); otherwise a CaseError naming the
    key, the value and the rule."""
    pattern, rule = RULES[kind]
    if not isinstance(name, str) or not pattern.fullmatch(name) or (kind == "case" and ".." in name):
        raise CaseError(key, name, f"a {kind} name of {rule}; pattern {pattern.pattern}")
    return name
