"""The Python API (crossdem/api.py): the README's worked example runs as written, and each function does what
its docstring says (a case from a dict or TOML text, overrides, runs as DataFrames, refusals before writing)."""
from __future__ import annotations

import math
import re
from pathlib import Path

import pandas as pd
import pytest

import crossdem
from reference_dem.errors import CaseError, UnsupportedEffectError
from tests.helpers import require

ROOT = Path(__file__).resolve().parents[1]
IMPACT = ROOT / "cases" / "two_disc_impact.toml"
# the two engines' restitution of the same head-on impact: both evaluate the same clipped spring-dashpot with
# the same step (measured: 1.5e-16 relative; the head-on case's RTOL_HEAD_ON in test_adapter_conformance)
RTOL_RESTITUTION = 1e-12


def readme_example() -> str:
    """The first python code block of README.md's "Python API" section."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)
    assert len(section) == 2, "README.md has no '## Python API' section"
    block = re.search(r"```python\n(.*?)```", section[1].split("\n## ", 1)[0], re.S)
    assert block, "the Python API section has no ```python block"
    return block.group(1)


def test_the_readme_example_runs_as_written(tmp_path, monkeypatch, capsys):
    require("liggghts")
    (tmp_path / "cases").symlink_to(ROOT / "cases")        # the example runs from the repository root
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(readme_example(), "README.md (Python API)", "exec"), ns)
    out = capsys.readouterr().out
    e = ns["restitution"]
    assert set(e) == {"reference", "liggghts"} and 0.0 < e["reference"] < 1.0
    assert math.isclose(e["liggghts"], e["reference"], rel_tol=RTOL_RESTITUTION)
    assert "peak_stress_ratio" in out and ns["code"] in (0, 3)
    v = ns["verdicts"]
    assert isinstance(v, pd.DataFrame) and {"divergence", "same-start"} <= set(v.kind)
    assert "verification" not in set(v.kind)             # the verification suite: verification.csv, not a verdict
    assert (tmp_path / "runs" / "api" / "compare" / "report.md").exists()
    assert (tmp_path / "runs" / "api" / "liggghts" / "meta.json").exists()


def test_a_case_from_toml_text_equals_the_case_from_its_file():
    a = crossdem.case_from_toml(IMPACT.read_text(), {"time.dt": 5e-5})
    b = crossdem.load_case(IMPACT, ["time.dt=5e-5"])
    assert a.raw == b.raw and a.dt == 5e-5
    with pytest.raises(CaseError, match="valid TOML"):
        crossdem.case_from_toml("[case\n")


def test_with_overrides_makes_a_new_validated_case_and_leaves_the_old_one():
    c = crossdem.load_case(IMPACT)
    d = crossdem.with_overrides(c, {"effects.normal_spring.kn": 2e4, "stages.impact.duration": 0.01})
    assert d.param("normal_spring", "kn") == 2e4 and d.stages[0].duration == 0.01
    assert c.param("normal_spring", "kn") == 1e4                  # the case it came from is unchanged
    assert crossdem.with_overrides(c, ["time.dt=5e-5"]).dt == 5e-5   # the --set syntax too
    with pytest.raises(CaseError, match="did you mean 'impact'"):
        crossdem.with_overrides(c, {"stages.impakt.duration": 0.01})
    with pytest.raises(CaseError, match="did you mean 'kn'"):
        crossdem.with_overrides(c, {"effects.normal_spring.k_n": 1.0})


def test_run_on_the_reference_gives_dataframes(tmp_path):
    c = crossdem.with_overrides(crossdem.load_case(IMPACT), {"stages.impact.duration": 0.005})
    metas = crossdem.run(c, "reference", tmp_path / "ref")
    assert metas["two_disc_impact"]["status"] == "complete"
    r = crossdem.run(c, "reference", tmp_path / "ref", load=True)["two_disc_impact"]
    assert isinstance(r.series, pd.DataFrame) and isinstance(r.particles, pd.DataFrame)
    assert r.series.t.iloc[-1] == pytest.approx(0.005)
    assert crossdem.load_run(tmp_path / "ref").meta["engine"]["name"] == "reference"


def test_run_refuses_before_writing_anything(tmp_path):
    c = crossdem.load_case(IMPACT, ["effects.normal_spring.form=incremental"])
    with pytest.raises(UnsupportedEffectError, match="incremental"):
        crossdem.run(c, "liggghts", tmp_path / "lig")
    with pytest.raises(CaseError, match=r"unknown liggghts engine option 'nP': did you mean 'np'"):
        crossdem.run(crossdem.load_case(IMPACT), "liggghts", tmp_path / "lig", options={"nP": 2})
    with pytest.raises(CaseError, match="did you mean 'liggghts'"):
        crossdem.run(crossdem.load_case(IMPACT), "ligghts", tmp_path / "lig")
    assert not (tmp_path / "lig").exists()


def test_api_names_survive_the_import_of_the_submodules():
    """``crossdem.compare`` is a module; the API's function has another name, so importing the module
    (as the CLI and the tests do) never replaces a function of the API."""
    import crossdem
    import crossdem.compare  # noqa: F401
    import crossdem.sweep  # noqa: F401
    for name in crossdem.__all__:
        assert not isinstance(getattr(crossdem, name), type(crossdem)), name
