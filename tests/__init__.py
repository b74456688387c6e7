"""The test suite as a package, so that test modules import their shared helpers as
``from tests.helpers import require`` and ``from tests.engine_cases import head_on`` (pytest's
default import mode puts the repository root on sys.path for a package of tests)."""
import pytest

pytest.register_assert_rewrite("tests.helpers", "tests.engine_cases")   # detailed assertion messages there too
