"""Drag law, gravity and added mass of a shot in air (paper eqs. 1-2; PHYSICS.md, "Shot motion").

Scalar numba functions: the kernel calls them per shot per step.
"""

from __future__ import annotations

import math

from solver.jit import njit

RE_STOKES = 0.1  # below: C_d = 24/Re
RE_NEWTON = 1000.0  # above: C_d = 0.445 (Perry and Green)
RE_TABLE_MAX = 35000.0  # the law's stated range; beyond it the Newton value is kept (and warned)
CD_NEWTON = 0.445


@njit
def drag_times_reynolds(reynolds: float) -> float:
    """C_d Re of Perry and Green: finite as Re -> 0, where C_d itself is not (24 / Re)."""
    if reynolds < RE_STOKES:
        return 24.0
    if reynolds < RE_NEWTON:
        return 24.0 * (1.0 + 0.14 * math.exp(0.7 * math.log(reynolds)))
    return CD_NEWTON * reynolds


@njit
def drag_coefficient(reynolds: float) -> float:
    """C_d(Re) of Perry and Green; Re > 0."""
    return drag_times_reynolds(reynolds) / reynolds


@njit
def drag_rate(slip_speed: float, diameter: float, air_density: float, air_viscosity: float,
              inertia_factor: float, density_ratio: float) -> float:
    """1/tau [1/s]: dv/dt = (v_f - v) / tau from the drag term of eq. (2).

    C_d |w| = C_d Re mu / (rho_f d) stays finite as the slip speed |w| goes to zero.
    """
    # grouped so that the scene's constants divide once, outside the kernel's loops: one
    # division per call is left on the chain a kick waits for (there were three)
    reynolds = slip_speed * diameter * (air_density / air_viscosity)
    return drag_times_reynolds(reynolds) * (
        inertia_factor * 0.75 * density_ratio * air_viscosity / air_density) / (diameter * diameter)


NEAR_RATIO = 1e-2  # drag_rate_near's series: |(slip / near slip)^2 - 1| below this
# (1 + d)^0.35 = (slip ratio)^0.7 by its binomial series to d^5: truncation 2.4e-14 at |d| 1e-2
NEAR_SERIES = (0.35, 0.35 * -0.65 / 2, 0.35 * -0.65 * -1.65 / 6,
               0.35 * -0.65 * -1.65 * -2.65 / 24, 0.35 * -0.65 * -1.65 * -2.65 * -3.65 / 120)


@njit
def drag_rate_near(slip_squared: float, near_slip_squared: float, near_rate: float,
                   near_reynolds: float, diameter: float, air_density: float,
                   air_viscosity: float, inertia_factor: float, density_ratio: float) -> float:
    """drag_rate at the slip speed sqrt(slip_squared), from its rate and Re at a nearby slip.

    Between the Stokes and Newton ranges the rate is the Stokes rate plus a part in Re^0.7, so
    at a slip near the known one that part scales by the slip ratio^0.7, which a short series
    gives with no libm call and no square root: the kick's midpoint rate (its slip differs by
    about a thousandth) spent two of the kick's libm calls on it. Elsewhere, drag_rate itself.
    """
    if RE_STOKES * (1.0 + NEAR_RATIO) <= near_reynolds < RE_NEWTON / (1.0 + NEAR_RATIO):
        d = slip_squared / near_slip_squared - 1.0  # (near_slip_squared > 0: Re > 0)
        if abs(d) < NEAR_RATIO:
            c1, c2, c3, c4, c5 = NEAR_SERIES
            stokes = drag_rate(0.0, diameter, air_density, air_viscosity, inertia_factor,
                               density_ratio)  # (the law at no slip: 24/Re)
            return stokes + (near_rate - stokes) * (
                1.0 + d * (c1 + d * (c2 + d * (c3 + d * (c4 + d * c5)))))
    return drag_rate(math.sqrt(slip_squared), diameter, air_density, air_viscosity,
                     inertia_factor, density_ratio)


def inertia_factor(density_ratio: float, added_mass: bool) -> float:
    """2/(2 + rho*) with the added-mass force of eq. (1), 1 without it."""
    return 2.0 / (2.0 + density_ratio) if added_mass else 1.0


def effective_gravity(g: tuple[float, float, float], density_ratio: float,
                      added_mass: bool) -> tuple[float, float, float]:
    """Weight minus buoyancy, scaled by the inertia factor: the g-term of eq. (2)."""
    scale = inertia_factor(density_ratio, added_mass) * (1.0 - density_ratio)
    return (g[0] * scale, g[1] * scale, g[2] * scale)


@njit
def relax_factor(rate: float, h: float) -> float:
    """phi = (1 - exp(-rate h)) / rate, the exact weight of an exponential (frozen-rate) update.

    v(h) = v + [(v_f - v) rate + g] phi solves dv/dt = (v_f - v) rate + g exactly for constant
    rate: unconditionally stable for stiff drag (tiny shots), and -> h as rate -> 0.
    """
    x = rate * h
    if x < 1e-2:  # the series to x^6: truncation x^7/40320 < 3e-19 relative, and no libm call
        # (a reference scene's full step is at x = 2.5e-3: expm1 was a tenth of a kick)
        return h * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (
            1.0 / 120.0 - x * (1.0 / 720.0 - x * (1.0 / 5040.0)))))))
    return -math.expm1(-x) / rate
