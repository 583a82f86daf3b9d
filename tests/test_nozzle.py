"""The nozzle's exit statistics against the distributions physics.md prescribes (assumptions 1-4).

Tolerances are statistical: with n samples a fraction's standard error is sqrt(p (1 - p) / n)
and a mean's is sd / sqrt(n); each bound is about four of them, so a correct sampler fails
about once in 10^4 runs (and the seed is fixed, so never by chance)."""

import math

import numpy as np
import pytest
from scipy import stats

from solver.nozzle import SHOT_STREAM, UNIFORMS_PER_SHOT, Nozzle, shot_uniforms
from solver.scene import load_scene

N = 200_000


def exit_shots(dimension: int, **nozzle) -> tuple[np.ndarray, object]:
    sc = load_scene({"dimension": dimension, "shots": N, "seed": 11, "nozzle": nozzle})
    _, states = Nozzle(sc).sample(N)
    return states, sc


def polar_angle(states: np.ndarray) -> np.ndarray:
    lateral = np.hypot(states[:, 3], states[:, 4])
    return np.arctan2(lateral, -states[:, 5])


def edge_share(states: np.ndarray, sc) -> np.ndarray:
    """|r0| / R of each shot: the spread of its angle scales with it."""
    return np.hypot(states[:, 0], states[:, 1]) / sc.nozzle_radius


@pytest.mark.parametrize("dimension", [2, 3])
def test_the_polar_angle_is_half_normal_with_the_edge_spread_in_both_dimensions(dimension):
    states, sc = exit_shots(dimension)
    s = sc.spread_edge  # 11.25 deg by default (alpha / 4)
    scaled = polar_angle(states) / edge_share(states, sc)  # the angle an edge shot would have
    # half-normal of scale s: rms s, and 95.45 % inside 2 s (the cone's half angle alpha / 2)
    rms = math.sqrt(np.mean(scaled**2))
    assert rms == pytest.approx(s, rel=4 * math.sqrt(2 / N))  # se of a mean square: sqrt(2/n)
    inside = np.mean(scaled <= 2 * s)
    p = stats.chi.cdf(2, 1)
    assert inside == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / N))
    # and the whole distribution: a Kolmogorov-Smirnov test against the half-normal
    assert stats.kstest(scaled / s, stats.halfnorm.cdf).pvalue > 1e-4


def test_in_3d_the_random_tilt_points_at_a_uniform_azimuth_about_the_radial_direction():
    states, sc = exit_shots(3)
    radial = states[:, :2] / np.hypot(states[:, 0], states[:, 1])[:, None]
    along = np.einsum("ij,ij->i", states[:, 3:5], radial)
    across = radial[:, 0] * states[:, 4] - radial[:, 1] * states[:, 3]
    azimuth = np.arctan2(across, along) % (2 * np.pi)
    assert stats.kstest(azimuth / (2 * np.pi), "uniform").pvalue > 1e-4


def test_a_mean_divergence_tilts_edge_shots_outward_by_its_angle():
    states, sc = exit_shots(3, divergence_edge_deg=10.0, spread_edge_deg=0.0)
    radial = states[:, :2] / np.hypot(states[:, 0], states[:, 1])[:, None]
    outward = np.einsum("ij,ij->i", states[:, 3:5], radial)
    scaled = np.arctan2(outward, -states[:, 5]) / edge_share(states, sc)
    assert np.allclose(scaled, math.radians(10.0), rtol=1e-9)  # no random part: exact


@pytest.mark.parametrize("dimension", [2, 3])
def test_exit_positions_are_uniform_and_the_mean_speed_is_the_exit_velocity(dimension):
    states, sc = exit_shots(dimension)
    share = edge_share(states, sc)
    # uniform on the segment: |r0|/R ~ U(0, 1); over the disk by area: (r0/R)^2 ~ U(0, 1)
    assert stats.kstest(share**(dimension - 1), "uniform").pvalue > 1e-4
    speed = np.linalg.norm(states[:, 3:], axis=1)
    sd = speed.std()
    assert speed.mean() == pytest.approx(sc.exit_velocity, abs=4 * sd / math.sqrt(N))


@pytest.mark.parametrize("dimension", [2, 3])
def test_the_speed_jitter_is_gaussian_and_leaves_the_other_draws_as_they_were(dimension):
    plain, sc = exit_shots(dimension)
    jittered, _ = exit_shots(dimension, speed_jitter=0.1)
    # the same positions and directions: the jitter has its own normal in each shot's draws
    assert np.array_equal(jittered[:, :3], plain[:, :3])
    # speed = the jet's speed at the exit position (plain) x (1 + 0.1 N(0, 1)), same direction
    factor = np.linalg.norm(jittered[:, 3:], axis=1) / np.linalg.norm(plain[:, 3:], axis=1)
    assert np.allclose(jittered[:, 3:], plain[:, 3:] * factor[:, None], rtol=1e-12, atol=0)
    normal = (factor - 1.0) / 0.1
    assert stats.kstest(normal, "norm").pvalue > 1e-4
    assert abs(normal.mean()) < 4 / math.sqrt(N)
    assert normal.std() == pytest.approx(1.0, abs=4 * math.sqrt(0.5 / N))  # se of an sd
    # independent of the tilt's normal (|N| s at the edge): the squares uncorrelated, within
    # 4 standard errors (1 / sqrt(n)); the same normal for both would correlate them fully
    tilt = polar_angle(plain) / edge_share(plain, sc)
    assert abs(np.corrcoef(normal**2, tilt**2)[0, 1]) < 4 / math.sqrt(N)


@pytest.mark.parametrize("dimension", [2, 3])
def test_a_size_mix_draws_each_class_by_number_and_leaves_the_exit_states_as_they_were(dimension):
    plain, _ = exit_shots(dimension)
    sieve = [[0.85, 0.25], [1.18, 0.5], [1.7, 0.25]]
    sc = load_scene({"dimension": dimension, "shots": N, "seed": 11,
                     "shot": {"diameter_mm": {"sieve": sieve}}})
    _, sized = Nozzle(sc).sample(N)
    assert np.array_equal(sized[:, :6], plain)  # the exit states do not depend on the size
    counts = np.bincount(sized[:, 6].astype(int), minlength=len(sc.diameters))
    expected = sc.number_fractions * N
    # multinomial counts: each within 4 standard errors of its expectation
    assert np.all(np.abs(counts - expected) < 4 * np.sqrt(expected * (1 - sc.number_fractions)))


@pytest.mark.parametrize("dimension", [2, 3])
def test_chunks_read_the_seed_stream_where_their_first_shot_starts(dimension):
    """The rows are a fresh Philox(key=(seed, SHOT_STREAM)) stream's, whatever the chunks (3D
    rows take 6 numbers: a chunk may start inside the generator's 4-number counter step)."""
    columns = UNIFORMS_PER_SHOT[dimension]
    fresh = np.random.Generator(np.random.Philox(key=np.array([11, SHOT_STREAM], np.uint64)))
    expected = fresh.random((40, columns))
    parts = [shot_uniforms(11, first, count, columns) for first, count in ((0, 7), (7, 1),
                                                                           (8, 32))]
    assert np.array_equal(np.concatenate(parts), expected)
    assert not np.array_equal(shot_uniforms(12, 0, 40, columns), expected)  # another seed
    # and the nozzle's shots, in chunks of 7 and at once
    sc = load_scene({"dimension": dimension, "shots": 40, "seed": 11})
    whole = Nozzle(sc).sample(40)
    nozzle = Nozzle(sc)
    chunked = [nozzle.sample(7) for _ in range(6)]
    for got, want in zip((np.concatenate([c[k] for c in chunked]) for k in (0, 1)), whole,
                         strict=True):
        assert np.array_equal(got, want)
