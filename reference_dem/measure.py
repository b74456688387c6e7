"""Measurements computed only from the common result format, so every engine is measured by the same code.

Nothing here knows which engine wrote a run: the inputs are the DataFrames of
:class:`reference_dem.results.RunResult` (``series``, ``particles``, ``contacts``), or pieces of
them, and plain numbers (thickness, solid area, density, diameter).

Sign conventions (stated once, used throughout)
-----------------------------------------------
* Strains are positive in compression: ``eps1 = (H0 - H)/H0``, ``eps3 = (W0 - W)/W0``,
  ``eps_v = eps1 + eps3``; a negative ``eps_v`` is dilation (C13).
* Stresses are positive in compression (soil mechanics), for the boundary stresses and for
  the contact (Love) stress tensor alike.
* Contacts: the unit normal ``n = (nx, ny)`` points from body ``i`` to body ``j``; the tangent is
  ``t = (-ny, nx)`` (``n`` turned +90 deg); ``fn`` and ``ft`` are the components of the force
  on body ``j`` along ``n`` and ``t``, body ``i`` gets the opposite. ``fn > 0`` is compression.
* Wall contacts have ``j < 0``: wall index ``-j - 1`` in the order of ``meta['walls']``; ``i`` is
  the disc and ``n`` points from the disc towards the wall (the wall's normal, which points
  into the domain, reversed); ``fn n + ft t`` is then the force of the disc on the wall.
* Series: ``wall_<name>_x, _y`` is a wall's reference point and ``wall_<name>_fx, _fy`` the force
  of the discs on that wall. A wall's normal points into the domain.
* Angles are in degrees from +x, counter-clockwise. A contact normal is a direction defined
  modulo 180 deg (``n`` and ``-n`` are the same contact seen from its two bodies; ``fn`` and
  ``ft`` do not change when ``i`` and ``j`` are swapped), so every direction returned here lies
  in [0, 180).

Thickness: stresses are forces divided by ``length * thickness`` (C1, C13), in Pa.

Functions
---------
``specimen_series`` (boundary stresses, strains, void ratio, inertial number per series row),
``force_carrying``, ``coordination_number``, ``fabric`` (a, a_n, a_t and the stress-force-fabric
relation), ``direction_histogram``, ``love_stress``, ``principal``, ``q_over_p``.

Beside it: ``reference_dem.specimen`` measures a whole run (one stage cut in memory, the six points,
per-snapshot measures) with these functions, and ``reference_dem.quantities`` names the numbers the
tools take from it.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from .errors import ResultError

DEFAULT_NORMALS = {"bottom": (0.0, 1.0), "top": (0.0, -1.0), "left": (1.0, 0.0), "right": (-1.0, 0.0)}
UNIT_TOLERANCE = 1e-6          # |n| must be 1 within this for a wall normal passed by the caller


# ----------------------------------------------------------------------------------------------
# small helpers

def _columns(df) -> list:
    """The column names of a DataFrame or of a dict of equal-length arrays (``tables_by_snapshot``'s tables)."""
    return list(df.columns) if isinstance(df, pd.DataFrame) else list(df)


def _nrows(df) -> int:
    return len(df) if isinstance(df, pd.DataFrame) else (len(next(iter(df.values()))) if df else 0)


def _rows_where(df, keep: np.ndarray):
    """The rows of ``df`` where ``keep`` (a DataFrame: index reset; a dict of arrays: the arrays cut)."""
    if isinstance(df, pd.DataFrame):
        return df[keep].reset_index(drop=True)
    return {c: np.asarray(v)[keep] for c, v in df.items()}


def tables_by_snapshot(df: pd.DataFrame, columns=None):
    """``k -> {column: array}``: the rows of snapshot k of ``df`` (particles or contacts of a run) in their order,
    as numpy arrays (none: empty arrays). Every function of this module that takes one snapshot's contacts or
    particles takes such a table too; slicing a DataFrame per snapshot costs far more than the measurement."""
    arrays = {c: df[c].to_numpy() for c in (columns if columns is not None else df.columns)}
    snap = df["snapshot"].to_numpy()
    order = np.argsort(snap, kind="stable")
    keys, starts = np.unique(snap[order], return_index=True)
    bounds = dict(zip(keys.tolist(), zip(starts.tolist(), starts[1:].tolist() + [len(snap)])))

    def rows(k: int) -> dict:
        a, b = bounds.get(k, (0, 0))
        sel = order[a:b]
        return {c: v[sel] for c, v in arrays.items()}
    return rows


def _require(df, cols, what: str) -> None:
    have = _columns(df)
    missing = [c for c in cols if c not in have]
    if missing:
        raise ResultError(f"{what}: missing column(s) {missing}; columns present: {have}")


def _one_snapshot(df, what: str):
    """The single snapshot number of ``df`` (None without a ``snapshot`` column); several: ValueError."""
    if "snapshot" not in _columns(df) or _nrows(df) == 0:
        return None
    snaps = pd.unique(np.asarray(df["snapshot"]))
    if len(snaps) > 1:
        raise ValueError(f"{what}: rows of {len(snaps)} snapshots ({list(snaps[:5])}...); "
                         f"pass one snapshot (RunResult.snapshot(k))")
    return snaps[0]


def _deviator_vector(tensor: np.ndarray) -> np.ndarray:
    """(T_xx - T_yy, 2 T_xy) of a symmetric 2x2 tensor: its deviator as a vector in (cos 2theta, sin 2theta) space.

    Its length is s1 - s2 and its angle is 2 theta of the major principal direction.
    """
    return np.array([tensor[0, 0] - tensor[1, 1], tensor[0, 1] + tensor[1, 0]])


def _magnitude_direction(v: np.ndarray) -> tuple[float, float]:
    """Length of a deviator vector and its direction theta in [0, 180) deg (0 for a zero vector)."""
    mag = float(np.hypot(v[0], v[1]))
    theta = 0.5 * np.degrees(np.arctan2(v[1], v[0])) if mag > 0.0 else 0.0
    return mag, float(np.mod(theta, 180.0)) % 180.0     # np.mod(-tiny, 180) can give 180.0


# ----------------------------------------------------------------------------------------------
# tensors

def principal(tensor) -> tuple[float, float, float]:
    """Principal values and direction of a 2x2 tensor (symmetrised first).

    tensor: array-like (2, 2). Returns ``(s1, s2, theta_deg)`` with ``s1 >= s2`` and ``theta_deg``
    in [0, 180) the direction of the major principal axis (eigenvector of ``s1``) from +x:
    ``c = (T_xx + T_yy)/2``, ``r = sqrt(((T_xx - T_yy)/2)^2 + T_xy^2)``, ``s1,2 = c +- r``,
    ``theta = atan2(2 T_xy, T_xx - T_yy)/2``. For an isotropic tensor the direction is
    undefined and 0 is returned.
    """
    t = np.asarray(tensor, dtype=float)
    if t.shape != (2, 2):
        raise ValueError(f"principal: expected a 2x2 tensor, got shape {t.shape}")
    s = 0.5 * (t + t.T)
    c = 0.5 * (s[0, 0] + s[1, 1])
    r, theta = _magnitude_direction(_deviator_vector(s))
    return float(c + 0.5 * r), float(c - 0.5 * r), theta


def q_over_p(tensor) -> float:
    """Stress ratio q/p = (s1 - s2)/(s1 + s2) of a 2x2 tensor (NaN if s1 + s2 = 0).

    In 2D with q = (s1 - s2)/2 and p = (s1 + s2)/2; sin(phi_mobilised) = q/p.
    """
    s1, s2, _ = principal(tensor)
    den = s1 + s2
    return float((s1 - s2) / den) if den != 0.0 else float("nan")


# ----------------------------------------------------------------------------------------------
# boundary measurements

def specimen_series(series: pd.DataFrame, thickness: float, axial=("bottom", "top"), lateral=("left", "right"),
                    normals: dict | None = None, solid_area: float | None = None, density: float | None = None,
                    mean_diameter: float | None = None, ref_row: int = 0) -> pd.DataFrame:
    """Boundary stresses, strains, void ratio and inertial number of a biaxial specimen, per series row.

    series: the run's series DataFrame (n rows) with ``t``, ``step`` (and ``stage``) and, for the
    four walls named by ``axial = (bottom, top)`` and ``lateral = (left, right)``, the columns
    ``wall_<name>_x, wall_<name>_y`` (reference point p) and ``wall_<name>_fx, wall_<name>_fy``
    (force F of the discs on the wall). ``normals``: wall name -> unit normal n into the domain;
    entries override the defaults bottom (0, 1), top (0, -1), left (1, 0), right (-1, 0).

    Per row (t = ``thickness``):

    * ``H = (p_top - p_bottom) . n_bottom``, ``W = (p_right - p_left) . n_left``;
    * ``sigma1 = -F_top . n_top / (W t)``, ``sigma3 = mean(-F_left . n_left, -F_right . n_right) / (H t)``
      (C13). The force of the discs on a wall pushes it outward, against n, so ``-F . n`` is the
      compressive wall force, equal to ``|F . n|`` whenever the discs push; a wall the discs pull
      on (tension) gives a negative stress rather than being hidden by an absolute value;
    * ``ratio = sigma1/sigma3``; ``p = (sigma1 + sigma3)/2``; ``q_over_p = (sigma1 - sigma3)/(sigma1 + sigma3)``;
    * ``eps1 = (H0 - H)/H0``, ``eps3 = (W0 - W)/W0``, ``eps_v = eps1 + eps3`` (compression positive,
      negative eps_v = dilation), with H0, W0 from the row at position ``ref_row``;
    * ``void_ratio = (W H - A_solid)/A_solid`` (C7; the 2D area ratio) if ``solid_area`` (m^2) is given;
    * ``inertial_number = |d eps1/dt| * d * sqrt(rho/p)`` if ``density`` (kg/m^3) and
      ``mean_diameter`` d (m) are given; ``d eps1/dt`` by ``np.gradient(eps1, t)`` (second-order
      central differences, one-sided at the ends). With rho the volumetric density and p in Pa
      the thickness cancels, as with the areal density and the line pressure (notes section 4).

    Returns a DataFrame (n rows) with columns ``t, step, stage`` (those present in ``series``),
    ``W, H, sigma1, sigma3, ratio, p, q_over_p, eps1, eps3, eps_v, void_ratio, inertial_number``;
    NaN where a value cannot be computed (no solid area, a zero denominator, p <= 0, one row).
    """
    nrm = {k: np.asarray(v, dtype=float) for k, v in DEFAULT_NORMALS.items()}
    for name, v in (normals or {}).items():
        v = np.asarray(v, dtype=float)
        if v.shape != (2,) or abs(np.hypot(v[0], v[1]) - 1.0) > UNIT_TOLERANCE:
            raise ValueError(f"specimen_series: normal of wall '{name}' = {v.tolist()}: expected a unit 2-vector")
        nrm[name] = v
    bottom, top = axial
    left, right = lateral
    for name in (bottom, top, left, right):
        if name not in nrm:
            raise ValueError(f"specimen_series: no normal for wall '{name}'; pass normals={{'{name}': (nx, ny)}}")
        _require(series, [f"wall_{name}_{c}" for c in ("x", "y", "fx", "fy")], "specimen_series")
    _require(series, ["t"], "specimen_series")
    if not thickness > 0.0:
        raise ValueError(f"specimen_series: thickness = {thickness!r}: expected > 0")
    n = len(series)
    if n == 0:
        raise ValueError("specimen_series: the series has no rows")

    def point(name):
        return series[[f"wall_{name}_x", f"wall_{name}_y"]].to_numpy(dtype=float)

    def compressive_force(name):
        f = series[[f"wall_{name}_fx", f"wall_{name}_fy"]].to_numpy(dtype=float)
        return 0.0 - (f @ nrm[name])          # 0.0 - x: an untouched wall gives +0.0, not -0.0

    H = (point(top) - point(bottom)) @ nrm[bottom]
    W = (point(right) - point(left)) @ nrm[left]
    nan = np.full(n, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma1 = np.where(W > 0.0, compressive_force(top) / (W * thickness), np.nan)
        sigma3 = np.where(H > 0.0, 0.5 * (compressive_force(left) + compressive_force(right)) / (H * thickness),
                          np.nan)
        ratio = np.where(sigma3 != 0.0, sigma1 / sigma3, np.nan)
        p = 0.5 * (sigma1 + sigma3)
        qp = np.where(p != 0.0, 0.5 * (sigma1 - sigma3) / p, np.nan)
        H0, W0 = H[ref_row], W[ref_row]
        eps1 = (H0 - H) / H0 if H0 != 0.0 else nan
        eps3 = (W0 - W) / W0 if W0 != 0.0 else nan
        eps_v = eps1 + eps3
        void = nan
        if solid_area is not None:
            if not solid_area > 0.0:
                raise ValueError(f"specimen_series: solid_area = {solid_area!r}: expected > 0 (m^2)")
            void = (W * H - solid_area) / solid_area
        inertial = nan
        if density is not None and mean_diameter is not None and n >= 2:
            t = series["t"].to_numpy(dtype=float)
            rate = np.gradient(eps1, t)
            inertial = np.where(p > 0.0, np.abs(rate) * mean_diameter * np.sqrt(density / np.where(p > 0.0, p, 1.0)),
                                np.nan)
            inertial = np.where(np.isfinite(inertial), inertial, np.nan)
    out = {c: series[c].to_numpy() for c in ("t", "step", "stage") if c in series.columns}
    out.update(W=W, H=H, sigma1=sigma1, sigma3=sigma3, ratio=ratio, p=p, q_over_p=qp, eps1=eps1, eps3=eps3,
               eps_v=eps_v, void_ratio=void, inertial_number=inertial)
    return pd.DataFrame(out, index=series.index)


# ----------------------------------------------------------------------------------------------
# contacts

def force_carrying(contacts: pd.DataFrame, include_walls: bool = False) -> pd.DataFrame:
    """The contacts with ``fn > 0`` (disc-disc only, ``j >= 0``, unless ``include_walls``).

    contacts: DataFrame with at least ``j`` and ``fn``. Returns a new DataFrame (index reset).
    """
    _require(contacts, ["j", "fn"], "force_carrying")
    keep = np.asarray(contacts["fn"]) > 0.0
    if not include_walls:
        keep &= np.asarray(contacts["j"]) >= 0
    return _rows_where(contacts, keep)


def coordination_number(contacts: pd.DataFrame, n_particles: int, include_walls: bool = False) -> float:
    """Mean coordination number ``z = (2 N_c + N_w)/N`` of one snapshot.

    N_c: force-carrying (fn > 0) disc-disc contacts, each shared by two discs; N_w: force-carrying
    disc-wall contacts, counted once (only if ``include_walls``, else N_w = 0); N = ``n_particles``.
    No rattler correction.
    """
    _one_snapshot(contacts, "coordination_number")
    if not n_particles > 0:
        raise ValueError(f"coordination_number: n_particles = {n_particles!r}: expected > 0")
    fc = force_carrying(contacts, include_walls=True)
    wall = np.asarray(fc["j"]) < 0
    n_c = int((~wall).sum())
    n_w = int(wall.sum()) if include_walls else 0
    return (2.0 * n_c + n_w) / n_particles


def _angles_deg(contacts: pd.DataFrame) -> np.ndarray:
    """Contact normal directions in [0, 180) deg."""
    a = np.mod(np.degrees(np.arctan2(np.asarray(contacts["ny"], dtype=float), np.asarray(contacts["nx"], dtype=float))),
               180.0)
    a[a >= 180.0] -= 180.0        # np.mod(-tiny, 180) rounds to 180
    return a


def direction_histogram(contacts: pd.DataFrame, bins: int = 18) -> tuple[np.ndarray, np.ndarray]:
    """Histogram of the normal directions of force-carrying disc-disc contacts over [0, 180) deg (C14, Fig. 5).

    Returns ``(edges_deg, counts)``: ``edges_deg`` shape (bins + 1,) from 0 to 180, ``counts``
    shape (bins,) integers. A direction is taken modulo 180 deg.
    """
    _one_snapshot(contacts, "direction_histogram")
    fc = force_carrying(contacts)
    counts, edges = np.histogram(_angles_deg(fc), bins=int(bins), range=(0.0, 180.0))
    return edges, counts


def fabric(contacts: pd.DataFrame) -> dict:
    """Fabric and force anisotropies of the force-carrying disc-disc contacts of one snapshot (C14).

    With n = (cos theta, sin theta), t = (-sin theta, cos theta), <.> the mean over the N_c
    force-carrying (fn > 0, j >= 0) contacts, and for a symmetric 2x2 tensor T its deviator
    vector dev(T) = (T_xx - T_yy, 2 T_xy) (length s1 - s2, angle 2 theta_major):

    * fabric tensor ``phi = <n n>`` (trace 1): ``a = 2(phi1 - phi2)``, i.e. a (cos 2theta_a,
      sin 2theta_a) = A := 2 dev(phi) = 2(<cos 2theta>, <sin 2theta>);
    * normal-force tensor ``chi_n = <fn n n>/<fn>`` (trace 1): V_n := 2 dev(chi_n) is the notes'
      ``a + a_n = 2(chi_n1 - chi_n2)/(chi_n1 + chi_n2)`` as a vector, so
      a_n (cos 2theta_n, sin 2theta_n) := V_n - A;
    * tangential-force tensor ``chi_t = sym<ft n t>/<fn>`` (trace 0): V_t := 2 dev(chi_t) =
      a_t (cos 2theta_t, sin 2theta_t), the notes' ``a + a_n + a_t`` from ``chi_n + chi_t``.

    These are the notes' tensor (moment) estimators (section 2.1), written as vectors so that
    a non-coaxial fabric is handled too (coaxial: exactly the notes' eigenvalue formulas, with
    a_n, a_t >= 0 and a direction rotated by 90 deg where the notes would give a negative value).

    Stress-force-fabric: ``q_over_p_sff = 1/2 [a cos 2(theta_a - theta_s) + a_n cos 2(theta_n - theta_s)
    + a_t cos 2(theta_t - theta_s)] = |A + (a_n) + (a_t)|/2`` with theta_s (``theta_sff``) the
    direction of the sum; coaxial: ``(a + a_n + a_t)/2``, the Rothenburg-Bathurst form. With these
    moment estimators it is exactly q/p of the disc-disc Love stress of equal discs with one
    branch length (the cross term a a_n is absorbed in the estimated a_n); a difference from
    ``q_over_p(love_stress(...))`` measures branch-length variation (polydispersity), wall
    contacts and contacts with fn <= 0 but ft != 0.

    The coefficients of the second-order Fourier forms of the notes,
    E(theta) = (1/2pi)[1 + a cos 2(theta - theta_a)], fn(theta) = f0 [1 + a_n cos 2(theta - theta_n)],
    ft(theta) = -f0 a_t sin 2(theta - theta_t), are not the moment estimators: for such data
    V_n = (A + B)/(1 + A.B/2) and V_t = C/(1 + A.B/2), with B, C the Fourier a_n, a_t vectors.
    Inverting exactly, k = A.B = (A.V_n - |A|^2)/(1 - A.V_n/2), B = (1 + k/2) V_n - A,
    C = (1 + k/2) V_t gives ``a_n_fourier, theta_n_fourier, a_t_fourier, theta_t_fourier``, and
    ``q_over_p_sff_exact = |A + B + C|/(2 + A.B)`` (coaxial: (a + a_n + a_t)/(2 + a a_n) in the
    Fourier coefficients). It equals ``q_over_p_sff`` identically; the RB approximation with the
    Fourier coefficients, (a + a_n_fourier + a_t_fourier)/2, is off by O(a a_n).

    contacts: DataFrame with ``j, nx, ny, fn, ft`` (one snapshot). Returns a dict:
    ``n_contacts`` (N_c), ``tensor`` (2, 2), ``a, theta_a, a_n, theta_n, a_t, theta_t``,
    ``chi_n, chi_t`` (2, 2), ``mean_fn`` (N), ``q_over_p_sff, theta_sff, q_over_p_sff_exact``,
    ``a_n_fourier, theta_n_fourier, a_t_fourier, theta_t_fourier``; angles in deg in [0, 180).
    Without force-carrying contacts every value is NaN (``n_contacts`` 0).
    """
    _one_snapshot(contacts, "fabric")
    _require(contacts, ["j", "nx", "ny", "fn", "ft"], "fabric")
    fc = force_carrying(contacts)
    keys = ("a", "theta_a", "a_n", "theta_n", "a_t", "theta_t", "mean_fn", "q_over_p_sff", "theta_sff",
            "q_over_p_sff_exact", "a_n_fourier", "theta_n_fourier", "a_t_fourier", "theta_t_fourier")
    if _nrows(fc) == 0:
        out = {k: float("nan") for k in keys}
        out.update(n_contacts=0, tensor=np.full((2, 2), np.nan), chi_n=np.full((2, 2), np.nan),
                   chi_t=np.full((2, 2), np.nan))
        return out
    nx, ny = np.asarray(fc["nx"], dtype=float), np.asarray(fc["ny"], dtype=float)
    norm = np.hypot(nx, ny)
    nx, ny = nx / norm, ny / norm
    fn, ft = np.asarray(fc["fn"], dtype=float), np.asarray(fc["ft"], dtype=float)
    nn = np.array([[nx * nx, nx * ny], [ny * nx, ny * ny]])            # (2, 2, N_c)
    nt = np.array([[nx * -ny, nx * nx], [ny * -ny, ny * nx]])          # n_i t_j, t = (-ny, nx)
    phi = nn.mean(axis=2)
    mean_fn = float(fn.mean())
    chi_n = (nn * fn).mean(axis=2) / mean_fn
    chi_t_raw = (nt * ft).mean(axis=2) / mean_fn
    chi_t = 0.5 * (chi_t_raw + chi_t_raw.T)

    A = 2.0 * _deviator_vector(phi)
    V_n = 2.0 * _deviator_vector(chi_n) / np.trace(chi_n)
    V_t = 2.0 * _deviator_vector(chi_t) / np.trace(chi_n)
    a, theta_a = _magnitude_direction(A)
    a_n, theta_n = _magnitude_direction(V_n - A)
    a_t, theta_t = _magnitude_direction(V_t)
    total = V_n + V_t
    qp_sff, theta_s = _magnitude_direction(total)
    qp_sff *= 0.5

    k = (A @ V_n - A @ A) / (1.0 - 0.5 * (A @ V_n))
    B = (1.0 + 0.5 * k) * V_n - A
    C = (1.0 + 0.5 * k) * V_t
    a_nf, theta_nf = _magnitude_direction(B)
    a_tf, theta_tf = _magnitude_direction(C)
    qp_exact = float(np.hypot(*(A + B + C)) / (2.0 + A @ B))
    return {"n_contacts": _nrows(fc), "tensor": phi, "a": a, "theta_a": theta_a, "a_n": a_n,
            "theta_n": theta_n, "a_t": a_t, "theta_t": theta_t, "chi_n": chi_n, "chi_t": chi_t,
            "mean_fn": mean_fn, "q_over_p_sff": qp_sff, "theta_sff": theta_s, "q_over_p_sff_exact": qp_exact,
            "a_n_fourier": a_nf, "theta_n_fourier": theta_nf, "a_t_fourier": a_tf, "theta_t_fourier": theta_tf}


def love_stress(contacts: pd.DataFrame, particles: pd.DataFrame, area: float, thickness: float,
                include_walls: bool = True, return_asymmetry: bool = False):
    """Average (Love-Weber) stress of one snapshot from its contacts, compression positive.

    ``sigma_ij = 1/(A t) sum_c f_i l_j``, then symmetrised, with for every contact c of the
    snapshot (all of them, whatever fn; contacts with zero force add nothing):

    * f = fn n + ft t, t = (-ny, nx): the force on body j (on the wall for a wall contact);
    * disc-disc (j >= 0): l = x_j - x_i, the branch vector from the centre of i to the centre
      of j, from the particle positions of the same snapshot (``particles`` columns ``id, x, y``);
    * disc-wall (j < 0, only if ``include_walls``): l = (r_i - overlap) n, from the disc centre to
      the point where the wall line cuts the contact normal (the point of the wall at which the
      disc's force acts).

    Sign: the Cauchy average over the assembly, tension positive, is
    ``-(1/V) sum_c f_i l_j`` with f the force on j and l from i towards j (a contact in compression
    has f along l); this function returns its negative, so compression is positive.
    In static equilibrium without gravity or other body forces the sum with the walls
    included equals the boundary stress ``(1/V) sum_walls F_i x_j`` (e.g. sigma_yy = F_top/(W t)
    for an axis-aligned box of area A = W H), independently of where inside a disc the pair
    contact points lie; without walls it is the disc-disc part only. With gravity, or out of
    equilibrium, the two differ by ``(1/V) sum_p x_p (m_p a_p - m_p g)``.

    contacts: DataFrame ``i, j, nx, ny, fn, ft, overlap`` (shape (M, .)); particles: ``id, x, y, r``
    (shape (N, .)); both of one and the same snapshot. area: A in m^2 (e.g. W H);
    thickness: t in m. Returns the symmetric (2, 2) array in Pa; with ``return_asymmetry`` also
    the antisymmetric part (sigma_xy - sigma_yx)/2 of the unsymmetrised sum, in Pa (zero in
    moment equilibrium).
    """
    sc = _one_snapshot(contacts, "love_stress contacts")
    sp = _one_snapshot(particles, "love_stress particles")
    if sc is not None and sp is not None and sc != sp:
        raise ValueError(f"love_stress: contacts of snapshot {sc} with particles of snapshot {sp}")
    _require(contacts, ["i", "j", "nx", "ny", "fn", "ft", "overlap"], "love_stress")
    _require(particles, ["id", "x", "y", "r"], "love_stress")
    if not area > 0.0 or not thickness > 0.0:
        raise ValueError(f"love_stress: area = {area!r}, thickness = {thickness!r}: expected both > 0")
    c = contacts if include_walls else _rows_where(contacts, np.asarray(contacts["j"]) >= 0)
    ids = np.asarray(particles["id"])
    pos = np.column_stack([np.asarray(particles[k], dtype=float) for k in ("x", "y", "r")])   # (N, 3), by id
    order = np.argsort(ids, kind="stable")
    if len(ids) and (np.diff(ids[order]) == 0).any():
        raise ValueError("love_stress: particle ids repeat (particles of several snapshots?)")
    i = np.asarray(c["i"])
    j = np.asarray(c["j"])
    for name, q in (("i", i), ("j", j[j >= 0])):
        absent = ~np.isin(q, ids)
        if absent.any():
            raise ValueError(f"love_stress: contact body {name} = {q[absent][:5].tolist()} not in particles")

    def at(q):                                                                # the rows of pos of the ids q
        return pos[order[np.searchsorted(ids, q, sorter=order)]]
    nx, ny = np.asarray(c["nx"], dtype=float), np.asarray(c["ny"], dtype=float)
    fn, ft = np.asarray(c["fn"], dtype=float), np.asarray(c["ft"], dtype=float)
    f = np.stack([fn * nx - ft * ny, fn * ny + ft * nx], axis=1)             # (M, 2)
    xi = at(i)                                                                # (M, 3): x, y, r
    wall = j < 0
    l = np.empty_like(f)
    if (~wall).any():
        xj = at(j[~wall])
        l[~wall] = xj[:, :2] - xi[~wall, :2]
    if wall.any():
        lever = xi[wall, 2] - np.asarray(c["overlap"], dtype=float)[wall]
        l[wall] = lever[:, None] * np.stack([nx[wall], ny[wall]], axis=1)
    s = np.einsum("ci,cj->ij", f, l) / (area * thickness)
    sym = 0.5 * (s + s.T)
    if return_asymmetry:
        return sym, float(0.5 * (s[0, 1] - s[1, 0]))
    return sym
