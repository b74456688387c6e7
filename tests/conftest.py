"""Shared test helpers. External engines: a missing engine skips on a developer machine and fails
when CI=true (CI installs yade and liggghts; a missing one there is a broken set-up)."""
import os
import shutil

import pytest


def require(executable: str) -> str:
    path = shutil.which(executable)
    if path is None:
        msg = f"'{executable}' is not installed (apt-get install {executable.split('-')[0]})"
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true: {msg}; the CI set-up must install it")
        pytest.skip(msg)
    return path
