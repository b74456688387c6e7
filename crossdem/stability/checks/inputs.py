"""Bad input is refused before any engine sees it: 08a (two discs overlapping beyond the tolerance),
08b (a disc and a wall); 08c (overlaps within the tolerance) loads, and the stored spring energy is
released without an explosion."""
from __future__ import annotations

from reference_dem.errors import CaseError

from ..diagnostics import box_clearance, kinetic
from ..verdict import short
from .base import Check, Judge


class BadInput(Check):
    """The case file must not load: a CaseError whose message holds every one of ``words``."""
    expected = "refused"
    words: tuple[str, ...] = ()

    def run(self, ctx):
        j = Judge(ctx, expected=self.expected)
        try:
            ctx.load()
        except CaseError as e:
            msg = str(e)
            ok = all(w in msg for w in self.words) and not ctx.out_dir.exists()
            j.figures.update({"key": e.key, "value": short(str(e.value), 80)})
            return j.verdict("refused", ok, short(msg))
        return j.verdict("failed", False, "the case loaded: an overlap beyond the tolerance was accepted")


class OverlapBeyondTolerance(BadInput):
    name = "08a_overlap_beyond_tolerance"
    criterion = "refused as bad input (CaseError naming the discs and the overlap), nothing written"
    words = ("particles[0]", "overlap", "overlap_tolerance", "'with': 1")


class WallOverlapBeyondTolerance(BadInput):
    name = "08b_wall_overlap_beyond_tolerance"
    criterion = "refused as bad input (CaseError naming the disc, the wall and the overlap), nothing written"
    words = ("particles[0]", "overlap", "'bottom'", "overlap_tolerance")


class OverlapWithinTolerance(Check):
    name = "08c_overlap_within_tolerance"
    criterion = "loads and completes; max KE <= 1.01 x the initial spring energy; discs in the box"

    def judge(self, j, case, att):
        run = att.run
        c0 = run.contacts[run.contacts.snapshot == run.snapshots.snapshot.iloc[0]]
        es0 = float(0.5 * case.param("normal_spring", "kn") * (c0.overlap ** 2).sum())
        ke = kinetic(run)
        j.figures.update({"E_spring0_J": es0, "KE_max_J": float(ke.max()),
                          "KE_max_over_E_spring0": float(ke.max() / es0)})
        bc = box_clearance(run, case)
        j.figures["min_wall_clearance_R"] = bc["min_wall_clearance_R"]
        j.need(ke.max() <= 1.01 * es0, f"explosive release: KE reached {ke.max() / es0:.4g} x the stored spring energy")
        j.need(bc["min_wall_clearance_R"] > 0, f"disc {bc['at_disc']} left the box")
        j.notes.append(f"KE_max = {ke.max() / es0:.4f} x E_spring0 = {es0:.4g} J")
