"""reference_dem.measure: boundary stresses and strains, fabric, force anisotropies, Love stress.

Every expected value is computed here by hand from a construction whose answer is known
(a square lattice in equilibrium, one contact direction, a rotated set, contacts drawn from the
second-order Fourier forms), never from the module itself. Tolerances are named below.
"""
import numpy as np
import pandas as pd
import pytest

from reference_dem import measure as ms
from reference_dem.errors import ResultError

EXACT = 1e-12          # relative: pure arithmetic on the same numbers (sums of a few terms)
IDENTITY = 1e-10       # relative: algebraic identities over 20000 contacts (round-off of the sums)
QUADRATURE = 1e-11     # absolute: 20000 quantile-midpoint contacts of a smooth periodic density
                       # integrate the 2nd-order moments spectrally (error seen ~1e-15); margin for round-off
ANGLE = 1e-7           # deg

R, DELTA, T = 0.01, 1e-4, 0.01          # disc radius, overlap (m), thickness (m)
FV, FH = 3.0, 2.0                        # N: vertical and horizontal contact forces of the lattice
WALLS = ["bottom", "top", "left", "right"]   # wall index = -j - 1 in this order


def angle_diff(a, b):
    """a - b modulo 180 deg, in (-90, 90]."""
    d = np.mod(a - b, 180.0)
    return d - 180.0 if d > 90.0 else d


def lattice(n=4, fv=FV, fh=FH, extra_zero_contact=True):
    """n x n equal discs in a square box, in static equilibrium; returns particles, contacts, W, H.

    Pair spacing d = 2R - delta, walls at R - delta from the outer centres (overlap delta with
    the walls too). Vertical contacts (disc and wall) carry fv, horizontal ones fh.
    """
    d = 2 * R - DELTA
    c0 = R - DELTA
    ids = np.arange(n * n).reshape(n, n)          # ids[row, col]
    x = c0 + d * np.arange(n)
    X, Y = np.meshgrid(x, x)                       # X[row, col], Y[row, col]
    particles = pd.DataFrame({"snapshot": 0, "id": ids.ravel(), "x": X.ravel(), "y": Y.ravel(), "r": R})
    rows = []
    for r in range(n):
        for c in range(n):
            if c + 1 < n:
                rows.append((ids[r, c], ids[r, c + 1], 1.0, 0.0, fh))
            if r + 1 < n:
                rows.append((ids[r, c], ids[r + 1, c], 0.0, 1.0, fv))
    for k in range(n):
        rows.append((ids[0, k], -1, 0.0, -1.0, fv))        # bottom: n from disc to wall = -(0, 1)
        rows.append((ids[n - 1, k], -2, 0.0, 1.0, fv))     # top
        rows.append((ids[k, 0], -3, -1.0, 0.0, fh))        # left
        rows.append((ids[k, n - 1], -4, 1.0, 0.0, fh))     # right
    if extra_zero_contact:                                 # a touching diagonal pair without force
        s = np.sqrt(0.5)
        rows.append((ids[0, 0], ids[1, 1], s, s, 0.0))
    i, j, nx, ny, fn = map(np.array, zip(*rows))
    contacts = pd.DataFrame({"snapshot": 0, "i": i, "j": j, "nx": nx, "ny": ny, "fn": fn, "ft": 0.0,
                             "overlap": np.where(fn > 0, DELTA, 0.0)})
    W = H = 2 * c0 + (n - 1) * d
    return particles, contacts, W, H


def wall_series(t, bottom, top, left, right, forces):
    """A series DataFrame: per wall its point (arrays (n, 2)) and force (n, 2)."""
    out = {"step": np.arange(len(t)) * 100, "t": t, "stage": "compression"}
    for name, p in zip(WALLS, (bottom, top, left, right)):
        out[f"wall_{name}_x"], out[f"wall_{name}_y"] = p[:, 0], p[:, 1]
        out[f"wall_{name}_fx"], out[f"wall_{name}_fy"] = forces[name][:, 0], forces[name][:, 1]
    return pd.DataFrame(out)


def fourier_contacts(n=20000, a=0.3, a_n=0.4, a_t=0.1, th_a=0.0, th_n=None, th_t=None, f0=5.0, seed=1):
    """Equal discs (radius R, overlap DELTA): contact normals from E(theta) = (1/2pi)(1 + a cos 2(theta - th_a)),
    at the quantile midpoints u_k = (k + 1/2)/n, fn = f0 (1 + a_n cos 2(theta - th_n)),
    ft = -f0 a_t sin 2(theta - th_t). Each contact has its own pair of discs, placed at random.
    """
    th_n = th_a if th_n is None else th_n
    th_t = th_a if th_t is None else th_t
    ta, tn, tt = np.radians([th_a, th_n, th_t])
    u = (np.arange(n) + 0.5) / n
    # CDF F(theta) = [theta + (a/2)(sin 2(theta - ta) + sin 2 ta)] / 2pi; solve F = u by Newton
    th = 2 * np.pi * u
    for _ in range(50):
        g = th + 0.5 * a * (np.sin(2 * (th - ta)) + np.sin(2 * ta)) - 2 * np.pi * u
        th -= g / (1 + a * np.cos(2 * (th - ta)))
    assert np.max(np.abs(g)) < 1e-13
    fn = f0 * (1 + a_n * np.cos(2 * (th - tn)))
    ft = -f0 * a_t * np.sin(2 * (th - tt))
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.0, 1.0, size=(n, 2))
    nvec = np.stack([np.cos(th), np.sin(th)], axis=1)
    other = base + (2 * R - DELTA) * nvec
    ids = np.arange(2 * n)
    particles = pd.DataFrame({"snapshot": 3, "id": ids, "x": np.r_[base[:, 0], other[:, 0]],
                              "y": np.r_[base[:, 1], other[:, 1]], "r": R})
    contacts = pd.DataFrame({"snapshot": 3, "i": ids[:n], "j": ids[n:], "nx": nvec[:, 0], "ny": nvec[:, 1],
                             "fn": fn, "ft": ft, "overlap": DELTA})
    return particles, contacts


# ------------------------------------------------------------------------------------------------
# square lattice

def test_lattice_fabric_is_isotropic_and_counts_force_carrying_contacts_only():
    particles, contacts, _, _ = lattice()
    fab = ms.fabric(contacts)
    assert fab["n_contacts"] == 24                     # 12 horizontal + 12 vertical; walls and fn = 0 left out
    np.testing.assert_allclose(fab["tensor"], [[0.5, 0.0], [0.0, 0.5]], rtol=0, atol=EXACT)
    assert abs(np.trace(fab["tensor"]) - 1.0) < EXACT
    assert abs(fab["a"]) < EXACT
    # normal-force anisotropy: chi_n = diag(FH, FV)/(FH + FV), a + a_n = 2 (FV - FH)/(FV + FH) along y
    assert abs(fab["a_n"] - 2 * (FV - FH) / (FV + FH)) < EXACT
    assert abs(angle_diff(fab["theta_n"], 90.0)) < ANGLE
    assert abs(fab["a_t"]) < EXACT
    assert abs(ms.coordination_number(contacts, 16) - 2 * 24 / 16) < EXACT
    assert abs(ms.coordination_number(contacts, 16, include_walls=True) - (2 * 24 + 16) / 16) < EXACT
    fc = ms.force_carrying(contacts)
    assert len(fc) == 24 and (fc.j >= 0).all() and (fc.fn > 0).all()
    assert len(ms.force_carrying(contacts, include_walls=True)) == 40
    edges, counts = ms.direction_histogram(contacts, bins=4)
    np.testing.assert_array_equal(edges, [0, 45, 90, 135, 180])
    np.testing.assert_array_equal(counts, [12, 0, 12, 0])


def test_lattice_love_stress_equals_boundary_stress_and_force_ratio():
    particles, contacts, W, H = lattice()
    A = W * H
    s, asym = ms.love_stress(contacts, particles, A, T, return_asymmetry=True)
    # with walls, per column: 3 pair contacts with branch d and 2 wall contacts with lever R - delta:
    # sum f_y l_y = FV H per column, 4 columns -> sigma_yy = 4 FV / (W t) = the top-wall stress
    np.testing.assert_allclose(s, [[4 * FH / (H * T), 0.0], [0.0, 4 * FV / (W * T)]], rtol=EXACT, atol=EXACT)
    assert abs(s[1, 1] / s[0, 0] - FV / FH) < EXACT
    assert abs(asym) < EXACT
    assert s[0, 0] > 0 and s[1, 1] > 0                  # compression positive
    d = 2 * R - DELTA
    s_dd = ms.love_stress(contacts, particles, A, T, include_walls=False)
    np.testing.assert_allclose(s_dd, [[12 * FH * d / (A * T), 0.0], [0.0, 12 * FV * d / (A * T)]],
                               rtol=EXACT, atol=EXACT)
    s1, s2, theta = ms.principal(s)
    assert abs(s1 - 4 * FV / (W * T)) < EXACT * s1 and abs(angle_diff(theta, 90.0)) < ANGLE
    assert abs(ms.q_over_p(s) - (FV - FH) / (FV + FH)) < EXACT
    # stress-force-fabric for equal discs with one branch length: exact for the disc-disc part
    assert abs(ms.fabric(contacts)["q_over_p_sff"] - ms.q_over_p(s_dd)) < EXACT


def test_specimen_series_of_the_lattice_boxes():
    _, _, W0, H0 = lattice()
    n = 11
    t = np.linspace(0.0, 0.1, n)
    v, u = 0.01, 0.002                      # top moves down at v, right wall moves out at u (m/s)
    H, W = H0 - v * t, W0 + u * t
    zero = np.zeros(n)
    bottom, left = np.stack([zero, zero], 1), np.stack([zero, zero], 1)
    top, right = np.stack([zero, H], 1), np.stack([W, zero], 1)
    ones = np.ones(n)
    forces = {"bottom": np.stack([zero, -4 * FV * ones], 1), "top": np.stack([zero, 4 * FV * ones], 1),
              "left": np.stack([-4 * FH * ones, zero], 1), "right": np.stack([4 * FH * ones, zero], 1)}
    series = wall_series(t, bottom, top, left, right, forces)
    a_solid = 16 * np.pi * R ** 2
    rho, dmean = 2650.0, 2 * R
    out = ms.specimen_series(series, T, solid_area=a_solid, density=rho, mean_diameter=dmean)
    assert list(out.columns) == ["t", "step", "stage", "W", "H", "sigma1", "sigma3", "ratio", "p", "q_over_p",
                                 "eps1", "eps3", "eps_v", "void_ratio", "inertial_number"]
    s1, s3 = 4 * FV / (W * T), 4 * FH / (H * T)
    np.testing.assert_allclose(out.H, H, rtol=EXACT)
    np.testing.assert_allclose(out.W, W, rtol=EXACT)
    np.testing.assert_allclose(out.sigma1, s1, rtol=EXACT)
    np.testing.assert_allclose(out.sigma3, s3, rtol=EXACT)
    np.testing.assert_allclose(out.ratio, s1 / s3, rtol=EXACT)
    np.testing.assert_allclose(out.eps1, v * t / H0, rtol=EXACT, atol=EXACT)
    np.testing.assert_allclose(out.eps3, -u * t / W0, rtol=EXACT, atol=EXACT)     # widening: negative
    np.testing.assert_allclose(out.eps_v, v * t / H0 - u * t / W0, rtol=EXACT, atol=EXACT)
    np.testing.assert_allclose(out.void_ratio, (W * H - a_solid) / a_solid, rtol=EXACT)
    p = 0.5 * (s1 + s3)
    # eps1 is linear in t, so np.gradient is exact: I = (v / H0) d sqrt(rho / p)
    np.testing.assert_allclose(out.inertial_number, v / H0 * dmean * np.sqrt(rho / p), rtol=1e-9)
    # row 0 of the boundary stress is the lattice's Love stress with walls
    particles, contacts, _, _ = lattice()
    s = ms.love_stress(contacts, particles, W0 * H0, T)
    assert abs(out.sigma1[0] - s[1, 1]) < EXACT * s[1, 1] and abs(out.sigma3[0] - s[0, 0]) < EXACT * s[0, 0]
    # another reference row
    ref = ms.specimen_series(series, T, ref_row=5)
    np.testing.assert_allclose(ref.eps1, (H[5] - H) / H[5], rtol=EXACT, atol=EXACT)
    assert ref.void_ratio.isna().all() and ref.inertial_number.isna().all()


def test_specimen_series_tilted_box_with_normals_and_tension_sign():
    """The same box turned by 30 deg, walls given by their normals: the same W, H and stresses."""
    alpha = np.radians(30.0)
    rot = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    W, H = 0.08, 0.12
    pts = {"bottom": (0.0, 0.0), "top": (0.0, H), "left": (0.0, 0.0), "right": (W, 0.0)}
    nrm = {"bottom": (0.0, 1.0), "top": (0.0, -1.0), "left": (1.0, 0.0), "right": (-1.0, 0.0)}
    comp = {"bottom": 7.0, "top": 7.0, "left": 3.0, "right": 5.0}     # N, the discs push outward
    p_rot = {k: np.array([rot @ np.array(v)]) for k, v in pts.items()}
    f_rot = {k: np.array([rot @ (-comp[k] * np.array(nrm[k]))]) for k in WALLS}
    n_rot = {k: tuple(rot @ np.array(v)) for k, v in nrm.items()}
    series = wall_series(np.array([0.0]), p_rot["bottom"], p_rot["top"], p_rot["left"], p_rot["right"], f_rot)
    out = ms.specimen_series(series, T, normals=n_rot, density=2650.0, mean_diameter=0.016)
    assert abs(out.W[0] - W) < EXACT and abs(out.H[0] - H) < EXACT
    assert abs(out.sigma1[0] - 7.0 / (W * T)) < EXACT * out.sigma1[0]
    assert abs(out.sigma3[0] - 4.0 / (H * T)) < EXACT * out.sigma3[0]       # mean of 3 N and 5 N
    assert np.isnan(out.inertial_number[0])                                  # one row: no rate
    # the default normals do not fit the turned box: a different (wrong) width
    assert abs(ms.specimen_series(series, T).W[0] - W) > 1e-3
    # discs pulling on the top wall: negative sigma1, not hidden by an absolute value
    series.loc[0, ["wall_top_fx", "wall_top_fy"]] *= -1
    assert ms.specimen_series(series, T, normals=n_rot).sigma1[0] < 0
    with pytest.raises(ValueError):
        ms.specimen_series(series, T, normals={"top": (0.0, -2.0)})
    with pytest.raises(ResultError):
        ms.specimen_series(series.drop(columns=["wall_left_fx"]), T)


# ------------------------------------------------------------------------------------------------
# fabric

@pytest.mark.parametrize("theta", [0.0, 37.0, 121.5])
def test_one_direction_gives_a_equal_2(theta):
    n = 10
    th = np.radians(np.where(np.arange(n) % 2 == 0, theta, theta + 180.0))    # n and -n: the same direction
    contacts = pd.DataFrame({"snapshot": 0, "i": np.arange(n), "j": np.arange(n) + n, "nx": np.cos(th),
                             "ny": np.sin(th), "fn": 1.0 + np.arange(n), "ft": 0.0, "overlap": DELTA})
    fab = ms.fabric(contacts)
    assert abs(fab["a"] - 2.0) < 1e-12
    assert abs(angle_diff(fab["theta_a"], theta)) < ANGLE
    assert 0.0 <= fab["theta_a"] < 180.0
    assert abs(np.trace(fab["tensor"]) - 1.0) < EXACT
    s1, s2, th1 = ms.principal(fab["tensor"])
    assert abs(s1 - 1.0) < EXACT and abs(s2) < EXACT and abs(angle_diff(th1, theta)) < ANGLE
    edges, counts = ms.direction_histogram(contacts, bins=18)
    assert counts.sum() == n and counts[int(theta // 10)] == n


def test_direction_just_below_zero_falls_in_the_first_bin():
    # atan2(-1e-18, 1) = -1e-18 deg; np.mod(-1e-18, 180) rounds to 180.0, the last bin's right edge
    contacts = pd.DataFrame({"i": [0, 1], "j": [2, 3], "nx": [1.0, -1.0], "ny": [-1e-18, 1e-18], "fn": 1.0,
                             "ft": 0.0, "overlap": DELTA})
    edges, counts = ms.direction_histogram(contacts, bins=18)
    assert counts[0] == 2 and counts.sum() == 2
    assert ms.fabric(contacts)["theta_a"] == 0.0


def test_rotating_a_contact_set_rotates_fabric_and_stress():
    rng = np.random.default_rng(7)
    n = 400
    th = rng.vonmises(0.5, 1.0, n) / 2 + 0.3 * rng.standard_normal(n)        # anisotropic, non-coaxial forces
    base = rng.uniform(0, 0.2, (n, 2))
    nvec = np.stack([np.cos(th), np.sin(th)], 1)
    other = base + (2 * R - DELTA) * nvec
    fn = rng.uniform(0.1, 5.0, n) * (1 + 0.5 * np.sin(2 * th))
    ft = rng.uniform(-1.0, 1.0, n)
    wall_n = np.array([[0.0, -1.0], [1.0, 0.0]] * 5)
    particles = pd.DataFrame({"id": np.arange(2 * n), "x": np.r_[base[:, 0], other[:, 0]],
                              "y": np.r_[base[:, 1], other[:, 1]], "r": R})
    contacts = pd.DataFrame({"i": np.r_[np.arange(n), np.arange(10)], "j": np.r_[np.arange(n) + n, [-1, -4] * 5],
                             "nx": np.r_[nvec[:, 0], wall_n[:, 0]], "ny": np.r_[nvec[:, 1], wall_n[:, 1]],
                             "fn": np.r_[fn, np.full(10, 2.0)], "ft": np.r_[ft, np.full(10, 0.3)],
                             "overlap": DELTA})
    alpha = 35.0
    c, s = np.cos(np.radians(alpha)), np.sin(np.radians(alpha))
    rot = np.array([[c, -s], [s, c]])
    p2, c2 = particles.copy(), contacts.copy()
    p2[["x", "y"]] = particles[["x", "y"]].to_numpy() @ rot.T
    c2[["nx", "ny"]] = contacts[["nx", "ny"]].to_numpy() @ rot.T
    f1, f2 = ms.fabric(contacts), ms.fabric(c2)
    np.testing.assert_allclose(f2["tensor"], rot @ f1["tensor"] @ rot.T, atol=EXACT)
    for key in ("a", "a_n", "a_t", "q_over_p_sff", "a_n_fourier", "a_t_fourier"):
        assert abs(f2[key] - f1[key]) < 1e-10, key
    for key in ("theta_a", "theta_n", "theta_t", "theta_sff"):
        assert abs(angle_diff(f2[key], f1[key] + alpha)) < ANGLE, key
    assert f1["a"] > 0.1 and f1["a_n"] > 0.05 and f1["a_t"] > 0.01      # the test has something to rotate
    assert abs(angle_diff(f1["theta_a"], f1["theta_n"])) > 1.0          # and is non-coaxial
    area = 0.04
    s1 = ms.love_stress(contacts, particles, area, T)
    s2 = ms.love_stress(c2, p2, area, T)
    np.testing.assert_allclose(s2, rot @ s1 @ rot.T, rtol=0, atol=1e-10 * np.abs(s1).max())
    a1, b1, t1 = ms.principal(s1)
    a2, b2, t2 = ms.principal(s2)
    assert abs(a2 - a1) < 1e-10 * a1 and abs(b2 - b1) < 1e-10 * a1
    assert abs(angle_diff(t2, t1 + alpha)) < ANGLE
    assert abs(ms.q_over_p(s2) - ms.q_over_p(s1)) < 1e-10


def test_stress_force_fabric_with_fourier_contacts_coaxial():
    a, a_n, a_t, th = 0.3, 0.4, 0.1, 30.0
    particles, contacts = fourier_contacts(a=a, a_n=a_n, a_t=a_t, th_a=th)
    fab = ms.fabric(contacts)
    s = ms.love_stress(contacts, particles, 1.0, T)        # no wall contacts here
    qp = ms.q_over_p(s)
    # the 2nd-order Fourier forms: exact q/p = (a + a_n + a_t)/(2 + a a_n) (notes 2.1)
    assert abs(qp - (a + a_n + a_t) / (2 + a * a_n)) < QUADRATURE
    assert abs(ms.principal(s)[2] - th) < ANGLE
    # the moment estimators make (a + a_n + a_t)/2 equal to it identically (equal discs, one branch length)
    assert abs(fab["q_over_p_sff"] - qp) < IDENTITY * qp
    assert abs(fab["q_over_p_sff_exact"] - qp) < IDENTITY * qp
    assert abs(fab["q_over_p_sff"] - (fab["a"] + fab["a_n"] + fab["a_t"]) / 2) < EXACT
    # recovered: a exactly; the estimators' a_n, a_t carry the cross term, the Fourier inversion does not
    assert abs(fab["a"] - a) < QUADRATURE
    assert abs(fab["a_n"] - ((a + a_n) / (1 + a * a_n / 2) - a)) < QUADRATURE
    assert abs(fab["a_t"] - a_t / (1 + a * a_n / 2)) < QUADRATURE
    assert abs(fab["a_n_fourier"] - a_n) < QUADRATURE
    assert abs(fab["a_t_fourier"] - a_t) < QUADRATURE
    assert abs(fab["a_n"] - a_n) > 0.03                    # so the two really differ here
    for key in ("theta_a", "theta_n", "theta_t", "theta_n_fourier", "theta_t_fourier", "theta_sff"):
        assert abs(angle_diff(fab[key], th)) < ANGLE, key
    # the Rothenburg-Bathurst approximation in the Fourier coefficients is off by O(a a_n)
    rb = (a + a_n + a_t) / 2
    assert 0.01 < rb - qp < 0.05
    assert abs(np.trace(fab["tensor"]) - 1.0) < EXACT
    assert abs(fab["mean_fn"] - 5.0 * (1 + a * a_n / 2)) < 5.0 * QUADRATURE


def test_stress_force_fabric_with_fourier_contacts_non_coaxial():
    a, a_n, a_t = 0.25, 0.35, 0.15
    th_a, th_n, th_t = 10.0, 50.0, 80.0
    particles, contacts = fourier_contacts(a=a, a_n=a_n, a_t=a_t, th_a=th_a, th_n=th_n, th_t=th_t)
    fab = ms.fabric(contacts)
    qp = ms.q_over_p(ms.love_stress(contacts, particles, 1.0, T))

    def vec(mag, deg):
        return mag * np.array([np.cos(np.radians(2 * deg)), np.sin(np.radians(2 * deg))])

    A, B, C = vec(a, th_a), vec(a_n, th_n), vec(a_t, th_t)
    assert abs(qp - np.hypot(*(A + B + C)) / (2 + A @ B)) < QUADRATURE
    assert abs(fab["q_over_p_sff"] - qp) < IDENTITY * qp
    assert abs(fab["q_over_p_sff_exact"] - qp) < IDENTITY * qp
    assert abs(fab["a"] - a) < QUADRATURE and abs(angle_diff(fab["theta_a"], th_a)) < ANGLE
    assert abs(fab["a_n_fourier"] - a_n) < QUADRATURE and abs(angle_diff(fab["theta_n_fourier"], th_n)) < ANGLE
    assert abs(fab["a_t_fourier"] - a_t) < QUADRATURE and abs(angle_diff(fab["theta_t_fourier"], th_t)) < ANGLE


def test_one_snapshot_only_and_empty_sets():
    particles, contacts, W, H = lattice()
    two = pd.concat([contacts, contacts.assign(snapshot=1)])
    for f in (ms.fabric, ms.direction_histogram):
        with pytest.raises(ValueError):
            f(two)
    with pytest.raises(ValueError):
        ms.coordination_number(two, 16)
    with pytest.raises(ValueError):
        ms.love_stress(contacts, particles.assign(snapshot=1), W * H, T)
    with pytest.raises(ValueError):
        ms.love_stress(contacts.assign(i=contacts.i + 100), particles, W * H, T)
    empty = ms.fabric(contacts[contacts.fn <= 0])
    assert empty["n_contacts"] == 0 and np.isnan(empty["a"])
