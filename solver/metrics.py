"""Streaming counters and histograms of a run; per-event logs only when a scene asks for them.

The kernel adds to fixed-size arrays as events happen, so memory does not grow with the number of
shots; the logs (numba typed lists of floats, row after row) exist only when a scene asks for
them (``outputs.events``, ``outputs.trajectories``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pandas as pd
from numba import types
from numba.typed import List

from solver.jit import njit, njit_borrowing
from solver.result import HISTOGRAMS

# counter slots
PLATE_IMPACTS = 0
FIRST_IMPACTS = 1
NEVER_REACHED = 2
RESTING = 3
COLLISIONS = 4
ABSORBED_ENERGY = 5
SUM_FIRST_VZ = 6
SUM_VZ = 7
MAX_VZ = 8
SUM_FIRST_X = 9
SUM_FIRST_X2 = 10
SUM_COLLISION_Z = 11
STEPS = 12
SHOT_STEPS = 13
EMITTED = 14
MAX_REYNOLDS = 15
INCIDENT_ENERGY = 16
EVENT_LIMIT_HITS = 17
SLOW_CONTACTS = 18
WAITED = 19  # shot-steps spent waiting at the nozzle for a clear exit spot
OUTSIDE_BINS = 20  # a slot per histogram row: its entries beyond the bin range
N_COUNTERS = OUTSIDE_BINS + len(HISTOGRAMS)

# per size class (mixed sizes only: kernel.Sizes.counters, a row per class)
SIZE_SHOTS, SIZE_PLATE_IMPACTS, SIZE_FIRST_IMPACTS, SIZE_NEVER_REACHED = range(4)
SIZE_INCIDENT_ENERGY, SIZE_ABSORBED_ENERGY, SIZE_SUM_FIRST_VZ, SIZE_SUM_VZ = range(4, 8)
N_SIZE_COUNTERS = 8

# histogram rows, in the order of solver.result.HISTOGRAMS
HIST_NAMES = tuple(HISTOGRAMS)
(IMPACT_X, IMPACT_VELOCITY, INCIDENT_ENERGY_X, ABSORBED_ENERGY_X, COLLISION_X, COLLISION_Z,
 COLLISION_VZ) = range(len(HIST_NAMES))
# the scene setting that sets each histogram's bin range (histogram_ranges)
RANGE_SETTINGS = ("plate.half_width_mm", "outputs.velocity_max_m_s", "plate.half_width_mm",
                  "plate.half_width_mm", "plate.half_width_mm", "outputs.height_max_mm",
                  "outputs.velocity_max_m_s")

IMPACT_COLUMNS = ("shot", "t", "x", "y", "z", "vx", "vy", "vz", "incident_energy",
                  "absorbed_energy", "first", "resting")
# velocities of both shots just before (vx_i ...) and just after (vx_i_out ...) the impulse, at
# the collision's instant: the verify checks read conservation off the kernel's own numbers
COLLISION_COLUMNS = ("t", "x", "y", "z", "shot_i", "shot_j", "vx_i", "vy_i", "vz_i",
                     "vx_j", "vy_j", "vz_j", "vx_i_out", "vy_i_out", "vz_i_out",
                     "vx_j_out", "vy_j_out", "vz_j_out")
TRAJECTORY_COLUMNS = ("shot", "t", "x", "y", "z")

def new_log() -> List:
    """An empty log: a typed list of floats, its rows (a float per column of IMPACT_COLUMNS,
    COLLISION_COLUMNS ...) laid end to end. One element type for every log, so numba compiles
    the list's methods once, not once per row width (0.5 s of the first run each)."""
    return List.empty_list(types.float64)


@njit(inline="always")
def log_row(log, row) -> None:
    """Append a row (a tuple of floats) to a log."""
    for value in row:
        log.append(value)


@functools.lru_cache(maxsize=64)
def histogram_ranges(half_width: float, velocity_max: float, height_max: float) -> np.ndarray:
    """(7, 2) bin range of each histogram, in the histogram's units (mm, m/s). Cached, and
    shared by the runs of a study: the kernel and the histograms only read it."""
    w = half_width * 1e3
    return np.array([
        [-w, w],  # impact_x, mm
        [0.0, velocity_max],  # impact_velocity, m/s
        [-w, w],  # incident_energy_x, mm
        [-w, w],  # absorbed_energy_x, mm
        [-w, w],  # collision_x, mm
        [0.0, height_max * 1e3],  # collision_z, mm
        [-velocity_max, velocity_max],  # collision_vz, m/s
    ])


# Its callers pass the row as np.int64(ROW): a bare constant is a numba literal, and each
# literal argument compiles a specialisation of its own (six, for one function).
@njit(inline="always")
def bin_of(ranges: np.ndarray, row: int, value: float, bins: int) -> int:
    """The bin of value among `bins` over histogram row's range; -1 outside it."""
    lo = ranges[row, 0]
    hi = ranges[row, 1]
    position = (value - lo) / (hi - lo) * bins
    return int(position) if 0.0 <= position < bins else -1


@njit_borrowing
def add_to_histogram(hist: np.ndarray, ranges: np.ndarray, row: int, value: float,
                     weight: float, counters: np.ndarray) -> None:
    where = bin_of(ranges, row, value, hist.shape[1])
    if where >= 0:
        hist[row, where] += weight
    else:
        counters[OUTSIDE_BINS + row] += 1.0


@njit_borrowing
def record_impact(counters, hist, ranges, x, vx, vy, vz, mass, absorbed, first,
                  resting) -> float:
    """Book one plate impact at x; (vx, vy, vz) is the velocity just before it (vz < 0),
    absorbed the energy the plate takes from it. Returns its incident energy."""
    speed_n = -vz
    incident = 0.5 * mass * (vx * vx + vy * vy + vz * vz)
    counters[PLATE_IMPACTS] += 1.0
    counters[INCIDENT_ENERGY] += incident
    counters[ABSORBED_ENERGY] += absorbed
    counters[SUM_VZ] += speed_n
    if speed_n > counters[MAX_VZ]:
        counters[MAX_VZ] = speed_n
    if first:
        counters[FIRST_IMPACTS] += 1.0
        counters[SUM_FIRST_VZ] += speed_n
        counters[SUM_FIRST_X] += x
        counters[SUM_FIRST_X2] += x * x
    if resting:
        counters[RESTING] += 1.0
    if hist is not None:
        add_to_histogram(hist, ranges, np.int64(IMPACT_X), x * 1e3, 1.0, counters)
        add_to_histogram(hist, ranges, np.int64(IMPACT_VELOCITY), speed_n, 1.0, counters)
        add_to_histogram(hist, ranges, np.int64(INCIDENT_ENERGY_X), x * 1e3, incident, counters)
        add_to_histogram(hist, ranges, np.int64(ABSORBED_ENERGY_X), x * 1e3, absorbed, counters)
    return incident


@njit_borrowing
def record_size_impact(size_counters, size_hist, ranges, size_class, vz, incident, absorbed,
                       first) -> None:
    """Book one plate impact (vz < 0 just before it) in its shot's size class, and in the
    class's impact velocity histogram (size_hist, None without histograms; one outside the
    bins is counted by the histogram of all shots)."""
    if size_hist is not None:
        where = bin_of(ranges, np.int64(IMPACT_VELOCITY), -vz, size_hist.shape[1])
        if where >= 0:
            size_hist[size_class, where] += 1.0
    row = size_counters[size_class]
    row[SIZE_PLATE_IMPACTS] += 1.0
    row[SIZE_INCIDENT_ENERGY] += incident
    row[SIZE_ABSORBED_ENERGY] += absorbed
    row[SIZE_SUM_VZ] -= vz
    if first:
        row[SIZE_FIRST_IMPACTS] += 1.0
        row[SIZE_SUM_FIRST_VZ] -= vz


@njit_borrowing
def record_collision(counters, hist, ranges, x, z, vzi, vzj) -> None:
    """Book one shot-shot collision at contact point (x, ., z); vzi and vzj: the two shots'
    instantaneous vertical velocities just before it."""
    counters[COLLISIONS] += 1.0
    counters[SUM_COLLISION_Z] += z
    if hist is not None:
        add_to_histogram(hist, ranges, np.int64(COLLISION_X), x * 1e3, 1.0, counters)
        add_to_histogram(hist, ranges, np.int64(COLLISION_Z), z * 1e3, 1.0, counters)
        add_to_histogram(hist, ranges, np.int64(COLLISION_VZ), vzi, 1.0, counters)
        add_to_histogram(hist, ranges, np.int64(COLLISION_VZ), vzj, 1.0, counters)


@njit
def log_to_array(log, width: int) -> np.ndarray:
    """The log's rows of `width` floats as a (rows, width) array."""
    out = np.empty(len(log))
    for k in range(len(log)):
        out[k] = log[k]
    return out.reshape((len(log) // width, width))


def summarise(counters: np.ndarray) -> dict[str, float]:
    """The scalar metrics of solver.result.METRICS from the kernel's counters (Python floats:
    a list's items, each read faster than a numpy scalar, the same IEEE arithmetic)."""
    c = counters.tolist()
    impacts, first = c[PLATE_IMPACTS], c[FIRST_IMPACTS]
    mean_first_x = c[SUM_FIRST_X] / first if first else math.nan
    spread = math.sqrt(max(c[SUM_FIRST_X2] / first - mean_first_x**2, 0.0)) if first else math.nan
    return {
        "shots": c[EMITTED],
        "plate_impacts": impacts,
        "first_impacts": first,
        "never_reached": c[NEVER_REACHED],
        "resting_contacts": c[RESTING],
        "shot_collisions": c[COLLISIONS],
        "incident_energy_J": c[INCIDENT_ENERGY],
        "absorbed_energy_J": c[ABSORBED_ENERGY],
        "incident_energy_per_impact_J": c[INCIDENT_ENERGY] / impacts if impacts else 0.0,
        "absorbed_energy_per_shot_J": c[ABSORBED_ENERGY] / c[EMITTED] if c[EMITTED] else 0.0,
        "first_impact_velocity_m_s": c[SUM_FIRST_VZ] / first if first else math.nan,
        "impact_velocity_m_s": c[SUM_VZ] / impacts if impacts else math.nan,
        "impact_velocity_max_m_s": c[MAX_VZ],
        "impact_spread_mm": spread * 1e3,
        "collision_height_mm": (c[SUM_COLLISION_Z] / c[COLLISIONS] * 1e3
                                if c[COLLISIONS] else math.nan),
        "steps": c[STEPS],
        "shot_steps": c[SHOT_STEPS],
    }


def summarise_sizes(size_counters: np.ndarray, diameters: np.ndarray,
                    mass_fractions: np.ndarray) -> pd.DataFrame:
    """The per-class metrics of solver.result.SIZE_CLASS_COLUMNS, a row per size class."""
    c = size_counters
    with np.errstate(invalid="ignore", divide="ignore"):  # a class with no impacts: NaN means
        return pd.DataFrame({
            "diameter_mm": diameters * 1e3,
            "mass_fraction": mass_fractions,
            "shots": c[:, SIZE_SHOTS],
            "plate_impacts": c[:, SIZE_PLATE_IMPACTS],
            "first_impacts": c[:, SIZE_FIRST_IMPACTS],
            "never_reached": c[:, SIZE_NEVER_REACHED],
            "incident_energy_J": c[:, SIZE_INCIDENT_ENERGY],
            "absorbed_energy_J": c[:, SIZE_ABSORBED_ENERGY],
            "absorbed_energy_per_shot_J": np.where(
                c[:, SIZE_SHOTS] > 0, c[:, SIZE_ABSORBED_ENERGY] / c[:, SIZE_SHOTS], 0.0),
            "first_impact_velocity_m_s": c[:, SIZE_SUM_FIRST_VZ] / c[:, SIZE_FIRST_IMPACTS],
            "impact_velocity_m_s": c[:, SIZE_SUM_VZ] / c[:, SIZE_PLATE_IMPACTS],
        })
