"""Shots leaving the nozzle: the paper's four assumptions and the emission rate (PHYSICS.md).

Numpy draws the random numbers, seeded from the scene, and two small numba functions turn them
into shots. Each random quantity has its own child stream of the scene seed, so sampling the
shots in chunks of any size gives the same shots as sampling them all at once.
"""

from __future__ import annotations

import math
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


STREAMS = ("position", "azimuth", "angle", "jitter", "tilt_azimuth", "size")


@dataclass
class Nozzle:
    """Draws shots in emission order; ``sample(count)`` continues where the last call stopped."""

    scene: Scene

    def __post_init__(self) -> None:
        self._generators: dict[str, np.random.Generator] = {}
        self.k, self.centreline_velocity = jet_parameters(self.scene)
        self.rate = emission_rate(self.scene)
        self.emitted = 0

    def _stream(self, name: str) -> np.random.Generator:
        """The generator of one stream, made when first drawn from (a 2D scene without jitter
        or sizes draws from half of them). Its seed is SeedSequence(seed).spawn(n)'s child at the
        stream's index, made alone (children are fixed by index: a stream added at the end
        leaves the others; spawning all six cost 40 us a run)."""
        if name not in self._generators:
            self._generators[name] = np.random.default_rng(np.random.SeedSequence(
                self.scene.seed, spawn_key=(STREAMS.index(name),)))
        return self._generators[name]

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
        times = np.arange(first, first + count) / self.rate
        # numpy draws the streams and takes the exp, sin and cos (its SIMD versions: numba's
        # libm ones differ in the last bit); the arithmetic between them is two numba calls
        # (numpy's fixed cost per call was most of the time on a few hundred shots)
        u = self._stream("position").random(count)
        # the tilt's Gaussians are drawn in pairs, one kept: the stream stays as it was, and
        # so do the 2D shots
        normal = self._stream("angle").standard_normal((count, 2))[:, 0]
        if s.dimension == 2:
            rho = 2.0 * u - 1.0  # signed exit position / R, uniform on the segment
            radial = np.empty((0, 2))  # (rx, ry) = (sign(rho), 0): computed in _tilts
            turn = radial
        else:
            rho = np.sqrt(u)  # uniform over the disk's area
            phi = 2.0 * np.pi * self._stream("azimuth").random(count)
            psi = 2.0 * np.pi * self._stream("tilt_azimuth").random(count)
            radial = np.column_stack((np.cos(phi), np.sin(phi)))
            turn = np.column_stack((np.cos(psi), np.sin(psi)))
        speed = self.centreline_velocity * np.exp(-rho**2 / self.k)
        if s.speed_jitter:  # (0: the stream is not drawn; no other stream depends on it)
            speed *= 1.0 + s.speed_jitter * self._stream("jitter").standard_normal(count)
        tilt = _tilts(rho, normal, radial, turn, s.divergence_edge, s.spread_edge)
        theta = tilt[:, 2]
        states = np.empty((count, 7 if s.sized else 6))
        if s.sized:  # each shot's class, by number: the classes' mass shares are their fractions
            states[:, 6] = self._stream("size").choice(len(s.diameters), size=count,
                                                       p=s.number_fractions)
        _fill_states(states, rho, radial, speed, tilt, np.sin(theta), np.cos(theta),
                     s.nozzle_radius, s.standoff)
        return times, states


@njit
def _tilts(rho, normal, radial, turn, divergence_edge, spread_edge):
    """(count, 3): each shot's tilt away from the axis, (tilt_x, tilt_y, theta = its polar
    angle). rho: the exit position over R (signed in 2D); radial: the radial unit vectors
    (rx, ry) in 3D (empty in 2D: (sign(rho), 0)); turn: (cos, sin) of the random tilt's
    azimuth about the radial direction (3D). The mean divergence and the random spread both grow
    with |rho|; the random tilt's polar angle is |N(0, s)| in both dimensions (the 2D model's
    Gaussian is its section), pointing radially outward or inward in 2D and at a uniform azimuth
    about the radial direction in 3D: two Gaussian tilt axes would make it Rayleigh, 1.4x
    wider."""
    count = rho.size
    out = np.empty((count, 3))
    planar = radial.shape[0] == 0
    for i in range(count):
        spread = abs(rho[i])
        if planar:
            rx, ry = np.sign(rho[i]), 0.0
            random_x, random_y = normal[i] * rx, normal[i] * ry
        else:
            rx, ry = radial[i, 0], radial[i, 1]
            size = abs(normal[i])
            cos_psi, sin_psi = turn[i, 0], turn[i, 1]
            random_x = size * (cos_psi * rx + sin_psi * -ry)
            random_y = size * (cos_psi * ry + sin_psi * rx)
        mean_tilt, random_tilt = divergence_edge * spread, spread_edge * spread
        tilt_x = mean_tilt * rx + random_tilt * random_x
        tilt_y = mean_tilt * ry + random_tilt * random_y
        out[i, 0] = tilt_x
        out[i, 1] = tilt_y
        out[i, 2] = math.hypot(tilt_x, tilt_y)
    return out


@njit
def _fill_states(states, rho, radial, speed, tilt, sin_theta, cos_theta, radius, standoff):
    """states[:, :6] = x, y, z, vx, vy, vz of the shots leaving at rho (over R; radial as in
    _tilts) with the given speeds and tilts."""
    planar = radial.shape[0] == 0
    for i in range(rho.size):
        lateral = speed[i] * sin_theta[i]
        theta = tilt[i, 2]
        if planar:
            states[i, 0] = rho[i] * radius
            states[i, 1] = 0.0
        else:
            states[i, 0] = rho[i] * radius * radial[i, 0]
            states[i, 1] = rho[i] * radius * radial[i, 1]
        states[i, 2] = standoff
        states[i, 3] = lateral * (tilt[i, 0] / theta) if theta > 0 else 0.0
        states[i, 4] = lateral * (tilt[i, 1] / theta) if theta > 0 else 0.0
        states[i, 5] = -speed[i] * cos_theta[i]


def _as_3d(rows: np.ndarray, dimension: int) -> np.ndarray:
    """Scene rows ([x, z, vx, vz] in 2D) as (n, 6) x, y, z, vx, vy, vz."""
    if dimension == 3:
        return np.array(rows, dtype=np.float64)
    out = np.zeros((len(rows), 6))
    out[:, [0, 2, 3, 5]] = rows
    return out
