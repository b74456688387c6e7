"""Terms of the energy account that loop over every disc or contact (compiled; ``engine.Simulation.energies``
adds them up with the accumulators of the step)."""
from numba import njit

from . import assemble as asm


@njit(cache=True)
def kinetic_terms(vel, omega, force, torque, mass, inertia, dt, g, rotation):
    """Kinetic energy at step n with the whole-step velocity v(n) = v(n-1/2) + a(n) dt/2 (never negative)."""
    et = 0.0
    er = 0.0
    for i in range(vel.shape[0]):
        vx = vel[i, 0] + 0.5 * dt * force[i, 0] / mass[i]
        vy = vel[i, 1] + 0.5 * dt * (force[i, 1] / mass[i] - g)
        et += 0.5 * mass[i] * (vx * vx + vy * vy)
        if rotation:
            w = omega[i] + 0.5 * dt * torque[i] / inertia[i]
            er += 0.5 * inertia[i] * w * w
    return et, er


@njit(cache=True)
def spring_terms(hist, n_rows, kn, kt, total_form, tangential):
    """Spring energies of the history rows with an overlap: 1/2 kn delta^2 (total form) or 1/2 fe^2 / kn
    (incremental), 1/2 ft^2 / kt; and how many rows touch."""
    en = 0.0
    ek = 0.0
    count = 0
    for h in range(n_rows):
        ov = hist[h, asm.H_OUT_OV]
        if ov > 0.0:
            count += 1
            if total_form:
                en += 0.5 * kn * ov * ov
            else:
                en += 0.5 * hist[h, asm.H_FN] * hist[h, asm.H_FN] / kn
            if tangential:
                ek += 0.5 * hist[h, asm.H_FT] * hist[h, asm.H_FT] / kt
    return en, ek, count
