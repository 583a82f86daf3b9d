"""Shots leaving the nozzle: the paper's four assumptions and the emission rate (PHYSICS.md).

Numpy draws the random numbers, seeded from the scene, and a small numba function turns them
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


# each random quantity's child stream of the scene seed, by spawn key (fixed: a stream added
# with a new key leaves the others; 1 and 4 were the 3D azimuths', now drawn with the position)
STREAMS = {"position": 0, "angle": 2, "jitter": 3, "size": 5}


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
        """The generator of one stream, made when first drawn from (a scene without jitter or
        sizes draws from two). Its seed is SeedSequence(seed).spawn(n)'s child at the stream's
        key, made alone (spawning them all cost 40 us a run; each costs 15)."""
        if name not in self._generators:
            self._generators[name] = np.random.default_rng(np.random.SeedSequence(
                self.scene.seed, spawn_key=(STREAMS[name],)))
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
        # numpy draws the streams, one numba call makes the shots of them (numpy's fixed cost per
        # call was most of the time on a few hundred shots). A shot's draws are the same however
        # the shots are chunked: (u, azimuth, tilt azimuth) rows in 3D; the tilt's Gaussians in
        # pairs, one kept
        uniform = self._stream("position").random(count if s.dimension == 2 else (count, 3))
        normal = self._stream("angle").standard_normal((count, 2))
        jitter = (self._stream("jitter").standard_normal(count) if s.speed_jitter
                  else np.empty(0))  # (0: not drawn; no other stream depends on it)
        states = np.empty((count, 7 if s.sized else 6))
        if s.sized:  # each shot's class, by number: the classes' mass shares are their fractions
            states[:, 6] = self._stream("size").choice(len(s.diameters), size=count,
                                                       p=s.number_fractions)
        uniform = uniform.reshape(count, 1 if s.dimension == 2 else 3)
        _make_shots(states, uniform, normal, jitter, self.k, self.centreline_velocity,
                    s.speed_jitter, s.divergence_edge, s.spread_edge, s.nozzle_radius, s.standoff)
        return times, states


@njit
def _make_shots(states, uniform, normal, jitter, k, centreline_velocity, speed_jitter,
                divergence_edge, spread_edge, radius, standoff):
    """states[:, :6] = x, y, z, vx, vy, vz of the shots drawn as uniform ((count, 1) in 2D, the
    exit position; (count, 3) in 3D, with the azimuths of the position and of the random tilt),
    normal (count, 2): the random tilt's Gaussian in column 0, and jitter (count, or empty).

    The exit position over R, rho, is uniform on the segment in 2D (signed) and over the disk's
    area in 3D; the speed is the jet's Gaussian there, W_c exp(-rho^2 / k). The mean divergence
    and the random spread both grow with |rho|; the random tilt's polar angle is |N(0, s)| in
    both dimensions (the 2D model's Gaussian is its section), pointing radially outward or
    inward in 2D and at a uniform azimuth about the radial direction in 3D: two Gaussian tilt
    axes would make it Rayleigh, 1.4x wider."""
    planar = uniform.shape[1] == 1
    for i in range(states.shape[0]):
        if planar:
            rho = 2.0 * uniform[i, 0] - 1.0
            rx, ry = np.sign(rho), 0.0
            random_x, random_y = normal[i, 0] * rx, 0.0
        else:
            rho = math.sqrt(uniform[i, 0])
            phi = 2.0 * math.pi * uniform[i, 1]
            psi = 2.0 * math.pi * uniform[i, 2]
            rx, ry = math.cos(phi), math.sin(phi)
            size = abs(normal[i, 0])
            cos_psi, sin_psi = math.cos(psi), math.sin(psi)
            random_x = size * (cos_psi * rx - sin_psi * ry)
            random_y = size * (cos_psi * ry + sin_psi * rx)
        speed = centreline_velocity * math.exp(-rho * rho / k)
        if jitter.size > 0:
            speed *= 1.0 + speed_jitter * jitter[i]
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
