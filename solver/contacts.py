"""Contacts: swept time of impact, the impulse updates, and the cell grid for neighbour search.

Shots move on straight lines within a drift (the kernel's kick-drift splitting), so the time of
impact on the swept path is a root of a quadratic: no shot tunnels through another or through the
plate, whatever the step or the speed.
"""

from __future__ import annotations

import math

import numpy as np

from solver.jit import njit, njit_borrowing

NO_HIT = np.inf
TOUCH_SPEED = 1e-9  # m/s: normal approach below it, at contact, is round-off


@njit
def pair_time_of_impact(dx: float, dy: float, dz: float, ux: float, uy: float, uz: float,
                        contact: float) -> float:
    """First s >= 0 with |d + u s| = contact (d: relative position j - i, u: relative velocity).

    Overlapping or touching pairs collide at once (s = 0) if they approach faster than
    TOUCH_SPEED (a pair left sliding past each other at zero normal speed, up to round-off,
    does not re-trigger); separating pairs never do.
    """
    b = dx * ux + dy * uy + dz * uz
    if b >= 0.0:
        return NO_HIT
    c = dx * dx + dy * dy + dz * dz - contact * contact
    if c <= 0.0:
        return 0.0 if b < -TOUCH_SPEED * contact else NO_HIT
    a = ux * ux + uy * uy + uz * uz
    disc = b * b - a * c
    if disc < 0.0:
        return NO_HIT
    return c / (-b + math.sqrt(disc))  # the smaller root, in the cancellation-free form


@njit
def plate_time_of_impact(z: float, vz: float, radius: float) -> float:
    """First s >= 0 at which a shot centre at height z moving at vz reaches z = radius."""
    if vz >= 0.0:
        return NO_HIT
    gap = z - radius
    if gap <= 0.0:
        return 0.0
    return gap / -vz


@njit_borrowing
def collide(rows: np.ndarray, i: int, j: int, nx: float, ny: float, nz: float,
            mass_i: float, mass_j: float, restitution: float, vx: int = 0) -> None:
    """Normal impulse between smooth spheres i and j; n is the unit line of centres i -> j.

    The velocities are columns vx, vx + 1, vx + 2 of rows i and j (an (n, 3) velocity array,
    or the kernel's state rows). Only the normal component of the relative velocity changes
    (-e times itself); tangential components are untouched. With e = 1 momentum and energy are
    conserved to round-off.
    """
    un = ((rows[j, vx] - rows[i, vx]) * nx + (rows[j, vx + 1] - rows[i, vx + 1]) * ny
          + (rows[j, vx + 2] - rows[i, vx + 2]) * nz)
    if un >= 0.0:
        return
    impulse = -(1.0 + restitution) * un / (1.0 / mass_i + 1.0 / mass_j)
    di = impulse / mass_i
    dj = impulse / mass_j
    rows[i, vx] -= di * nx
    rows[i, vx + 1] -= di * ny
    rows[i, vx + 2] -= di * nz
    rows[j, vx] += dj * nx
    rows[j, vx + 1] += dj * ny
    rows[j, vx + 2] += dj * nz


@njit_borrowing
def fill_cells(pos: np.ndarray, n: int, size_x: float, size_y: float, size_z: float,
               max_cells: int, cell_of: np.ndarray, order: np.ndarray, start: np.ndarray,
               fill: np.ndarray, dims: np.ndarray) -> int:
    """Counting sort of the first n shots into a dense grid of boxes of at least the given sides
    (positions in columns 0-2 of pos: an (n, 3) array, or the kernel's state rows), into arrays
    with room for n shots and max_cells cells, so that the kernel's drift allocates nothing.

    Shot i lies in cell cell_of[i]; the shots of cell c are order[start[c]:start[c + 1]]; dims:
    the cells per axis (fill: room for the sort's running starts). Returns the number of cells.
    The sides grow together when the box would need more than max_cells cells, so memory stays
    O(n) whatever the spread of the shots.
    """
    lo_x, lo_y, lo_z = np.inf, np.inf, np.inf
    hi_x, hi_y, hi_z = -np.inf, -np.inf, -np.inf
    for i in range(n):
        lo_x, hi_x = min(lo_x, pos[i, 0]), max(hi_x, pos[i, 0])
        lo_y, hi_y = min(lo_y, pos[i, 1]), max(hi_y, pos[i, 1])
        lo_z, hi_z = min(lo_z, pos[i, 2]), max(hi_z, pos[i, 2])
    sx, sy, sz = max(size_x, 1e-12), max(size_y, 1e-12), max(size_z, 1e-12)
    while True:
        dims[0] = int((hi_x - lo_x) / sx) + 1
        dims[1] = int((hi_y - lo_y) / sy) + 1
        dims[2] = int((hi_z - lo_z) / sz) + 1
        total = dims[0] * dims[1] * dims[2]
        if total <= max_cells:
            break
        sx, sy, sz = 1.5 * sx, 1.5 * sy, 1.5 * sz
    for c in range(total + 1):
        start[c] = 0
    for i in range(n):
        c = ((int((pos[i, 0] - lo_x) / sx) * dims[1] + int((pos[i, 1] - lo_y) / sy)) * dims[2]
             + int((pos[i, 2] - lo_z) / sz))
        cell_of[i] = c
        start[c + 1] += 1
    for c in range(total):
        start[c + 1] += start[c]
        fill[c] = start[c]
    for i in range(n):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1
    return total


@njit
def cell_candidates(start: np.ndarray, dims: np.ndarray) -> float:
    """About how many pairs a sweep of build_cells' grid tests, each shot against the shots of
    its cell and the cells around (3 per axis that has more than one): the neighbours' count
    times the sum over cells of count^2, halved (each pair once)."""
    neighbours = 1
    for k in range(3):
        neighbours *= min(3, dims[k])
    total = 0.0
    for c in range(start.size - 1):
        count = start[c + 1] - start[c]
        total += count * count
    return 0.5 * neighbours * total
