"""crossdem: cross-validation harness for DEM codes (command line, comparison, reports, benchmarks).

The Python API (``crossdem.api``; README.md, "Python API"): build a case (``load_case``,
``case_from_dict``, ``case_from_toml``, ``with_overrides``), run it on any engine (``run``), read a
run directory as pandas DataFrames (``load_run``), judge engines against each other
(``compare_engines``; not ``compare``: the module ``crossdem.compare`` would shadow it).
"""
from reference_dem import __version__  # noqa: F401

from .api import (Case, RunResult, case_from_dict, case_from_toml, compare_engines, engine_ready,  # noqa: F401
                  load_case, load_run, run, run_directories, with_overrides)

__all__ = ["Case", "RunResult", "case_from_dict", "case_from_toml", "compare_engines", "engine_ready",
           "load_case", "load_run", "run", "run_directories", "with_overrides"]
