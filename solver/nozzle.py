"""Shots leaving the nozzle: the paper's four assumptions and the emission rate (PHYSICS.md).

Numpy draws the random numbers, seeded from the scene, and a small numba function turns them
into shots. Every shot takes the same count of uniform numbers from one stream of the scene
seed, whatever the scene asks of them, and the stream is counter-based (Philox), so a chunk of
shots starts where its first shot's numbers lie: sampling in chunks of any size gives the same
shots as sampling them all at once, and a speed jitter or a size mix leaves the other draws as
they were.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from solver.flow import jet_width, mean_exit_factor
from solver.jit import njit
from solver.scene import Scene


def emission_rate(scene: Scene) -> float:
    """Shots per second: the scene's rate, or the mass flow (the planar slab's share in 2D)
    over the mean shot mass (mixed sizes: over the number of shots)."""
    if scene.rate is not None:
        return scene.rate
    return scene.mass_flow / scene.shot_mass * section_share(scene)


def section_share(scene: Scene) -> float:
    """The share of the round jet's shots a scene emits: 1 in 3D; in 2D that of the planar
    slab one shot diameter thick through the axis, (d D) / (pi D^2 / 4) = 4 d / (pi D)."""
    if scene.dimension == 3:
        return 1.0
    return 4.0 * scene.shot_diameter / (math.pi * scene.nozzle_diameter)


def jet_rate(scene: Scene) -> float:
    """Shots per second of the whole round jet that the scene's section stands for."""
    return emission_rate(scene) / section_share(scene)


def jet_parameters(scene: Scene) -> tuple[float, float]:
    """(k, W_c): the jet's Gaussian width and the centreline velocity that makes the mean exit
    speed of the shots equal the scene's exit velocity (assumption 3)."""
    k = jet_width(scene.standoff / scene.nozzle_radius)
    return k, scene.exit_velocity / mean_exit_factor(k, scene.dimension)


# the shots' stream: Philox keyed (scene seed, SHOT_STREAM), a key being the generator's own
# stream id. A generator made afresh each run (a PCG64 of a SeedSequence child, spawn keys 0-6
# before) cost it about 110 us cold, a fifteenth of the 2D reference scene; setting the key
# and counter of a kept Philox costs 14
SHOT_STREAM = 7
PHILOX_WORDS = 4  # 64-bit words a Philox counter step makes; random() takes one a number
_KEPT = threading.local()  # each thread's Philox and its Generator: a sample sets their state
POSITION_COLUMNS = {2: 1, 3: 3}
UNIFORMS_PER_SHOT = {d: c + 3 for d, c in POSITION_COLUMNS.items()}


@dataclass
class Nozzle:
    """Draws shots in emission order; ``sample(count)`` continues where the last call stopped."""

    scene: Scene

    def __post_init__(self) -> None:
        self.k, self.centreline_velocity = jet_parameters(self.scene)
        self.rate = emission_rate(self.scene)
        self.emitted = 0

    def sample(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(times (count,), states (count, 6) = x, y, z, vx, vy, vz) of the next count shots;
        with mixed sizes a seventh column holds each shot's size class (of scene.diameters)."""
        s = self.scene
        first = self.emitted
        count = min(count, s.shots - first)
        self.emitted += count
        if s.initial_states is not None:
            states = _as_3d(s.initial_states[first:first + count], s.dimension)
            if s.sized:
                states = np.column_stack([states, s.initial_classes[first:first + count]])
            return np.zeros(count), states
        # numpy draws a row of uniforms a shot, one numba call makes the shots of them (numpy's
        # fixed cost per call was most of the time on a few hundred shots)
        uniform = shot_uniforms(s.seed, first, count, UNIFORMS_PER_SHOT[s.dimension])
        times = np.empty(count)
        states = np.empty((count, 7 if s.sized else 6))
        if s.sized:  # each shot's class, by number (the classes' mass shares are their
            # fractions): the inverse of the classes' cumulative share at the last uniform
            cumulative = np.cumsum(s.number_fractions)
            states[:, 6] = np.minimum(np.searchsorted(cumulative / cumulative[-1],
                                                      uniform[:, -1], side="right"),
                                      len(cumulative) - 1)
        _make_shots(times, states, uniform, first, self.rate, POSITION_COLUMNS[s.dimension],
                    self.k, self.centreline_velocity, s.speed_jitter, s.divergence_edge,
                    s.spread_edge, s.nozzle_radius, s.standoff)
        return times, states


def shot_uniforms(seed: int, first: int, count: int, columns: int) -> np.ndarray:
    """(count, columns) uniforms on [0, 1): the rows of shots first, first + 1, ... of the
    scene seed's stream, Philox(key=(seed, SHOT_STREAM)) read from where shot `first` starts."""
    if not hasattr(_KEPT, "bits"):
        _KEPT.bits = np.random.Philox(key=0)
        _KEPT.generator = np.random.Generator(_KEPT.bits)
    steps, words = divmod(first * columns, PHILOX_WORDS)
    _KEPT.bits.state = {
        "bit_generator": "Philox",
        "state": {"counter": np.array([steps, 0, 0, 0], np.uint64),
                  "key": np.array([seed, SHOT_STREAM], np.uint64)},
        "buffer": np.zeros(PHILOX_WORDS, np.uint64), "buffer_pos": PHILOX_WORDS,
        "has_uint32": 0, "uinteger": 0}
    if words:
        _KEPT.bits.random_raw(words)
    return _KEPT.generator.random((count, columns))


@njit
def _make_shots(times, states, uniform, first, rate, positions, k, centreline_velocity,
                speed_jitter, divergence_edge, spread_edge, radius, standoff):
    """times, states[:, :6] = x, y, z, vx, vy, vz of the shots first, first + 1, ... (leaving
    at rate shots/s), drawn as uniform, a row a shot: its first `positions` columns the exit
    position (2D; 3D: with the azimuths of the position and of the random tilt), the next two a
    Box-Muller pair of standard normals, the random tilt's Gaussian and the speed jitter's.

    The exit position over R, rho, is uniform on the segment in 2D (signed) and over the disk's
    area in 3D; the speed is the jet's Gaussian there, W_c exp(-rho^2 / k). The mean divergence
    and the random spread both grow with |rho|; the random tilt's polar angle is |N(0, s)| in
    both dimensions (the 2D model's Gaussian is its section), pointing radially outward or
    inward in 2D and at a uniform azimuth about the radial direction in 3D: two Gaussian tilt
    axes would make it Rayleigh, 1.4x wider."""
    planar = positions == 1
    for i in range(states.shape[0]):
        times[i] = (first + i) / rate
        # Box-Muller: 1 - u is in (0, 1], so the log is finite
        gauss = math.sqrt(-2.0 * math.log(1.0 - uniform[i, positions]))
        angle = 2.0 * math.pi * uniform[i, positions + 1]
        tilt_normal, jitter_normal = gauss * math.cos(angle), gauss * math.sin(angle)
        if planar:
            rho = 2.0 * uniform[i, 0] - 1.0
            rx, ry = np.sign(rho), 0.0
            random_x, random_y = tilt_normal * rx, 0.0
        else:
            rho = math.sqrt(uniform[i, 0])
            phi = 2.0 * math.pi * uniform[i, 1]
            psi = 2.0 * math.pi * uniform[i, 2]
            rx, ry = math.cos(phi), math.sin(phi)
            size = abs(tilt_normal)
            cos_psi, sin_psi = math.cos(psi), math.sin(psi)
            random_x = size * (cos_psi * rx - sin_psi * ry)
            random_y = size * (cos_psi * ry + sin_psi * rx)
        speed = centreline_velocity * math.exp(-rho * rho / k)
        if speed_jitter != 0.0:
            speed *= 1.0 + speed_jitter * jitter_normal
        spread = abs(rho)
        mean_tilt, random_tilt = divergence_edge * spread, spread_edge * spread
        tilt_x = mean_tilt * rx + random_tilt * random_x
        tilt_y = mean_tilt * ry + random_tilt * random_y
        theta = math.hypot(tilt_x, tilt_y)
        lateral = speed * math.sin(theta)
        states[i, 0] = spread * radius * rx
        states[i, 1] = spread * radius * ry
        states[i, 2] = standoff
        states[i, 3] = lateral * (tilt_x / theta) if theta > 0 else 0.0
        states[i, 4] = lateral * (tilt_y / theta) if theta > 0 else 0.0
        states[i, 5] = -speed * math.cos(theta)


def _as_3d(rows: np.ndarray, dimension: int) -> np.ndarray:
    """Scene rows ([x, z, vx, vz] in 2D) as (n, 6) x, y, z, vx, vy, vz."""
    if dimension == 3:
        return np.array(rows, dtype=np.float64)
    out = np.zeros((len(rows), 6))
    out[:, [0, 2, 3, 5]] = rows
    return out
