"""The Gaussian impinging jet (solver/flow.py) against independent references.

Lengths in nozzle radii, velocities in W_c. The reference scene: H = 120 mm, D = 9.5 mm.
"""

import math
import warnings
from decimal import Decimal, getcontext

import numba
import numpy as np
import pytest
from scipy.integrate import quad

from solver import flow

K_REF = flow.jet_width(120.0 / 4.75)  # 4.537
K_TABLE2 = (flow.jet_width(60.0 / 7.95), K_REF, flow.jet_width(180.0 / 3.2))  # 1.81 .. 9.31


def fd(f, x, h):
    """Fourth-order central difference: error h^4 f^(5) / 30."""
    return (f(x - 2 * h) - 8 * f(x - h) + 8 * f(x + h) - f(x + 2 * h)) / (12 * h)


# ------------------------------------------------------------------------------ exit profile


def test_jet_width_reference_scene():
    assert flow.jet_width(120.0 / 4.75) == pytest.approx(2.2 * (0.07 * 25.263157894736842 + 0.294))
    assert K_REF == pytest.approx(4.5373, abs=1e-4)
    with pytest.raises(ValueError):
        flow.jet_width(0.0)


def test_mean_exit_factor_against_quadrature():
    # Gauss-Legendre with 60 nodes integrates these entire functions to round-off: 1e-13.
    u, wq = np.polynomial.legendre.leggauss(60)
    for k in (*K_TABLE2, 0.5, 30.0):
        mean_2d = 0.5 * np.sum(wq * np.exp(-(u**2) / k))  # r0 uniform on [-1, 1]
        rr = 0.5 * (u + 1.0)  # r0 on [0, 1] with density 2 r0 (uniform over the disk)
        mean_3d = 0.5 * np.sum(wq * 2.0 * rr * np.exp(-(rr**2) / k))
        assert flow.mean_exit_factor(k, 2) == pytest.approx(mean_2d, abs=1e-13)
        assert flow.mean_exit_factor(k, 3) == pytest.approx(mean_3d, abs=1e-13)
    # physics.md's figures for the reference scene, to their three digits (the 3D value is
    # 0.89747: physics.md rounds it up to 0.898)
    assert flow.mean_exit_factor(K_REF, 2) == pytest.approx(0.931, abs=5e-4)
    assert flow.mean_exit_factor(K_REF, 3) == pytest.approx(0.898, abs=6e-4)
    with pytest.raises(ValueError):
        flow.mean_exit_factor(K_REF, 1)


# ------------------------------------------------------------------------------ the series


def exact_scaled_laguerre(m, x):
    """exp(-x/2) L^1_m(x) for integer x, exactly in integers, then to 40 digits."""
    fm = math.factorial(m)
    s, xj, fj = 0, 1, 1
    for j in range(m + 1):
        if j:
            xj *= x
            fj *= j
        s += (-1) ** j * math.comb(m + 1, m - j) * xj * (fm // fj)
    getcontext().prec = 40
    return float(Decimal(s) / Decimal(fm) * (Decimal(-x) / 2).exp())


@pytest.mark.parametrize("x", [30, 300, 1399, 1401, 2250])
def test_scaled_laguerre_against_exact_arithmetic(x):
    # x = 1401 and 2250 start below exp(-700) and take the rescaled branch. Tolerance 1e-12
    # relative: measured 1.5e-13 (the fold's exp(-600) carries 600 eps); values below 1e-100
    # are dropped by design (they count as zero).
    terms = 1001
    p = np.empty((terms, 1))
    q = np.empty((terms, 1))
    flow._laguerre_columns(np.array([float(x)]), terms, p, q)
    for m in (10, 100, 300, 500, 700, 1000):
        e = exact_scaled_laguerre(m, x)
        if abs(e) > 1e-100:
            assert p[m, 0] == pytest.approx(e, rel=1e-12, abs=0.0)
        else:
            assert abs(p[m, 0]) <= 1e-100


@pytest.mark.parametrize("k", [1.8, K_REF])
@pytest.mark.parametrize("z", [0.05, 0.1, 0.25])
def test_smooth_sum_equals_plain_sum(k, z):
    # Independent of the smooth summation: 200000 plain terms. Their tail is below the first
    # dropped term, 2 exp(-sqrt(8 N / k) z) <= 2 exp(-29.7) = 3e-13 here, so 1e-11 is the
    # plain sums' own accuracy with a margin for round-off. r = 45 at k = 1.8 is x = 2250:
    # the rescaled (underflow) branch.
    r = np.array([0.0, 0.3, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0, 20.0, 31.0, 45.0])
    ur, uz = flow.jet_velocity(r, z, k)
    ur_p, uz_p = flow.jet_velocity(r, z, k, terms=200_000, taper=0.0)
    np.testing.assert_allclose(ur, ur_p, rtol=0, atol=1e-11)
    np.testing.assert_allclose(uz, uz_p, rtol=0, atol=1e-11)


def test_plain_sums_converge_slowly_near_plate():
    # physics.md: plain partial sums converge slowly next to the plate; the smooth sum with
    # DEFAULT_TERMS is the reference here (previous test). Errors fall with terms, and the
    # plain 2000-term sum is still off by > 1e-4 at z = 0.1 (measured 2.6e-3 on the axis).
    r = np.linspace(0.0, 10.0, 41)
    z = 0.1
    errs = [flow.series_truncation_error(K_REF, r, z, n, taper=0.0) for n in (500, 2000, 8000)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[1] > 1e-4
    assert flow.series_truncation_error(K_REF, r, z, 300) < 1e-12


def test_wall_condition_psi_zero_on_plate():
    # psi(r, 0) = 0: at z = 0 the series only converges in the Abel sense; the smooth sum
    # gives that value. psi is O(k/2) = O(1) away from the wall; 1e-11 leaves a margin over
    # the round-off of ~2000 terms (measured 7e-14).
    r = np.linspace(0.0, 45.0, 451)
    for k in K_TABLE2:
        assert np.max(np.abs(flow.stream_function(r, 0.0, k))) < 1e-11
    # and psi(r, z) -> 0 as z -> 0, linearly (psi ~ z r u_r(r, 0)): the limit is the wall value
    for zz in (1e-2, 1e-3, 1e-4):
        psi = flow.stream_function(r, zz, K_REF)
        assert np.max(np.abs(psi)) < 1.0 * zz * (r.max() + 1.0)


def test_axis_psi_zero():
    z = np.array([0.0, 0.1, 1.0, 10.0])
    assert np.all(flow.stream_function(0.0, z, K_REF) == 0.0)


def test_stagnation_point():
    # On the axis u_z = -1 - 2 sum (-1)^n exp(-lambda_n z): the smooth sum gives -1 - 2 (-1/2)
    # = 0 at z = 0 to round-off (tolerance 1e-12); near it u_z ~ -z (inviscid stagnation flow,
    # measured -0.97 z at z = 0.01), so |u_z| < 2 z.
    assert abs(flow.jet_velocity(0.0, 0.0, K_REF)[1]) < 1e-12
    for zz in (1e-2, 1e-3, 1e-4):
        uz = float(flow.jet_velocity(0.0, zz, K_REF)[1])
        assert -2.0 * zz < uz < 0.0
    ur = flow.jet_velocity(0.0, np.array([0.0, 0.5, 5.0]), K_REF)[0]
    assert np.all(ur == 0.0)


@pytest.mark.parametrize("k", K_TABLE2)
def test_free_jet_far_upstream(k):
    # Every series term decays at least like exp(-lambda_1 z), lambda_1 = sqrt(8/k), and its
    # factors are bounded by 2 (u_z) and r lambda_1 e^{-r^2/k} < 1.2 (u_r): so the departure
    # from the Gaussian free jet u_z = -exp(-r^2/k), u_r = 0 is below 3 exp(-lambda_1 z).
    r = np.linspace(0.0, 10.0, 101)
    for z in (10.0, 20.0, 40.0):
        ur, uz = flow.jet_velocity(r, z, k)
        bound = 3.0 * math.exp(-math.sqrt(8.0 / k) * z) + 1e-15
        assert np.max(np.abs(uz + np.exp(-(r**2) / k))) < bound
        assert np.max(np.abs(ur)) < bound


def points():
    r = np.array([0.3, 1.0, 2.0, 3.5, 6.0, 12.0, 20.0])
    z = np.array([0.05, 0.1, 0.3, 1.0, 3.0])
    return np.meshgrid(r, z)


@pytest.mark.parametrize("k", [1.8, K_REF])
def test_divergence_free(k):
    # (1/r) d(r u_r)/dr + du_z/dz = 0 by fourth-order differences, h = 1e-3: truncation
    # h^4 f^(5)/30 with the wall jet's scale >= 0.05 gives < 1e-7, round-off 1e-14/h = 1e-11.
    r, z = points()
    h = 1e-3
    d_rur = fd(lambda rr: rr * flow.jet_velocity(rr, z, k)[0], r, h)
    d_uz = fd(lambda zz: flow.jet_velocity(r, zz, k)[1], z, h)
    div = d_rur / r + d_uz
    scale = np.abs(d_uz) + np.abs(d_rur / r)
    assert np.max(np.abs(div)) < 1e-6
    assert np.max(scale) > 0.5  # the test is not vacuous


@pytest.mark.parametrize("k", [1.8, K_REF])
def test_velocities_are_derivatives_of_psi(k):
    # Independent of the hand-derived velocity formulas (and of the Laguerre identity used for
    # dL/dx): u_r = psi_z / r, u_z = -psi_r / r by the differences of the previous test (1e-6).
    r, z = points()
    h = 1e-3
    ur, uz = flow.jet_velocity(r, z, k)
    psi_z = fd(lambda zz: flow.stream_function(r, zz, k), z, h)
    psi_r = fd(lambda rr: flow.stream_function(rr, z, k), r, h)
    np.testing.assert_allclose(ur, psi_z / r, rtol=0, atol=1e-6)
    np.testing.assert_allclose(uz, -psi_r / r, rtol=0, atol=1e-6)


def test_wall_jet_peak_reference_scene():
    # physics.md: the radial wall jet peaks between r = 3 and 5 at about 0.8-0.9 W_c. That holds
    # close to the plate, for the centres of the finer shots: measured 0.898 at r = 4.08
    # (z = 0.05) and 0.824 at r = 3.63 (z = 0.1). Higher up it is weaker: 0.793 at r = 3.49
    # for the reference shot's centre (z = 1.18/9.5 = 0.124), 0.66 at r = 3.0 for z = 0.25. On
    # the plate itself u_r rises monotonically to 1 (Bernoulli on the wall streamline).
    r = np.linspace(0.0, 10.0, 1001)
    for z in (0.05, 0.1):
        ur = flow.jet_velocity(r, z, K_REF)[0]
        i = int(np.argmax(ur))
        assert 3.0 < r[i] < 5.0
        assert 0.8 < ur[i] < 0.9
    ur0 = flow.jet_velocity(np.array([5.0, 10.0, 20.0, 40.0]), 0.0, K_REF)[0]
    assert np.all(np.diff(ur0) > 0.0) and abs(ur0[-1] - 1.0) < 1e-5  # 1 - 1.0e-6 at r = 40


def test_no_overflow_or_nan():
    # r up to 45 and beyond, down to and on the plate, over the Table 2 range of k and
    # further; beyond the supported range the terms do not suffice, which warns.
    r = np.concatenate([np.linspace(0.0, 45.0, 181), [60.0, 100.0, 1e3]])
    z = np.array([0.0, 0.02, 0.03, 0.1, 1.0, 60.0])
    rr, zz = np.meshgrid(r, z)
    for k in (0.5, *K_TABLE2, 30.0):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ur, uz = flow.jet_velocity(rr, zz, k)
            psi = flow.stream_function(rr, zz, k)
        assert np.all(np.isfinite(ur)) and np.all(np.isfinite(uz)) and np.all(np.isfinite(psi))
        assert np.max(np.hypot(ur, uz)) <= 1.0 + 1e-9  # inviscid: no air faster than W_c


def test_underflow_branch_is_continuous():
    # exp(-x/2) underflows for x > 1400, where the recurrence switches to a rescaled start;
    # the field must not notice (1e-12: both branches are exact to ~1e-13).
    k = 1.8
    r0 = math.sqrt(1400.0 * k / 2.0)
    r = np.array([r0 * (1 - 1e-12), r0 * (1 + 1e-12)])
    for z in (0.0, 0.03):
        ur, uz = flow.jet_velocity(r, z, k)
        assert abs(ur[0] - ur[1]) < 1e-12 and abs(uz[0] - uz[1]) < 1e-12
        assert ur[0] > 0.1  # the wall jet is still there at r = 35: not a trivial zero


def test_too_few_terms_warns():
    with pytest.warns(RuntimeWarning, match="do not converge"):
        flow.jet_velocity(45.0, 0.1, 1.8, terms=500)
    with pytest.raises(ValueError):
        flow.jet_velocity(-1.0, 0.1, K_REF)


def test_required_terms():
    assert flow.required_terms(1.8, 45.0) == flow.DEFAULT_TERMS
    assert flow.required_terms(K_REF, 100 / 4.75) == flow.MIN_TERMS


# ------------------------------------------------------------------------------ the table


def reference_table(**kw):
    return flow.build_flow_table(K_REF, 100 / 4.75, 1.18 / 9.5, 120 / 4.75, **kw)


def test_table_matches_series_at_nodes():
    # The table builder (matrix products over a grid) and jet_velocity (one recurrence per
    # point) are two implementations of the sum: equal to round-off, 1e-12.
    t = flow.build_flow_table(1.8, 45.0, 0.03, 7.5, nr=91, nz=33)  # x up to 2250
    ur, uz = flow.jet_velocity(t.r[None, :], t.z[:, None], t.k, terms=t.terms)
    np.testing.assert_allclose(t.u_r, ur, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t.u_z, uz, rtol=0, atol=1e-12)


def test_table_layout():
    t = reference_table()
    assert t.u_r.shape == t.u_z.shape == (flow.DEFAULT_NZ, flow.DEFAULT_NR)
    # the kernel reads nodes: a node's (u_r, u_z) side by side, C order; u_r, u_z are its views
    assert t.nodes.shape == (flow.DEFAULT_NZ, flow.DEFAULT_NR, 2) and t.nodes.flags.c_contiguous
    assert np.shares_memory(t.u_r, t.nodes) and np.array_equal(t.u_z, t.nodes[..., 1])
    assert t.nodes.dtype == np.float64 and not (t.nodes.flags.writeable or t.u_r.flags.writeable)
    np.testing.assert_allclose(t.r, np.linspace(0.0, t.r_max, t.nr), rtol=0, atol=1e-15)
    assert t.z[0] == t.z_min and t.z[-1] == t.z_max and np.all(np.diff(t.z) > 0)
    assert np.diff(t.z)[0] < 0.01 < np.diff(t.z)[-1]  # graded towards the plate
    s = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(flow.s_of_z(flow.z_of_s(s, 0.1, 25, 6.0), 0.1, 25, 6.0), s,
                               rtol=0, atol=1e-14)
    tup = t.arrays()
    assert tup is t.arrays()  # made once per table
    # the kernel's nodes: float32, rounded from nodes (by at most half a float32 ulp, 3e-8 W_c)
    assert tup[0].dtype == np.float32 and not tup[0].flags.writeable
    assert np.array_equal(tup[0], t.nodes.astype(np.float32)) and tup[0].flags.c_contiguous
    assert np.abs(tup[0] - t.nodes).max() <= 2.0 ** -25 * max(1.0, np.abs(t.nodes).max())
    assert tup[1:6] == (t.z_min, t.z_max, t.grading, t.nr, t.nz)
    assert [type(v) for v in tup[1:]] == [float] * 3 + [int] * 2 + [float] * 4
    assert tup[6] == (t.nr - 1) / t.r_max  # r in table columns: r_max is the last column


@numba.njit
def _probe(table, r, z):
    out = np.empty((r.shape[0], 2))
    for p in range(r.shape[0]):
        out[p, 0], out[p, 1] = flow.interpolate(table, r[p], z[p])
    return out


def test_interpolate_from_numba_exact_at_nodes_and_bilinear():
    t = reference_table(nr=64, nz=48)
    rr, zz = np.meshgrid(t.r, t.z)
    out = _probe(t.arrays(), rr.ravel(), zz.ravel())
    # at nodes: the kernel's (float32) node values, up to the round-off of inverting the z map
    # (1e-12)
    nodes = t.arrays()[0].astype(np.float64)
    np.testing.assert_allclose(out[:, 0], nodes[..., 0].ravel(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[:, 1], nodes[..., 1].ravel(), rtol=0, atol=1e-12)
    # bilinear in (r, s): the centre of a cell is the mean of its corners
    i, j = 17, 5
    rc = 0.5 * (t.r[i] + t.r[i + 1])
    zc = float(flow.z_of_s((j + 0.5) / (t.nz - 1), t.z_min, t.z_max, t.grading))
    u = _probe(t.arrays(), np.array([rc]), np.array([zc]))[0]
    assert u[0] == pytest.approx(nodes[j:j + 2, i:i + 2, 0].mean(), abs=1e-12)
    assert u[1] == pytest.approx(nodes[j:j + 2, i:i + 2, 1].mean(), abs=1e-12)


def test_interpolate_clamps():
    t = reference_table(nr=64, nz=48)
    tab = t.arrays()
    assert flow.interpolate(tab, 3.0, 0.0) == flow.interpolate(tab, 3.0, t.z_min)
    assert flow.interpolate(tab, 3.0, 1e9) == flow.interpolate(tab, 3.0, t.z_max)
    assert flow.interpolate(tab, 1e9, 0.5) == flow.interpolate(tab, t.r_max, 0.5)
    assert flow.interpolate(tab, -1.0, 0.5) == flow.interpolate(tab, 0.0, 0.5)
    ur, uz = flow.interpolate(tab, math.nan, math.nan)  # reads a table corner: memory-safe
    assert math.isfinite(ur) and math.isfinite(uz)


@pytest.mark.parametrize(
    "name, d, D, H, max_bound, rms_bound",
    [
        # Bilinear error on the axis, where the free jet's curvature is 2/k: dr^2 / (4k), with
        # dr = r_max / 511: 9.6e-5 (reference), 2.7e-4 (D = 6.4, H = 60: the worst Table 2 corner).
        # Measured max 9.9e-5 / 2.6e-4, rms 1e-5 / 2e-5; bounds 2x that (the sample's max moves).
        ("reference", 1.18, 9.5, 120.0, 2e-4, 2e-5),
        ("worst corner", 0.5, 6.4, 60.0, 5e-4, 4e-5),
        ("lowest z_min", 0.5, 15.9, 60.0, 2e-4, 2e-5),
    ],
)
def test_table_error_at_defaults(name, d, D, H, max_bound, rms_bound):
    R = D / 2
    t = flow.build_flow_table(flow.jet_width(H / R), 100 / R, d / D, H / R)
    e = flow.table_error(t)
    assert e["max"] < max_bound, (name, e)
    assert e["rms"] < rms_bound, (name, e)
    assert e["max_near_plate"] < max_bound, (name, e)


def test_table_error_falls_with_resolution():
    e1 = flow.table_error(reference_table(nr=128, nz=64), samples=1500)
    e2 = flow.table_error(reference_table(nr=256, nz=128), samples=1500)
    assert e2["rms"] < 0.4 * e1["rms"]  # second order: 1/4 expected


def test_flow_table_for_caches():
    a = flow.flow_table_for(K_REF, 100 / 4.75, 1.18 / 9.5, 120 / 4.75)
    b = flow.flow_table_for(K_REF * (1 + 1e-9), 100 / 4.75, 1.18 / 9.5, 120 / 4.75, terms=None)
    assert a is b
    c = flow.flow_table_for(K_REF, 100 / 4.75, 1.18 / 9.5, 120 / 4.75, terms=400)
    assert c is not a and c.terms == 400
    with pytest.raises(ValueError):
        a.u_r[0, 0] = 1.0  # shared between runs: read-only


# ------------------------------------------------------------------- the decaying wall jet
#
# Measured numbers it is held to (solver/PHYSICS.md, "The wall jet"): Poreh, Tsuei & Cermak
# (1967), u_m ~ r^-1.1 and half-velocity thickness delta/H = 0.098 (r/H)^0.9 (Pease et al.
# 2025's table of it); the free jet's momentum flux pi k / 2 where the wall jet starts.

WALL_JET_SCENES = {  # (k, r_max, z_min, H/R): the reference scene, and Table 2's lowest H/D
    "reference": (K_REF, 100 / 4.75, 1.18 / 9.5, 120 / 4.75),  # r_i = 0.22 H
    "H/D 3.8": (flow.jet_width(60 / 7.95), 100 / 7.95, 0.5 / 15.9, 60 / 7.95),  # r_i = 2.5 sqrt(k)
}


@pytest.fixture(scope="module", params=list(WALL_JET_SCENES))
def wall_jet_scene(request):
    k, r_max, z_min, h = WALL_JET_SCENES[request.param]
    decaying = flow.build_flow_table(k, r_max, z_min, h, wall_jet="decaying")
    return decaying, flow.build_flow_table(k, r_max, z_min, h), flow.wall_jet_start(k, h)


def test_verhoff_flux_is_the_profile_integral():
    # the closed form (incomplete gamma) against quadrature of the profile: 1e-12
    for eta in (0.01, 0.165, 1.0, 2.5, 8.0):
        ref = quad(lambda e: float(flow.verhoff_profile(e)), 0.0, eta, limit=200)[0]
        assert float(flow.verhoff_flux(eta)) == pytest.approx(ref, rel=1e-12, abs=1e-14)
    # Verhoff's fit: peak 1.0 at eta = 0.165, half the peak at eta = 1 (to 0.4 %)
    eta = np.linspace(0.0, 3.0, 300001)
    f = flow.verhoff_profile(eta)
    peak = int(np.argmax(f))
    half = peak + int(np.argmax(f[peak:] < 0.5 * f[peak]))
    assert eta[peak] == pytest.approx(0.165, abs=1e-3) and f[peak] == pytest.approx(1.0, abs=1e-3)
    assert eta[half] == pytest.approx(0.996, abs=1e-3)


def _half_thickness(table, r):
    """Height above the plate (nozzle radii) where the table's u_r at r falls to half its peak,
    on the outer side, from 20001 interpolated heights (steps of 3e-5 to 2e-4 R)."""
    z = np.linspace(table.z_min, 0.5 * r, 20001)
    ur, _ = flow.interpolate_points(table, np.full_like(z, r), z)
    i = int(np.argmax(ur))
    j = i + int(np.argmax(ur[i:] < 0.5 * ur[i]))
    return z[j - 1] + (z[j] - z[j - 1]) * (ur[j - 1] - 0.5 * ur[i]) / (ur[j - 1] - ur[j])


def test_decaying_wall_jet_spreads_as_measured(wall_jet_scene):
    # delta/r = 0.098 (r/H)^-0.1 at the named r/H past the blend (2 r_i) and on the plate. The
    # 1 % allows Verhoff's half point at eta = 0.9964 (-0.36 %) and the table's interpolation
    # (1e-4 W_c on a slope of ~1 u_m per delta: < 0.1 %); measured -0.36 % to -0.37 %.
    table, _, r_i = wall_jet_scene
    h = table.z_max
    named = [q for q in (0.5, 0.6, 0.75, 1.0, 1.5) if 2 * r_i <= q * h <= table.r_max]
    assert named
    for q in named:
        assert _half_thickness(table, q * h) / (q * h) == pytest.approx(0.098 * q**-0.1, rel=0.01)


def test_decaying_wall_jet_peak_falls_as_r_to_the_minus_1_1(wall_jet_scene):
    # Poreh et al.'s u_m ~ r^-1.1 from the table's nodes past the blend (the peak, at
    # z = 0.165 delta, on a node grid of spacing < 0.03 delta: its max is within 1e-3 of the
    # peak, which moves the fitted exponent by < 1e-3); the inviscid field's peak stays near W_c
    # (Bernoulli on the plate streamline), which is what the option corrects.
    table, inviscid, r_i = wall_jet_scene
    out = table.r >= 2 * r_i
    peak = table.u_r[:, out].max(axis=0)
    slope = np.polyfit(np.log(table.r[out]), np.log(peak), 1)[0]
    assert slope == pytest.approx(-1.1, abs=5e-3)
    r = table.r[out][::16]
    z = np.linspace(0.0, 1.0, 201)[:, None]
    assert np.all(flow.jet_velocity(r[None, :], z, table.k)[0].max(axis=0) > 0.9)


def test_decaying_wall_jet_carries_the_jets_momentum(wall_jet_scene):
    # Where the wall jet starts it carries the free jet's momentum flux int w^2 dA = pi k / 2
    # (W_c R)^2, which beyond it falls as (r/r_i)^-0.3 (the exponents: 1 - 2.2 + 0.9): the
    # flux 2 pi r int u_r^2 dz of the point field past the blend, by quadrature (1e-8).
    table, _, r_i = wall_jet_scene
    k, h = table.k, table.z_max
    for r in (2 * r_i, min(3 * r_i, table.r_max)):
        flux = 2 * math.pi * r * quad(
            lambda z, r=r: float(flow.air_velocity(r, z, k, h, "decaying")[0]) ** 2, 0.0, h,
            points=[0.1, 1.0, 3.0], limit=200)[0]
        assert flux * (r / r_i) ** 0.3 == pytest.approx(math.pi * k / 2, rel=1e-6)


def test_decaying_wall_jet_is_divergence_free_and_continuous(wall_jet_scene):
    # div u = 0 by fourth-order differences (h = 1e-3: truncation and round-off < 1e-8), in the
    # blend and beyond, up to the nozzle; and no step where the blend starts or ends (1e-8).
    table, _, r_i = wall_jet_scene
    k, h = table.k, table.z_max
    r, z = np.meshgrid([1.2 * r_i, 1.5 * r_i, 1.9 * r_i, 2.5 * r_i, 0.9 * table.r_max],
                       [0.05, 0.2, 1.0, 3.0, 0.5 * h])
    d_rur = fd(lambda rr: rr * flow.air_velocity(rr, z, k, h, "decaying")[0], r, 1e-3)
    d_uz = fd(lambda zz: flow.air_velocity(r, zz, k, h, "decaying")[1], z, 1e-3)
    assert np.max(np.abs(d_rur / r + d_uz)) < 1e-6 < 0.01 < np.max(np.abs(d_uz))
    for edge in (r_i, 2 * r_i):
        below = np.array(flow.air_velocity(edge * (1 - 1e-9), z[:, 0], k, h, "decaying"))
        above = np.array(flow.air_velocity(edge * (1 + 1e-9), z[:, 0], k, h, "decaying"))
        np.testing.assert_allclose(below, above, rtol=0, atol=1e-8)


def test_decaying_table_is_the_inviscid_one_inside_the_impingement_region(wall_jet_scene):
    # bit for bit up to r_i (the stagnation flow, where the paper's field holds); changed
    # beyond; and the table reads its own field (air_velocity) as well as the inviscid table
    # reads the series (test_table_error_at_defaults: < 2e-4 W_c)
    table, inviscid, r_i = wall_jet_scene
    inside = table.r <= r_i
    assert np.array_equal(table.u_r[:, inside], inviscid.u_r[:, inside])
    assert np.array_equal(table.u_z[:, inside], inviscid.u_z[:, inside])
    assert np.max(np.abs(table.u_r - inviscid.u_r)[:, ~inside]) > 0.2
    assert flow.table_error(table, samples=1500)["max"] < 2e-4


def test_default_air_is_the_inviscid_field():
    # the paper's field stays the default, and the option is part of the table cache's key
    from solver.scene import load_scene

    assert load_scene({}).wall_jet == "inviscid"
    args = WALL_JET_SCENES["reference"]
    default = flow.flow_table_for(*args)
    assert default.wall_jet == "inviscid"
    built = flow.build_flow_table(default.k, default.r_max, default.z_min, default.z_max)
    assert np.array_equal(default.u_r, built.u_r) and np.array_equal(default.u_z, built.u_z)
    decaying = flow.flow_table_for(*args, wall_jet="decaying")
    assert decaying is flow.flow_table_for(*args, wall_jet="decaying")
    assert decaying.wall_jet == "decaying" and not np.array_equal(decaying.u_r, default.u_r)
    with pytest.raises(ValueError, match="wall_jet must be one of inviscid, decaying"):
        flow.build_flow_table(*args, wall_jet="viscous")


# ------------------------------------------------------------------------------ the jet table


def test_field_is_one_function_of_r_and_z_over_sqrt_k():
    # the similarity the shared jet table rests on: u(r, z; k) = u(r / sqrt k, z / sqrt k; 1),
    # each side summed by the series itself (converged to 1e-12 W_c)
    rng = np.random.default_rng(4)
    for k in K_TABLE2:
        r, z = rng.uniform(0, 30, 300), rng.uniform(0, 25, 300)
        ur, uz = flow.jet_velocity(r, z, k)
        ur1, uz1 = flow.jet_velocity(r / math.sqrt(k), z / math.sqrt(k), 1.0)
        assert np.max(np.abs(ur - ur1)) < 1e-11 and np.max(np.abs(uz - uz1)) < 1e-11


def test_jet_table_error_at_its_size():
    # the jet table's size is chosen from verify convergence's curve of its error against the
    # kernel's time (flow.py): 1024 x 160, max 1.7e-4 W_c; a scene's own 512 x 256 table over
    # the reference scene's extent is finer (9.9e-5), as it spans 4x less of the jet
    args, kwargs = flow.jet_table_arguments()
    jet = flow.flow_table_for(*args, **kwargs)
    assert jet is flow.flow_table_for(*args, **kwargs)  # built once per process
    assert (jet.nr, jet.nz) == (flow.JET_TABLE_NR, flow.JET_TABLE_NZ)
    error = flow.table_error(jet, samples=3000)
    assert 1e-4 < error["max"] < 2e-4 and error["rms"] < 3e-5  # measured 1.7e-4, rms 2.1e-5


def test_scenes_share_the_jet_table_within_its_extent():
    from solver.nozzle import Nozzle
    from solver.scene import load_scene
    from solver.simulation import scene_flow_table

    def table_of(extra):
        sc = load_scene(extra, warn=False)
        return scene_flow_table(sc, Nozzle(sc))

    (a, unit_a), (b, unit_b) = table_of({}), table_of({"nozzle": {"standoff_mm": 60.0}})
    assert a is b and unit_a == pytest.approx(4.75e-3 * math.sqrt(K_REF))
    assert unit_b == pytest.approx(4.75e-3 * math.sqrt(flow.jet_width(60 / 4.75)))
    for own in ({"air": {"wall_jet": "decaying"}}, {"plate": {"half_width_mm": 300.0}},
                {"solver": {"flow_terms": 400}}):
        table, unit = table_of(own)
        assert table is not a and unit == pytest.approx(4.75e-3)  # in nozzle radii
