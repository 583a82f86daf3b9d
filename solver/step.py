"""The default time step: chosen per scene so that the step's error stays within a tolerance.

The step's error on the plate metrics (absorbed energy, first-impact velocity, impact
spread) comes from the drag integration: contacts are exact at any step. Two parts of it:

* The drag integral along a step's straight path. kdk's two points (the path's ends) cannot
  follow the air where it changes within a step, in the plate's stagnation layer, which a shot
  crosses in one step; there the kernel integrates in substeps (``path_error``: the velocity
  change along the path above which it does, a share of the tolerance), so this part stays
  below the tolerance at any step (kernel.path_velocity).
* The straight drifts: positions, so the impact spread, which binds. Across Table 2's 32
  corners its error scales with h / tau, tau the shot's drag relaxation time at a slip of the
  exit velocity, to a power of about 1.5 at the fast small corners that bind, and hardly with
  the nozzle, the stand-off or the restitution. Where a shot meets the plate or another shot
  the kernel reports the point on the drift's parabola, not on its chord
  (kernel.on_parabola), which took the worst corners from 0.58 (2D) and 0.52 (3D) of the
  tolerance to 0.37 and 0.38 at the old rule (5e-3 tau, capped at 2 ms); the rule below spends
  part of that on larger steps.

So the step is a fixed fraction of tau, capped, both scaled by the tolerance: at the cap too
the error grows with the step (capped at 2 ms at every tolerance before, d 3.35 mm at 47.78 m/s
reached 0.93 of 1e-4). ``peen-doe verify convergence`` measures the error it gives at the corners
(``doe.verify.tolerance_check``), where these constants were calibrated, with a margin: worst
corners 0.50 (2D) and 0.47 (3D) of 3e-4, 0.58 and 0.66 of 1e-4, 0.38 and 0.41 of 1e-3.
``euler`` (first order, for comparison) keeps the fraction calibrated before the substeps,
7e-4 tau, which its error is not held to.
"""

from __future__ import annotations

from solver.drag import drag_rate, inertia_factor
from solver.jit import in_python

DEFAULT_TOLERANCE = 3e-4  # relative; the worst Table 2 corner's error at the old fixed 200 us
STEP_PER_DRAG_TIME = 7e-3  # h / tau at DEFAULT_TOLERANCE (1e-2: 0.62 of it in 2D)
EULER_STEP_PER_DRAG_TIME = 7e-4  # the rule before the path substeps (kdk's, then)
TOLERANCE_EXPONENT = 0.67  # h grows as tolerance ** (1 / 1.5), the error's order in h
MAX_STEP = 2.5e-3  # s at DEFAULT_TOLERANCE, most of Table 2 reaches it (3 ms: 0.59 of it in 3D)
PATH_ERROR_PER_TOLERANCE = 1.0  # path_error = this x tolerance x exit speed (0.3 and 1 gave
# errors of the same size, 3: up to 1.6x larger; measured at Table 2's binding corners)

_drag_rate = in_python(drag_rate)  # the kernel's drag law, run by Python here (solver/jit.py)


def drag_time(slip: float, diameter: float, shot_density: float, air_density: float,
              air_viscosity: float, added_mass: bool) -> float:
    """tau [s] = 1 / drag_rate: the time a shot takes to relax to the air at the given slip."""
    ratio = air_density / shot_density
    rate = _drag_rate(slip, diameter, air_density, air_viscosity,
                      inertia_factor(ratio, added_mass), ratio)
    return 1.0 / rate


def default_step(tolerance: float, speed: float, diameter: float, shot_density: float,
                 air_density: float, air_viscosity: float, added_mass: bool,
                 drag: bool, integrator: str = "kdk") -> float:
    """The step [s] for a relative step error of about ``tolerance`` on the plate metrics, for
    shots that start at ``speed`` (the exit velocity; injected shots: the fastest).

    Without drag the step only sets how far the straight drifts stray from the parabola
    (g h^2 / 8, 8 um at the cap; the contacts report the parabola's points): the cap.
    """
    scale = (tolerance / DEFAULT_TOLERANCE) ** TOLERANCE_EXPONENT
    if not drag:
        return MAX_STEP * scale
    tau = drag_time(speed, diameter, shot_density, air_density, air_viscosity, added_mass)
    fraction = STEP_PER_DRAG_TIME if integrator == "kdk" else EULER_STEP_PER_DRAG_TIME
    return min(fraction * tau, MAX_STEP) * scale


def path_error(tolerance: float, speed: float) -> float:
    """The velocity change [m/s] along a step's path above which the kernel integrates the drag
    in substeps (kdk): the tolerance's share of a shot at ``speed``, the exit velocity."""
    return PATH_ERROR_PER_TOLERANCE * tolerance * speed
