"""Air velocity of the Gaussian impinging jet, and the table the shot kernel interpolates.

The model is PHYSICS.md (beside this file), "The air: a Gaussian impinging jet" (the paper's
eqs. 3-7 with their slips corrected). Lengths are in nozzle radii R (r from the jet axis, z
above the plate), velocities in units of the centreline exit velocity W_c.

Two things make the series usable next to the plate, where the shot centres are:

* Scaled Laguerre functions. L^1_m(x) overflows for large x long before the product
  exp(-x/2) L^1_m(x) does, so the three-term recurrence runs on the scaled functions (which
  are bounded by m + 1). When exp(-x/2) itself underflows (x > 1400) the recurrence starts on
  the raw polynomial with a separate log scale and folds the scale in once the values are
  representable; the terms before that are below 1e-100 and count as zero.
* Smooth summation. At z = 0 the series converges only in the Abel sense, and for small z the
  plain partial sums converge like exp(-sqrt(8N/k) z): at z = 0.05 even 4000 terms are off by
  1e-3 W_c. The terms are (-1)^n times a smooth function of n once n is past the turning point
  x/4 of the Laguerre function, so a smooth cut-off cancels the tail to high order: the sum
  uses weights w_n = 1 up to (1 - taper) N, then an erfc step of width taper N (+- 6 sigma)
  down to 1e-17 at n = N. It is a regular summation method (for any fixed z > 0 it tends to the
  ordinary sum as N grows) and at z = 0 it gives the Abel sum. Measured against 200000 plain
  terms at z = 0.05 to 0.25, r = 0..45, k = 1.8 and 4.54: the error is 1e-14 W_c with 1000
  terms, against 5e-3 for the plain 1000-term sum at z = 0.05. It needs the taper to start past
  the turning point of the largest x = 2 r^2 / k: see `required_terms`. `taper=0` gives the
  plain partial sums (for the convergence curves).

The velocity term with the derivative of L^1_{n-1} uses x L^2_{n-2} = n L^1_{n-2} - (n-1) L^1_{n-1}
(DLMF 18.9.14), so one recurrence gives both velocities; tests check the velocities against
finite differences of the stream function. (Its round-off near the axis is ~eps N^1.5: 2e-11 W_c
at z = 0 with 2000 terms.)

For the shot kernel: `flow_table_for(k, r_max, z_min, z_max)` (cached) gives a `FlowTable`; pass
`table.arrays()` to the njit kernel and call `interpolate(table, r, z)` with r, z in the table's
length unit; it returns (u_r, u_z) in W_c units (multiply by W_c). The inviscid field is a
function of r / sqrt(k) and z / sqrt(k) alone, so scenes share one table in the jet's own unit
R sqrt(k) (`jet_table_arguments`, built with k = 1); a scene beyond its extent, with the
decaying wall jet (which depends on H/R too) or with `solver.flow_terms` gets its own table in
nozzle radii. u_r is the radial component: in 3D
u_x = u_r x / r, u_y = u_r y / r; in 2D u_x = sign(x) u_r(|x|). Positions outside the table are
clamped to it (r > r_max reads r_max, z < z_min reads z_min). Defaults and the error/time
figures behind them: `print_default_errors()`.

`wall_jet="decaying"` (scene key `air.wall_jet`) replaces the inviscid wall flow beyond the
impingement region by a turbulent radial wall jet that slows down and thickens (Poreh, Tsuei &
Cermak 1967; Verhoff's profile), blended in through the stream function so that the field stays
divergence-free: `decaying_wall_jet`. It is built into the same table, so the kernel is the same
and the default (`"inviscid"`, the paper's field) computes nothing more.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from types import MappingProxyType

import numba
import numpy as np
from scipy.integrate import quad
from scipy.special import erfc, gamma, gammainc

from solver.jit import njit

DEFAULT_TAPER = 0.25
"""Fraction of the series terms inside the smooth cut-off (0: plain partial sums)."""

DEFAULT_TERMS = 1750  # = required_terms(1.8, 45.0)
"""Terms for point evaluations: converged (1e-12 W_c, any z >= 0) for x = 2 r^2/k <= 2290, which
covers r <= 45 down to k = 1.8 (H/R = 7.5), the supported scenes (see `required_terms`). Cost:
6 ns per point and term (fewer terms are used where lambda_n z > 70)."""

REFERENCE_TERMS = 6000
"""Terms of the reference evaluation in `table_error` (good for x <= 8000)."""

MIN_TERMS = 300
"""Fewest terms `required_terms` returns: keeps the cut-off at least 75 terms wide."""

_BIG = 1e150  # rescaling step of the raw recurrence when exp(-x/2) underflows
_LOG_BIG = math.log(_BIG)
_FOLD = -600.0  # fold the log scale into the values once it rises above this
_CUTOFF = 70.0  # stop when lambda_n z > 70: the rest is below exp(-70) n^3 < 1e-19


def jet_width(standoff_over_radius: float) -> float:
    """Width k of the Gaussian exit profile exp(-r^2/k) (paper eq. 7), from H/R."""
    if not standoff_over_radius > 0.0:
        raise ValueError(f"standoff_over_radius must be > 0, got {standoff_over_radius!r}")
    return 2.2 * (0.07 * standoff_over_radius + 0.294)


def mean_exit_factor(k: float, dimension: int) -> float:
    """Mean of exp(-r0^2/k) over the nozzle exit, with r0 uniform over the exit.

    W_c = V / mean_exit_factor sets the centreline velocity from the study's mean exit velocity
    V: uniform over the segment [-1, 1] in 2D, uniform over the unit disk (by area) in 3D.
    """
    if not k > 0.0:
        raise ValueError(f"k must be > 0, got {k!r}")
    if dimension == 2:
        return 0.5 * math.sqrt(math.pi * k) * math.erf(1.0 / math.sqrt(k))
    if dimension == 3:
        return -k * math.expm1(-1.0 / k)
    raise ValueError(f"dimension must be 2 or 3, got {dimension!r}")


def required_terms(k: float, r_max: float, taper: float = DEFAULT_TAPER) -> int:
    """Series terms that make the smooth sum converged (1e-11 W_c) for all r <= r_max, any z.

    The cut-off must start past the turning point x/4 of the Laguerre functions, where the
    terms stop alternating; measured: start at 0.55 x + 50 is converged to < 1e-13 for
    x = 500..2250 at z = 0..0.1 (start at 0.3 x: 1e-4..1e-8). Rounded up to a multiple of 50.
    """
    x_max = 2.0 * r_max * r_max / k
    n = (0.55 * x_max + 50.0) / (1.0 - taper) if taper > 0.0 else 0.0
    return int(max(MIN_TERMS, 50 * math.ceil(n / 50.0)))


def summation_weights(terms: int, taper: float = DEFAULT_TAPER) -> np.ndarray:
    """Weights w_n, n = 1..terms, of the smooth summation (module docstring)."""
    if terms < 1:
        raise ValueError(f"terms must be >= 1, got {terms!r}")
    if not 0.0 <= taper < 1.0:
        raise ValueError(f"taper must be in [0, 1), got {taper!r}")
    w = np.ones(terms)
    if taper > 0.0:
        width = taper * terms
        n = np.arange(1, terms + 1, dtype=np.float64)
        w = np.minimum(1.0, 0.5 * erfc((n - (terms - 0.5 * width)) / (width / 12.0)))
    return w


@numba.njit(cache=True)
def _series_points(r, z, k, coef, ur, uz, psi):
    """u_r, u_z and psi at scattered points (r[p], z[p]); one recurrence per point.

    coef[n-1] = w_n a_n. The recurrence is l_n = (2 - x/n) l_{n-1} - l_{n-2} (alpha = 1).
    """
    terms = coef.shape[0]
    lam = np.empty(terms)
    inv_n = np.empty(terms)
    for i in range(terms):
        lam[i] = math.sqrt(8.0 * (i + 1) / k)
        inv_n[i] = 1.0 / (i + 1)
    for p in range(r.shape[0]):
        rp = r[p]
        zp = z[p]
        x = 2.0 * rp * rp / k
        half = 0.5 * x
        if half < 700.0:
            cur = math.exp(-half)  # exp(-x/2) L^1_0
            lsc = 0.0
        else:  # exp(-x/2) underflows: raw polynomial times exp(lsc)
            cur = 1.0
            lsc = -half
        prev = 0.0  # exp(-x/2) L^1_{-1}
        s_r = 0.0
        s_z = 0.0
        s_p = 0.0
        for i in range(terms):
            n2 = 2.0 * (i + 1)  # term n uses cur = l_{n-1}, prev = l_{n-2}
            if lsc == 0.0:
                a = lam[i] * zp
                if a > _CUTOFF:
                    break
                e = coef[i] * math.exp(-a)
                s_p += e * cur
                s_r += (e * lam[i]) * cur
                s_z += e * ((n2 - x) * cur - n2 * prev)
            nxt = (2.0 - x * inv_n[i]) * cur - prev
            prev = cur
            cur = nxt
            if lsc != 0.0:
                if abs(cur) > _BIG:
                    cur *= 1.0 / _BIG
                    prev *= 1.0 / _BIG
                    lsc += _LOG_BIG
                if lsc > _FOLD:
                    f = math.exp(lsc)
                    cur *= f
                    prev *= f
                    lsc = 0.0
        g = math.exp(-half)
        ur[p] = -rp * s_r
        uz[p] = -g - s_z
        psi[p] = 0.5 * k * (1.0 - g) + rp * rp * s_p


@numba.njit(cache=True)
def _laguerre_columns(x, terms, pmat, qmat):
    """pmat[n-1, i] = l_{n-1}(x_i), qmat[n-1, i] = (2n - x_i) l_{n-1} - 2n l_{n-2}.

    l_m = exp(-x/2) L^1_m(x); qmat is the bracket of u_z (module docstring). Vectorised over
    the points so that the table is two matrix products.
    """
    nx = x.shape[0]
    cur = np.empty(nx)
    prev = np.zeros(nx)
    lsc = np.zeros(nx)
    for j in range(nx):
        half = 0.5 * x[j]
        if half < 700.0:
            cur[j] = math.exp(-half)
        else:
            cur[j] = 1.0
            lsc[j] = -half
    for i in range(terms):
        n = i + 1.0
        inv_n = 1.0 / n
        for j in range(nx):
            xj = x[j]
            c = cur[j]
            pv = prev[j]
            if lsc[j] == 0.0:
                pmat[i, j] = c
                qmat[i, j] = (2.0 * n - xj) * c - 2.0 * n * pv
            else:
                pmat[i, j] = 0.0
                qmat[i, j] = 0.0
            nxt = (2.0 - xj * inv_n) * c - pv
            if lsc[j] != 0.0:
                if abs(nxt) > _BIG:
                    nxt *= 1.0 / _BIG
                    c *= 1.0 / _BIG
                    lsc[j] += _LOG_BIG
                if lsc[j] > _FOLD:
                    f = math.exp(lsc[j])
                    nxt *= f
                    c *= f
                    lsc[j] = 0.0
            prev[j] = c
            cur[j] = nxt


def _coefficients(terms: int, taper: float) -> np.ndarray:
    """w_n a_n, n = 1..terms, with a_n = (-1)^n / n (PHYSICS.md)."""
    n = np.arange(1, terms + 1, dtype=np.float64)
    return summation_weights(terms, taper) * np.where(n % 2 == 1, -1.0, 1.0) / n


def _check_terms(k: float, r_max: float, terms: int, taper: float) -> None:
    if taper > 0.0 and terms < required_terms(k, r_max, taper):
        warnings.warn(
            f"{terms} series terms do not converge the jet field out to r = {r_max:.4g} "
            f"(k = {k:.4g}): need {required_terms(k, r_max, taper)}",
            RuntimeWarning,
            stacklevel=3,
        )


def _evaluate(r, z, k, terms, taper):
    r, z = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(z, dtype=np.float64))
    if not k > 0.0:
        raise ValueError(f"k must be > 0, got {k!r}")
    if r.size and (np.any(~(r >= 0.0)) or np.any(~(z >= 0.0))):
        raise ValueError("r and z must be >= 0 (z = 0 is the plate)")
    if r.size:
        _check_terms(k, float(r.max()), terms, taper)
    rf = np.ascontiguousarray(r.ravel())
    zf = np.ascontiguousarray(z.ravel())
    ur = np.empty_like(rf)
    uz = np.empty_like(rf)
    ps = np.empty_like(rf)
    _series_points(rf, zf, float(k), _coefficients(terms, taper), ur, uz, ps)
    return ur.reshape(r.shape), uz.reshape(r.shape), ps.reshape(r.shape)


def jet_velocity(
    r: np.ndarray, z: np.ndarray, k: float, terms: int = DEFAULT_TERMS, taper: float = DEFAULT_TAPER
) -> tuple[np.ndarray, np.ndarray]:
    """Air velocity (u_r, u_z) in W_c units at r >= 0, z >= 0 (nozzle radii; broadcast).

    Evaluates the series directly (about 6 ns per point and term): for a few points, tests and
    references. The shot kernel uses a `FlowTable` instead. u_z < 0 is towards the plate.
    """
    ur, uz, _ = _evaluate(r, z, k, terms, taper)
    return ur, uz


def stream_function(
    r: np.ndarray, z: np.ndarray, k: float, terms: int = DEFAULT_TERMS, taper: float = DEFAULT_TAPER
) -> np.ndarray:
    """Stokes stream function psi (u_r = psi_z / r, u_z = -psi_r / r); 0 on the plate and axis."""
    return _evaluate(r, z, k, terms, taper)[2]


def series_truncation_error(
    k: float,
    r: np.ndarray,
    z: np.ndarray,
    terms: int,
    reference_terms: int = REFERENCE_TERMS,
    taper: float = DEFAULT_TAPER,
) -> float:
    """Max |u(terms, taper) - u(reference_terms, smooth)| over the points, in W_c units."""
    ur, uz = jet_velocity(r, z, k, terms, taper)
    ur_ref, uz_ref = jet_velocity(r, z, k, reference_terms, DEFAULT_TAPER)
    return float(max(np.max(np.abs(ur - ur_ref)), np.max(np.abs(uz - uz_ref))))


# --------------------------------------------------------------------------------------------
# The decaying wall jet (air.wall_jet: decaying; PHYSICS.md, "The wall jet")
# --------------------------------------------------------------------------------------------

WALL_JETS = ("inviscid", "decaying")
"""`air.wall_jet`: the paper's inviscid field, or a turbulent radial wall jet that decays."""

WALL_JET_DECAY = 1.1
"""u_m ~ r^-1.1 (Poreh, Tsuei & Cermak 1967; Guo et al. 2017 measure -1.1 for Re_d > 2500)."""

WALL_JET_SPREAD = 0.098
WALL_JET_SPREAD_EXPONENT = 0.9
"""Half-velocity thickness delta/H = 0.098 (r/H)^0.9 (Poreh et al. 1967, as tabulated by Pease
et al. 2025: beta_r = 0.098 (r/H)^-0.1, delta = beta_r r)."""

IMPINGEMENT_RADIUS = 0.22
"""r/H at which the impingement region ends and the wall jet starts (Beltaos & Rajaratnam 1974)."""

FREE_JET_CLEARANCE = 2.5
"""The wall jet starts no nearer than 2.5 sqrt(k), where the free jet is below 0.2 % of W_c, so
that the blend never cuts into the Gaussian jet: this decides for H/D < 11.7 (H/R < 23.5)."""

VERHOFF = (1.48, 1.0 / 7.0, 0.68)
"""u/u_m = 1.48 eta^(1/7) (1 - erf(0.68 eta)), eta = z/delta (Verhoff 1963): its peak is 1.0 at
eta = 0.165 and it is 1/2 at eta = 0.996, so delta is the half-velocity thickness."""


def verhoff_profile(eta: np.ndarray) -> np.ndarray:
    """Verhoff's wall-jet profile u/u_m at eta = z/delta >= 0."""
    scale, power, width = VERHOFF
    eta = np.asarray(eta, dtype=np.float64)
    return scale * eta**power * erfc(width * eta)


def verhoff_flux(eta: np.ndarray) -> np.ndarray:
    """int_0^eta of `verhoff_profile`, in closed form: by parts, with
    int_0^eta s^q e^(-c^2 s^2) ds = Gamma((q+1)/2) P((q+1)/2, c^2 eta^2) / (2 c^(q+1))."""
    scale, power, width = VERHOFF
    q = power + 1.0
    eta = np.asarray(eta, dtype=np.float64)
    a = 0.5 * (q + 1.0)
    tail = gamma(a) * gammainc(a, (width * eta) ** 2) / (math.sqrt(math.pi) * width**q)
    return scale / q * (eta**q * erfc(width * eta) + tail)


@lru_cache(maxsize=1)
def verhoff_momentum() -> float:
    """int_0^inf of the profile squared (0.751): the wall jet's momentum flux is
    2 pi r u_m^2 delta times it."""
    return quad(lambda eta: float(verhoff_profile(eta)) ** 2, 0.0, np.inf)[0]


def wall_jet_start(k: float, standoff_over_radius: float) -> float:
    """r_i (nozzle radii): where the impingement region ends, 0.22 H, and at least
    2.5 sqrt(k) out (FREE_JET_CLEARANCE). The blend to the wall jet runs from r_i to 2 r_i."""
    return max(IMPINGEMENT_RADIUS * standoff_over_radius, FREE_JET_CLEARANCE * math.sqrt(k))


def wall_jet_scales(
    r: np.ndarray, k: float, standoff_over_radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """(u_m, delta) of the wall jet at r (nozzle radii): peak velocity in W_c units and
    half-velocity thickness in nozzle radii.

    delta is Poreh's; u_m falls as r^-1.1 from r_i, where the wall jet carries the free jet's
    momentum flux, int w^2 dA = pi k / 2 (in (W_c R)^2): 2 pi r_i u_m^2 delta_i I_2 = pi k / 2,
    I_2 = `verhoff_momentum()`. Beyond r_i the flux falls as (r/r_i)^-0.3 (the exponents' sum).
    """
    h = standoff_over_radius
    r = np.asarray(r, dtype=np.float64)
    r_i = wall_jet_start(k, h)
    delta_i = WALL_JET_SPREAD * h * (r_i / h) ** WALL_JET_SPREAD_EXPONENT
    u_i = math.sqrt(k / (4.0 * r_i * delta_i * verhoff_momentum()))
    delta = WALL_JET_SPREAD * h * (r / h) ** WALL_JET_SPREAD_EXPONENT
    return u_i * (r / r_i) ** -WALL_JET_DECAY, delta


def _smooth_step(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C2 step 0 -> 1 over t in [0, 1], and its derivative."""
    t = np.clip(t, 0.0, 1.0)
    return t**3 * (10.0 + t * (6.0 * t - 15.0)), 30.0 * t**2 * (1.0 - t) ** 2


def decaying_wall_jet(
    r: np.ndarray, z: np.ndarray, u_r: np.ndarray, u_z: np.ndarray, psi: np.ndarray, k: float,
    standoff_over_radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The decaying field (u_r, u_z) from the inviscid one (u_r, u_z, psi) at (r, z) (broadcast).

    Stream functions are blended, psi = (1 - w) psi_inviscid + w psi_wall, with
    psi_wall = r u_m delta F(z/delta) (F = `verhoff_flux`, so u_r = u_m f) and w(r) a C2 step
    from 0 at r_i to 1 at 2 r_i; the velocities are psi's derivatives, so div u = 0 exactly, and
    u_r, u_z are continuous. Inside r_i the inviscid values pass through unchanged.
    """
    r, z, u_r, u_z, psi = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64)
                                                for a in (r, z, u_r, u_z, psi)))
    u_r, u_z = u_r.copy(), u_z.copy()
    r_i = wall_jet_start(k, standoff_over_radius)
    on = r > r_i
    rr = r[on]
    u_m, delta = wall_jet_scales(rr, k, standoff_over_radius)
    eta = z[on] / delta
    f, flux = verhoff_profile(eta), verhoff_flux(eta)
    growth = 1.0 - WALL_JET_DECAY + WALL_JET_SPREAD_EXPONENT  # r u_m delta ~ r^0.8: entrainment
    psi_wall = rr * u_m * delta * flux
    uz_wall = u_m * delta / rr * (WALL_JET_SPREAD_EXPONENT * eta * f - growth * flux)
    w, dw = _smooth_step((rr - r_i) / r_i)
    u_r[on] = (1.0 - w) * u_r[on] + w * (u_m * f)
    u_z[on] = (1.0 - w) * u_z[on] + w * uz_wall - (dw / r_i) * (psi_wall - psi[on]) / rr
    return u_r, u_z


def check_wall_jet(wall_jet: str) -> None:
    """ValueError unless wall_jet is one of `WALL_JETS` (scenes check it first, as air.wall_jet)."""
    if wall_jet not in WALL_JETS:
        raise ValueError(f"wall_jet must be one of {', '.join(WALL_JETS)}, got {wall_jet!r}")


def air_velocity(
    r: np.ndarray,
    z: np.ndarray,
    k: float,
    standoff_over_radius: float,
    wall_jet: str = "inviscid",
    terms: int = DEFAULT_TERMS,
    taper: float = DEFAULT_TAPER,
) -> tuple[np.ndarray, np.ndarray]:
    """(u_r, u_z) in W_c units of a scene's air (`air.wall_jet`): `jet_velocity`, and for
    "decaying" the wall jet of `decaying_wall_jet` over it. Point evaluation, like
    `jet_velocity`; the kernel reads the same field from its table."""
    check_wall_jet(wall_jet)
    ur, uz, psi = _evaluate(r, z, k, terms, taper)
    if wall_jet == "decaying":
        ur, uz = decaying_wall_jet(r, z, ur, uz, psi, k, standoff_over_radius)
    return ur, uz


# --------------------------------------------------------------------------------------------
# The table of the shot kernel
# --------------------------------------------------------------------------------------------

# Table defaults, from `print_default_errors()` (the eight Table 2 corners and the reference
# scene; 6000 random samples each, a third of them within one radius of the plate):
# * the error is bilinear, ~ dr^2 / (4 k) on the axis, where the free jet's curvature is 2/k:
#   max 5e-5..2.6e-4 W_c, rms 5e-6..2e-5 at 512 x 256 (the worst: D = 6.4 mm, H = 60 mm,
#   r_max = 31, k = 3.5); 256 x 256: max 3.7e-4 (reference) to 1.0e-3 (worst); 128 x 128:
#   1.5e-3 (reference).
# * nz = 256 with nodes spaced as (z - z_min + 0.05) keeps the z part at ~3e-5; wall scales 0.02 and
#   0.1 are as good, 0.3 is 2-5x worse near the plate; nz = 128 doubles it.
# * build time (warm, 2 cores): 3-6 ms with 300-500 terms; 17 ms for r_max = 45, k = 1.8
#   (1750 terms, max error 1e-3). The series is converged to 1e-12: the table error is all
#   interpolation.
DEFAULT_NR = 512
DEFAULT_NZ = 256
DEFAULT_WALL_SCALE = 0.05

# The jet table. The inviscid field depends on r and z only through r / sqrt(k) and z / sqrt(k):
# the series has x = 2 r^2 / k and lambda_n z = sqrt(8 n) z / sqrt(k), and its coefficients do
# not depend on k. So in the jet's own length unit, R sqrt(k), one table serves every scene
# within its extent, instead of a table per (k, r_max, z_min, z_max) that a Sobol sample
# rebuilds at almost every point (4-17 ms each). Extent: Table 2 reaches r / (R sqrt k) = 16.6
# at a 100 mm plate (D 6.4, H 60) and z / (R sqrt k) = 18.4 at the nozzle (D 6.4, H 180).
# Resolution, from `peen-doe verify convergence` (the table's error and what it costs the kernel,
# `flow_table_convergence.csv` and `flow_table_kernel_time.csv`): 1024 x 160, the size past which
# a finer table costs kernel time, the reference scenes' 2D kernel 1.18x and 3D 1.05x slower at
# 2048 x 320 (its 5 MB of float32 nodes outgrow the cache; 512 x 80 ran 3 % faster than 1024 x
# 160), while the field's error, max 1.7e-4 W_c (rms 2.1e-5; 2048 x 320: 4.7e-5), moves the
# single shots' impact velocities by 2.4e-6 m/s rms (the worst corner 3.3e-6) against the
# finest table: a thousandth of the default step's error budget (3e-4 of 7.8-48 m/s) or less.
# Build 0.03 s once per process, 1.3 MB of float32 nodes (FlowTable.arrays).
JET_TABLE_R_MAX = 24.0  # in R sqrt(k)
JET_TABLE_Z_MAX = 20.0
JET_TABLE_NR = 1024
JET_TABLE_NZ = 160
JET_TABLE_WALL_SCALE = 0.02  # node spacing ~ (z + 0.02): fine at the plate, where the layer is thin


def default_grading(z_min: float, z_max: float, wall_scale: float = DEFAULT_WALL_SCALE) -> float:
    """Grading g with node spacing proportional to (z - z_min + wall_scale)."""
    return math.log1p((z_max - z_min) / wall_scale)


def z_of_s(s: np.ndarray, z_min: float, z_max: float, grading: float) -> np.ndarray:
    """Graded height of the table coordinate s in [0, 1]."""
    s = np.asarray(s, dtype=np.float64)
    if grading == 0.0:
        return z_min + (z_max - z_min) * s
    return z_min + (z_max - z_min) * np.expm1(grading * s) / math.expm1(grading)


def s_of_z(z: np.ndarray, z_min: float, z_max: float, grading: float) -> np.ndarray:
    """Inverse of `z_of_s`."""
    q = (np.asarray(z, dtype=np.float64) - z_min) / (z_max - z_min)
    if grading == 0.0:
        return q
    return np.log1p(q * math.expm1(grading)) / grading


@dataclass(frozen=True)
class FlowTable:
    """u_r, u_z (W_c units) at nodes (z[j], r[i]), arrays shape (nz, nr), read-only: views of
    ``nodes`` (nz, nr, 2), which holds a node's two components side by side, so that a lookup
    reads two cache lines, not four.

    r = linspace(0, r_max, nr). z = z_of_s(s) with s = linspace(0, 1, nz):
    z = z_min + (z_max - z_min) expm1(g s) / expm1(g), spacing proportional to z - z_min + c with
    c = (z_max - z_min) / expm1(g), fine at the plate where the wall jet is thin, and inverted in
    closed form by `interpolate` (no search). Lengths in nozzle radii.
    """

    k: float
    r_max: float
    z_min: float
    z_max: float
    grading: float
    terms: int
    u_r: np.ndarray
    u_z: np.ndarray
    r: np.ndarray
    z: np.ndarray
    nodes: np.ndarray
    taper: float = DEFAULT_TAPER
    build_seconds: float = 0.0
    wall_jet: str = "inviscid"

    @property
    def nr(self) -> int:
        return int(self.r.shape[0])

    @property
    def nz(self) -> int:
        return int(self.z.shape[0])

    def arrays(self) -> tuple:
        """(nodes, z_min, z_max, grading, nr, nz, r_scale, z_scale, grade_scale,
        inverse_grading): the argument of `interpolate`, with the constants its lookup would
        otherwise divide by or exponentiate per call (no division on its chain but the log).
        Made once per table (every run of a scene asks for it).

        Its nodes are float32, rounded from ``nodes``: the rounding, 3e-8 of W_c at most, is a
        thousandth of the interpolation error of any table the solver builds (4e-5 W_c and up,
        `table_error`), and half the bytes halve the memory the lookups range over. They are
        the kernel's one scattered memory access (a shot's lookups lie a step's travel apart,
        the jet table is megabytes), and on a shared machine the ones that miss the cache were
        a large part of a kernel's time (`peen-doe bench --only profile`; what the table's size
        costs a run: `peen-doe verify convergence`, flow_table_kernel_time.csv)."""
        if "_arrays" not in self.__dict__:
            object.__setattr__(self, "_arrays", self._make_arrays())
        return self.__dict__["_arrays"]

    def _make_arrays(self) -> tuple:
        g = float(self.grading)
        nodes = self.nodes.astype(np.float32)
        nodes.flags.writeable = False
        return (
            nodes,
            float(self.z_min),
            float(self.z_max),
            g,
            int(self.nr),
            int(self.nz),
            (self.nr - 1) / float(self.r_max),
            1.0 / (float(self.z_max) - float(self.z_min)),
            math.expm1(g),
            1.0 / g if g > 0.0 else 0.0,
        )


def build_flow_table(
    k: float,
    r_max: float,
    z_min: float,
    z_max: float,
    nr: int = DEFAULT_NR,
    nz: int = DEFAULT_NZ,
    grading: float | None = None,
    terms: int | None = None,
    taper: float = DEFAULT_TAPER,
    wall_jet: str = "inviscid",
) -> FlowTable:
    """Tabulate the field for one scene (see `flow_table_for` for the cached version).

    k = jet_width(H/R); r_max = plate half width / R; z_min = d / (2R), the lowest shot centre;
    z_max = H/R (also the stand-off of the decaying wall jet). grading None: `default_grading`;
    terms None: `required_terms(k, r_max)`. The sum is two matrix products over the grid;
    3-6 ms warm at the defaults for Table 2 scenes (17 ms at r_max = 45, k = 1.8).
    wall_jet "decaying" adds a third product (the stream function) and `decaying_wall_jet`.
    """
    check_wall_jet(wall_jet)
    t0 = time.perf_counter()
    if not (k > 0.0 and r_max > 0.0 and 0.0 <= z_min < z_max):
        raise ValueError(f"need k > 0, r_max > 0, 0 <= z_min < z_max; got {k}, {r_max}, "
                         f"{z_min}, {z_max}")
    if nr < 2 or nz < 2:
        raise ValueError(f"need nr, nz >= 2; got {nr}, {nz}")
    if grading is None:
        grading = default_grading(z_min, z_max)
    if not 0.0 <= grading <= 50.0:
        raise ValueError(f"grading must be in [0, 50], got {grading!r}")
    if terms is None:
        terms = required_terms(k, r_max, taper)
    _check_terms(k, r_max, terms, taper)
    r = np.linspace(0.0, r_max, nr)
    s = np.linspace(0.0, 1.0, nz)
    z = z_of_s(s, z_min, z_max, grading)
    z[0], z[-1] = z_min, z_max
    x = 2.0 * r * r / k
    pmat = np.empty((terms, nr))
    qmat = np.empty((terms, nr))
    _laguerre_columns(x, terms, pmat, qmat)
    n = np.arange(1, terms + 1, dtype=np.float64)
    lam = np.sqrt(8.0 * n / k)
    coef = _coefficients(terms, taper)
    ez = np.exp(-np.outer(z, lam)) * coef  # (nz, terms)
    u_z = -np.exp(-0.5 * x) - ez @ qmat
    psi = None
    if wall_jet == "decaying":  # the stream function, before ez takes the factor lambda_n
        psi = 0.5 * k * (1.0 - np.exp(-0.5 * x)) + (ez @ pmat) * (r * r)
    ez *= lam
    u_r = -(ez @ pmat) * r
    if psi is not None:
        u_r, u_z = decaying_wall_jet(r[None, :], z[:, None], u_r, u_z, psi, k, z_max)
    nodes = np.stack([u_r, u_z], axis=-1)  # a node's two components side by side (interpolate)
    u_r, u_z = nodes[..., 0], nodes[..., 1]
    for a in (nodes, u_r, u_z, r, z):
        a.flags.writeable = False
    return FlowTable(
        k=float(k),
        r_max=float(r_max),
        z_min=float(z_min),
        z_max=float(z_max),
        grading=float(grading),
        terms=int(terms),
        u_r=u_r,
        u_z=u_z,
        r=r,
        z=z,
        nodes=nodes,
        taper=float(taper),
        build_seconds=time.perf_counter() - t0,
        wall_jet=wall_jet,
    )


@njit(inline="always")
def interpolate(table: tuple, r: float, z: float) -> tuple[float, float]:
    """(u_r, u_z) in W_c units at (r, z) in nozzle radii: bilinear in (r, s) on the table.

    table = FlowTable.arrays(): the (nz, nr, 2) float32 array of (u_r, u_z), three floats,
    two ints and four constants of the lookup. r is clamped to [0, r_max]
    (shots leave at the plate edge, so r > r_max is only met in their last step) and z to
    [z_min, z_max]. NaN reads a table edge instead of memory outside it. About 24 ns a call
    alone on the reference scene's own points (`peen-doe bench --only floors`); a node's two
    components side by side ran the kernel 3.6-4.8 % faster than two separate arrays (medians
    of 6 interleaved processes, Table 2 points and the reference scenes).
    """
    nodes, z_min, z_max, grading, nr, nz, r_scale, z_scale, grade_scale, inverse_grading = table
    fr = r * r_scale
    if not fr < nr - 1:  # r >= r_max (or NaN): the value at r_max
        fr = nr - 1.0
    if not fr > 0.0:
        fr = 0.0
    if not z < z_max:  # (z itself: z_max - z_min times z_scale may fall an ulp short of 1)
        q = 1.0
    elif not z > z_min:  # (or NaN)
        q = 0.0
    else:
        q = (z - z_min) * z_scale
        if grading > 0.0:  # log (not log1p): an LLVM intrinsic
            q = math.log(1.0 + q * grade_scale) * inverse_grading
    fs = q * (nz - 1)
    i = min(int(fr), nr - 2)
    j = min(int(fs), nz - 2)
    tr = fr - i
    ts = fs - j
    a = (1.0 - tr) * nodes[j, i, 0] + tr * nodes[j, i + 1, 0]
    b = (1.0 - tr) * nodes[j + 1, i, 0] + tr * nodes[j + 1, i + 1, 0]
    c = (1.0 - tr) * nodes[j, i, 1] + tr * nodes[j, i + 1, 1]
    d = (1.0 - tr) * nodes[j + 1, i, 1] + tr * nodes[j + 1, i + 1, 1]
    return (1.0 - ts) * a + ts * b, (1.0 - ts) * c + ts * d


@numba.njit(cache=True)
def _interpolate_many(table, r, z, ur, uz):
    for p in range(r.shape[0]):
        ur[p], uz[p] = interpolate(table, r[p], z[p])


def interpolate_points(table: FlowTable, r: np.ndarray, z: np.ndarray):
    """`interpolate` over arrays (for tests, plots and `table_error`)."""
    r, z = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(z, dtype=np.float64))
    rf = np.ascontiguousarray(r.ravel())
    zf = np.ascontiguousarray(z.ravel())
    ur = np.empty_like(rf)
    uz = np.empty_like(rf)
    _interpolate_many(table.arrays(), rf, zf, ur, uz)
    return ur.reshape(r.shape), uz.reshape(r.shape)


def table_error(
    table: FlowTable, terms: int = REFERENCE_TERMS, samples: int = 3000, seed: int = 0
) -> dict[str, float]:
    """Error of the table's interpolated (u_r, u_z) against the point evaluation of its field
    (`air_velocity`: the series, and the wall jet if the table has it), in W_c units.

    r is uniform in [0, r_max]; z is uniform in [z_min, z_max] for a third of the samples,
    uniform in the graded coordinate s for a third and uniform within one radius of the plate
    for the rest. Returns max and rms (over both components), per component, the max within
    one radius of the plate, and where the max is.
    """
    rng = np.random.default_rng(seed)
    m = samples // 3
    r = rng.uniform(0.0, table.r_max, samples)
    z = np.concatenate([
        rng.uniform(table.z_min, table.z_max, m),
        z_of_s(rng.uniform(0.0, 1.0, m), table.z_min, table.z_max, table.grading),
        rng.uniform(table.z_min, min(table.z_max, table.z_min + 1.0), samples - 2 * m),
    ])
    ur, uz = interpolate_points(table, r, z)
    ur_ref, uz_ref = air_velocity(r, z, table.k, table.z_max, table.wall_jet, terms=terms)
    er = np.abs(ur - ur_ref)
    ez = np.abs(uz - uz_ref)
    e = np.maximum(er, ez)
    worst = int(np.argmax(e))
    near = z < table.z_min + 1.0
    return {
        "max": float(e.max()),
        "rms": float(np.sqrt(np.mean(er**2 + ez**2) / 2.0)),
        "max_u_r": float(er.max()),
        "max_u_z": float(ez.max()),
        "rms_u_r": float(np.sqrt(np.mean(er**2))),
        "rms_u_z": float(np.sqrt(np.mean(ez**2))),
        "max_near_plate": float(e[near].max()) if near.any() else 0.0,
        "worst_r": float(r[worst]),
        "worst_z": float(z[worst]),
    }


def _round(v: float, digits: int = 6) -> float:
    return float(f"{v:.{digits}g}")


@lru_cache(maxsize=32)
def _cached_table(k, r_max, z_min, z_max, nr, nz, grading, terms, taper, wall_jet) -> FlowTable:
    return build_flow_table(k, r_max, z_min, z_max, nr, nz, grading, terms, taper, wall_jet)


def flow_table_for(
    k: float,
    r_max: float,
    z_min: float,
    z_max: float,
    *,
    nr: int = DEFAULT_NR,
    nz: int = DEFAULT_NZ,
    grading: float | None = None,
    terms: int | None = None,
    taper: float = DEFAULT_TAPER,
    wall_jet: str = "inviscid",
) -> FlowTable:
    """`build_flow_table`, cached on its arguments rounded to 6 significant digits.

    The table is built at the rounded values, so equal keys give identical tables. Its arrays
    are read-only because the runs of a study share them.
    """
    return _table_as_given(k, r_max, z_min, z_max, nr, nz, grading, terms, taper, wall_jet)


@lru_cache(maxsize=8)  # (few: a table it holds outlives _cached_table's hold on it)
def _table_as_given(k, r_max, z_min, z_max, nr, nz, grading, terms, taper, wall_jet):
    """_cached_table's table for the arguments as given: the rounding's five string formats
    cost more than a lookup (every run of an inviscid scene asks for the jet table)."""
    return _cached_table(
        _round(k), _round(r_max), _round(z_min), _round(z_max), int(nr), int(nz),
        None if grading is None else _round(grading), None if terms is None else int(terms),
        float(taper), str(wall_jet),
    )


def jet_length(nozzle_radius: float, k: float) -> float:
    """The jet's own length unit R sqrt(k) [units of nozzle_radius]: the jet table's."""
    return nozzle_radius * math.sqrt(k)


def jet_table_covers(r_max: float, z_max: float) -> bool:
    """Whether the jet table reaches (r_max, z_max), in units of R sqrt(k)."""
    return r_max <= JET_TABLE_R_MAX and z_max <= JET_TABLE_Z_MAX


@lru_cache(maxsize=1)
def jet_table_arguments() -> tuple[tuple, Mapping]:
    """(args, kwargs) of `flow_table_for` that give the jet table (k = 1, from the plate)."""
    return ((1.0, JET_TABLE_R_MAX, 0.0, JET_TABLE_Z_MAX),
            MappingProxyType({"nr": JET_TABLE_NR, "nz": JET_TABLE_NZ,
                              "grading": default_grading(0.0, JET_TABLE_Z_MAX,
                                                         JET_TABLE_WALL_SCALE)}))


def print_default_errors(samples: int = 6000) -> None:
    """Print table error and build time at the defaults for the Table 2 corners (the measurement
    behind the defaults): `python -c "from solver.flow import *; print_default_errors()"`."""
    scenes = [("reference", 1.18, 9.5, 120.0)]
    scenes += [(f"d={d} D={D} H={H}", d, D, H)
               for d in (0.5, 3.35) for D in (6.4, 15.9) for H in (60.0, 180.0)]
    for name, d, big_d, h in scenes:
        radius = 0.5 * big_d
        args = (jet_width(h / radius), 100.0 / radius, d / big_d, h / radius)
        build_flow_table(*args)  # warm
        best = min(build_flow_table(*args).build_seconds for _ in range(3))
        t = build_flow_table(*args)
        e = table_error(t, samples=samples)
        print(f"{name:22s} k={args[0]:5.2f} r_max={args[1]:5.1f} z_min={args[2]:.3f} "
              f"terms={t.terms:4d} build={best * 1e3:5.1f} ms max={e['max']:.1e} "
              f"rms={e['rms']:.1e} near-plate max={e['max_near_plate']:.1e}")
