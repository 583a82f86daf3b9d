"""The kernel's work on one scene, counted, and what each kind of work costs alone: the floor
of each stage (``peen-doe bench --only floors``).

A scene is run once with numba off (``NUMBA_DISABLE_JIT=1``, in a fresh interpreter, the
bench's child: the kernel's functions are then Python, and the module's names can be wrapped),
counting the calls that are the kernel's work (air lookups, drag-law evaluations, pair tests,
path integrations, contact searches, events) and keeping the arguments of the three that have a
unit cost of their own. Back in the compiled solver, each of those three runs alone in a tight
loop over the scene's own arguments, in the scene's order (the scene's access pattern, though a
loop that repeats it finds the table's lines cached): its cost per call at full speed. Count
times that cost is the stage's floor: what the stage would cost if nothing else (branches, the
event heap, waiting on the previous result) stood in its way. The kernel's measured time minus
the floors is what the rest costs.
"""

from __future__ import annotations

import statistics
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from solver.drag import drag_rate
from solver.flow import interpolate
from solver.jit import njit
from solver.kernel import pair_hit

# the kernel functions whose calls are counted, and what a call is
COUNTED = {
    "interpolate": "air lookups (flow table)",
    "drag_rate": "drag-law evaluations",
    "pair_hit": "pair tests (exact time of contact)",
    "path_velocity": "path integrations",
    "schedule": "contact searches (a step's first pass, or one shot's after a contact)",
    "plate_impact": "plate impacts",
    "shot_collision": "shot-shot collisions",
    "release": "releases from the nozzle",
    "push": "events queued",
    "pop": "events popped",
}
PRICED = ("interpolate", "drag_rate", "pair_hit")  # the stages given a floor


def count_work(scene: Mapping, samples: str | Path) -> dict:
    """Run scene with numba off (call from a process with ``NUMBA_DISABLE_JIT=1``): the calls
    of COUNTED, the substeps of the path integrations, and (to ``samples``, .npz) the
    arguments of the PRICED calls."""
    from numba.core.dispatcher import Dispatcher

    from solver import kernel as K
    from solver import simulate

    if isinstance(K.run, Dispatcher):
        raise RuntimeError("count_work needs NUMBA_DISABLE_JIT=1 set before numba is imported")
    calls: Counter = Counter()
    kept: dict[str, list] = {name: [] for name in PRICED}
    substeps = [0]

    def wrapped(name, function):
        def call(*args):
            calls[name] += 1
            if name == "interpolate":
                kept[name].append(args[1:3])  # (r, z), in table units
            elif name == "drag_rate":
                kept[name].append(args[:2])  # (slip, diameter); the rest is the scene's
            elif name == "pair_hit":
                kept[name].append(args)
            elif name == "path_velocity":
                substeps[0] += int(args[4])
            elif name == "schedule" and args[12]:  # later_only: a step's first pass
                calls["schedule first pass"] += 1
            return function(*args)
        return call

    for name in COUNTED:
        setattr(K, name, wrapped(name, getattr(K, name)))
    result = simulate(scene)
    np.savez(samples, **{name: np.array(kept[name], dtype=np.float64) for name in PRICED})
    return {"calls": dict(calls), "substeps": substeps[0], "metrics": result.metrics}


# Each loop runs its calls alone (independent: their throughput) or chained (each call's first
# argument waits on the previous result, times zero: their latency, the bound of a serial chain
# such as a path integration's substeps)
@njit
def _lookups(table, rz, reps, chained):
    s = 0.0
    carry = 0.0
    for _ in range(reps):
        for p in range(rz.shape[0]):
            ur, uz = interpolate(table, rz[p, 0] + carry, rz[p, 1])
            s += ur + uz
            if chained:
                carry = 0.0 * ur
    return s


@njit
def _drag_rates(args, air_density, air_viscosity, factor, ratio, reps, chained):
    s = 0.0
    carry = 0.0
    for _ in range(reps):
        for p in range(args.shape[0]):
            rate = drag_rate(args[p, 0] + carry, args[p, 1], air_density, air_viscosity,
                             factor, ratio)
            s += rate
            if chained:
                carry = 0.0 * rate
    return s


@njit
def _pair_hits(a, reps, chained):
    s = 0.0
    carry = 0.0
    for _ in range(reps):
        for p in range(a.shape[0]):
            hit = min(pair_hit(a[p, 0] + carry, a[p, 1], a[p, 2], a[p, 3], a[p, 4], a[p, 5],
                               a[p, 6], a[p, 7], a[p, 8], a[p, 9], a[p, 10], a[p, 11],
                               a[p, 12], a[p, 13], a[p, 14], a[p, 15]), 1.0)
            s += hit
            if chained:
                carry = 0.0 * hit
    return s


def unit_costs(scene: Mapping, samples: str | Path, repeats: int = 7) -> dict[str, dict]:
    """ns per call of each PRICED function that was called, alone and chained (see the loops),
    over the scene's own arguments: medians of repeats, each a loop over all of them enough
    times to take about 10 ms."""
    from solver.drag import inertia_factor
    from solver.nozzle import Nozzle
    from solver.scene import load_scene
    from solver.simulation import scene_flow_table

    sc = load_scene(scene, warn=False)
    table = scene_flow_table(sc, Nozzle(sc))[0].arrays()
    kept = np.load(samples)
    factor = inertia_factor(sc.density_ratio, sc.added_mass)
    loops = {
        "interpolate": lambda a, n, c: _lookups(table, a, n, c),
        "drag_rate": lambda a, n, c: _drag_rates(a, sc.air_density, sc.air_viscosity, factor,
                                                 sc.density_ratio, n, c),
        "pair_hit": _pair_hits,
    }
    out = {}
    for name, loop in loops.items():
        args = np.ascontiguousarray(kept[name])
        if len(args) == 0:  # (no such calls: no cost, and no floor)
            continue
        out[name] = {}
        for chained in (False, True):
            loop(args, 1, chained)  # compile, and warm the caches
            reps = max(1, int(1e-2 / max(_seconds(loop, args, 1, chained), 1e-7)))
            out[name][chained] = statistics.median(
                _seconds(loop, args, reps, chained) for _ in range(repeats)) / (
                reps * len(args)) * 1e9
    return out


def _seconds(loop, args, reps, chained) -> float:
    start = time.perf_counter()
    loop(args, reps, chained)
    return time.perf_counter() - start


def floors(scene: Mapping, counted: Mapping, samples: str | Path,
           kernel_ns_per_shot_step: float, repeats: int = 7) -> list[dict]:
    """Rows (stage, calls per scene and per shot-step, ns per call alone, floor in ns per
    shot-step, share of the kernel) for scene, whose work count_work counted (a process with
    numba off: the bench's child) into counted and samples, and whose kernel took
    kernel_ns_per_shot_step."""
    costs = unit_costs(scene, samples, repeats)
    shot_steps = max(counted["metrics"]["shot_steps"], 1.0)
    calls = counted["calls"]
    rows = []
    for name, what in COUNTED.items():
        n = calls.get(name, 0)
        cost = costs.get(name, {})
        floor = None if not cost else n * cost[False] / shot_steps
        rows.append({"stage": what, "function": name, "calls": n,
                     "per_shot_step": n / shot_steps, "ns_per_call_alone": cost.get(False),
                     "ns_per_call_chained": cost.get(True),
                     "floor_ns_per_shot_step": floor,
                     "chained_ns_per_shot_step": None if not cost else
                     n * cost[True] / shot_steps,
                     "floor_share": None if floor is None else floor / kernel_ns_per_shot_step})
    first = calls.get("schedule first pass", 0)
    rows.append({"stage": "of the contact searches, after a contact (rescans)",
                 "function": "schedule", "calls": calls.get("schedule", 0) - first,
                 "per_shot_step": (calls.get("schedule", 0) - first) / shot_steps})
    rows.append({"stage": "path integration substeps (a lookup and a drag law each)",
                 "function": "path_velocity", "calls": counted["substeps"],
                 "per_shot_step": counted["substeps"] / shot_steps})
    priced = sum(r["floor_ns_per_shot_step"] for r in rows
                 if r.get("floor_ns_per_shot_step") is not None)
    rows.append({"stage": "the rest (control flow, memory, the heap, waiting on results)",
                 "function": "", "floor_ns_per_shot_step": kernel_ns_per_shot_step - priced,
                 "floor_share": 1.0 - priced / kernel_ns_per_shot_step})
    for row in rows:
        row["shot_steps"] = shot_steps
    return rows
