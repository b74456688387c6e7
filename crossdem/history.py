"""What starting the branches without contact history changes, measured on the reference.

The reference's branches start from the consolidated state with its contact history and exact
leapfrog state (engine option ``history = keep``, the paper's protocol); an external engine cannot
take that history (``adapters.external.ExternalAdapter.run``), so it and the reference run it is
compared with start with the history reset (``history = reset``). ``reset_effect(case, out)`` runs
the reference both ways from one prepared state and gives, per branch, what the reset changes:

- ``peak_stress_ratio``: the peak of sigma1/sigma3 (``reference_dem.quantities``);
- ``eps1_at_peak``: the axial strain there;
- ``early_stiffness_Pa``: the secant modulus of the deviator q = sigma1 - sigma3 from the start of the
  compression to eps1 = ``EARLY_STRAIN`` (``reference_dem.measure.specimen_series``, interpolated);
- ``early_ratio_slope``: the same secant of the stress ratio (per unit axial strain).

``measure_reset_effect(keep, reset)`` does the measuring on run directories that already exist (one per
branch each way), e.g. those of a comparison.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

EARLY_STRAIN = 0.005            # axial strain up to which the early stiffness is taken (0.5 %)
MEASURED = ("peak_stress_ratio", "eps1_at_peak", "early_stiffness_Pa", "early_ratio_slope")


def _secant(spec, column: str, strain: float) -> float:
    """(y(strain) - y(0)) / strain along the stage's rows, y interpolated at eps1 = strain; NaN if not reached."""
    e1 = spec.eps1.to_numpy(dtype=float)
    y = spec[column].to_numpy(dtype=float)
    k = int(np.argmax(e1 >= strain)) if np.any(e1 >= strain) else -1
    if k <= 0:
        return float("nan")
    f = (strain - e1[k - 1]) / (e1[k] - e1[k - 1])
    return float((y[k - 1] + f * (y[k] - y[k - 1]) - y[0]) / strain)


def measure_branch(run_dir) -> dict:
    """The measured quantities of one branch run directory (its compression stage)."""
    from reference_dem import quantities
    from reference_dem.results import load_run
    run = load_run(Path(run_dir))
    m = quantities.measure(run, None)
    spec = m.spec.assign(q=m.spec.sigma1 - m.spec.sigma3)
    return {"peak_stress_ratio": quantities.get("peak_stress_ratio").extract(m),
            "eps1_at_peak": quantities.get("eps1_at_peak").extract(m),
            "early_stiffness_Pa": _secant(spec, "q", EARLY_STRAIN),
            "early_ratio_slope": _secant(spec, "ratio", EARLY_STRAIN)}


def measure_reset_effect(keep: dict, reset: dict) -> dict:
    """{branch: {'keep': values, 'reset': values, 'difference': reset - keep, 'relative': (reset - keep)/|keep|}}
    from run directories ``keep`` and ``reset`` ({branch: dir}, the same branches)."""
    out = {}
    for b in keep:
        k, r = measure_branch(keep[b]), measure_branch(reset[b])
        out[b] = {"keep": k, "reset": r,
                  "difference": {q: r[q] - k[q] for q in MEASURED},
                  "relative": {q: (r[q] - k[q]) / abs(k[q]) if k[q] else float("nan") for q in MEASURED}}
    return out


def reset_effect(case, out, progress=None) -> dict:
    """Run the reference on ``case`` (with branches) into ``out``: the preparation and the branches with their
    history (``out/keep``), then the same branches from the same saved state with the history reset
    (``out/reset/<branch>``); returns ``measure_reset_effect`` of them, with what was compared."""
    from reference_dem.case import CaseError, branch_case, dump_toml, read_state
    from reference_dem.engine import run_case, run_protocol
    if not case.branches:
        raise CaseError("branches", None, "a case with branches (the history is that of their shared saved state)")
    out = Path(out)
    run_protocol(case, out / "keep", command=["crossdem.history.reset_effect"], progress=progress, history="keep")
    state_path = (out / "keep" / "initial_state.json").resolve()
    state = read_state(state_path)
    for b in case.branches:
        bc = branch_case(case, b, state, state_path=state_path)
        run_case(bc, out / "reset" / b.name, ["crossdem.history.reset_effect"], progress=progress,
                 case_text=dump_toml(bc.raw), history="reset")
    names = [b.name for b in case.branches]
    effect = measure_reset_effect({b: out / "keep" / b for b in names}, {b: out / "reset" / b for b in names})
    return {"case": case.name, "early_strain": EARLY_STRAIN, "keep": str(out / "keep"), "reset": str(out / "reset"),
            "branches": effect}
