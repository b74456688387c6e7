"""crossdem: cross-validation harness for DEM codes (command line, comparison, reports, benchmarks)."""
from reference_dem import __version__  # noqa: F401
