"""Shared test helpers. ``require``: a missing external engine skips on a developer machine and fails
when CI=true (CI installs yade and liggghts; a missing one there is a broken set-up). The comparison
helpers hold two runs' tables to a relative tolerance over ATOL_ROUNDOFF."""
import os
import shutil

import numpy as np
import pytest

# Round-off floor for values that are zero or nearly so in one engine (a disc at rest, no contact).
ATOL_ROUNDOFF = 1e-15


def require(executable: str, package: str | None = None) -> str:
    """The path of ``executable``; skip the test when it is absent (fail under CI=true). ``package``: the
    Debian package that brings it (default: the executable's name up to its first '-')."""
    path = shutil.which(executable)
    if path is None:
        msg = f"'{executable}' is not installed (apt-get install {package or executable.split('-')[0]})"
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true: {msg}; the CI set-up must install it")
        pytest.skip(msg)
    return path


def assert_scaled(x, y, rtol, what):
    """The largest |x - y| within rtol of the largest |x| (+ round-off)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    assert np.max(np.abs(x - y), initial=0.0) <= rtol * np.max(np.abs(x), initial=0.0) + ATOL_ROUNDOFF, what


def assert_close(a, b, cols, rtol, what):
    """Column by column: within rtol of the largest |value| and within rtol of each value (+ round-off)."""
    for col in cols:
        assert_scaled(a[col], b[col], rtol, (what, col))
        assert np.allclose(b[col], a[col], rtol=rtol, atol=ATOL_ROUNDOFF), (what, col)


def merged_contacts(r, y, on=("snapshot", "i", "j")):
    """Contacts of two runs side by side (suffixes _r, _e); both must hold the same contacts."""
    m = r.merge(y, on=list(on), suffixes=("_r", "_e"))
    assert len(m) == len(r) == len(y)                  # the same contacts at the same snapshots
    return m
