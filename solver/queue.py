"""A binary min-heap of contact events for the event-driven drift (numba, plain arrays).

An event is (time, i, j, version_i, version_j); j = -1 is the plate. Events go stale when a shot
takes part in another contact first: each shot carries a version number, bumped at every contact,
and a popped event whose versions no longer match is skipped (the classic event-driven MD lazy
deletion), so nothing is ever searched for and removed.

``push`` never reallocates: a function that returns new arrays from inside a hot loop makes numba
reference-count them at every iteration (7x slower scheduling, measured). A full queue drops the
event and raises the overflow flag ``size[1]``; the drift then grows the queue and re-schedules.
"""

from __future__ import annotations

import numpy as np

from solver.jit import njit, njit_borrowing


def new_queue(capacity: int):
    """(times, ints [i, j, version_i, version_j], size [count, overflowed]) for capacity events."""
    return np.empty(capacity), np.empty((capacity, 4), dtype=np.int64), np.zeros(2, np.int64)


@njit
def grow(times: np.ndarray, ints: np.ndarray):
    bigger_t = np.empty(2 * times.size)
    bigger_i = np.empty((2 * times.size, 4), dtype=np.int64)
    for k in range(times.size):  # loops, not slice assignment: its shape-mismatch error
        bigger_t[k] = times[k]  # message alone took 4 s of CPU to compile (string formatting)
        for c in range(4):
            bigger_i[k, c] = ints[k, c]
    return bigger_t, bigger_i


@njit(inline="always")
def push(times, ints, size, t, i, j, vi, vj):
    """Insert an event; when the queue is full, drop it and set the overflow flag."""
    n = size[0]
    if n == times.size:
        size[1] = 1
        return
    k = n
    while k > 0:  # sift up
        parent = (k - 1) >> 1
        if times[parent] <= t:
            break
        times[k] = times[parent]
        for c in range(4):
            ints[k, c] = ints[parent, c]
        k = parent
    times[k] = t
    ints[k, 0] = i
    ints[k, 1] = j
    ints[k, 2] = vi
    ints[k, 3] = vj
    size[0] = n + 1


# a call, not inlined: inlined into drift, which numba reference-counts, each pop counted its
# two arrays in and out (half of a 2D reference scene's counts)
@njit_borrowing
def pop(times, ints, size):
    """Remove the earliest event; returns (t, i, j, version_i, version_j)."""
    t = times[0]
    i, j, vi, vj = ints[0, 0], ints[0, 1], ints[0, 2], ints[0, 3]
    n = size[0] - 1
    size[0] = n
    if n > 0:
        last_t = times[n]
        li, lj, lvi, lvj = ints[n, 0], ints[n, 1], ints[n, 2], ints[n, 3]
        k = 0
        while True:  # sift down
            child = 2 * k + 1
            if child >= n:
                break
            if child + 1 < n and times[child + 1] < times[child]:
                child += 1
            if times[child] >= last_t:
                break
            times[k] = times[child]
            for c in range(4):
                ints[k, c] = ints[child, c]
            k = child
        times[k] = last_t
        ints[k, 0] = li
        ints[k, 1] = lj
        ints[k, 2] = lvi
        ints[k, 3] = lvj
    return t, i, j, vi, vj
