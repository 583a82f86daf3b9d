"""Compiling one kernel specialisation on several processes at once.

numba compiles a kernel as one tree, callees first, in one process: about 20 s of CPU for the
runs' kernel of Table 2. But a callee compiled in another process and saved to numba's on-disk
cache is loaded, not compiled again, when the kernel's own compile reaches it (the dispatcher
looks in the cache first). So the runner first has each worker compile one share of the
kernel's callees (``compile_share``), then one worker compiles the kernel itself on top of
them while the other compiles the next kernel (on 2 workers: the base figures', as it draws
them), which loads every callee but drift and run (with steps): the event logs are written
by drift, so no other function's types depend on them (the base figures' kernel then compiles
in 6.6 s instead of 11.2 s).

Each callee is compiled for the argument types its caller passes, typed from stand-ins of the
scene's own kernel inputs (``solver.simulation.kernel_inputs``). A stand-in of another type
would only cost a compile of its own: the kernel's compile then compiles the callee it needs.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numba
import numpy as np

from solver import kernel as K
from solver.nozzle import Nozzle
from solver.scene import load_scene
from solver.simulation import kernel_inputs, kernel_switches

# The shares, balanced by the CPU each callee's compile took (Table 2's runs' kernel, numba's
# compile event listener, before drift took over release's call of waiting_in_order): kick 2.3 s
# (with path_velocity), release 2.8 s (with waiting_in_order and wait_again), from_instant 0.8 s,
# shot_collision 1.1 s; and schedule 3.2 s, to_instant 1.2 s, fill_cells 0.9 s, reorder 0.9 s,
# plate_impact 0.8 s, _velocity_bounds 0.3 s, grow 0.2 s. Only drift and run (with steps) are
# left for the kernel's own compile (about 5 s). Order matters across the shares: a callee
# another share compiles is loaded if it is in the cache by then, and compiled twice if not.
# So kick comes first (it compiles path_velocity, which to_instant calls, in its first second;
# schedule leads the other share), and shot_collision last (it calls to_instant, done by then
# in the other share).
SHARES = (("kick", "release", "from_instant", "shot_collision", "sort_by_buckets_into",
           "pending_by_due"),
          ("schedule", "to_instant", "fill_cells", "reorder", "plate_impact",
           "_velocity_bounds", "grow", "covers_pending", "to_release_events"))


def callee_arguments(scene: Mapping) -> dict[str, tuple]:
    """Stand-in arguments, of the types drift and run pass, for each callee in SHARES."""
    sc = load_scene(scene, warn=False)
    k = kernel_inputs(sc, Nozzle(sc), kernel_switches(sc))
    kin, tag = k.state.kin, k.state.tag
    p, flow, drag, contacts, counters, sizes = (k.params, k.flow, k.drag, k.contacts,
                                                k.counters, k.sizes)
    i, x = np.int64(0), 0.0
    cells = (np.empty(0, np.int64),) * 3 + (np.ones(3, np.int64),)  # as fill_cells fills
    rows = np.empty(0, np.int64)  # fast, release's lists
    grid = (0.0,) * 10
    scratch = K.new_scratch(0, 0)  # the shots' swept boxes and their gaps, as drift has them
    boxes, gaps = scratch.boxes, scratch.gaps
    times, ints, _ = k.queue
    return {
        "kick": (kin, tag, i, x, p, flow, drag, counters, sizes, np.empty((3, 0))),
        "schedule": (kin, tag, i, i, x, p, contacts, cells, boxes, gaps, rows, k.queue,
                     np.bool_(True), rows, i, grid, sizes),
        "release": (kin, tag, i, x, p, flow, drag, contacts, cells, boxes, rows, i, grid,
                    (x, x, x), counters, sizes, rows, rows, i, rows, np.bool_(True)),
        "to_instant": (kin, tag, i, x, x, p, flow, drag, counters, sizes),
        "from_instant": (kin, tag, i, x, x, p, flow, drag, counters, sizes, (x, x, x)),
        "shot_collision": (kin, tag, i, i, x, x, p, flow, drag, contacts, counters, k.hist,
                           k.ranges, sizes),
        "fill_cells": (kin, i, x, x, x, i, rows, rows, rows, rows, rows),
        "reorder": (kin, tag, i, x, sizes),
        "plate_impact": (kin, tag, i, p, counters, k.hist, k.ranges, sizes),
        "_velocity_bounds": (kin, i),
        "grow": (times, ints),
        "sort_by_buckets_into": (gaps, rows, rows, rows),
        "pending_by_due": (kin, tag, rows, x, rows),
        "covers_pending": (kin, tag, i, rows, i, i, x, sizes),
        "to_release_events": (kin, tag, rows, i, i, x, p, sizes, boxes),
    }


def compile_share(scene: Mapping, share: int,
                  shares: tuple[tuple[str, ...], ...] = SHARES) -> int:
    """Compile, or load from numba's cache, this process's share of the scene's kernel callees
    (share modulo the shares). How many had to compile; nothing is raised (the kernel's own
    compile makes up whatever this did not do)."""
    try:
        arguments = callee_arguments(scene)
    except Exception:
        return 0
    compiled = 0
    for name in shares[share % len(shares)]:
        compiled += _compile(getattr(K, name), arguments[name])
    return compiled


def _compile(dispatcher: Callable, arguments: tuple) -> int:
    signature = tuple(numba.typeof(a) for a in arguments)
    misses = sum(dispatcher.stats.cache_misses.values())
    try:
        dispatcher.compile(signature)
    except Exception:
        return 0
    return int(sum(dispatcher.stats.cache_misses.values()) > misses)
