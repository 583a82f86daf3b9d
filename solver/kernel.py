"""The time loop: kick (drag, gravity, added mass) and event-driven drift (contacts).

Splitting: each step is a kick of the velocities at fixed positions (exponential drag update, so
stiff drag stays stable) and a drift on straight lines during which every contact is found on the
swept path and resolved in time order (event-driven within the step). ``kdk`` is Strang
splitting, half kick - drift - half kick, with consecutive half kicks merged into one (leapfrog):
second order at the cost of one air-velocity lookup per shot-step; ``euler`` is kick - drift,
first order.

Leaving out what a scene does not ask for: ``flow`` (None: still air), ``drag`` (None: no drag),
``contacts`` (None: no shot-shot collisions), ``hist`` and the logs (None: not recorded) are
arguments whose None-ness numba sees at compile time, so each branch they guard is pruned from the
compiled kernel, and each combination is its own cached specialisation.

The kernel is resumable: all of its state lives in arrays, and it returns at a step boundary
when it needs room for more shots or the next chunk of emitted shots, so memory is bounded by the
shots in flight, not by the shots in a run.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np

from solver import metrics as M
from solver.contacts import (
    build_cells,
    collide,
    pair_time_of_impact,
    plate_time_of_impact,
)
from solver.drag import drag_rate, relax_factor
from solver.flow import interpolate
from solver.queue import grow, pop, push

# kernel return codes
DONE, TIME_LIMIT, NEED_ROOM, NEED_SHOTS = 0, 1, 2, 3

SPEED_MARGIN = 1.25  # the cell reach assumes no shot speeds up by more than this within a drift
AXIS_FLOOR = 0.25  # each axis' speed bound is at least this share of the largest speed
EVENTS_PER_SHOT_LIMIT = 10000  # per drift: beyond it a contact cluster is collapsing (warned)

Params = namedtuple("Params", [
    "step", "order", "radius", "mass", "half_width", "standoff", "inv_nozzle_radius",
    "centreline_velocity", "gx", "gy", "gz", "restitution", "rest_speed", "max_time",
])
Drag = namedtuple("Drag", ["diameter", "air_density", "air_viscosity", "inertia_factor",
                           "density_ratio"])
Contacts = namedtuple("Contacts", ["restitution", "max_cells_per_shot"])
# vel holds drift velocities; accel the mean acceleration of the last kick; sync the drift time of
# the shot's last kick (0, its release from the nozzle, or its last contact), from which
# to_instant rebuilds the instantaneous velocity at a contact; held: waiting at the nozzle
State = namedtuple("State", ["pos", "vel", "accel", "local_time", "sync", "shot", "resting", "held",
                             "impacts", "version", "clock"])
# clock slots: time, steps, active shots, next injection row
T, STEP, ACTIVE, NEXT = 0, 1, 2, 3


def new_state(capacity: int) -> State:
    return State(
        pos=np.zeros((capacity, 3)),
        vel=np.zeros((capacity, 3)),
        accel=np.zeros((capacity, 3)),
        local_time=np.zeros(capacity),
        sync=np.zeros(capacity),
        shot=np.zeros(capacity, dtype=np.int64),
        resting=np.zeros(capacity, dtype=np.bool_),
        held=np.zeros(capacity, dtype=np.bool_),
        impacts=np.zeros(capacity, dtype=np.int64),
        version=np.zeros(capacity, dtype=np.int64),
        clock=np.zeros(4),
    )


def grow_state(state: State, capacity: int) -> State:
    """A copy of state with room for capacity shots."""
    bigger = new_state(capacity)
    n = len(state.shot)
    for old, new in zip(state, bigger, strict=True):
        if new is bigger.clock:
            new[:] = old
        else:
            new[:n] = old
    return bigger


@nb.njit(cache=True, inline="always")
def slip_and_rate(x, y, z, vx, vy, vz, p, flow, drag, counters):
    """(w, 1/tau): the air's velocity relative to the shot, and the drag's relaxation rate."""
    if drag is None:
        return 0.0, 0.0, 0.0, 0.0
    fx = 0.0
    fy = 0.0
    fz = 0.0
    if flow is not None:
        r = math.sqrt(x * x + y * y)
        ur, uz = interpolate(flow, r * p.inv_nozzle_radius, z * p.inv_nozzle_radius)
        fz = uz * p.centreline_velocity
        if r > 0.0:
            scale = ur * p.centreline_velocity / r
            fx = scale * x
            fy = scale * y
    wx = fx - vx
    wy = fy - vy
    wz = fz - vz
    slip = math.sqrt(wx * wx + wy * wy + wz * wz)
    reynolds = drag.air_density * slip * drag.diameter / drag.air_viscosity
    if reynolds > counters[M.MAX_REYNOLDS]:
        counters[M.MAX_REYNOLDS] = reynolds
    return wx, wy, wz, drag_rate(slip, drag.diameter, drag.air_density, drag.air_viscosity,
                                 drag.inertia_factor, drag.density_ratio)


@nb.njit(cache=True, inline="always")
def kicked(x, y, z, vx, vy, vz, h, p, flow, drag, counters):
    """The velocity after a kick of h at the fixed position (x, y, z): drag, gravity, added mass,
    by the exponential update of drag.relax_factor (stable however stiff the drag)."""
    wx, wy, wz, rate = slip_and_rate(x, y, z, vx, vy, vz, p, flow, drag, counters)
    if drag is not None and p.order == 2:  # the rate at the midpoint: second order
        phi = relax_factor(rate, 0.5 * h)
        mx = wx - (wx * rate + p.gx) * phi
        my = wy - (wy * rate + p.gy) * phi
        mz = wz - (wz * rate + p.gz) * phi
        rate = drag_rate(math.sqrt(mx * mx + my * my + mz * mz), drag.diameter,
                         drag.air_density, drag.air_viscosity, drag.inertia_factor,
                         drag.density_ratio)
    phi = relax_factor(rate, h)
    return (vx + (wx * rate + p.gx) * phi, vy + (wy * rate + p.gy) * phi,
            vz + (wz * rate + p.gz) * phi)


@nb.njit(cache=True)
def kick(pos, vel, accel, resting, held, sync, first, last, h, end_of_step, p, flow, drag,
         counters):
    """Kick shots first..last-1 at their positions, by h; or, at the end of a step, by what the
    step still owes each shot and the next step's first (half) kick.

    One call covers a whole range: numba reference-counts array arguments at every call, which
    per shot would cost more than the kick itself.
    """
    for i in range(first, last):
        if held[i]:  # still waiting at the nozzle: it keeps its exit velocity
            continue
        length = h
        if end_of_step and p.order == 2:
            length = 0.5 * (h - sync[i]) + 0.5 * h
        vx, vy, vz = kicked(pos[i, 0], pos[i, 1], pos[i, 2], vel[i, 0], vel[i, 1], vel[i, 2],
                            length, p, flow, drag, counters)
        if resting[i]:
            if vz > 0.0:  # the air lifts it off the plate
                resting[i] = False
            else:  # the plate's normal force
                vz = 0.0
        accel[i, 0] = (vx - vel[i, 0]) / length
        accel[i, 1] = (vy - vel[i, 1]) / length
        accel[i, 2] = (vz - vel[i, 2]) / length
        vel[i, 0] = vx
        vel[i, 1] = vy
        vel[i, 2] = vz
        if end_of_step:
            sync[i] = 0.0


@nb.njit(cache=True)
def to_instant(pos, vel, accel, sync, k, t, h, p, flow, drag, counters):
    """Drift velocity -> instantaneous velocity of shot k at drift time t (it is at pos[k]).

    The drift velocity is the velocity at the shot's last sync point plus a kick of
    w (h - sync), w = 1/2 (kdk) or 1 (euler). kdk integrates from the sync point to t by the
    trapezoidal rule between the acceleration there and at the contact point: second order
    even where the air changes across a layer thinner than one step (the plate's stagnation
    layer). Euler: the acceleration at the sync point, first order.
    """
    w = 0.5 if p.order == 2 else 1.0
    lived = t - sync[k]
    vx = vel[k, 0] - accel[k, 0] * w * (h - sync[k])  # the velocity at the sync point
    vy = vel[k, 1] - accel[k, 1] * w * (h - sync[k])
    vz = vel[k, 2] - accel[k, 2] * w * (h - sync[k])
    ax, ay, az = accel[k, 0], accel[k, 1], accel[k, 2]
    if p.order == 2 and lived > 0.0:
        px, py, pz = vx + ax * lived, vy + ay * lived, vz + az * lived  # predictor
        wx, wy, wz, rate = slip_and_rate(pos[k, 0], pos[k, 1], pos[k, 2], px, py, pz, p, flow,
                                         drag, counters)
        ax = 0.5 * (ax + wx * rate + p.gx)
        ay = 0.5 * (ay + wy * rate + p.gy)
        az = 0.5 * (az + wz * rate + p.gz)
    vel[k, 0] = vx + ax * lived
    vel[k, 1] = vy + ay * lived
    vel[k, 2] = vz + az * lived


@nb.njit(cache=True)
def from_instant(pos, vel, accel, resting, held, sync, k, t, h, p, flow, drag, counters):
    """Instantaneous velocity after a contact at t -> drift velocity for the rest of the step:
    the kick of the remaining time at the contact point, so a contact costs no order."""
    sync[k] = t
    if h > t:
        kick(pos, vel, accel, resting, held, sync, k, k + 1,
             (0.5 if p.order == 2 else 1.0) * (h - t), False, p, flow, drag, counters)


@nb.njit(cache=True, inline="always")
def advance(pos, vel, local_time, i, t):
    """Move shot i on its straight path to time t of the drift (no-op if it is already there)."""
    dt = t - local_time[i]
    if dt > 0.0:
        pos[i, 0] += vel[i, 0] * dt
        pos[i, 1] += vel[i, 1] * dt
        pos[i, 2] += vel[i, 2] * dt
        local_time[i] = t


@nb.njit(cache=True)
def neighbour_cells(c, dims):
    """Index ranges (x0, x1, y0, y1, z0, z1) of cell c and its neighbours in the grid."""
    cz = c % dims[2]
    cy = (c // dims[2]) % dims[1]
    cx = c // (dims[2] * dims[1])
    return (max(cx - 1, 0), min(cx + 2, dims[0]), max(cy - 1, 0), min(cy + 2, dims[1]),
            max(cz - 1, 0), min(cz + 2, dims[2]))


@nb.njit(cache=True)
def schedule(pos, vel, local_time, version, first, last, h, p, contacts, cell_of, order, start,
             dims, times, ints, size, later_only):
    """Queue the next plate contact of shots first..last-1, and their contacts with neighbours,
    within the drift. later_only: pair shot i only with j > i (the initial pass, so each pair is
    queued once). A range per call, arrays one by one: numba reference-counts array arguments
    at every call.
    """
    contact = 2.0 * p.radius
    for i in range(first, last):
        if local_time[i] >= h:  # waiting at the nozzle through this step: no events
            continue
        t_plate = local_time[i] + plate_time_of_impact(pos[i, 2], vel[i, 2], p.radius)
        if t_plate < h:
            push(times, ints, size, t_plate, i, -1, version[i], 0)
        if contacts is None:
            continue
        x0, x1, y0, y1, z0, z1 = neighbour_cells(cell_of[i], dims)
        for ax in range(x0, x1):
            for ay in range(y0, y1):
                for az in range(z0, z1):
                    cell = (ax * dims[1] + ay) * dims[2] + az
                    for k in range(start[cell], start[cell + 1]):
                        j = order[k]
                        if j == i or (later_only and j < i) or local_time[j] >= h:
                            continue
                        t0 = max(local_time[i], local_time[j])  # both extrapolated to t0
                        ti = t0 - local_time[i]
                        tj = t0 - local_time[j]
                        dx = (pos[j, 0] + vel[j, 0] * tj) - (pos[i, 0] + vel[i, 0] * ti)
                        dy = (pos[j, 1] + vel[j, 1] * tj) - (pos[i, 1] + vel[i, 1] * ti)
                        dz = (pos[j, 2] + vel[j, 2] * tj) - (pos[i, 2] + vel[i, 2] * ti)
                        hit = t0 + pair_time_of_impact(
                            dx, dy, dz, vel[j, 0] - vel[i, 0], vel[j, 1] - vel[i, 1],
                            vel[j, 2] - vel[i, 2], contact)
                        if hit < h:
                            push(times, ints, size, hit, i, j, version[i], version[j])


@nb.njit(cache=True)
def plate_impact(pos, vel, resting, impacts, version, shot, i, t, p, counters, hist, ranges,
                 impact_log):
    """Shot i reaches the plate at time t: restitution, or rest below the rebound speed."""
    pos[i, 2] = p.radius  # on the plate exactly: no centre below d/2 beyond round-off
    vz = vel[i, 2]
    if vz >= 0.0:  # the straight drift dipped to the plate, the shot itself is already rising:
        vel[i, 2] = 0.0  # a touch, not an impact; it lifts off at the next kick
        resting[i] = True
        version[i] += 1
        return
    first = impacts[i] == 0
    rebound = -p.restitution * vz
    rests = rebound < p.rest_speed
    if rests:  # the rest of the bounce series: all normal energy, counted as one contact
        transferred = 0.5 * p.mass * vz * vz
        vel[i, 2] = 0.0
        resting[i] = True
    else:
        transferred = 0.5 * p.mass * vz * vz * (1.0 - p.restitution * p.restitution)
        vel[i, 2] = rebound
    M.record_impact(counters, hist, ranges, impact_log, shot[i], t, pos[i, 0], pos[i, 1],
                    pos[i, 2], vel[i, 0], vel[i, 1], vz, p.mass, transferred, first, rests)
    impacts[i] += 1
    version[i] += 1


@nb.njit(cache=True)
def shot_collision(pos, vel, accel, resting, held, sync, version, shot, i, j, t, t_step, h, p,
                   flow, drag, contacts, counters, hist, ranges, collision_log):
    """Shots i and j touch at drift time t (both are there): a collision, or a sustained contact.

    A collision exchanges the normal impulse on the instantaneous velocities and is booked.
    Shots meeting slower than the rebound threshold (resting against each other, or pressed
    together only by this step's kick) are in sustained contact: the approaching normal part of
    their drift velocities is removed, which, unlike a bounce, cannot re-trigger at the same
    instant; these are counted apart, as the plate's resting contacts are.
    """
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dz = pos[j, 2] - pos[i, 2]
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist == 0.0:  # coincident centres: no line of centres, nothing to exchange
        return
    nx, ny, nz = dx / dist, dy / dist, dz / dist
    to_instant(pos, vel, accel, sync, i, t, h, p, flow, drag, counters)
    to_instant(pos, vel, accel, sync, j, t, h, p, flow, drag, counters)
    vxi, vyi, vzi = vel[i, 0], vel[i, 1], vel[i, 2]
    vxj, vyj, vzj = vel[j, 0], vel[j, 1], vel[j, 2]
    approach = (vxi - vxj) * nx + (vyi - vyj) * ny + (vzi - vzj) * nz
    bounce = approach >= p.rest_speed
    if bounce:
        collide(vel, i, j, nx, ny, nz, p.mass, p.mass, contacts.restitution)
        M.record_collision(counters, hist, ranges, collision_log, t_step + t,
                           0.5 * (pos[i, 0] + pos[j, 0]), 0.5 * (pos[i, 1] + pos[j, 1]),
                           0.5 * (pos[i, 2] + pos[j, 2]), shot[i], shot[j],
                           vxi, vyi, vzi, vxj, vyj, vzj)
    from_instant(pos, vel, accel, resting, held, sync, i, t, h, p, flow, drag, counters)
    from_instant(pos, vel, accel, resting, held, sync, j, t, h, p, flow, drag, counters)
    if not bounce:
        collide(vel, i, j, nx, ny, nz, p.mass, p.mass, 0.0)
        counters[M.SLOW_CONTACTS] += 1.0
    for k in (i, j):
        if vel[k, 2] != 0.0:
            resting[k] = False
        version[k] += 1


@nb.njit(cache=True)
def release(pos, vel, accel, local_time, sync, resting, held, shot, n, h, t_step, p, flow, drag,
            contacts, cell_of, order, start, dims, counters, trajectory_log, trajectory_shots):
    """Let the shots waiting at the nozzle leave, each once its exit spot is clear.

    A shot is due at its emission time; if a shot already in flight (or one emitted before it)
    still covers its exit position, it waits there until that shot has moved on: a nozzle does
    not place a shot on top of another. Shots leave in emission order: once one has to wait past
    the step's end, the later ones wait too (so a queue costs O(queue) per step, not a
    neighbour search each), and all try again next step. Leaving, a shot gets the (half) kick
    for the part of the step it lives.
    """
    count = 0
    for i in range(n):
        count += held[i]
    if count == 0:  # most steps: nothing to allocate
        return
    contact = 2.0 * p.radius
    waiting = np.empty(count, np.int64)
    count = 0
    for i in range(n):
        if held[i]:
            waiting[count] = i
            count += 1
    waiting = waiting[np.argsort(shot[waiting])]  # in emission order
    blocked = False
    for i in waiting:
        if blocked:  # an earlier shot waits past this step: so does this one
            local_time[i] = h
            counters[M.WAITED] += 1.0
            continue
        due = local_time[i]
        if contacts is not None:
            x0, x1, y0, y1, z0, z1 = neighbour_cells(cell_of[i], dims)
            moved = True
            while moved and due < h:  # until no neighbour covers the spot at the due time
                moved = False
                for ax in range(x0, x1):
                    for ay in range(y0, y1):
                        for az in range(z0, z1):
                            cell = (ax * dims[1] + ay) * dims[2] + az
                            for k in range(start[cell], start[cell + 1]):
                                j = order[k]
                                if j == i or (held[j] and shot[j] > shot[i]):
                                    continue  # later shots wait for earlier ones
                                if local_time[j] > due and shot[j] < shot[i]:
                                    due = local_time[j]  # an earlier shot waited: keep order
                                    moved = True
                                    continue
                                tj = due - local_time[j]
                                dx = pos[j, 0] + vel[j, 0] * tj - pos[i, 0]
                                dy = pos[j, 1] + vel[j, 1] * tj - pos[i, 1]
                                dz = pos[j, 2] + vel[j, 2] * tj - pos[i, 2]
                                gap = dx * dx + dy * dy + dz * dz - contact * contact
                                if gap >= -1e-9 * contact * contact or local_time[j] > due:
                                    continue  # clear (to round-off), or not there yet
                                a = vel[j, 0] ** 2 + vel[j, 1] ** 2 + vel[j, 2] ** 2
                                b = dx * vel[j, 0] + dy * vel[j, 1] + dz * vel[j, 2]
                                if a == 0.0:
                                    due = h  # a shot at rest on the exit: wait a step
                                else:  # the later root: when j leaves the spot
                                    due += (-b + math.sqrt(b * b - a * gap)) / a
                                moved = True
        if due >= h:
            local_time[i] = h  # no events this step; try again at the next one
            counters[M.WAITED] += 1.0
            blocked = True
            continue
        held[i] = False
        local_time[i] = due
        sync[i] = due
        kick(pos, vel, accel, resting, held, sync, i, i + 1,
             (0.5 if p.order == 2 else 1.0) * (h - due), False, p, flow, drag, counters)
        if trajectory_log is not None:
            if shot[i] < trajectory_shots:
                trajectory_log.append((float(shot[i]), t_step + due, pos[i, 0], pos[i, 1],
                                       pos[i, 2]))


@nb.njit(cache=True)
def drift(pos, vel, accel, local_time, sync, resting, held, impacts, version, shot, n, h, t_step,
          p, flow, drag, contacts, times, ints, size, counters, hist, ranges, impact_log,
          collision_log, trajectory_log, trajectory_shots):
    """Move the n shots in flight on straight paths over the step that starts at t_step,
    resolving every contact in time order. Returns the (possibly grown) queue arrays."""
    start_time = 0.0
    released = False
    no_cells = np.empty(0, np.int64)
    cell_of, order, start, dims = no_cells, no_cells, no_cells, np.ones(3, np.int64)
    while True:
        size[0] = 0
        # per-axis speed bounds: a pair can only meet within the drift if, on every axis, its
        # centres start closer than 2r + 2 bound_k (h - start); the jet moves mostly along z,
        # so cells flat across it hold far fewer candidates than cubes would
        bx = 0.0
        by = 0.0
        bz = 0.0
        for i in range(n):
            bx = max(bx, abs(vel[i, 0]))
            by = max(by, abs(vel[i, 1]))
            bz = max(bz, abs(vel[i, 2]))
        floor = AXIS_FLOOR * math.sqrt(bx * bx + by * by + bz * bz)  # keeps restarts rare
        bx = SPEED_MARGIN * max(bx, floor) + 1e-9
        by = SPEED_MARGIN * max(by, floor) + 1e-9
        bz = SPEED_MARGIN * max(bz, floor) + 1e-9
        if contacts is not None:
            span = 2.0 * (h - start_time)
            cell_of, order, start, dims = build_cells(
                pos, n, 2.0 * p.radius + bx * span, 2.0 * p.radius + by * span,
                2.0 * p.radius + bz * span, contacts.max_cells_per_shot * n + 64)
        if start_time == 0.0 and not released:
            release(pos, vel, accel, local_time, sync, resting, held, shot, n, h, t_step, p, flow,
                    drag, contacts, cell_of, order, start, dims, counters, trajectory_log,
                    trajectory_shots)
            released = True
        schedule(pos, vel, local_time, version, 0, n, h, p, contacts, cell_of, order, start,
                 dims, times, ints, size, True)
        if size[1]:  # the queue overflowed: grow it and schedule again
            times, ints = grow(times, ints)
            size[1] = 0
            continue
        restart = -1.0
        events = 0
        while size[0] > 0:
            t, i, j, vi, vj = pop(times, ints, size)
            if version[i] != vi or (j >= 0 and version[j] != vj):
                continue  # stale: one of the shots has had another contact since
            events += 1
            if events > EVENTS_PER_SHOT_LIMIT * n:
                counters[M.EVENT_LIMIT_HITS] += 1.0
                break
            advance(pos, vel, local_time, i, t)
            if j < 0:
                to_instant(pos, vel, accel, sync, i, t, h, p, flow, drag, counters)
                plate_impact(pos, vel, resting, impacts, version, shot, i, t_step + t, p,
                             counters, hist, ranges, impact_log)
                from_instant(pos, vel, accel, resting, held, sync, i, t, h, p, flow, drag,
                             counters)
                schedule(pos, vel, local_time, version, i, i + 1, h, p, contacts, cell_of, order,
                         start, dims, times, ints, size, False)
            if contacts is not None:  # (a None test, so numba prunes it without contacts)
                if j >= 0:
                    advance(pos, vel, local_time, j, t)
                    shot_collision(pos, vel, accel, resting, held, sync, version, shot, i, j,
                                   t, t_step, h, p, flow, drag, contacts, counters, hist,
                                   ranges, collision_log)
                    for k in (i, j):
                        schedule(pos, vel, local_time, version, k, k + 1, h, p, contacts,
                                 cell_of, order, start, dims, times, ints, size, False)
                        if (abs(vel[k, 0]) > bx or abs(vel[k, 1]) > by
                                or abs(vel[k, 2]) > bz):
                            restart = t  # faster than the cells allow for: re-grid from here
            if size[1]:  # events were dropped: re-grid from here with a bigger queue
                restart = t
            if restart >= 0.0:
                break
        if restart < 0.0:
            break
        for k in range(n):
            advance(pos, vel, local_time, k, restart)
        start_time = restart
        if size[1]:
            times, ints = grow(times, ints)
            size[1] = 0
    for i in range(n):
        advance(pos, vel, local_time, i, h)
        local_time[i] = 0.0
    return times, ints


@nb.njit(cache=True)
def run(s, inj_times, inj_states, more_shots, p, flow, drag, contacts, queue, counters, hist,
        ranges, impact_log, collision_log, trajectory_log, trajectory_shots, trajectory_stride):
    """Step until every shot has left (DONE), the time limit (TIME_LIMIT), or the kernel needs
    room (NEED_ROOM) or the next chunk of shots (NEED_SHOTS). Returns (code, queue)."""
    pos, vel, accel, local_time, sync = s.pos, s.vel, s.accel, s.local_time, s.sync
    shot, resting, impacts, version, clock = s.shot, s.resting, s.impacts, s.version, s.clock
    held = s.held
    times, ints, size = queue
    h = p.step
    capacity = shot.size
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
            for k in range(3):
                pos[n, k] = inj_states[nxt, k]
                vel[n, k] = inj_states[nxt, 3 + k]
            local_time[n] = born
            sync[n] = born
            shot[n] = int(counters[M.EMITTED])
            resting[n] = False
            held[n] = True  # it leaves in the drift, once its exit spot is clear (release)
            impacts[n] = 0
            version[n] = 0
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
        times, ints = drift(pos, vel, accel, local_time, sync, resting, held, impacts, version,
                            shot, n, h, t, p, flow, drag, contacts, times, ints, size, counters,
                            hist, ranges, impact_log, collision_log, trajectory_log,
                            trajectory_shots)
        t += h
        clock[T] = t
        clock[STEP] += 1.0
        counters[M.STEPS] += 1.0
        counters[M.SHOT_STEPS] += n
        stride_step = int(clock[STEP]) % trajectory_stride == 0
        i = n - 1
        while i >= 0:  # backwards, so swap-removal never skips a shot
            gone = math.sqrt(pos[i, 0] ** 2 + pos[i, 1] ** 2) > p.half_width or (
                pos[i, 2] > p.standoff and vel[i, 2] > 0.0)
            if trajectory_log is not None:  # (a shot waiting at the nozzle has no path yet)
                if shot[i] < trajectory_shots and (stride_step or gone) and not held[i]:
                    trajectory_log.append((float(shot[i]), t, pos[i, 0], pos[i, 1], pos[i, 2]))
            if gone:
                if impacts[i] == 0:
                    counters[M.NEVER_REACHED] += 1.0
                last = n - 1  # swap-remove: the shot in the last slot takes slot i
                for k in range(3):
                    pos[i, k] = pos[last, k]
                    vel[i, k] = vel[last, k]
                    accel[i, k] = accel[last, k]
                sync[i] = sync[last]
                shot[i] = shot[last]
                resting[i] = resting[last]
                held[i] = held[last]
                impacts[i] = impacts[last]
                version[i] = version[last]
                n -= 1
            i -= 1
        kick(pos, vel, accel, resting, held, sync, 0, n, h, True, p, flow, drag, counters)
        clock[ACTIVE] = n
        if t >= p.max_time:
            code = TIME_LIMIT
            break
    return code, (times, ints, size)
