"""A nozzle moving over a panel (solver/raster.py): the swept stationary footprint against the
closed form for a Gaussian footprint, and in a run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver import raster as R
from solver import simulate
from solver.coverage import AVRAMI_98
from solver.nozzle import Nozzle, jet_rate
from solver.scene import SceneError, load_scene


def _gaussian_footprint(size: int, cell: float, s: float, total: float) -> np.ndarray:
    """A = Q / (2 pi s^2) exp(-r^2 / 2 s^2) on size x size cells centred on the axis."""
    c = (np.arange(size) - 0.5 * (size - 1)) * cell
    r2 = c[None, :] ** 2 + c[:, None] ** 2
    return total / (2 * math.pi * s * s) * np.exp(-r2 / (2 * s * s))


@pytest.mark.parametrize("size", [40, 41])  # the footprint's centre on a corner, on a centre
def test_raster_against_the_closed_form_for_a_gaussian_footprint(size):
    # A line along x at speed v leaves E(y) = Q / (v sqrt(2 pi) s) exp(-(y - y_j)^2 / 2 s^2)
    # wherever the line runs on for 4 s or more either side (its ends, and the step-over moves
    # there, add under exp(-8) = 3e-4 of it); a raster is the sum over its lines. Sharing each
    # path sample between the nodes around it interpolates the dose linearly in the line's
    # position: off by at most h^2 / (8 s^2) of each line's peak (|g''| <= 1/s^2 for the
    # Gaussian g), plus the samples' even spread along x and the tails' 3e-4.
    cell, s, total, speed = 1e-3, 5e-3, 2e-3, 0.05
    footprint = _gaussian_footprint(size, cell, s, total)
    length, width, step, overrun = 0.2, 0.06, 12.3e-3, 7.3e-3  # off the grid, a ripple
    vertices = R.raster_vertices(length, width, step, passes=2, overrun=overrun)
    points, pieces = R.sample_path(vertices, cell / R.SAMPLES_PER_CELL)
    x, y, exposure = R.swept_exposure(footprint, cell, points, pieces / speed, length, width,
                                      overrun)
    lines = np.arange(-0.5 * width - overrun, 0.5 * width + overrun + 1e-12, step)
    peak = 2 * total / (speed * math.sqrt(2 * math.pi) * s)  # two passes
    closed = peak * np.exp(-(y[:, None] - lines[None, :]) ** 2 / (2 * s * s)).sum(axis=1)
    middle = np.abs(x) < 0.5 * length + overrun - 4 * s
    # |g''| of each line, at its worst within a cell of each point (the interpolation's span)
    u = (y[:, None, None] - lines[None, :, None]
         + np.linspace(-cell, cell, 21)[None, None, :]) / s
    curvature = (np.abs(u * u - 1.0) * np.exp(-0.5 * u * u)).max(axis=2).sum(axis=1) / s**2
    bound = peak * cell**2 / 8 * curvature + 2e-3 * closed
    error = np.abs(exposure[:, middle] - closed[:, None])
    assert np.all(error < bound[:, None])
    # the footprint one cell off its centre misses by far more: the test sees the alignment
    _, _, shifted = R.swept_exposure(np.roll(footprint, 1, axis=0), cell, points,
                                     pieces / speed, length, width, overrun)
    assert np.max(np.abs(shifted[:, middle] - closed[:, None]) - bound[:, None]) > 0


def test_raster_vertices_and_samples():
    vertices = R.raster_vertices(0.1, 0.02, 0.01, passes=1)
    assert vertices.tolist() == [[-0.05, -0.01], [0.05, -0.01], [0.05, 0.0], [-0.05, 0.0],
                                 [-0.05, 0.01], [0.05, 0.01]]
    points, pieces = R.sample_path(vertices, 1e-3)
    assert pieces.sum() == pytest.approx(3 * 0.1 + 2 * 0.01, rel=1e-12)
    assert np.all(pieces <= 1e-3 + 1e-15)


pytestmark_solver = pytest.mark.usefixtures("compiled_kernels")


@pytestmark_solver
def test_a_run_gives_a_panel_and_its_metrics():
    scene = {"dimension": 3, "shots": 3000, "seed": 2,
             "outputs": {"events": True, "coverage": True},
             "path": {"traverse_speed_mm_s": 50, "step_over_mm": 5, "passes": 1,
                      "panel_length_mm": 150, "panel_width_mm": 60}}
    one = simulate(scene)
    two = simulate({**scene, "path": {**scene["path"], "passes": 2}})
    panel = one.maps["panel"]
    m1, m2 = one.metrics, two.metrics
    # the exposure is linear in the passes and in the time: twice the passes, twice the dose
    assert two.maps["panel"]["exposure"].values == pytest.approx(2 * panel["exposure"].values,
                                                                 rel=1e-9, abs=1e-12)
    assert m2["panel_time_s"] == pytest.approx(2 * m1["panel_time_s"], rel=1e-12)
    assert m2["panel_passes_98"] == pytest.approx(m1["panel_passes_98"], rel=1e-9)
    assert m1["panel_passes_98"] == pytest.approx(AVRAMI_98 / panel["exposure"].values.min())
    # the path's time: 13 lines of 150 mm and 12 steps of 5 mm at 50 mm/s
    assert m1["panel_time_s"] == pytest.approx((13 * 150 + 12 * 5) / 50, rel=1e-12)
    # the dose the panel holds is at most what the nozzle delivered over the path's time
    delivered = m1["coverage_rate_cm2_s"] * 1e-4 * AVRAMI_98 * m1["panel_time_s"]
    cell = (panel.x_mm[1] - panel.x_mm[0]).item() * 1e-3
    held = panel["exposure"].values.sum() * cell * cell
    assert 0.5 * delivered < held <= delivered * 1.001
    assert 0 <= m1["panel_coverage_min"] <= m1["panel_coverage_mean"] <= 1
    # running on past the panel's edges doses them as its middle: the least coverage rises
    over = simulate({**scene, "path": {**scene["path"], "overrun_mm": 30}})
    assert over.metrics["panel_coverage_min"] > m1["panel_coverage_min"]
    assert over.maps["panel"]["exposure"].shape == panel["exposure"].shape


def test_a_path_needs_coverage():
    with pytest.raises(SceneError, match="'path.traverse_speed_mm_s' needs outputs.coverage"):
        load_scene({"path": {"traverse_speed_mm_s": 50}})
    with pytest.raises(SceneError, match=r"'path.step_over_mm' must be a number in \(0, 1000\]"):
        load_scene({"path": {"step_over_mm": 0}})


# A direct run: the nozzle moved for real, shot by shot. The kernel's jet stays on the axis, so
# the air is still (physics.jet: false), where the model is translation-invariant as the sweep
# assumes, and shots do not meet (physics.shot_collisions: false), so each shot flies as if alone
# and the injected shots' common start at t = 0 changes nothing. A narrow cone (10 deg: a
# footprint of sigma 3.5 mm) and a step-over off the 1 mm grid give a ripple across the lines.
DIRECT = {"dimension": 3, "nozzle": {"opening_angle_deg": 10},
          "physics": {"jet": False, "shot_collisions": False},
          "outputs": {"events": True, "coverage": True, "map_half_width_mm": 25, "map_bins": 50}}
DIRECT_PATH = {"traverse_speed_mm_s": 20, "step_over_mm": 7.3, "passes": 2,
               "panel_length_mm": 60, "panel_width_mm": 45}
STATIONARY_SHOTS, DIRECT_SHOTS = 100_000, 50_000


def _nozzle_positions(path: R.Raster, times: np.ndarray) -> np.ndarray:
    """(n, 2) the nozzle's place (m) on the raster at ``times`` (s) from its start."""
    vertices = R.raster_vertices(path.length, path.width, path.step_over, path.passes,
                                 path.overrun)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(vertices, axis=0).T))])
    travelled = path.speed * times
    return np.stack([np.interp(travelled, along, vertices[:, k]) for k in (0, 1)], axis=1)


def _profile_z(impacts, dose: np.ndarray, edges: tuple[np.ndarray, np.ndarray], axis: int,
               swept: np.ndarray, variance_share: float) -> np.ndarray:
    """z-scores of the direct run's dose summed across ``axis`` (1: a profile across the
    lines, over y; 0: along them, over x) against the sweep's, in the panel's cells.

    The direct run's variance in a bin is estimated by the sum over its shots of the square of
    each shot's dose there (shots are independent; E[f^2] >= Var f: an upper bound). The
    sweep's is at most ``variance_share`` of it: it averages each stationary shot over the
    path, which by the law of total variance cannot raise the variance of a run with as many
    shots (variance_share = direct shots / stationary shots)."""
    y_edges, x_edges = edges
    inside = ((impacts.x >= x_edges[0]) & (impacts.x < x_edges[-1])
              & (impacts.y >= y_edges[0]) & (impacts.y < y_edges[-1])).to_numpy()
    along, bins = (impacts.y, y_edges) if axis == 1 else (impacts.x, x_edges)
    k = np.digitize(along.to_numpy()[inside], bins) - 1
    profile = np.bincount(k, weights=dose[inside], minlength=len(bins) - 1)
    per_shot = (impacts[inside].assign(k=k, dose=dose[inside]).groupby(["shot", "k"])["dose"]
                .sum())
    variance = np.bincount(per_shot.index.get_level_values("k"), weights=per_shot.to_numpy()**2,
                           minlength=len(bins) - 1)
    return (profile - swept.sum(axis=axis)) / np.sqrt(variance * (1.0 + variance_share))


@pytestmark_solver
def test_a_directly_moved_nozzle_doses_the_panel_as_the_swept_footprint():
    stationary = simulate({**DIRECT, "seed": 1, "shots": STATIONARY_SHOTS, "path": DIRECT_PATH})
    panel, duration = stationary.maps["panel"], stationary.metrics["panel_time_s"]
    path = stationary.scene.raster
    # the direct run: other shots, each leaving the nozzle where it is at its emission time,
    # uniform over the raster's duration (the jet's steady emission), moved with it
    scene = load_scene({**DIRECT, "seed": 2, "shots": DIRECT_SHOTS})
    _, states = Nozzle(scene).sample(DIRECT_SHOTS)
    times = np.random.default_rng(3).uniform(0.0, duration, DIRECT_SHOTS)
    states[:, :2] += _nozzle_positions(path, times)
    direct = simulate({**DIRECT, "outputs": {"events": True, "dents": True},
                       "injection": {"initial_states": states.tolist()}})
    impacts = direct.impacts
    # each simulated shot stands for the jet's shots over the raster shared among them
    cell = (panel.x_mm[1] - panel.x_mm[0]).item() * 1e-3
    each = jet_rate(scene) * duration / DIRECT_SHOTS
    dose = math.pi / 4 * (impacts["dent_diameter_mm"].to_numpy() * 1e-3) ** 2 * each / cell**2
    edges = tuple(np.append(c.to_numpy() * 1e-3 - cell / 2, c.to_numpy()[-1] * 1e-3 + cell / 2)
                  for c in (panel.y_mm, panel.x_mm))
    share = DIRECT_SHOTS / STATIONARY_SHOTS

    def misfit(swept: np.ndarray) -> list[tuple[float, float]]:
        return [(float(np.mean(z * z)), float(np.max(np.abs(z)))) for z in
                (_profile_z(impacts, dose, edges, axis, swept, share) for axis in (1, 0))]

    # Gaussian z (hundreds to thousands of dents a bin): mean z^2 over 46 and 61 bins stays below
    # chi^2's 99.9 % point (1.77 and 1.65; lower still, as the variances are upper bounds),
    # every |z| below 4. The sweep's own error, h^2 / (8 sigma^2) = 1 % of a line's peak for
    # h = 1 mm and sigma = 3.5 mm (PHYSICS.md, "A moving nozzle"), is a tenth of the bins'
    # statistical error (a few %).
    swept = panel["exposure"].to_numpy()
    for (mean_z2, worst), limit in zip(misfit(swept), (1.77, 1.65), strict=True):
        assert mean_z2 < limit and worst < 4.0
    # the whole panel's dose (the rate, the dwell, the units), within 4 standard errors: the
    # shots are fixed in number, so the sum's variance is N Var(a shot's dose in the panel)
    inside = ((impacts.x >= edges[1][0]) & (impacts.x < edges[1][-1])
              & (impacts.y >= edges[0][0]) & (impacts.y < edges[0][-1])).to_numpy()
    per_shot = (impacts[inside].assign(dose=dose[inside]).groupby("shot")["dose"].sum()
                .reindex(range(DIRECT_SHOTS), fill_value=0.0).to_numpy())
    error = math.sqrt(DIRECT_SHOTS * np.var(per_shot) * (1.0 + share))
    assert abs(per_shot.sum() - swept.sum()) < 4.0 * error
    assert 4.0 * error < 0.015 * swept.sum()  # a test of the dose to 1 % (0.25 % a sigma)
    # the footprint one cell (1 mm) off across the lines misses the ripple: the test sees it,
    # with a margin (mean z^2 across the lines 5.4 on the nozzle's PCG64 draws, 4.7 on Philox's)
    footprint, _ = R.stationary_footprint(stationary.scene, stationary.maps)
    shifted, _ = R.sweep(path, np.roll(footprint, 1, axis=0), cell)
    assert misfit(shifted["exposure"].to_numpy())[0][0] > 2 * 1.77
