"""The deck's stop criteria and snapshot times as LIGGGHTS equal-style variables (from ``deck.py``)."""
from __future__ import annotations

from ..external import fmt as _f


def criteria(case, st, k_stage: int) -> str:
    """A stage's ``until`` criteria as one LIGGGHTS condition (all must hold; "0" for none)."""
    names = [w.name for w in case.walls]
    rot = case.has("tangential_spring")
    terms = []
    for c, v in st.until.items():
        if c == "kinetic_energy_below":
            terms.append(f"((v_ket{'+v_ker' if rot else ''})<{_f(v)})")
        elif c == "servo_force_within":
            servo = [(k, st.walls[n]) for k, n in enumerate(names) if st.walls[n].kind == "servo"]
            if not servo:
                terms.append("0")
            for k, m in servo:
                terms.append(f"(abs(abs(v_w{k}fn)-{_f(m.target_force)})/{_f(m.target_force)}<{_f(v)})")
        elif c == "axial_strain_above":
            terms.append(f"((v_H0-v_H)/v_H0>{_f(v)})")
        elif c == "wall_force_above":
            for wname, f in v.items():
                terms.append(f"(abs(v_w{names.index(wname)}fn)>{_f(f)})")
    return "&&".join(terms) if terms else "0"


def snapshot_at(steps, total: int) -> list[str]:
    """Equal-style variables for snapshots at the listed run steps (sorted): ``tosnap``, the steps to the next
    one (after the last: more than the stage can run), and ``snapdue``, 1 at one of them."""
    terms = [f"(v_stepnow<{steps[0]})*({steps[0]}-v_stepnow)"]
    terms += [f"((v_stepnow>={a})&&(v_stepnow<{b}))*({b}-v_stepnow)" for a, b in zip(steps, steps[1:])]
    terms.append(f"(v_stepnow>={steps[-1]})*{total + 1}")
    return [f"variable tosnap equal {'+'.join(terms)}",
            f"variable snapdue equal {'+'.join(f'(v_stepnow=={s})' for s in steps)}"]
