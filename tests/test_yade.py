"""YADE-specific tests: the golden script, its effect blocks and material values, and the precision
executables. Everything asked of every engine (refusals, errors, same-start runs, readers, the
46-disc compression, the whole protocol) is in tests/test_adapter_conformance.py."""
from pathlib import Path

import pytest

from adapters.yade import PRECISIONS, YadeAdapter, script
from reference_dem.case import case_from_dict, load_case
from reference_dem.errors import CaseError
from tests.engine_cases import head_on, oblique

HERE = Path(__file__).parent
ROOT = HERE.parent


def case(d):
    return case_from_dict(d)


# ----------------------------------------------------------------------------- template (no YADE needed)
def test_golden_script_for_the_oblique_impact():
    text = script(case(oblique()))
    golden = HERE / "golden" / "yade_oblique.py"
    if not golden.exists():                      # first run writes it; review and commit
        golden.write_text(text)
    assert text == golden.read_text()


def test_blocks_absent_when_the_case_lacks_the_effect():
    s = script(case(head_on()))                  # no gravity, no friction, no walls, no servo
    assert "gravity=" not in s and "# gravity" not in s
    assert "math.radians" not in s and "# coulomb" not in s
    assert "def target" not in s and "servo" not in s.split("def apply_motions")[1]
    assert "# no tangential_spring: ks = 0" in s
    s2 = script(load_case(ROOT / "cases" / "biaxial46.toml"))
    assert "gravity=(0.0, -G_ACC, 0.0)" in s2 and "def target" in s2 and "PHI = math.radians(30.0)" in s2


def test_material_values_are_twice_the_pair_values():
    s = script(case(oblique()))
    assert "KN = 10000.0" in s and "kn=2 * KN" in s and "CN = 5.0" in s and "cs=2 * CT" in s


# ----------------------------------------------------------------------------- precision executables
@pytest.mark.parametrize("precision", sorted(PRECISIONS))
def test_precision_option_picks_its_executable(precision):
    prof = YadeAdapter().profile(precision=precision, timeout_s=5.0)
    assert prof.executable == PRECISIONS[precision] and prof.timeout_s == 5.0
    assert prof.executable == "yade" if precision == "double" else prof.executable == f"yade-{precision}"
    assert "apt-get install yade" in prof.install_hint


def test_unknown_precision_is_refused_naming_the_choices():
    with pytest.raises(CaseError, match="precision") as e:
        YadeAdapter().profile(precision="quad")
    for p in PRECISIONS:
        assert p in str(e.value)
