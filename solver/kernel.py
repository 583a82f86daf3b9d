"""The time loop: kick (drag, gravity, added mass) and event-driven drift (contacts).

Splitting: each step is a kick of the velocities at fixed positions (exponential drag update, so
stiff drag stays stable) and a drift on straight lines during which every contact is found on the
swept path and resolved in time order (event-driven within the step). ``kdk`` is Strang
splitting, half kick - drift - half kick, with consecutive half kicks merged into one (leapfrog):
second order at the cost of one air-velocity lookup per shot-step; ``euler`` is kick - drift,
first order.

Leaving out what a scene does not ask for: ``flow`` (None: still air), ``drag`` (None: no drag),
``contacts`` (None: no shot-shot collisions), ``sizes`` (None: every shot has Params' radius and
mass), ``hist`` and the logs (None: not recorded) are
arguments whose None-ness numba sees at compile time, so each branch they guard is pruned from the
compiled kernel, and each combination is its own cached specialisation. Only drift and run
(with its time loop, steps) write the event logs: every function below them is the same with
and without the logs, and a kernel with logs compiles just those on top of one without.

The kernel is resumable: all of its state lives in arrays, and it returns at a step boundary
when it needs room for more shots or the next chunk of emitted shots, so memory is bounded by the
shots in flight, not by the shots in a run.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import types
from numba.extending import overload

from solver import metrics as M
from solver.contacts import (
    cell_candidates,
    collide,
    fill_cells,
    pair_time_of_impact,
    plate_time_of_impact,
)
from solver.drag import drag_rate, drag_rate_near, relax_factor
from solver.flow import interpolate
from solver.jit import njit, njit_borrowing
from solver.queue import grow, pop, push

# kernel return codes
DONE, TIME_LIMIT, NEED_ROOM, NEED_SHOTS = 0, 1, 2, 3

SPEED_MARGIN = 1.25  # the margin of the velocity bounds (a kick within a drift)
OUTLIER_SIGMAS = 3.0  # shots beyond this many rms from the mean velocity (on an axis) are fast
# every this many steps the shots in flight are re-sorted in memory by where they are (boxes of
# REORDER_BOX_RADII shot radii), so that neighbours in space are near in memory: with 1e5 shots
# in flight (11 MB of state) the contact search otherwise waits on memory at every candidate
REORDER_EVERY = 16
REORDER_BOX_RADII = 16.0
INSERTION_MOVES = 8  # per key, before stable_argsort_into turns from insertion to merging
EVENTS_PER_SHOT_LIMIT = 10000  # per drift: beyond it a contact cluster is collapsing (warned)
MAX_SUBSTEPS = 32  # of path_velocity, per shot and step
NO_AIR = (np.nan, np.nan, np.nan)  # to_instant's air, where it read none
F32_WIDEN = 2.0 ** -22  # sweep_box's widening of a box before it is rounded to float32
F32_FLOOR = 1e-30  # [m], the same where a side is near 0
BOX_MARGIN = 1e-6  # of a shot's radius, added to its swept box: round-off never rejects a pair

Params = namedtuple("Params", [
    "step", "order", "radius", "mass", "half_width", "standoff", "inv_flow_length",
    "centreline_velocity", "gx", "gy", "gz", "restitution", "rest_speed", "max_time",
    "path_error",
])
# path_error [m/s]: the velocity change |a_end - a_start| (t - sync) along a shot's straight
# path above which kdk's two-point (trapezoidal) drag integral is replaced by path_velocity's
# substeps (solver.step.path_error); the plate's stagnation layer, crossed within a step, is
# where it binds
Drag = namedtuple("Drag", ["diameter", "air_density", "air_viscosity", "inertia_factor",
                           "density_ratio"])
# all_pairs_max: up to this many shots in flight every pair is tested, in one tight loop, with
# no bounds and no grid (the cells' sweep costs more per candidate than it saves below it);
# above it, cell_cost: what a candidate of the cells' sweep costs against one pair's box test
# in that loop (each drift takes the cheaper, from the cells' occupancy: cell_candidates)
Contacts = namedtuple("Contacts", ["restitution", "max_cells_per_shot", "all_pairs_max",
                                   "cell_cost"])
# Mixed sizes: the size class of the shot in each state row (it moves with the row), and per
# class the radius, mass and diameter, the class's counters (metrics.SIZE_*) and its impact
# velocity histogram (None without histograms). Params.radius is then the largest radius: the
# contact search's cells and reach are sized by it.
Sizes = namedtuple("Sizes", ["of_row", "radius", "mass", "diameter", "counters", "hist"])

# The shots in flight live in two arrays, a row per shot, because numba reference-counts every
# array argument at every call (about 20 ns an array): eleven arrays made a call cost more than
# a kick. kin (float64) columns: position; drift velocity; the mean acceleration of the last
# kick; the shot's time within the drift; sync, the drift time of its last kick (0, its release
# from the nozzle, or its last contact), from which to_instant rebuilds the instantaneous
# velocity at a contact; and the shot's per-axis bound on |v - c| (c: the velocities' mid-range)
# over the rest of the drift, which sets how far the contact search looks (see drift).
X, Y, Z, VX, VY, VZ, AX, AY, AZ, LOCAL_TIME, SYNC, BX, BY, BZ = range(14)
KIN_COLUMNS = 14
# tag (int64) columns: emission number; resting on the plate; held (WAITING at the nozzle, or
# LEAVING it at drift time SYNC, see release); plate impacts so far; version, bumped at every
# contact (stale events are skipped); fast (its bound exceeds the bulk's on some axis this drift)
SHOT, RESTING, HELD, IMPACTS, VERSION, FAST = range(6)
TAG_COLUMNS = 6
WAITING, LEAVING = 1, 2  # the held column's values
NO_VELOCITIES = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # a pair's, where shot_collision books none
NO_POINT = (0.0, 0.0, 0.0)  # the contact point of a pair shot_collision does not touch
RELEASE = -2  # the partner of a queued event at which a LEAVING shot leaves (-1: the plate)
State = namedtuple("State", ["kin", "tag", "clock"])
# drift's working arrays, made once per kernel.run call with a row (or two) per state row:
# made per drift, their allocations and frees were about a tenth of a 2D reference scene's
# kernel (boxes: the swept boxes; gaps, candidates: schedule's; near, nearby, listed:
# release's and its list; fast: the fast shots' rows; order, spare: stable_argsort_into's;
# held, emitted, waiting: waiting_in_order's; leaving: a RELEASE event's row, for release;
# no_cells, cell_of, start, dims: the every-pair search's one cell; air: the end-of-step kick's;
# pending: the rows leaving the nozzle in flight, not yet past their due time, see drift;
# grid_*: the cells' (fill_cells), room for max_cells_per_shot cells a row; spots: the box
# around the spots waiting at the drift's start, kept for a drift resumed after the queue grew)
Scratch = namedtuple("Scratch", ["boxes", "gaps", "candidates", "near", "nearby", "listed",
                                 "fast", "order", "spare", "held", "emitted", "waiting",
                                 "leaving", "no_cells", "cell_of", "start", "dims", "air",
                                 "pending", "grid_cell_of", "grid_order", "grid_start",
                                 "grid_fill", "grid_dims", "spots"])
# clock slots: time, steps, active shots, next injection row
T, STEP, ACTIVE, NEXT = 0, 1, 2, 3


def fields(value: tuple | None) -> tuple | None:
    """A named tuple as the plain tuple of its fields (None stays None): how run takes its
    named tuples. numba types a call's plain tuple (of scalars, arrays, None) in C and a named
    tuple in Python, about 4 us each, warm or cold: run's five were most of its dispatch."""
    return None if value is None else tuple(value)


def rebuilt(kind, fields):
    """kind(*fields), or None for None: in run, its named tuples from their fields."""
    return None if fields is None else kind(*fields)


@overload(rebuilt)
def _rebuilt(kind, fields):
    # chosen by the fields' type as run compiles: a conditional expression would make the
    # result an Optional, tested at run time, and no None test below could prune a branch
    if isinstance(fields, types.NoneType):
        return lambda kind, fields: None
    return lambda kind, fields: kind(*fields)


def new_state(capacity: int) -> State:
    return State(kin=np.zeros((capacity, KIN_COLUMNS)),
                 tag=np.zeros((capacity, TAG_COLUMNS), dtype=np.int64),
                 clock=np.zeros(4))


def grow_sizes(sizes: Sizes, capacity: int) -> Sizes:
    """A copy of sizes with room for capacity rows (the state's, grown with it)."""
    of_row = np.zeros(capacity, np.int64)
    of_row[:len(sizes.of_row)] = sizes.of_row
    return sizes._replace(of_row=of_row)


@njit
def radius_of(p, sizes, i):
    """The radius of the shot in row i."""
    if sizes is None:
        return p.radius
    return sizes.radius[sizes.of_row[i]]


@njit
def mass_of(p, sizes, i):
    """The mass of the shot in row i."""
    if sizes is None:
        return p.mass
    return sizes.mass[sizes.of_row[i]]


@njit
def contact_of(contact, sizes, i, j):
    """The centres' distance at which the shots in rows i and j touch: r_i + r_j (contact,
    the one size's 2 r, without sizes)."""
    if sizes is None:
        return contact
    return sizes.radius[sizes.of_row[i]] + sizes.radius[sizes.of_row[j]]


@njit
def diameter_of(drag, sizes, i):
    """The drag's diameter of the shot in row i (0 without drag: unused)."""
    if drag is None:
        return 0.0
    if sizes is None:
        return drag.diameter
    return sizes.diameter[sizes.of_row[i]]


def grow_state(state: State, capacity: int) -> State:
    """A copy of state with room for capacity shots."""
    bigger = new_state(capacity)
    n = len(state.kin)
    bigger.kin[:n] = state.kin
    bigger.tag[:n] = state.tag
    bigger.clock[:] = state.clock
    return bigger


@njit(inline="always")
def air_at(x, y, z, p, flow, drag):
    """The air's velocity at (x, y, z) (zero in still air, or where no drag reads it)."""
    fx = 0.0
    fy = 0.0
    fz = 0.0
    if flow is not None and drag is not None:
        if y == 0.0:  # in the plane of a 2D scene: r = |x|, u_x = sign(x) u_r (no sqrt, no
            # division on the chain a kick waits for)
            ur, uz = interpolate(flow, abs(x) * p.inv_flow_length, z * p.inv_flow_length)
            fz = uz * p.centreline_velocity
            if x != 0.0:
                fx = math.copysign(ur * p.centreline_velocity, x)
            return fx, fy, fz
        r = math.sqrt(x * x + y * y)
        ur, uz = interpolate(flow, r * p.inv_flow_length, z * p.inv_flow_length)
        fz = uz * p.centreline_velocity
        if r > 0.0:  # (W_c / r does not wait for the lookup: no division after it)
            scale = ur * (p.centreline_velocity / r)
            fx = scale * x
            fy = scale * y
    return fx, fy, fz


@njit(inline="always")
def slip_and_rate(x, y, z, vx, vy, vz, p, flow, drag, diameter):
    """(w, 1/tau, Re): the air's velocity relative to the shot (of the given diameter), the
    drag's relaxation rate and the particle Reynolds number. Scalars in and out: an inlined
    function with array arguments costs a reference count per call, which in the kick loop
    would cost more than the lookup."""
    fx, fy, fz = air_at(x, y, z, p, flow, drag)
    return slip_and_rate_in(fx, fy, fz, vx, vy, vz, drag, diameter)


@njit(inline="always")
def slip_and_rate_in(fx, fy, fz, vx, vy, vz, drag, diameter):
    """slip_and_rate in the air velocity (fx, fy, fz)."""
    if drag is None:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    wx = fx - vx
    wy = fy - vy
    wz = fz - vz
    slip = math.sqrt(wx * wx + wy * wy + wz * wz)
    reynolds = slip * diameter * (drag.air_density / drag.air_viscosity)  # (as drag_rate's)
    return wx, wy, wz, drag_rate(slip, diameter, drag.air_density, drag.air_viscosity,
                                 drag.inertia_factor, drag.density_ratio), reynolds


@njit(inline="always")
def substep_kicked(x, y, z, vx, vy, vz, h, p, flow, drag, diameter):
    """(velocity after a substep's kick of h at the fixed position (x, y, z), Re at its start):
    drag, gravity, added mass, by the exponential update of drag.relax_factor (stable however
    stiff the drag), at the rate of the substep's first velocity. The velocity changes by a
    thousandth of the slip within a substep, so the rate at the substep's midpoint velocity,
    a second drag law per kick, moved the impact metrics by at most 3e-7 relative (the
    reference scenes and Table 2's worst corner, collisions off), a thousandth of the default
    tolerance, and `peen-doe verify convergence`'s worst corners not at all (0.58 and 0.521 of
    it, at the step rule of then): the air's change along the path, which the substeps are for,
    is in the positions."""
    wx, wy, wz, rate, reynolds = slip_and_rate(x, y, z, vx, vy, vz, p, flow, drag, diameter)
    return kicked_by(wx, wy, wz, rate, reynolds, vx, vy, vz, h, p, drag, diameter, False)


@njit(inline="always")
def kicked_by(wx, wy, wz, rate, reynolds, vx, vy, vz, h, p, drag, diameter, midpoint=True):
    """The kick's update, from the slip w and drag rate at the kick's point; kdk's takes the
    rate at the kick's midpoint velocity (second order), unless midpoint is False."""
    if drag is not None and p.order == 2 and midpoint:  # the rate at the midpoint
        phi = relax_factor(rate, 0.5 * h)
        mx = wx - (wx * rate + p.gx) * phi
        my = wy - (wy * rate + p.gy) * phi
        mz = wz - (wz * rate + p.gz) * phi
        rate = drag_rate_near(mx * mx + my * my + mz * mz, wx * wx + wy * wy + wz * wz, rate,
                              reynolds, diameter, drag.air_density, drag.air_viscosity,
                              drag.inertia_factor, drag.density_ratio)
    phi = relax_factor(rate, h)
    return (vx + (wx * rate + p.gx) * phi, vy + (wy * rate + p.gy) * phi,
            vz + (wz * rate + p.gz) * phi, reynolds)


@njit_borrowing
def kick(kin, tag, n, h, p, flow, drag, counters, sizes, air):
    """The end of a step: kick shots 0..n-1 by what the step still owes each and the next
    step's first (half) kick. air: room for (3, n), the air at each shot.

    Two loops: every shot's air first, then the kicks. A lookup does not wait on anything, but
    a kick is a chain of drag laws that each waits on the last; in one loop each shot's lookup
    waited behind the previous shot's chain, and the kernel ran 4 % slower (2D and 3D, the
    same numbers to the bit; kernel minima of 6 alternating processes). One call covers every
    shot, and the loop bodies touch the arrays themselves: numba reference-counts array
    arguments at every call, inlined or not, which per shot would cost more than the kick.
    """
    for i in range(n):  # (a shot held at the nozzle is looked up too: it is at its exit)
        air[0, i], air[1, i], air[2, i] = air_at(kin[i, X], kin[i, Y], kin[i, Z], p, flow, drag)
    max_reynolds = counters[M.MAX_REYNOLDS]
    for i in range(n):
        if tag[i, HELD]:  # still waiting at the nozzle: it keeps its exit velocity
            continue
        max_reynolds = max(max_reynolds, kick_one(kin, tag, i, h, np.bool_(True), air[0, i],
                                                  air[1, i], air[2, i], p, flow, drag,
                                                  counters, sizes))
    counters[M.MAX_REYNOLDS] = max_reynolds


@njit(inline="always")
def kick_shot(kin, tag, k, length, air, p, flow, drag, counters, sizes):
    """Kick shot k by length mid-step (leaving the nozzle, or after a contact), in the air at
    its position: air, or NO_AIR to read it here. A shot held at the nozzle is not kicked."""
    if tag[k, HELD]:
        return
    fx, fy, fz = air
    if math.isnan(fx):
        fx, fy, fz = air_at(kin[k, X], kin[k, Y], kin[k, Z], p, flow, drag)
    reynolds = kick_one(kin, tag, k, length, np.bool_(False), fx, fy, fz, p, flow, drag,
                        counters, sizes)
    counters[M.MAX_REYNOLDS] = max(counters[M.MAX_REYNOLDS], reynolds)


@njit(inline="always")
def kick_one(kin, tag, i, h, end_of_step, fx, fy, fz, p, flow, drag, counters, sizes):
    """kick's update of shot i, in the air (fx, fy, fz) at its position. Returns the Reynolds
    number at the kick's start. (Inlined into kick and kick_shot's callers, all borrowing: no
    reference counts.)"""
    length = h
    if end_of_step and p.order == 2:
        length = 0.5 * (h - kin[i, SYNC]) + 0.5 * h
    diameter = diameter_of(drag, sizes, i)
    ux, uy, uz = kin[i, VX], kin[i, VY], kin[i, VZ]  # the velocity the kick starts from
    wx, wy, wz, rate, reynolds = slip_and_rate_in(fx, fy, fz, ux, uy, uz, drag, diameter)
    if end_of_step and p.order == 2 and not tag[i, RESTING]:  # (in free flight: a resting
        # shot's normal force comes after the kick, below)
        m = substeps(wx * rate + p.gx - kin[i, AX], wy * rate + p.gy - kin[i, AY],
                     wz * rate + p.gz - kin[i, AZ], h - kin[i, SYNC], p.path_error)
        if m > 1:  # the step's own part along the path, then the next step's half kick
            ux, uy, uz = path_velocity(kin, i, h, h, m, p, flow, drag, counters, sizes)
            length = 0.5 * h
            wx, wy, wz, rate, reynolds = slip_and_rate_in(fx, fy, fz, ux, uy, uz, drag,
                                                          diameter)  # (the same air)
    vx, vy, vz, reynolds = kicked_by(wx, wy, wz, rate, reynolds, ux, uy, uz, length, p,
                                     drag, diameter)
    if tag[i, RESTING]:
        if vz > 0.0:  # the air lifts it off the plate
            tag[i, RESTING] = 0
        else:  # the plate's normal force
            vz = 0.0
    kin[i, AX] = (vx - ux) / length
    kin[i, AY] = (vy - uy) / length
    kin[i, AZ] = (vz - uz) / length
    kin[i, VX] = vx
    kin[i, VY] = vy
    kin[i, VZ] = vz
    if end_of_step:
        kin[i, SYNC] = 0.0
    return reynolds


@njit_borrowing
def to_instant(kin, tag, k, t, h, p, flow, drag, counters, sizes):
    """Drift velocity -> instantaneous velocity of shot k at drift time t (it is there).

    The drift velocity is the velocity at the shot's last sync point plus a kick of
    w (h - sync), w = 1/2 (kdk) or 1 (euler). kdk integrates from the sync point to t by the
    trapezoidal rule between the acceleration there and at the contact point, or, where the
    acceleration changes along the path by more than p.path_error (the plate's stagnation
    layer, crossed within a step), by path_velocity's substeps; a shot resting on the plate,
    held by the normal force that the kicks apply, keeps the trapezoid. Euler: the
    acceleration at the sync point, first order.

    Returns the air's velocity at the shot's position if it read it (kdk, some time lived),
    else NO_AIR: from_instant's kick after the contact, at the same point, reuses it.
    """
    w = 0.5 if p.order == 2 else 1.0
    sync = kin[k, SYNC]
    lived = t - sync
    vx = kin[k, VX] - kin[k, AX] * w * (h - sync)  # the velocity at the sync point
    vy = kin[k, VY] - kin[k, AY] * w * (h - sync)
    vz = kin[k, VZ] - kin[k, AZ] * w * (h - sync)
    ax, ay, az = kin[k, AX], kin[k, AY], kin[k, AZ]
    air = NO_AIR
    if p.order == 2 and lived > 0.0:
        px, py, pz = vx + ax * lived, vy + ay * lived, vz + az * lived  # predictor
        air = air_at(kin[k, X], kin[k, Y], kin[k, Z], p, flow, drag)
        wx, wy, wz, rate, reynolds = slip_and_rate_in(air[0], air[1], air[2], px, py, pz, drag,
                                                      diameter_of(drag, sizes, k))
        counters[M.MAX_REYNOLDS] = max(counters[M.MAX_REYNOLDS], reynolds)
        m = substeps(wx * rate + p.gx - ax, wy * rate + p.gy - ay, wz * rate + p.gz - az, lived,
                     p.path_error)
        if m > 1 and not tag[k, RESTING]:
            kin[k, VX], kin[k, VY], kin[k, VZ] = path_velocity(kin, k, t, h, m, p, flow, drag,
                                                               counters, sizes)
            return air
        ax = 0.5 * (ax + wx * rate + p.gx)
        ay = 0.5 * (ay + wy * rate + p.gy)
        az = 0.5 * (az + wz * rate + p.gz)
    kin[k, VX] = vx + ax * lived
    kin[k, VY] = vy + ay * lived
    kin[k, VZ] = vz + az * lived
    return air


@njit(inline="always")
def substeps(dax, day, daz, lived, path_error):
    """How many substeps path_velocity takes where the acceleration changes by (dax, day, daz)
    between a path's ends, lived apart: one (kdk's trapezoid) while the change is below
    path_error, else 1 + sqrt(change / path_error), up to MAX_SUBSTEPS: the midpoint rule's
    error on a smooth change falls as 1/m^2, so the substeps it needs grow as the square root
    of the change (one per path_error of it gave errors of the same size, with more lookups)."""
    change = math.sqrt(dax * dax + day * day + daz * daz) * lived
    if not change > path_error:
        return 1
    return min(MAX_SUBSTEPS, int(math.sqrt(change / path_error)) + 1)


@njit_borrowing
def path_velocity(kin, k, t, h, m, p, flow, drag, counters, sizes):
    """The instantaneous velocity of shot k (at its position at drift time t), integrated from
    its sync point to t by m exponential kicks, each at its substep's midpoint on the straight
    path (kdk: the drift velocity holds half of the step's kick from the sync point)."""
    sync = kin[k, SYNC]
    vx = kin[k, VX] - kin[k, AX] * 0.5 * (h - sync)  # the velocity at the sync point
    vy = kin[k, VY] - kin[k, AY] * 0.5 * (h - sync)
    vz = kin[k, VZ] - kin[k, AZ] * 0.5 * (h - sync)
    piece = (t - sync) / m
    diameter = diameter_of(drag, sizes, k)
    max_reynolds = counters[M.MAX_REYNOLDS]
    for q in range(m):
        back = t - sync - (q + 0.5) * piece  # the substep's midpoint, this long before t
        vx, vy, vz, reynolds = substep_kicked(kin[k, X] - kin[k, VX] * back,
                                              kin[k, Y] - kin[k, VY] * back,
                                              kin[k, Z] - kin[k, VZ] * back, vx, vy, vz,
                                              piece, p, flow, drag, diameter)
        max_reynolds = max(max_reynolds, reynolds)
    counters[M.MAX_REYNOLDS] = max_reynolds
    return vx, vy, vz


@njit_borrowing
def from_instant(kin, tag, k, t, h, p, flow, drag, counters, sizes, air):
    """Instantaneous velocity after a contact at t -> drift velocity for the rest of the step:
    the kick of the remaining time at the contact point, so a contact costs no order. air: the
    air's velocity there, as to_instant returns it (NO_AIR: not read yet; the plate's contact
    moves the shot onto the plate exactly, by round-off, so its air is the same)."""
    kin[k, SYNC] = t
    if h > t:
        kick_shot(kin, tag, k, (0.5 if p.order == 2 else 1.0) * (h - t), air, p, flow, drag,
                  counters, sizes)


@njit(inline="always")
def advance(kin, i, t):
    """Move shot i on its straight path to time t of the drift (no-op if it is already there)."""
    dt = t - kin[i, LOCAL_TIME]
    if dt > 0.0:
        kin[i, X] += kin[i, VX] * dt
        kin[i, Y] += kin[i, VY] * dt
        kin[i, Z] += kin[i, VZ] * dt
        kin[i, LOCAL_TIME] = t


@njit(inline="always")
def on_parabola(kin, i, t, h, p):
    """Where shot i is at drift time t on the parabola its kick implies, not on the straight
    chord it drifts along: the positions a contact reports. kdk's drift from the sync point s
    at v_s + a (h - s) / 2 leaves the parabola x_s + v_s (t - s) + a (t - s)^2 / 2 by
    a (t - s)(h - t) / 2 mid-step, a second-order error in where the shot meets the plate or
    another shot, now third order; the shots still move on the chords, so every contact stays
    exact (PHYSICS.md, "Time integration"). Euler's drift reports its chord."""
    if p.order != 2:
        return kin[i, X], kin[i, Y], kin[i, Z]
    q = 0.5 * (t - kin[i, SYNC]) * (h - t)
    return kin[i, X] - q * kin[i, AX], kin[i, Y] - q * kin[i, AY], kin[i, Z] - q * kin[i, AZ]


@njit(inline="always")
def sweep_box(kin, boxes, k, h, radius):
    """Column k of boxes (float32, each side rounded outwards): the box that shot k's sphere
    (of the given radius) sweeps on its straight path over the rest of the drift, (x_lo, x_hi,
    y_lo, y_hi, z_lo, z_hi); empty for a shot out of the drift's searches (its time at h). Two
    shots can only touch within the drift if their boxes overlap, so this one comparison per
    axis rejects most pairs before pair_hit (a rejected pair is never tested exactly; a box is
    made again whenever its shot's path changes: a contact, leaving the nozzle). Single
    precision halves what the every-pair scan after a contact reads, which bounds its speed."""
    span = h - kin[k, LOCAL_TIME]
    if span <= 0.0:
        for c in range(3):
            boxes[2 * c, k] = np.inf
            boxes[2 * c + 1, k] = -np.inf
        return
    reach = radius * (1.0 + BOX_MARGIN)
    for c in range(3):
        start = kin[k, X + c]
        end = start + kin[k, VX + c] * span
        lo = min(start, end) - reach
        hi = max(start, end) + reach
        # in single precision, widened by more than its rounding (half an ulp: 2^-24 of the
        # value, and at most 1e-45 where it is subnormal): the box only grows
        boxes[2 * c, k] = lo - (abs(lo) * F32_WIDEN + F32_FLOOR)
        boxes[2 * c + 1, k] = hi + (abs(hi) * F32_WIDEN + F32_FLOOR)


@njit(inline="always")
def box_gap(boxes, box, j):
    """The largest of the six per-axis gaps between shot j's swept box (boxes' column j) and
    box: positive where they are apart."""
    return max(boxes[0, j] - box[1], box[0] - boxes[1, j], boxes[2, j] - box[3],
               box[2] - boxes[3, j], boxes[4, j] - box[5], box[4] - boxes[5, j])


@njit(inline="always")
def boxes_apart(boxes, box, j):
    """Whether shot j's swept box and box are apart on some axis: one branch on the axes'
    largest gap (a branch per axis mispredicts on most pairs, and ran the 3D reference scene's
    kernel 1.6x slower)."""
    return box_gap(boxes, box, j) > 0.0


@njit(inline="always")
def off_box(boxes, j, spot):
    """Whether the sphere spot = (x, y, z, radius) lies clear of shot j's swept box: then
    shot j cannot touch it within the rest of the drift (the sphere's box and j's are apart)."""
    x, y, z, radius = spot
    return boxes_apart(boxes, (x - radius, x + radius, y - radius, y + radius, z - radius,
                               z + radius), j)


@njit(inline="always")
def beyond_edge(x, y, p):
    """Whether (x, y) lies beyond the plate's edge: a shot there has left the scene, and one
    reaching z = d/2 there passes the plate instead of hitting it."""
    return x * x + y * y > p.half_width * p.half_width


@njit(inline="always")
def cell_coords(c, dims):
    """(cx, cy, cz) of cell c in the grid."""
    return c // (dims[2] * dims[1]), (c // dims[2]) % dims[1], c % dims[2]


@njit(inline="always")
def neighbour_cells(c, dims, mx, my, mz):
    """Index ranges (x0, x1, y0, y1, z0, z1) of the cells within (mx, my, mz) cells of cell c."""
    cx, cy, cz = cell_coords(c, dims)
    return (max(cx - mx, 0), min(cx + mx + 1, dims[0]), max(cy - my, 0),
            min(cy + my + 1, dims[1]), max(cz - mz, 0), min(cz + mz + 1, dims[2]))


@njit(inline="always")
def reach_cells(bound, fast_bound, span, side, radius):
    """How many cells a fast shot's search must reach on one axis: its pairs with any shot,
    whose bound is at most fast_bound, start within 2r + (bound + fast_bound) span."""
    return max(1, int(math.ceil((2.0 * radius + (bound + fast_bound) * span) / side)))


@njit(inline="always")
def pair_hit(xi, yi, zi, vxi, vyi, vzi, ti0, xj, yj, zj, vxj, vyj, vzj, tj0, contact, h):
    """Drift time at which shots i and j (at their positions at drift times ti0, tj0) touch
    before h; inf if they do not. Scalars only, so the search loops can inline it for free."""
    t0 = max(ti0, tj0)  # both extrapolated to t0
    ti = t0 - ti0
    tj = t0 - tj0
    dx = (xj + vxj * tj) - (xi + vxi * ti)
    dy = (yj + vyj * tj) - (yi + vyi * ti)
    dz = (zj + vzj * tj) - (zi + vzi * ti)
    ux = vxj - vxi
    uy = vyj - vyi
    uz = vzj - vzi
    span = h - t0  # most candidates are too far apart on some axis to close the gap by h
    if (abs(dz) > contact + abs(uz) * span or abs(dx) > contact + abs(ux) * span
            or abs(dy) > contact + abs(uy) * span):
        return np.inf
    return t0 + pair_time_of_impact(dx, dy, dz, ux, uy, uz, contact)


@njit(inline="always")
def queued_order(kin, tag, i, j):
    """(i, j) in the order their contact is queued: a shot leaving the nozzle within the drift
    (LEAVING, in flight from its due time) first, and of two the later to leave, as the search
    at its leaving queued it when a RELEASE event stood for it (the same numbers to the bit)."""
    if tag[j, HELD] == LEAVING and (tag[i, HELD] != LEAVING or kin[j, SYNC] > kin[i, SYNC]):
        return j, i
    return i, j


@njit(inline="always")
def queue_pair(kin, tag, i, j, contact, sizes, h, times, ints, size):
    """Queue the contact of shots i and j, if they meet within the drift."""
    hit = pair_hit(kin[i, X], kin[i, Y], kin[i, Z], kin[i, VX], kin[i, VY], kin[i, VZ],
                   kin[i, LOCAL_TIME],
                   kin[j, X], kin[j, Y], kin[j, Z], kin[j, VX], kin[j, VY], kin[j, VZ],
                   kin[j, LOCAL_TIME], contact_of(contact, sizes, i, j), h)
    if hit < h:
        push(times, ints, size, hit, i, j, tag[i, VERSION], tag[j, VERSION])


@njit_borrowing
def schedule(kin, tag, first, last, h, p, contacts, cells, boxes, gaps, candidates, queue,
             later_only, fast, n_fast, grid, sizes):
    """Queue the next plate contact of shots first..last-1, and their contacts with other shots,
    within the drift. later_only: the initial pass, which queues each pair once. gaps,
    candidates: room for a box gap and a row per shot.

    Bulk shots look one cell around; a fast shot looks as far as its bound and the fastest
    shot's need, so it finds every partner it can meet, and its pairs are its own to queue. A
    bulk shot rescheduled after a contact checks the fast ones too: from their list, or, once
    the list is longer than the cells a fast partner could come from, in those cells.
    """
    cell_of, order, start, dims = cells
    times, ints, size = queue
    span, side_x, side_y, side_z, fast_x, fast_y, fast_z, bulk_x, bulk_y, bulk_z = grid
    contact = 2.0 * p.radius
    # the every-pair search's first pass: in the order of the boxes' x_lo (drift sorts the one
    # cell by it), each shot meets its partners in that order up to the first whose box starts
    # beyond its own, and no further
    sweep = contacts is not None and later_only and side_x == np.inf
    for place in range(first, last):
        i = order[place] if sweep else place
        ti0 = kin[i, LOCAL_TIME]
        if ti0 >= h:  # waiting at the nozzle through this step: no events, but its leaving
            if tag[i, HELD] == LEAVING:
                push(times, ints, size, kin[i, SYNC], i, RELEASE, tag[i, VERSION], 0)
            continue
        s_plate = plate_time_of_impact(kin[i, Z], kin[i, VZ], radius_of(p, sizes, i))
        if ti0 + s_plate < h and not beyond_edge(kin[i, X] + kin[i, VX] * s_plate,
                                                 kin[i, Y] + kin[i, VY] * s_plate, p):
            push(times, ints, size, ti0 + s_plate, i, -1, tag[i, VERSION], 0)
        if contacts is None:
            continue
        box = (boxes[0, i], boxes[1, i], boxes[2, i], boxes[3, i], boxes[4, i], boxes[5, i])
        if sweep:  # all pairs (few shots in flight), each once at the start
            meeting = 0
            for later in range(place + 1, order.size):
                j = order[later]
                if boxes[0, j] > box[1]:
                    break  # its box starts beyond i's on x, and so do all after it
                candidates[meeting] = j  # (as below: without a branch on the boxes)
                meeting += box_gap(boxes, box, j) <= 0.0
            for q in range(meeting):
                j = candidates[q]
                if kin[j, LOCAL_TIME] < h:  # (the lower row as i, as a sweep in the rows'
                    # order books a pair: the same i and j)
                    a, b = queued_order(kin, tag, min(i, j), max(i, j))
                    queue_pair(kin, tag, a, b, contact, sizes, h, times, ints, size)
            continue
        if side_x == np.inf:  # all pairs, after a contact: its own loops, like the fast list's
            # below (one loop for both, choosing its candidates per pair, ran the 2D kernel
            # 2 % and the 3D one 4 % slower). Every gap first, in a loop without branches that
            # LLVM vectorises, then the few that meet
            for j in range(order.size):
                gaps[j] = box_gap(boxes, box, j)
            meeting = 0
            for j in range(order.size):  # the rows whose boxes meet i's, without a branch: a
                # branch on each mispredicts at every one that meets
                candidates[meeting] = j
                meeting += gaps[j] <= 0.0
            for q in range(meeting):
                j = candidates[q]
                if not (j == i or kin[j, LOCAL_TIME] >= h):
                    a, b = queued_order(kin, tag, i, j)
                    queue_pair(kin, tag, a, b, contact, sizes, h, times, ints, size)
            continue
        i_fast = tag[i, FAST]
        mx, my, mz = 1, 1, 1  # how many cells around the search looks, per axis
        fast_in_cells = False  # (a bulk shot's fast partners come from the cells)
        if i_fast:
            mx = reach_cells(kin[i, BX], fast_x, span, side_x, p.radius)
            my = reach_cells(kin[i, BY], fast_y, span, side_y, p.radius)
            mz = reach_cells(kin[i, BZ], fast_z, span, side_z, p.radius)
        elif not later_only and n_fast > 0:
            fx = reach_cells(bulk_x, fast_x, span, side_x, p.radius)
            fy = reach_cells(bulk_y, fast_y, span, side_y, p.radius)
            fz = reach_cells(bulk_z, fast_z, span, side_z, p.radius)
            fast_in_cells = n_fast > (2 * fx + 1) * (2 * fy + 1) * (2 * fz + 1)
            if fast_in_cells:
                mx, my, mz = fx, fy, fz
            else:
                for q in range(n_fast):
                    j = fast[q]
                    if not (boxes_apart(boxes, box, j) or j == i or kin[j, LOCAL_TIME] >= h):
                        queue_pair(kin, tag, i, j, contact, sizes, h, times, ints, size)
        cx, cy, cz = cell_coords(cell_of[i], dims)
        x0, x1, y0, y1, z0, z1 = neighbour_cells(cell_of[i], dims, mx, my, mz)
        for ax in range(x0, x1):
            for ay in range(y0, y1):
                for az in range(z0, z1):
                    cell = (ax * dims[1] + ay) * dims[2] + az
                    close = abs(ax - cx) <= 1 and abs(ay - cy) <= 1 and abs(az - cz) <= 1
                    for k in range(start[cell], start[cell + 1]):
                        j = order[k]
                        if j == i or kin[j, LOCAL_TIME] >= h:
                            continue
                        if not i_fast and not (fast_in_cells if tag[j, FAST] else close):
                            continue  # a fast shot queues its own pairs with bulk shots
                        if later_only and j < i and tag[j, FAST] == i_fast:
                            continue  # queued from j's side
                        if not boxes_apart(boxes, box, j):
                            queue_pair(kin, tag, i, j, contact, sizes, h, times, ints, size)


@njit_borrowing
def plate_impact(kin, tag, i, p, counters, hist, ranges, sizes):
    """Shot i reaches the plate (at its drift time kin[i, LOCAL_TIME], after to_instant):
    restitution, or rest below the rebound speed. Returns what an impact log keeps: whether it
    was an impact (a touch is not), where (x, y on the parabola: on_parabola), the normal
    velocity just before, the incident and absorbed energies, whether it was the shot's first
    and whether it rests now (drift logs it: the function is the same with and without the
    log)."""
    x, y, _ = on_parabola(kin, i, kin[i, LOCAL_TIME], p.step, p)
    kin[i, Z] = radius_of(p, sizes, i)  # on the plate exactly: no centre below d/2 beyond round-off
    mass = mass_of(p, sizes, i)
    vz = kin[i, VZ]
    tag[i, VERSION] += 1
    if vz >= 0.0:  # the straight drift dipped to the plate, the shot itself is already rising:
        kin[i, VZ] = 0.0  # a touch, not an impact; it lifts off at the next kick
        tag[i, RESTING] = 1
        return False, x, y, vz, 0.0, 0.0, False, True
    first = tag[i, IMPACTS] == 0
    rebound = -p.restitution * vz
    rests = rebound < p.rest_speed
    if rests:  # the rest of the bounce series: all normal energy, counted as one contact
        absorbed = 0.5 * mass * vz * vz
        kin[i, VZ] = 0.0
        tag[i, RESTING] = 1
    else:
        absorbed = 0.5 * mass * vz * vz * (1.0 - p.restitution * p.restitution)
        kin[i, VZ] = rebound
    incident = M.record_impact(counters, hist, ranges, x, kin[i, VX], kin[i, VY], vz, mass,
                               absorbed, first, rests)
    if sizes is not None:
        M.record_size_impact(sizes.counters, sizes.hist, ranges, sizes.of_row[i], vz, incident,
                             absorbed, first)
    tag[i, IMPACTS] += 1
    return True, x, y, vz, incident, absorbed, first, rests


@njit_borrowing
def shot_collision(kin, tag, i, j, t, h, p, flow, drag, contacts, counters, hist, ranges, sizes):
    """Shots i and j touch at drift time t (both are there): a collision, or a sustained contact.

    A collision exchanges the normal impulse on the instantaneous velocities and is booked.
    Shots meeting slower than the rebound threshold (resting against each other, or pressed
    together only by this step's kick) are in sustained contact: the approaching normal part of
    their drift velocities is removed, which, unlike a bounce, cannot re-trigger at the same
    instant; these are counted apart, as the plate's resting contacts are.

    A shot past the plate's edge has left the scene (the step's end removes it): it meets
    nothing, and waits where it is until then.

    Returns what a collision log keeps: whether it was a collision, the contact point (midway
    between the centres on their parabolas: on_parabola), and the pair's instantaneous
    velocities just before and just after it (drift logs it: the function is the same with and
    without the log).
    """
    if beyond_edge(kin[i, X], kin[i, Y], p) or beyond_edge(kin[j, X], kin[j, Y], p):
        for k in (i, j):
            if beyond_edge(kin[k, X], kin[k, Y], p):
                kin[k, LOCAL_TIME] = h  # no more events this step (as a shot held at the nozzle)
            tag[k, VERSION] += 1  # the other one's queued events are re-found by schedule
        return False, NO_POINT, NO_VELOCITIES, NO_VELOCITIES
    dx = kin[j, X] - kin[i, X]
    dy = kin[j, Y] - kin[i, Y]
    dz = kin[j, Z] - kin[i, Z]
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist == 0.0:  # coincident centres: no line of centres, nothing to exchange
        return False, NO_POINT, NO_VELOCITIES, NO_VELOCITIES
    nx, ny, nz = dx / dist, dy / dist, dz / dist
    air_i = to_instant(kin, tag, i, t, h, p, flow, drag, counters, sizes)
    air_j = to_instant(kin, tag, j, t, h, p, flow, drag, counters, sizes)
    xi, yi, zi = on_parabola(kin, i, t, h, p)  # (before from_instant moves the sync points)
    xj, yj, zj = on_parabola(kin, j, t, h, p)
    at = (0.5 * (xi + xj), 0.5 * (yi + yj), 0.5 * (zi + zj))
    vxi, vyi, vzi = kin[i, VX], kin[i, VY], kin[i, VZ]
    vxj, vyj, vzj = kin[j, VX], kin[j, VY], kin[j, VZ]
    approach = (vxi - vxj) * nx + (vyi - vyj) * ny + (vzi - vzj) * nz
    bounce = approach >= p.rest_speed
    before = (vxi, vyi, vzi, vxj, vyj, vzj)
    after = NO_VELOCITIES
    if bounce:
        collide(kin, i, j, nx, ny, nz, mass_of(p, sizes, i), mass_of(p, sizes, j),
                contacts.restitution, VX)
        M.record_collision(counters, hist, ranges, at[0], at[2], vzi, vzj)
        after = (kin[i, VX], kin[i, VY], kin[i, VZ], kin[j, VX], kin[j, VY], kin[j, VZ])
    from_instant(kin, tag, i, t, h, p, flow, drag, counters, sizes, air_i)
    from_instant(kin, tag, j, t, h, p, flow, drag, counters, sizes, air_j)
    if not bounce:
        collide(kin, i, j, nx, ny, nz, mass_of(p, sizes, i), mass_of(p, sizes, j), 0.0, VX)
        counters[M.SLOW_CONTACTS] += 1.0
    for k in (i, j):
        if kin[k, VZ] != 0.0:
            tag[k, RESTING] = 0
        tag[k, VERSION] += 1
    return bounce, at, before, after


@njit_borrowing
def release(kin, tag, n, h, p, flow, drag, contacts, cells, boxes, fast, n_fast, grid, centre,
            counters, sizes, waiting, nearby, count_nearby, near, in_flight):
    """Let the shots waiting at the nozzle leave, each once its exit spot is clear.

    A shot is due at its emission time; if a shot already in flight (or one emitted before it)
    still covers its exit position, it waits there until that shot has moved on: a nozzle does
    not place a shot on top of another. Shots on overlapping spots leave in emission order, and
    once one has to wait past the step's end, the later ones wait too (so a queue costs
    O(queue) per step, not a neighbour search each), and all try again next step. Leaving, a
    shot gets the (half) kick for the part of the step it lives.

    The clear spot is foreseen at the drift's start from straight paths, which a contact before
    the due time may bend back onto it: a shot due within the drift is LEAVING, out of every
    search until its queued RELEASE event, at which release looks again with the paths as they
    are then, and lets it leave, or makes it wait on. waiting: the rows to try, in emission
    order (the drift's start: every waiting shot; a RELEASE event: its shot). in_flight (the
    every-pair search, at the drift's start): a LEAVING shot is in the searches from its due
    time instead, and drift stands in for the event: a path only changes at a contact, so drift
    tests each path a contact changes before a LEAVING shot's due time against its spot
    (on_spot, release's own test), and only if one covers it do the LEAVING shots go back to
    RELEASE events. So a shot that leaves as foreseen, nearly every one, costs no event, no
    second look and no search of its own (the 2D reference scene's 249 events of 250 shots).

    The shots that may cover a spot are the held ones (at their own spots, or leaving onto
    them) and those in flight whose swept box (kernel.sweep_box, current for every shot) comes
    within a shot's radius of it: in the every-pair search, each spot's own from nearby[:
    count_nearby], the shots near any spot waiting at the drift's start (few: the spots are at
    the nozzle; drift keeps the list, see near_spots); in the cells', those of the cells a shot
    could reach the spot from (many spots, all over a scene of injected shots). near: room for
    2 n rows, so that a call allocates nothing.

    Those of the waiting shots not HELD any more have left (drift logs their paths' first rows:
    the function is the same with and without the log).
    """
    if waiting.size == 0:  # most steps
        return
    cell_of, order, start, dims = cells
    span, side_x, side_y, side_z, fast_x, fast_y, fast_z, bulk_x, bulk_y, bulk_z = grid
    c_x, c_y, c_z = centre
    contact = 2.0 * p.radius
    every_pair = side_x == np.inf
    # a waiting shot stands still, so a shot reaches its spot at up to |c| + its bound: the
    # cells a bulk shot may come from, and a fast one
    bx = reach_cells(abs(c_x), bulk_x, span, side_x, p.radius)
    by = reach_cells(abs(c_y), bulk_y, span, side_y, p.radius)
    bz = reach_cells(abs(c_z), bulk_z, span, side_z, p.radius)
    fx = reach_cells(abs(c_x), fast_x, span, side_x, p.radius)
    fy = reach_cells(abs(c_y), fast_y, span, side_y, p.radius)
    fz = reach_cells(abs(c_z), fast_z, span, side_z, p.radius)
    fast_in_cells = n_fast > (2 * fx + 1) * (2 * fy + 1) * (2 * fz + 1)
    mx, my, mz = (max(bx, fx), max(by, fy), max(bz, fz)) if fast_in_cells else (bx, by, bz)
    blocked = False
    for i in waiting:
        if blocked:  # an earlier shot waits past this step: so does this one
            kin[i, LOCAL_TIME] = h
            counters[M.WAITED] += 1.0
            continue
        due = exit_time(kin, tag, i)
        if contacts is not None:
            count = 0
            spot = (kin[i, X], kin[i, Y], kin[i, Z], radius_of(p, sizes, i))
            for q in range(count_nearby if every_pair else 0):
                j = nearby[q]
                if j != i and (tag[j, HELD] or not off_box(boxes, j, spot)):
                    near[count] = j
                    count += 1
            if not every_pair:  # bulk shots within reach, fast ones (listed or in the cells)
                cx, cy, cz = cell_coords(cell_of[i], dims)
                x0, x1, y0, y1, z0, z1 = neighbour_cells(cell_of[i], dims, mx, my, mz)
                for ax in range(x0, x1):
                    for ay in range(y0, y1):
                        for az in range(z0, z1):
                            cell = (ax * dims[1] + ay) * dims[2] + az
                            close = (abs(ax - cx) <= bx and abs(ay - cy) <= by
                                     and abs(az - cz) <= bz)
                            for k in range(start[cell], start[cell + 1]):
                                j = order[k]
                                if (j != i and (fast_in_cells if tag[j, FAST] else close)
                                        and (tag[j, HELD] or not off_box(boxes, j, spot))):
                                    near[count] = j
                                    count += 1
                for q in range(0 if fast_in_cells else n_fast):
                    j = fast[q]
                    if j != i and (tag[j, HELD] or not off_box(boxes, j, spot)):
                        near[count] = j
                        count += 1
            moved = True
            while moved and due < h:  # until no neighbour covers the spot at the due time
                moved = False
                for k in range(count):
                    j = near[k]
                    if tag[j, HELD] and tag[j, SHOT] > tag[i, SHOT]:
                        continue  # later shots wait for earlier ones
                    dx, dy, dz, gap, covers, tj0 = on_spot(kin, tag, i, j, due, contact, sizes)
                    if not covers:
                        continue
                    if tj0 > due:  # j waits on an overlapping spot: i leaves after it if
                        if tag[j, SHOT] < tag[i, SHOT]:  # j is earlier (the spots' order,
                            due = tj0  # the same whichever search listed j)
                            moved = True
                        continue
                    a = kin[j, VX] ** 2 + kin[j, VY] ** 2 + kin[j, VZ] ** 2
                    b = dx * kin[j, VX] + dy * kin[j, VY] + dz * kin[j, VZ]
                    if a == 0.0:
                        due = h  # a shot at rest on the exit: wait a step
                    else:  # the later root: when j leaves the spot
                        due += (-b + math.sqrt(b * b - a * gap)) / a
                    moved = True
        if tag[i, HELD] == LEAVING:  # its RELEASE event
            if due == kin[i, SYNC]:  # still clear: it leaves (it had its kick)
                tag[i, HELD] = 0
                kin[i, LOCAL_TIME] = due
                continue
            wait_again(kin, tag, i, h, p)  # a neighbour's contact put it on the spot
        if due >= h:
            kin[i, LOCAL_TIME] = h  # no events this step; try again at the next one
            counters[M.WAITED] += 1.0
            blocked = True
            continue
        tag[i, HELD] = 0
        kin[i, LOCAL_TIME] = due
        kin[i, SYNC] = due
        kick_shot(kin, tag, i, (0.5 if p.order == 2 else 1.0) * (h - due), NO_AIR, p, flow,
                  drag, counters, sizes)
        if contacts is not None and due > 0.0:  # contacts before due may cover its spot
            tag[i, HELD] = LEAVING
            if in_flight:  # in the searches from due (drift checks the paths changed before)
                sweep_box(kin, boxes, i, h, radius_of(p, sizes, i))
            else:
                kin[i, LOCAL_TIME] = h  # (schedule queues its RELEASE at due)
        elif contacts is not None:  # in flight from the drift's start: the later spots' searches
            sweep_box(kin, boxes, i, h, radius_of(p, sizes, i))  # see it by its box


@njit_borrowing
def waiting_in_order(tag, n, held, emitted, order, spare, waiting):
    """How many shots wait at the nozzle; their rows, in emission order, in waiting[:count]
    (held, emitted, order, spare: room for the sort's rows and keys)."""
    count = 0
    for i in range(n):
        if tag[i, HELD]:
            held[count] = i
            emitted[count] = tag[i, SHOT]
            count += 1
    stable_argsort_into(emitted[:count], order, spare)
    for k in range(count):
        waiting[k] = held[order[k]]
    return count


@njit(inline="always")
def exit_time(kin, tag, j):
    """The drift time from which shot j is where release's search finds it: the due time of a
    LEAVING shot, else its own time (h for one waiting through the step)."""
    return kin[j, SYNC] if tag[j, HELD] == LEAVING else kin[j, LOCAL_TIME]


@njit(inline="always")
def on_spot(kin, tag, i, j, due, contact, sizes):
    """Shot j, on its path, against shot i's exit spot at drift time due: (dx, dy, dz) from the
    spot to j's centre, the gap |d|^2 - (r_i + r_j)^2, whether j covers the spot there (beyond
    round-off) and j's exit time (release's test, and drift's of a path changed before due)."""
    tj0 = exit_time(kin, tag, j)
    tj = max(due - tj0, 0.0)  # (one leaving after due waits on its spot)
    dx = kin[j, X] + kin[j, VX] * tj - kin[i, X]
    dy = kin[j, Y] + kin[j, VY] * tj - kin[i, Y]
    dz = kin[j, Z] + kin[j, VZ] * tj - kin[i, Z]
    touch = contact_of(contact, sizes, i, j)
    gap = dx * dx + dy * dy + dz * dz - touch * touch
    return dx, dy, dz, gap, not gap >= -1e-9 * touch * touch, tj0


@njit_borrowing
def pending_by_due(kin, tag, waiting, h, pending):
    """The rows of these shots that release let leave in flight (LEAVING, in the searches from
    their due time), in pending[:count] by due time (emission order among equal ones): the
    order their RELEASE events would have come in. Returns the count."""
    count = 0
    for i in waiting:
        if tag[i, HELD] == LEAVING and kin[i, LOCAL_TIME] < h:
            k = count
            while k > 0 and kin[pending[k - 1], SYNC] > kin[i, SYNC]:
                pending[k] = pending[k - 1]
                k -= 1
            pending[k] = i
            count += 1
    return count


@njit_borrowing
def covers_pending(kin, tag, k, pending, first, last, contact, sizes):
    """Whether shot k, on the path it has now, covers the exit spot of one of the pending
    shots pending[first:last] at that shot's due time."""
    for q in range(first, last):
        i = pending[q]
        if on_spot(kin, tag, i, k, kin[i, SYNC], contact, sizes)[4]:
            return True
    return False


@njit(inline="always")
def spots_box(kin, waiting, radius):
    """The box around the exit spots of these shots (empty: none)."""
    x_lo, y_lo, z_lo = np.inf, np.inf, np.inf
    x_hi, y_hi, z_hi = -np.inf, -np.inf, -np.inf
    for i in waiting:
        x_lo, x_hi = min(x_lo, kin[i, X] - radius), max(x_hi, kin[i, X] + radius)
        y_lo, y_hi = min(y_lo, kin[i, Y] - radius), max(y_hi, kin[i, Y] + radius)
        z_lo, z_hi = min(z_lo, kin[i, Z] - radius), max(z_hi, kin[i, Z] + radius)
    return x_lo, x_hi, y_lo, y_hi, z_lo, z_hi


@njit_borrowing
def near_spots(tag, n, boxes, spots, nearby, listed):
    """The every-pair search's list for release: the rows of the held shots and of those whose
    swept box meets spots, the box around the spots waiting at the drift's start (nearby, in
    row order; listed marks them). Returns their count. Only a contact (or leaving) changes a
    box after this, so drift adds a shot whose new box meets the spots, and calls this again
    only when every box is made anew (a restart)."""
    count = 0
    for j in range(n):
        listed[j] = tag[j, HELD] != 0 or not boxes_apart(boxes, spots, j)
        if listed[j]:
            nearby[count] = j
            count += 1
    return count


@njit_borrowing
def wait_again(kin, tag, i, h, p):
    """LEAVING shot i waits at the nozzle again: its release kick is undone (to round-off)."""
    length = (0.5 if p.order == 2 else 1.0) * (h - kin[i, SYNC])
    for c in range(3):
        kin[i, VX + c] -= kin[i, AX + c] * length
    tag[i, HELD] = WAITING
    kin[i, LOCAL_TIME] = h


@njit_borrowing
def to_release_events(kin, tag, pending, first, last, h, p, sizes, boxes):
    """The shots pending[first:last], LEAVING in flight from their due times, are out of the
    searches again until a RELEASE event at each one's due time: the contacts queued for them
    are stale (version), and their boxes are empty; schedule queues the events."""
    for q in range(first, last):
        i = pending[q]
        tag[i, VERSION] += 1
        kin[i, LOCAL_TIME] = h
        sweep_box(kin, boxes, i, h, radius_of(p, sizes, i))


@njit(inline="always")
def leave_due(kin, tag, pending, first, last, until, t_step, trajectory_log,
              trajectory_shots):
    """Of the shots pending[first:last] (by due time), those due by drift time until have left
    the nozzle: their spots stayed clear. Returns the first not due yet. (Inlined: drift calls
    it at most once an event, 408 times in the 2D reference scene, and a call of an array-taking
    function that may allocate, as its log may, costs reference counts; inlined into drift, its
    log's branch goes with the log.)"""
    while first < last and kin[pending[first], SYNC] <= until:
        tag[pending[first], HELD] = 0
        if trajectory_log is not None:
            log_releases(kin, tag, pending[first:first + 1], t_step, trajectory_log,
                         trajectory_shots)
        first += 1
    return first


@njit
def log_releases(kin, tag, shots, t_step, trajectory_log, trajectory_shots):
    """The first trajectory row of each of these shots that has left the nozzle (the rows
    release tried): where and when it left."""
    for i in shots:
        if tag[i, HELD] == 0 and tag[i, SHOT] < trajectory_shots:
            M.log_row(trajectory_log, (float(tag[i, SHOT]), t_step + kin[i, SYNC], kin[i, X],
                                       kin[i, Y], kin[i, Z]))


@njit_borrowing
def _velocity_bounds(kin, n):
    """((c_x, c_y, c_z), (b_x, b_y, b_z)): the mid-range of the n shots' velocities (shots
    falling and others rebounding: the mid-range narrows the bounds along z) and the bulk's
    bound on |v - c| per axis: the half-range, but at most OUTLIER_SIGMAS rms about c, with
    the margin."""
    lo_x, lo_y, lo_z = np.inf, np.inf, np.inf
    hi_x, hi_y, hi_z = -np.inf, -np.inf, -np.inf
    for i in range(n):
        lo_x = min(lo_x, kin[i, VX])
        lo_y = min(lo_y, kin[i, VY])
        lo_z = min(lo_z, kin[i, VZ])
        hi_x = max(hi_x, kin[i, VX])
        hi_y = max(hi_y, kin[i, VY])
        hi_z = max(hi_z, kin[i, VZ])
    cx, cy, cz = 0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y), 0.5 * (lo_z + hi_z)
    qx, qy, qz = 0.0, 0.0, 0.0
    for i in range(n):
        qx += (kin[i, VX] - cx) ** 2
        qy += (kin[i, VY] - cy) ** 2
        qz += (kin[i, VZ] - cz) ** 2
    bx = SPEED_MARGIN * min(0.5 * (hi_x - lo_x), OUTLIER_SIGMAS * math.sqrt(qx / n)) + 1e-9
    by = SPEED_MARGIN * min(0.5 * (hi_y - lo_y), OUTLIER_SIGMAS * math.sqrt(qy / n)) + 1e-9
    bz = SPEED_MARGIN * min(0.5 * (hi_z - lo_z), OUTLIER_SIGMAS * math.sqrt(qz / n)) + 1e-9
    return (cx, cy, cz), (bx, by, bz)


def _drift(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist, ranges,
          impact_log, collision_log, trajectory_log, trajectory_shots, sizes, scratch,
          start_time, n_waiting):
    """Move the n shots in flight on straight paths over the step that starts at t_step, from
    drift time start_time on, resolving every contact in time order. scratch: its working
    arrays (Scratch, new_scratch), for at least n rows; n_waiting: -1 (a drift's start).

    Returns (-1, n_waiting) when done, else (t, n_waiting): the queue overflowed at drift time
    t, every shot is there, and run grows the queue and calls again with both (n_waiting: how
    many shots waited at the drift's start, in scratch.waiting). So drift allocates nothing,
    and numba counts no references at its calls (njit_borrowing): 73 a call, the 2D reference
    scene's kernel ran 3 % faster without them. With event logs, whose rows may need room, it
    is compiled with them (logging_drift)."""
    times, ints, size = queue
    (boxes, gaps, candidates, near, nearby, listed, fast, order, spare, held, emitted, waiting,
     leaving, no_cells, cell_of, start, dims, _, pending, grid_cell_of, grid_order, grid_start,
     grid_fill, grid_dims, spots_at_start) = scratch
    cells = (no_cells, no_cells, no_cells, dims)
    count_nearby = 0
    first_pending, n_pending = 0, 0  # pending[first_pending:n_pending]: not yet due
    released = n_waiting >= 0  # (a drift resumed: its shots have been released)
    if not released:  # the shots waiting at the nozzle at the drift's start, and their spots
        n_waiting = waiting_in_order(tag, n, held, emitted, order, spare, waiting)
        spots_at_start[:] = spots_box(kin, waiting[:n_waiting], p.radius)
    waiting = waiting[:n_waiting]
    spots = (spots_at_start[0], spots_at_start[1], spots_at_start[2], spots_at_start[3],
             spots_at_start[4], spots_at_start[5])
    size[0] = 0
    # A pair can only meet within the rest of the drift if, on every axis k, its centres
    # start closer than 2r + (B_ik + B_jk) span, B bounding each shot's |v_k - c_k| over
    # the drift (c: the velocities' mid-range; |v_i - v_j| <= |v_i - c| + |v_j - c|). The
    # bulk bound b_k (the half-range, but at most OUTLIER_SIGMAS rms) sets the cells'
    # sides 2r + 2 b_k span, so one cell around holds every bulk partner; the few shots
    # beyond it (scattered by collisions) are fast, with bounds of their own, and search
    # further: a handful of outliers no longer inflates every shot's cells.
    span = h - start_time
    cx, cy, cz, bx, by, bz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    fast_x, fast_y, fast_z = 0.0, 0.0, 0.0
    n_fast = np.int64(0)  # not the literal 0: callees typed on it would compile twice
    side_x, side_y, side_z = np.inf, np.inf, np.inf
    all_pairs = contacts is not None and n <= contacts.all_pairs_max
    if contacts is not None and not all_pairs:
        (cx, cy, cz), (bx, by, bz) = _velocity_bounds(kin, n)
        for i in range(n):
            kin[i, BX] = max(SPEED_MARGIN * abs(kin[i, VX] - cx), bx)
            kin[i, BY] = max(SPEED_MARGIN * abs(kin[i, VY] - cy), by)
            kin[i, BZ] = max(SPEED_MARGIN * abs(kin[i, VZ] - cz), bz)
            tag[i, FAST] = kin[i, BX] > bx or kin[i, BY] > by or kin[i, BZ] > bz
            if tag[i, FAST]:
                fast[n_fast] = i
                n_fast += 1
                fast_x = max(fast_x, kin[i, BX])
                fast_y = max(fast_y, kin[i, BY])
                fast_z = max(fast_z, kin[i, BZ])
        side_x = 2.0 * p.radius + 2.0 * bx * span
        side_y = 2.0 * p.radius + 2.0 * by * span
        side_z = 2.0 * p.radius + 2.0 * bz * span
        total = fill_cells(kin, n, side_x, side_y, side_z, contacts.max_cells_per_shot * n + 64,
                           grid_cell_of, grid_order, grid_start, grid_fill, grid_dims)
        cells = (grid_cell_of[:n], grid_order[:n], grid_start[:total + 1], grid_dims)
        # where the shots' spread is not much wider than a step's travel (a jet whose
        # shots cross the scene in a few steps), the cells hold most shots each, and
        # testing every pair's boxes is cheaper than sweeping them
        all_pairs = (contacts.cell_cost * cell_candidates(cells[2], cells[3])
                     > 0.5 * n * n)
    if all_pairs:  # every pair's boxes are compared, and no bounds are kept
        for i in range(n):
            tag[i, FAST] = 0
        n_fast = np.int64(0)
        cx, cy, cz, bx, by, bz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        fast_x, fast_y, fast_z = 0.0, 0.0, 0.0
        side_x, side_y, side_z = np.inf, np.inf, np.inf
    grid = (span, side_x, side_y, side_z, fast_x, fast_y, fast_z, bx, by, bz)
    if contacts is not None:
        for i in range(n):
            sweep_box(kin, boxes, i, h, radius_of(p, sizes, i))
        if all_pairs and waiting.size > 0:
            count_nearby = near_spots(tag, n, boxes, spots, nearby, listed)
    if not released:
        release(kin, tag, n, h, p, flow, drag, contacts, cells, boxes, fast, n_fast, grid,
                (cx, cy, cz), counters, sizes, waiting, nearby, count_nearby, near,
                np.bool_(all_pairs))
        if trajectory_log is not None:
            log_releases(kin, tag, waiting, t_step, trajectory_log, trajectory_shots)
        if all_pairs:
            n_pending = pending_by_due(kin, tag, waiting, h, pending)
    if all_pairs:  # one cell holding every shot, in the order of the boxes' x_lo, for
        # schedule's first pass (release, before it, looks at the boxes, not the cells)
        sort_by_buckets_into(boxes[0, :n], order, spare, candidates)
        start[1] = n
        cells = (cell_of[:n], order[:n], start, dims)
    schedule(kin, tag, np.int64(0), n, h, p, contacts, cells, boxes, gaps, candidates, queue,
             np.bool_(True), fast, n_fast, grid, sizes)
    if size[1]:  # the queue overflowed: run grows it, and drift schedules again
        to_release_events(kin, tag, pending, first_pending, n_pending, h, p, sizes, boxes)  # (as
        # after a re-grid, below)
        return start_time, n_waiting
    restart = -1.0
    events = 0
    while size[0] > 0:
        t, i, j, vi, vj = pop(times, ints, size)
        if tag[i, VERSION] != vi or (j >= 0 and tag[j, VERSION] != vj):
            continue  # stale: one of the shots has had another contact since
        if first_pending < n_pending:
            first_pending = leave_due(kin, tag, pending, first_pending, n_pending, t, t_step,
                                      trajectory_log, trajectory_shots)
        events += 1
        if events > EVENTS_PER_SHOT_LIMIT * n:
            counters[M.EVENT_LIMIT_HITS] += 1.0
            for k in range(n):  # the shots not yet out wait for the next step
                if tag[k, HELD] == LEAVING:
                    wait_again(kin, tag, k, h, p)
            first_pending = n_pending
            break
        advance(kin, i, t)
        if j == RELEASE:
            leaving[0] = i
            release(kin, tag, n, h, p, flow, drag, contacts, cells, boxes, fast, n_fast,
                    grid, (cx, cy, cz), counters, sizes, leaving, nearby, count_nearby, near,
                    np.bool_(False))
            if trajectory_log is not None:
                log_releases(kin, tag, leaving, t_step, trajectory_log, trajectory_shots)
        elif j < 0:
            air = to_instant(kin, tag, i, t, h, p, flow, drag, counters, sizes)
            impact, x, y, vz, incident, absorbed, first, rests = plate_impact(
                kin, tag, i, p, counters, hist, ranges, sizes)
            if impact_log is not None and impact:
                M.log_row(impact_log, (float(tag[i, SHOT]), t_step + t, x, y, kin[i, Z],
                                       kin[i, VX], kin[i, VY], vz, incident,
                                       absorbed, 1.0 if first else 0.0,
                                       1.0 if rests else 0.0))
            from_instant(kin, tag, i, t, h, p, flow, drag, counters, sizes, air)
        elif contacts is not None:  # (a None test, so numba prunes it without contacts)
            advance(kin, j, t)
            bounce, at, before, after = shot_collision(kin, tag, i, j, t, h, p, flow, drag,
                                                       contacts, counters, hist, ranges,
                                                       sizes)
            if collision_log is not None and bounce:
                M.log_row(collision_log, (t_step + t, at[0], at[1], at[2],
                                          float(tag[i, SHOT]), float(tag[j, SHOT])))
                M.log_row(collision_log, before)
                M.log_row(collision_log, after)
        for k in (i, j):
            if k < 0:
                continue
            if trajectory_log is not None and j != RELEASE:  # a path's corner: where it
                if tag[k, SHOT] < trajectory_shots:  # met the plate or another shot
                    M.log_row(trajectory_log, (float(tag[k, SHOT]), t_step + t, kin[k, X],
                                               kin[k, Y], kin[k, Z]))
            if contacts is not None and not all_pairs:  # its new velocity may widen its bound
                kin[k, BX] = max(kin[k, BX], SPEED_MARGIN * abs(kin[k, VX] - cx))
                kin[k, BY] = max(kin[k, BY], SPEED_MARGIN * abs(kin[k, VY] - cy))
                kin[k, BZ] = max(kin[k, BZ], SPEED_MARGIN * abs(kin[k, VZ] - cz))
                if kin[k, BX] > bx or kin[k, BY] > by or kin[k, BZ] > bz:
                    if not tag[k, FAST]:
                        tag[k, FAST] = 1
                        fast[n_fast] = k
                        n_fast += 1
                    fast_x = max(fast_x, kin[k, BX])
                    fast_y = max(fast_y, kin[k, BY])
                    fast_z = max(fast_z, kin[k, BZ])
                    grid = (span, side_x, side_y, side_z, fast_x, fast_y, fast_z, bx, by,
                            bz)
            if contacts is not None:
                sweep_box(kin, boxes, k, h, radius_of(p, sizes, k))
                if (all_pairs and waiting.size > 0 and not listed[k]
                        and not boxes_apart(boxes, spots, k)):  # now near the spots
                    listed[k] = True
                    nearby[count_nearby] = k
                    count_nearby += 1
                if first_pending < n_pending and (
                        tag[k, HELD] or kin[k, LOCAL_TIME] >= h
                        or not boxes_apart(boxes, spots, k)) and covers_pending(
                        kin, tag, k, pending, first_pending, n_pending, 2.0 * p.radius, sizes):
                    # (a shot in flight whose box misses the spots' covers none of them: its
                    # centre stays within its box, a spot's within the spots' box)
                    to_release_events(kin, tag, pending, first_pending, n_pending, h, p, sizes,
                                      boxes)  # back to RELEASE events, at which release looks
                    # again (as if they had stood from the start)
                    for q in range(first_pending, n_pending):
                        schedule(kin, tag, pending[q], pending[q] + 1, h, p, contacts, cells,
                                 boxes, gaps, candidates, queue, np.bool_(False), fast,
                                 n_fast, grid, sizes)
                    first_pending = n_pending
            schedule(kin, tag, k, k + 1, h, p, contacts, cells, boxes, gaps, candidates, queue,
                     np.bool_(False), fast, n_fast, grid, sizes)
        if size[1]:  # events were dropped: re-grid from here with a bigger queue
            restart = t
            break
    if restart >= 0.0:  # run grows the queue, and drift re-grids from restart
        to_release_events(kin, tag, pending, first_pending, n_pending, h, p, sizes, boxes)  # (the
        # search may change with the re-grid)
        for k in range(n):
            advance(kin, k, restart)
        return restart, n_waiting
    leave_due(kin, tag, pending, first_pending, n_pending, np.inf, t_step, trajectory_log,
              trajectory_shots)  # (the rest: all due within the drift)
    for i in range(n):
        advance(kin, i, h)
        kin[i, LOCAL_TIME] = 0.0
    return -1.0, n_waiting


drift = njit_borrowing(_drift)
logging_drift = njit(_drift)  # (a log's rows may need room: the one allocation, with logs on)


def drift_for_logs(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist,
                   ranges, impact_log, collision_log, trajectory_log, trajectory_shots, sizes,
                   scratch, start_time, n_waiting):
    """drift without event logs, logging_drift with any: chosen by the logs' types when run
    compiles (overload below), so that a kernel compiles the one it calls (numba compiles both
    branches of a test on a log that is not None)."""
    one = drift if (impact_log is None and collision_log is None
                    and trajectory_log is None) else logging_drift
    return one(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist, ranges,
               impact_log, collision_log, trajectory_log, trajectory_shots, sizes, scratch,
               start_time, n_waiting)


def _logged(impact_log, collision_log, trajectory_log) -> bool:
    """Whether any of the logs (numba types, as an overload sees them) is on."""
    return not all(isinstance(log, types.NoneType)
                   for log in (impact_log, collision_log, trajectory_log))


def _calling(one):
    """drift_for_logs' implementation: a call of one (drift or logging_drift)."""
    def call(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist, ranges,
             impact_log, collision_log, trajectory_log, trajectory_shots, sizes, scratch,
             start_time, n_waiting):
        return one(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist,
                   ranges, impact_log, collision_log, trajectory_log, trajectory_shots, sizes,
                   scratch, start_time, n_waiting)
    return call


# Two overloads, each declining the other's types. Without logs the call borrows, as drift does:
# with numba's reference counts it counted one to each of its 34 arrays on entry and released it
# on exit, each step, 3 % of the 2D reference scene's samples (inlined into the caller, 2 %: the
# inlined arguments are counted as variables). With logs it keeps them: the logs' appends, typed
# in the same compile, need them.
@overload(drift_for_logs, jit_options={"_nrt": False})
def _drift_unlogged(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist,
                    ranges, impact_log, collision_log, trajectory_log, trajectory_shots, sizes,
                    scratch, start_time, n_waiting):
    return None if _logged(impact_log, collision_log, trajectory_log) else _calling(drift)


@overload(drift_for_logs)
def _drift_logged(kin, tag, n, h, t_step, p, flow, drag, contacts, queue, counters, hist,
                  ranges, impact_log, collision_log, trajectory_log, trajectory_shots, sizes,
                  scratch, start_time, n_waiting):
    return _calling(logging_drift) if _logged(impact_log, collision_log, trajectory_log) else None


@njit
def stable_argsort(key):
    """The permutation that sorts key, equal keys in their given order: np.argsort(key,
    kind="mergesort")'s, by a bottom-up merge sort, which compiles in a fraction of the CPU time
    of numba's generic sorts (1.5 s for mergesort, 2 s more for the default quicksort)."""
    order = np.empty(key.size, np.int64)
    stable_argsort_into(key, order, np.empty(key.size, np.int64))
    return order


@njit_borrowing
def insertion_sort(key, order, n, limit):
    """Sort the rows order[:n] by key in place, by insertion (a move per inversion; equal keys
    keep their order: stable), giving up past limit moves, the rows then a sorted head and the
    rest as given. Returns whether it sorted them."""
    moves = 0
    for i in range(1, n):
        j = i
        row = order[i]
        k = key[row]
        while j > 0 and key[order[j - 1]] > k:  # (strictly: equal keys keep their order)
            order[j] = order[j - 1]
            j -= 1
        order[j] = row
        moves += i - j
        if moves > limit:
            return False
    return True


@njit_borrowing
def sort_by_buckets_into(key, order, spare, counts):
    """stable_argsort_into's permutation of float keys (+inf ones last), for keys spread over
    their range: a counting sort into n - 1 buckets over the finite keys' range (stable), then
    insertion within the buckets, O(n) where the keys' given order holds little of theirs. The
    drift's boxes' x_lo are such keys: in the 2D reference scene 26 keys had 156 inversions (a
    random order's), which cost the insertion 1,500 cycles a drift, and 3D's 106 keys 3,550,
    where it gave up for the merge sort. spare, counts: room for n rows."""
    n = key.size
    lo, hi = np.inf, -np.inf
    for i in range(n):
        if key[i] < lo:
            lo = key[i]
        if key[i] > hi and key[i] < np.inf:
            hi = key[i]
    if not hi > lo:  # (fewer than two distinct finite keys)
        stable_argsort_into(key, order, spare)
        return
    buckets = n - 1
    scale = (buckets - 1) / (hi - lo)
    for b in range(buckets + 1):
        counts[b] = 0
    for i in range(n):  # (the bucket grows with the key: the buckets are in the keys' order)
        b = buckets - 1 if key[i] == np.inf else min(int((key[i] - lo) * scale), buckets - 1)
        spare[i] = b
        counts[b + 1] += 1
    for b in range(buckets):
        counts[b + 1] += counts[b]
    for i in range(n):  # (in row order within a bucket: stable)
        order[counts[spare[i]]] = i
        counts[spare[i]] += 1
    insertion_sort(key, order, n, n * n)


@njit_borrowing
def stable_argsort_into(key, order, spare):
    """stable_argsort into order[:key.size], without allocating (spare: as much room).

    First by insertion, which costs a move per inversion: the drift's boxes come in rows that
    reorder keeps near x order, so few are out of place. Past INSERTION_MOVES moves per key it
    gives up for the merge sort, whose cost does not depend on the order, from the rows as the
    insertion left them (a sorted head, the rest as given: equal keys still in their order).
    Both are stable, so they give the same permutation."""
    n = key.size
    into = order
    for i in range(n):
        into[i] = i
    if insertion_sort(key, into, n, INSERTION_MOVES * n):
        return
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            a, b = lo, mid
            for k in range(lo, hi):  # the left run's element first among equals: stable
                if b >= hi or (a < mid and key[into[a]] <= key[into[b]]):
                    spare[k] = into[a]
                    a += 1
                else:
                    spare[k] = into[b]
                    b += 1
        into, spare = spare, into
        width *= 2
    if into is not order:  # (an odd number of passes)
        for i in range(n):
            order[i] = into[i]


@njit
def reorder(kin, tag, n, box, sizes):
    """Permute the rows of the n shots in flight into the order of the boxes of side `box`
    they lie in (x-major, z fastest). Between steps no event refers to a row, so any order is
    valid; only where the rows sit in memory changes."""
    lo = np.empty(3)
    hi = np.empty(3)
    for k in range(3):
        lo[k] = kin[0, X + k]
        hi[k] = kin[0, X + k]
        for i in range(1, n):
            lo[k] = min(lo[k], kin[i, X + k])
            hi[k] = max(hi[k], kin[i, X + k])
    ny = int((hi[1] - lo[1]) / box) + 1
    nz = int((hi[2] - lo[2]) / box) + 1
    key = np.empty(n, np.int64)
    for i in range(n):
        key[i] = ((int((kin[i, X] - lo[0]) / box) * ny + int((kin[i, Y] - lo[1]) / box)) * nz
                  + int((kin[i, Z] - lo[2]) / box))
    order = stable_argsort(key)  # stable: the same order on every machine
    kin_old = kin[:n].copy()
    tag_old = tag[:n].copy()
    for r in range(n):
        for c in range(KIN_COLUMNS):
            kin[r, c] = kin_old[order[r], c]
        for c in range(TAG_COLUMNS):
            tag[r, c] = tag_old[order[r], c]
    if sizes is not None:
        sizes.of_row[:n] = sizes.of_row[:n][order]


@njit
def new_scratch(capacity, cells_per_shot):
    """drift's Scratch for up to capacity shots in flight, and cells_per_shot cells a shot
    (Contacts.max_cells_per_shot; 0 without contacts)."""
    max_cells = cells_per_shot * capacity + 64
    return Scratch(np.empty((6, capacity), np.float32), np.empty(capacity, np.float32),
                   np.empty(capacity, np.int64),
                   np.empty(2 * capacity, np.int64),
                   np.empty(capacity, np.int64), np.zeros(capacity, np.bool_),
                   np.empty(capacity, np.int64), np.empty(capacity, np.int64),
                   np.empty(capacity, np.int64), np.empty(capacity, np.int64),
                   np.empty(capacity, np.int64), np.empty(capacity, np.int64),
                   np.empty(1, np.int64), np.empty(0, np.int64), np.zeros(capacity, np.int64),
                   np.array([0, 0]), np.ones(3, np.int64), np.empty((3, capacity)),
                   np.empty(capacity, np.int64), np.empty(capacity, np.int64),
                   np.empty(capacity, np.int64), np.empty(max_cells + 1, np.int64),
                   np.empty(max_cells, np.int64), np.ones(3, np.int64), np.empty(6))


@njit
def run(state, inj_times, inj_states, more_shots, params, flow, drag_fields, contacts_fields,
        queue, counters, hist, ranges, impact_log, collision_log, trajectory_log,
        trajectory_shots, trajectory_stride, sizes_fields):
    """Step until every shot has left (DONE), the time limit (TIME_LIMIT), or the kernel needs
    room (NEED_ROOM) or the next chunk of shots (NEED_SHOTS). Returns (code, queue).

    state, params, drag_fields, contacts_fields and sizes_fields: the fields of a State,
    Params, Drag, Contacts and Sizes (or None), as plain tuples (fields(): a faster call)."""
    return steps(State(*state), inj_times, inj_states, more_shots, Params(*params), flow,
                 rebuilt(Drag, drag_fields), rebuilt(Contacts, contacts_fields), queue,
                 counters, hist, ranges, impact_log, collision_log, trajectory_log,
                 trajectory_shots, trajectory_stride, rebuilt(Sizes, sizes_fields))


@njit
def steps(s, inj_times, inj_states, more_shots, p, flow, drag, contacts, queue, counters, hist,
          ranges, impact_log, collision_log, trajectory_log, trajectory_shots, trajectory_stride,
          sizes):
    """run's time loop, on the named tuples (arguments: numba prunes each branch that a None
    among them rules out)."""
    kin, tag, clock = s.kin, s.tag, s.clock
    h = p.step
    capacity = kin.shape[0]
    scratch = new_scratch(capacity, 0 if contacts is None else contacts.max_cells_per_shot)
    n_inj = inj_times.size
    code = DONE
    while True:
        t = clock[T]
        n = int(clock[ACTIVE])
        nxt = int(clock[NEXT])
        if n == 0 and nxt < n_inj and inj_times[nxt] >= t + h:  # idle: jump to the next shot
            t = t + math.floor((inj_times[nxt] - t) / h) * h
            clock[T] = t
        while nxt < n_inj and inj_times[nxt] < t + h:  # shots leaving the nozzle this step
            if n == capacity:
                break
            born = max(inj_times[nxt] - t, 0.0)
            for c in range(KIN_COLUMNS):
                kin[n, c] = 0.0
            for k in range(3):
                kin[n, X + k] = inj_states[nxt, k]
                kin[n, VX + k] = inj_states[nxt, 3 + k]
            kin[n, LOCAL_TIME] = born
            kin[n, SYNC] = born
            for c in range(TAG_COLUMNS):
                tag[n, c] = 0
            tag[n, SHOT] = int(counters[M.EMITTED])
            tag[n, HELD] = 1  # it leaves in the drift, once its exit spot is clear (release)
            if sizes is not None:  # its size class: the nozzle's seventh column
                sizes.of_row[n] = int(inj_states[nxt, 6])
                sizes.counters[sizes.of_row[n], M.SIZE_SHOTS] += 1.0
            counters[M.EMITTED] += 1.0
            n += 1
            nxt += 1
        clock[ACTIVE] = n
        clock[NEXT] = nxt
        if n == capacity and nxt < n_inj and inj_times[nxt] < t + h:
            code = NEED_ROOM
            break
        if nxt == n_inj and more_shots:  # this chunk is out: the next may start in this step
            code = NEED_SHOTS
            break
        if n == 0:
            if nxt < n_inj:
                continue
            break
        if contacts is not None and n > 1 and int(clock[STEP]) % REORDER_EVERY == 0:
            reorder(kin, tag, n, REORDER_BOX_RADII * p.radius, sizes)
        restart, n_waiting = 0.0, -1
        while restart >= 0.0:  # (restart: the queue overflowed; drift goes on from there)
            if n_waiting >= 0:  # (a drift call before this one: it returned for room)
                times, ints = grow(queue[0], queue[1])
                queue = (times, ints, queue[2])
                queue[2][1] = 0
            restart, n_waiting = drift_for_logs(
                kin, tag, n, h, t, p, flow, drag, contacts, queue, counters, hist, ranges,
                impact_log, collision_log, trajectory_log, trajectory_shots, sizes, scratch,
                restart, n_waiting)
        t += h
        clock[T] = t
        clock[STEP] += 1.0
        counters[M.STEPS] += 1.0
        counters[M.SHOT_STEPS] += n
        stride_step = int(clock[STEP]) % trajectory_stride == 0
        i = n - 1
        while i >= 0:  # backwards, so swap-removal never skips a shot
            gone = beyond_edge(kin[i, X], kin[i, Y], p) or (
                kin[i, Z] > p.standoff and kin[i, VZ] > 0.0)
            if trajectory_log is not None:  # (a shot waiting at the nozzle has no path yet)
                if tag[i, SHOT] < trajectory_shots and (stride_step or gone) and not tag[i, HELD]:
                    M.log_row(trajectory_log, (float(tag[i, SHOT]), t, kin[i, X], kin[i, Y],
                                               kin[i, Z]))
            if gone:
                if tag[i, IMPACTS] == 0:
                    counters[M.NEVER_REACHED] += 1.0
                    if sizes is not None:
                        sizes.counters[sizes.of_row[i], M.SIZE_NEVER_REACHED] += 1.0
                last = n - 1  # swap-remove: the shot in the last slot takes slot i
                for c in range(KIN_COLUMNS):
                    kin[i, c] = kin[last, c]
                for c in range(TAG_COLUMNS):
                    tag[i, c] = tag[last, c]
                if sizes is not None:
                    sizes.of_row[i] = sizes.of_row[last]
                n -= 1
            i -= 1
        kick(kin, tag, n, h, p, flow, drag, counters, sizes, scratch.air)
        clock[ACTIVE] = n
        if t >= p.max_time:
            code = TIME_LIMIT
            break
    return code, queue
