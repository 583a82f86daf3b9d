"""Benchmarks of the solver and the study runner, run on demand (``peen-doe bench``).

Never timed in unit tests. The machines are shared and noisy, so every figure is a median of
repeated runs, and every ratio compares runs interleaved in the same invocation (variant A, B,
C, then A, B, C again ...), so that a change of load hits all of them alike.

Parts (``peen-doe bench --only PART``), each written to ``results/bench/<part>.md`` (+ csv, png);
``summary.md`` gathers the latest of every part:

* ``scene``: shots/s per core and particle-steps/s, reference scene 2D and 3D, default accuracy.
* ``switches``: the reference scene with each physics piece or output switched off, the cost of
  one shot in flight per step, and the breakdown of where a shot-step's time goes.
* ``floors``: the reference scene's work counted (air lookups, drag laws, pair tests, contact
  searches, events) and the floor of each priced stage: its calls at the cost of each alone
  (``doe.floors``).
* ``scaling``: kernel cost per step against the shots in flight (clouds of 1e2 to 1e5 shots at
  the reference jet's density), with and without shot-shot collisions; log-log slope.
* ``study``: a 40-run study of the reference scene on 1 and 2 workers.
* ``warmup``: JIT warm-up of a fresh process, cold (empty numba cache) and cached.
* ``baseline``: each shot integrated by scipy's ``solve_ivp``, collisions ignored (the paper's
  Matlab approach), the air from the series and from the solver's own table, side by side with
  the solver.
* ``search`` (opt-in, minutes): the drift's choice between its two contact searches (every pair,
  or cells sized by the velocity bounds) against each forced, on clouds, the dense jet and
  Table 1 at several steps, for candidate values of the choice's cost constant
  (``solver.simulation.CELL_COST``): how far each leaves the kernel from the faster search.
* ``large`` (opt-in, minutes): a 3D scene of 1e6 shots at Table 1's 5 kg/min, and the peak
  memory of 1e4, 1e5 and 1e6 shots; the dense jet's geometry (a wider nozzle and plate) at mass
  flows of 5-100 kg/min: the cost per step against the shots in flight, as a power law, and
  each flow again with contacts off, which prices what the contacts cost per collision.
* ``sobol`` (opt-in, minutes): a 3072-run Sobol study over Table 2 (N = 256, second order).
* ``against`` (with ``--against PATH``): the reference scenes run by this code and by another
  checkout (an earlier commit, say) in pairs of processes at once, one per core: the ratio of
  two versions on a machine whose speed drifts within minutes.
* ``profile`` (opt-in, minutes, needs Linux perf): where the reference scenes' time goes,
  sampled, per kernel function and per library outside the kernel (``doe.profile``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from solver import simulate
from solver.inputs import InputError
from solver.scene import load_scene
from solver.step import DEFAULT_TOLERANCE

REFERENCE = {"dimension": 2, "shots": 250, "seed": 1}
REFERENCE_3D = {**REFERENCE, "dimension": 3}
REFERENCE_SCENES = {"reference 2D (Table 1)": REFERENCE, "reference 3D (Table 1)": REFERENCE_3D}
PARTS = ("scene", "switches", "floors", "scaling", "study", "warmup", "baseline", "search",
         "large", "sobol", "against", "profile")
DEFAULT_PARTS = ("scene", "switches", "floors", "scaling", "study", "warmup", "baseline")
OPT_IN = ("search", "large", "sobol", "against", "profile")
SEARCH_COSTS = (4.0, 16.0, 48.0, 96.0)  # the search part's candidates for CELL_COST
SEARCH_STEPS_US = (2500.0, 625.0, 312.0, 156.0)  # the default step, and finer ones
SCALING_TARGETS = (1e2, 3e2, 1e3, 3e3, 1e4, 3e4, 1e5)
SCALING_TIME_S = 0.004  # simulated time of a scaling run: 20 steps, the cloud falls ~110 mm
SCALING_STEP_US = 200.0  # fixed, so that every cloud takes the same steps whatever its spread
# A cloud at the reference jet's density in flight (93 shots in ~190 cm3 in 3D, 21 in ~70 cm2
# of the planar section), in a slab 20-110 mm above the plate, falling at the exit speed with
# a 7 m/s spread: its size grows with the shots, its density does not.
CLOUD_DENSITY = {3: 0.5e6, 2: 0.3e4}  # shots per m3 (3D), per m2 (2D)
CLOUD_SLAB_M = (0.02, 0.11)
PLATE_HALF_WIDTH_MAX_M = 10.0  # the scene schema's limit (plate.half_width_mm)
SHOTS_PER_S_TARGET = {2: 3e5, 3: 2e5}  # per core, the reference scene at its defaults (issue 17)
LARGE_SHOTS = (10_000, 100_000, 1_000_000)
LARGE_TARGET_S = 5.0  # a 3D blast of 1e6 shots at 5 kg/min on one core (issue 17)
DENSE_JET = {"nozzle": {"mass_flow_kg_min": 50.0, "diameter_mm": 30.0},
             "plate": {"half_width_mm": 300.0}}  # ten times Table 1's flow, an exit that passes it
# the dense jet's geometry at these mass flows (kg/min), with DENSE_SHOTS_PER_KG_MIN shots per
# kg/min, so that every flow emits for the same time (0.8 s) and the shots in flight grow with
# the flow, not with the run's length (its ramp-up and tail are the same share of each run)
DENSE_FLOWS = (5.0, 10.0, 20.0, 50.0, 100.0)
DENSE_SHOTS_PER_KG_MIN = 2000
SOBOL_TARGET_S = 600.0
STUDY_RATIO_TARGET = 1.8
INTERLEAVED_REPEATS = 41  # runs per median of the scene and switches parts: a run is a few ms
# the seeds the scene part pools beside the reference scene's own (its default, 1): a seed is a
# draw of the nozzle, and the pooled figure says whether the reference draw's cost is typical
POOLED_SEEDS = tuple(range(1, 9))


def _with(scene: Mapping, **sections: Mapping) -> dict:
    """A copy of scene with the given sections updated (physics={...}, outputs={...}, ...)."""
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in scene.items()}
    for name, values in sections.items():
        out[name] = {**out.get(name, {}), **values}
    return out


# --------------------------------------------------------------------------------------------
# Timing helpers
# --------------------------------------------------------------------------------------------


def _iqr(values: Sequence[float]) -> float:
    q1, _, q3 = statistics.quantiles(values, n=4) if len(values) > 1 else (0.0, 0.0, 0.0)
    return q3 - q1


def interleaved(scenes: Mapping[str, Mapping | Sequence[Mapping]],
                repeats: int = 5) -> dict[str, dict]:
    """Time simulate() on each scene, after one warm-up call each, interleaving the repeats. A
    label may name several scenes (the seeds of one scene): each repeat runs each of them, and
    the label's figures pool them.

    Returns per label: medians of the total and kernel wall times, the spread of the totals
    (interquartile range over the median: a shared machine's outliers do not set it), the
    metrics of the runs (means over a label's scenes) and the derived rates (per core: one
    process, one thread).
    """
    groups = {label: [scene] if isinstance(scene, Mapping) else list(scene)
              for label, scene in scenes.items()}
    for group in groups.values():
        for scene in group:
            simulate(scene)
    totals = {label: [] for label in groups}
    kernels = {label: [] for label in groups}
    metrics = {label: {} for label in groups}  # each scene's metrics, from its last run
    for _ in range(repeats):
        for label, group in groups.items():
            for k, scene in enumerate(group):
                start = time.perf_counter()
                result = simulate(scene)
                totals[label].append(time.perf_counter() - start)
                kernels[label].append(result.timings["kernel"])
                metrics[label][k] = result.metrics
    out = {}
    for label in groups:
        total = statistics.median(totals[label])
        kernel = statistics.median(kernels[label])
        m = {key: statistics.fmean(run[key] for run in metrics[label].values())
             for key in ("shots", "steps", "shot_steps", "shot_collisions")}
        out[label] = {
            "seconds": total,
            "kernel_s": kernel,
            "spread": _iqr(totals[label]) / total,
            "scenes": len(groups[label]),
            "shots": m["shots"],
            "steps": m["steps"],
            "shot_steps": m["shot_steps"],
            "in_flight": m["shot_steps"] / max(m["steps"], 1.0),
            "shot_collisions": m["shot_collisions"],
            "shots_per_s": m["shots"] / total,
            "shot_steps_per_s": m["shot_steps"] / kernel,
            "ns_per_shot_step": kernel / max(m["shot_steps"], 1.0) * 1e9,
            "us_per_step": kernel / max(m["steps"], 1.0) * 1e6,
            "repeats": repeats,
        }
    return out


def scene_speed(scene: Mapping, repeats: int = 7) -> dict[str, float]:
    """Median wall time of simulate(scene) after one warm-up call, and the rates it implies."""
    return interleaved({"scene": scene}, repeats)["scene"]


def _python_child(task: str, payload: Mapping, timeout: float | None,
                  env: Mapping[str, str] | None = None) -> tuple[list[dict], bool]:
    """Run ``_child(task, payload)`` in a fresh interpreter, with env added to this one's
    environment; its JSON lines, and whether it finished before the timeout (the lines printed
    before a timeout are kept)."""
    code = "import sys, json; from doe.bench import _child; _child(sys.argv[1], sys.argv[2])"
    cmd = [sys.executable, "-c", code, task, json.dumps(payload)]
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False,
                             env=None if env is None else {**os.environ, **env})
        out, finished = run.stdout, True
        if run.returncode != 0:
            raise RuntimeError(f"bench child {task} failed:\n{run.stderr[-3000:]}")
    except subprocess.TimeoutExpired as expired:
        out, finished = expired.stdout or "", False
        if isinstance(out, bytes):
            out = out.decode(errors="replace")
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    return rows, finished


def _peak_rss_mb() -> float:
    """This process's peak resident memory, MB. On Linux VmHWM, the peak of this program's own
    memory: ru_maxrss carries over the forked parent's size across exec, so a child of a large
    bench process would report the parent's size and hide any growth below it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(task: str, payload_json: str) -> None:
    """Entry point of the measurement subprocesses (one JSON line per measurement)."""
    payload = json.loads(payload_json)
    if task == "scaling":  # the scene is built here: a large cloud's states pass no argv limit
        dimension, target, collisions, sim_time = payload["cloud"]
        # compile / load this specialisation on a small cloud: the same types, any size
        simulate(_with(scaling_scene(dimension, 10, collisions, sim_time, seed=2),
                       solver={"max_time_s": 0.0004}))
        scene = scaling_scene(dimension, target, collisions, sim_time)
        kernels, totals, result = [], [], None
        start_all = time.perf_counter()
        for _ in range(payload["repeats"]):
            start = time.perf_counter()
            result = simulate(scene)
            totals.append(time.perf_counter() - start)
            kernels.append(result.timings["kernel"])
            if time.perf_counter() - start_all > payload["budget_s"]:
                break
        m = result.metrics
        print(json.dumps({"kernel_s": statistics.median(kernels), "kernel_all": kernels,
                          "total_s": statistics.median(totals), "steps": m["steps"],
                          "shot_steps": m["shot_steps"], "shots": m["shots"],
                          "shot_collisions": m["shot_collisions"],
                          "plate_impacts": m["plate_impacts"]}), flush=True)
    elif task == "memory":
        simulate(payload["warm"])
        rss_before = _peak_rss_mb()
        start = time.perf_counter()
        result = simulate(payload["scene"])
        total = time.perf_counter() - start
        m = result.metrics
        print(json.dumps({"total_s": total, "kernel_s": result.timings["kernel"],
                          "rss_before_mb": rss_before, "peak_rss_mb": _peak_rss_mb(),
                          "shots": m["shots"], "steps": m["steps"],
                          "shot_steps": m["shot_steps"], "status": result.status,
                          "shot_collisions": m["shot_collisions"],
                          "absorbed_energy_J": m["absorbed_energy_J"]}), flush=True)
    elif task == "loop":  # the reference scene again and again for a while: its median
        simulate(payload["scene"])
        times = []
        start_all = time.perf_counter()
        while time.perf_counter() - start_all < payload["seconds"]:
            start = time.perf_counter()
            simulate(payload["scene"])
            times.append(time.perf_counter() - start)
        print(json.dumps({"median_s": statistics.median(times), "runs": len(times)}),
              flush=True)
    elif task == "counts":  # (with numba off: see floors_part)
        from doe import floors

        print(json.dumps(floors.count_work(payload["scene"], payload["samples"])), flush=True)
    else:
        raise ValueError(f"unknown bench child task {task!r}")


def parallel_capacity(seconds: float = 5.0, repeats: int = 2, scene: Mapping = REFERENCE
                      ) -> dict:
    """How many cores' worth of work two independent processes get on this machine right now:
    2 x (median scene time alone) / (median scene time when two run at once), interleaved
    alone, pair, alone, pair ... (2.0 on two free cores; less under others' load or with
    overcommitted virtual cores). Bounds any 2-worker speed-up."""
    import concurrent.futures as cf

    payload = {"scene": dict(scene), "seconds": seconds}
    alone, pair = [], []
    for _ in range(repeats):
        alone.append(_python_child("loop", payload, None)[0][0]["median_s"])
        with cf.ThreadPoolExecutor(2) as pool:
            got = list(pool.map(lambda _: _python_child("loop", payload, None)[0][0], range(2)))
        pair.append(statistics.median(g["median_s"] for g in got))
    a, b = statistics.median(alone), statistics.median(pair)
    return {"alone_s": a, "pair_s": b, "capacity": 2.0 * a / b}


def jit_warmup() -> dict[str, float]:
    """Seconds for a fresh process to import the solver and run a 1-shot scene, with an empty
    numba cache (cold: compiles everything) and again with the cache that run left (cached)."""
    code = ("import time; t = time.perf_counter(); from solver import simulate; "
            "simulate({'shots': 1}); print(time.perf_counter() - t)")
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "cached"):
            run = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                 capture_output=True, text=True)
            out[label] = float(run.stdout.strip().splitlines()[-1])
    return out


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


@dataclass
class Section:
    """One part's outcome: a markdown body, its rows (written as csv) and figure paths."""

    part: str
    title: str
    body: str
    rows: list[dict] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    seconds: float = 0.0


def _table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.1f} ms" if seconds < 10 else f"{seconds:.1f} s"


def _verdict(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def scene_part(repeats: int = INTERLEAVED_REPEATS, shots: int = 250) -> Section:
    """Shots/s per core and particle-steps/s of the reference scene, 2D and 3D."""
    events = {"events": True}
    scenes = {"reference 2D (Table 1)": {**REFERENCE, "shots": shots},
              "reference 3D (Table 1)": {**REFERENCE_3D, "shots": shots},
              "reference 2D, event tables on": _with({**REFERENCE, "shots": shots},
                                                     outputs=events),
              "reference 3D, event tables on": _with({**REFERENCE_3D, "shots": shots},
                                                     outputs=events)}
    seeds = f"seeds {POOLED_SEEDS[0]}-{POOLED_SEEDS[-1]} pooled"
    for dimension, reference in ((2, REFERENCE), (3, REFERENCE_3D)):
        scenes[f"reference {dimension}D, {seeds}"] = [
            {**reference, "shots": shots, "seed": seed} for seed in POOLED_SEEDS]
    got = interleaved(scenes, repeats)
    for dimension, reference in ((2, REFERENCE), (3, REFERENCE_3D)):  # each scene alone
        got[f"reference {dimension}D, back to back"] = scene_speed(
            {**reference, "shots": shots}, repeats)
    rows, table = [], []
    for label, s in got.items():
        rows.append({"scene": label, **s})
        table.append([label, int(s["shots"]), _ms(s["seconds"]), _ms(s["kernel_s"]),
                      _ms(s["seconds"] - s["kernel_s"]), f"{s['shots_per_s']:.3g}",
                      f"{s['shot_steps_per_s']:.3g}",
                      f"{s['in_flight']:.0f}", f"{s['spread']:.0%}"])
    best2d = got["reference 2D (Table 1)"]["shots_per_s"]
    best3d = got["reference 3D (Table 1)"]["shots_per_s"]
    with_events = got["reference 2D, event tables on"]["shots_per_s"]
    pooled2d = got[f"reference 2D, {seeds}"]["shots_per_s"]
    pooled3d = got[f"reference 3D, {seeds}"]["shots_per_s"]
    alone2d = got["reference 2D, back to back"]["shots_per_s"]
    alone3d = got["reference 3D, back to back"]["shots_per_s"]
    body = "\n".join([
        f"Default accuracy (kdk, `solver.tolerance` {DEFAULT_TOLERANCE:g}: a step of "
        f"{load_scene(REFERENCE).step * 1e6:.0f} us in the reference scene, its error "
        f"measured by `peen-doe verify convergence`); medians of {repeats} interleaved runs "
        f"after a warm-up run; one process, one thread (per core).",
        "",
        _table(["scene", "shots", "time per scene", "of it kernel", "outside the kernel",
                "shots/s per core",
                "shot-steps/s (kernel)", "mean shots in flight", "spread (IQR/median)"],
               table),
        "",
        f"Targets per core on the reference scene (its defaults: histograms on, per-shot "
        f"event tables off): 2D {SHOTS_PER_S_TARGET[2]:.0e} shots/s, "
        f"{_verdict(best2d >= SHOTS_PER_S_TARGET[2])} ({best2d:.3g}, "
        f"{best2d / SHOTS_PER_S_TARGET[2]:.2f} of it); 3D {SHOTS_PER_S_TARGET[3]:.0e}, "
        f"{_verdict(best3d >= SHOTS_PER_S_TARGET[3])} ({best3d:.3g}, "
        f"{best3d / SHOTS_PER_S_TARGET[3]:.2f} of it). The targets are on the reference scene's "
        f"own seed, 1; over seeds {POOLED_SEEDS[0]}-{POOLED_SEEDS[-1]} (other draws of the same "
        f"nozzle, each run in every repeat, medians pooled) 2D gives {pooled2d:.3g} shots/s "
        f"({pooled2d / SHOTS_PER_S_TARGET[2]:.2f} of its target) and 3D {pooled3d:.3g} "
        f"({pooled3d / SHOTS_PER_S_TARGET[3]:.2f}). Back to back (after the interleaved runs, "
        f"one scene run after run, as a study's runs of one scene follow each other) 2D gives "
        f"{alone2d:.3g} and 3D {alone3d:.3g}: an interleaved run follows another scene (the "
        f"event tables' pandas among them) whose memory it has to reload, so the targets are "
        f"judged on the slower figure. With the event tables "
        f"(`outputs.events: true`) 2D gives {with_events:.3g} shots/s. 'time per scene' is the "
        f"whole simulate() call; 'kernel' is the time loop alone; 'outside the kernel' is the "
        f"scene check, the flow table (from its cache), the nozzle sampling and the result "
        f"(with the events, their pandas tables).",
    ])
    return Section("scene", "Reference scene: shots per second per core", body, rows)


def switches_part(repeats: int = INTERLEAVED_REPEATS, shots: int = 250) -> Section:
    """The reference scene with each piece switched off, one shot in flight, the breakdown."""
    ref = _with({**REFERENCE, "shots": shots}, outputs={"events": True})  # every output on
    quiet = {"events": False, "histograms": False}
    scenes = {
        "full (reference 2D, event tables on)": ref,
        "no shot-shot collisions": _with(ref, physics={"shot_collisions": False}),
        "still air (jet off)": _with(ref, physics={"jet": False}),
        "no drag": _with(ref, physics={"drag": False}),
        "no events": _with(ref, outputs={"events": False}),
        "no histograms": _with(ref, outputs={"histograms": False}),
        "no events, no histograms": _with(ref, outputs=quiet),
        "trajectories of 100 shots on": _with(ref, outputs={"trajectories": 100}),
        "no collisions, no events, no histograms":
            _with(ref, physics={"shot_collisions": False}, outputs=quiet),
        "no collisions, still air, no outputs":
            _with(ref, physics={"shot_collisions": False, "jet": False}, outputs=quiet),
        "no collisions, no drag, no outputs (ballistic)":
            _with(ref, physics={"shot_collisions": False, "drag": False}, outputs=quiet),
        # one shot at a time (20 shots/s): the fixed cost of a step
        "1 shot in flight (full physics)": _with({**REFERENCE, "shots": 20},
                                                 nozzle={"rate_shots_s": 20.0},
                                                 outputs={"events": True}),
        "1 shot in flight, no collisions, no outputs":
            _with({**REFERENCE, "shots": 20}, nozzle={"rate_shots_s": 20.0},
                  physics={"shot_collisions": False}, outputs=quiet),
    }
    got = interleaved(scenes, repeats)
    full = got["full (reference 2D, event tables on)"]
    rows, table = [], []
    for label, s in got.items():
        saving = 1.0 - s["kernel_s"] / full["kernel_s"]
        rows.append({"scene": label, **s, "kernel_saving": saving})
        table.append([label, _ms(s["seconds"]), _ms(s["kernel_s"]), f"{saving:+.0%}",
                      f"{s['shot_steps']:.0f}", f"{s['ns_per_shot_step']:.0f}",
                      f"{s['us_per_step']:.1f}", f"{s['spread']:.0%}"])
    ns = {label: s["ns_per_shot_step"] for label, s in got.items()}
    nocoll_quiet = ns["no collisions, no events, no histograms"]
    breakdown = [
        ("shot-shot contacts (cells, pair times, collisions)",
         ns["no events, no histograms"] - nocoll_quiet),
        ("events and histograms (with collisions)",
         ns["full (reference 2D, event tables on)"] - ns["no events, no histograms"]),
        ("air velocity lookup (flow table)",
         nocoll_quiet - ns["no collisions, still air, no outputs"]),
        ("drag law (two rates per kick) and exponential update",
         ns["no collisions, still air, no outputs"]
         - ns["no collisions, no drag, no outputs (ballistic)"]),
        ("the rest: drift, plate contacts, the event heap, leaving, gravity kick",
         ns["no collisions, no drag, no outputs (ballistic)"]),
    ]
    total_ns = ns["full (reference 2D, event tables on)"]
    one = got["1 shot in flight, no collisions, no outputs"]
    body = "\n".join([
        f"Reference 2D scene ({shots} shots) with one piece off at a time; medians of {repeats} "
        "interleaved runs. 'saving' is the kernel time saved against the full scene (a switched-"
        "off piece changes the paths too, e.g. without drag shots bounce longer: compare the "
        "cost per shot-step). 'per step' is kernel time over steps taken.",
        "",
        _table(["scene", "time per scene", "kernel", "kernel saving", "shot-steps",
                "ns per shot-step", "us per step", "spread (IQR/median)"], table),
        "",
        "Where a shot-step's time goes in the full reference scene (differences of the "
        "per-shot-step costs above; differences of noisy medians, so small entries can come out "
        "negative):",
        "",
        _table(["piece", "ns per shot-step", "share"],
               [[name, f"{v:.0f}", f"{v / total_ns:.0%}"] for name, v in breakdown]
               + [["total (full scene)", f"{total_ns:.0f}", "100%"]]),
        "",
        f"Per-step overhead: with one shot in flight a step costs {one['us_per_step']:.2f} us "
        f"(kernel over steps; no collisions, no outputs), against "
        f"{full['us_per_step']:.1f} us per step for the full scene's "
        f"{full['in_flight']:.0f} shots in flight.",
    ])
    return Section("switches", "What each piece costs (switches) and where the time goes",
                   body, rows)


def floors_part(repeats: int = INTERLEAVED_REPEATS, shots: int = 250) -> Section:
    """The reference scenes' work, counted, and the floor of each priced stage (doe.floors)."""
    from doe import floors

    scenes = {f"reference {d}D": {**r, "shots": shots} for d, r in ((2, REFERENCE),
                                                                      (3, REFERENCE_3D))}
    got = interleaved(scenes, repeats)

    def cell(value, form):
        return "" if value is None else format(value, form)

    rows, parts = [], []
    for label, scene in scenes.items():
        kernel = got[label]["ns_per_shot_step"]
        with tempfile.TemporaryDirectory() as folder:
            samples = str(Path(folder) / "samples.npz")
            counted, finished = _python_child("counts", {"scene": scene, "samples": samples},
                                              600.0, env={"NUMBA_DISABLE_JIT": "1"})
            if not finished:
                raise RuntimeError(f"bench floors: counting {label}'s work took over 600 s")
            stages = floors.floors(scene, counted[0], samples, kernel, repeats=7)
        rows += [{"scene": label, "kernel_ns_per_shot_step": kernel, **r} for r in stages]
        parts += [f"**{label}**: the kernel {kernel:.0f} ns per shot-step "
                  f"({stages[0]['shot_steps']:.0f} shot-steps), median of {repeats} runs.", "",
                  _table(["stage", "calls", "per shot-step", "ns per call alone",
                          "chained", "floor, ns per shot-step", "chained", "of the kernel"],
                         [[r["stage"], cell(r.get("calls"), ".0f"),
                           cell(r.get("per_shot_step"), ".2f"),
                           cell(r.get("ns_per_call_alone"), ".1f"),
                           cell(r.get("ns_per_call_chained"), ".1f"),
                           cell(r.get("floor_ns_per_shot_step"), ".0f"),
                           cell(r.get("chained_ns_per_shot_step"), ".0f"),
                           cell(r.get("floor_share"), ".0%")] for r in stages]), ""]
    body = "\n".join([
        "Each scene run once with numba off, counting the kernel's calls; then each priced "
        "function alone in a compiled loop over the scene's own arguments, in the scene's "
        "order: 'alone' is a call's cost when the calls are independent (their throughput), "
        "'chained' when each waits on the one before (their latency, the bound of a serial "
        "chain such as a path integration's substeps). A stage's floor is its calls at the "
        "cost alone; 'the rest' is the kernel's time less the floors: control flow, the event "
        "heap, the contact searches' sweeps, memory, and waiting on results that the loops "
        "alone do not wait on.", "", *parts])
    return Section("floors", "Where a shot-step's time goes: the work counted, and its floors",
                   body, rows)


def cloud_size(dimension: int, count: int) -> tuple[float, float]:
    """(side of the cloud's square or line, the plate half-width that holds it), m."""
    thickness = CLOUD_SLAB_M[1] - CLOUD_SLAB_M[0]
    side = (count / (CLOUD_DENSITY[dimension] * thickness)) ** (1.0 / (dimension - 1))
    return side, 0.5 * side * math.sqrt(dimension - 1) + 0.05  # the cloud's corners, a margin


def scaling_scene(dimension: int, target: float, collisions: bool,
                  sim_time: float = SCALING_TIME_S, seed: int = 1) -> dict | None:
    """A cloud of `target` shots at the reference jet's density (CLOUD_DENSITY), all released
    at t = 0 in a slab above the plate, falling at the reference exit speed with a spread,
    through the reference jet's air, cut at `sim_time`; events off. Its cost per step against
    its size is the contact search's scaling at a fixed density. None if the cloud would need
    a plate wider than the scene schema allows."""
    count = int(target)
    side, half_width = cloud_size(dimension, count)
    if half_width > PLATE_HALF_WIDTH_MAX_M:
        return None
    rng = np.random.default_rng(seed)
    lateral = rng.uniform(-0.5 * side, 0.5 * side, (count, dimension - 1))
    height = rng.uniform(*CLOUD_SLAB_M, (count, 1))
    velocity = rng.normal(0.0, 7.0, (count, dimension))
    velocity[:, -1] -= 28.0
    states = np.hstack([lateral, height, velocity])
    return _with({"dimension": dimension, "seed": seed,
                  "injection": {"initial_states": states.tolist()}},
                 plate={"half_width_mm": half_width * 1e3},
                 solver={"max_time_s": sim_time, "step_us": SCALING_STEP_US},
                 physics={"shot_collisions": collisions}, outputs={"events": False})


def scaling_part(targets: Sequence[float] = SCALING_TARGETS, repeats: int = 3,
                 dimensions: Sequence[int] = (3, 2), point_timeout: float = 90.0,
                 sim_time: float = SCALING_TIME_S, out_dir: Path | None = None) -> Section:
    """Kernel cost per step against mean shots in flight, with and without collisions.

    Each point runs in a fresh process (warm-up first) with a timeout; a series stops at its
    first point that times out. Cost per step = kernel time / steps; mean shots in flight =
    shot-steps / steps, over the whole run (ramp-up included: for a linear cost c0 + c1 n per
    step the two averages obey the same line).
    """
    rows = []
    for dimension in dimensions:
        for collisions in (False, True):
            series = f"{dimension}D, collisions {'on' if collisions else 'off'}"
            for target in targets:
                if cloud_size(dimension, int(target))[1] > PLATE_HALF_WIDTH_MAX_M:
                    break  # the cloud would need a plate wider than the schema's
                got, finished = _python_child(
                    "scaling", {"cloud": [dimension, target, collisions, sim_time],
                                "repeats": repeats, "budget_s": 0.5 * point_timeout},
                    point_timeout)
                if not got:
                    rows.append({"series": series, "dimension": dimension,
                                 "collisions": collisions, "target": target,
                                 "timed_out_s": point_timeout})
                    break
                g = got[0]
                rows.append({"series": series, "dimension": dimension, "collisions": collisions,
                             "target": target,
                             "in_flight": g["shot_steps"] / g["steps"],
                             "us_per_step": g["kernel_s"] / g["steps"] * 1e6,
                             "ns_per_shot_step": g["kernel_s"] / g["shot_steps"] * 1e9,
                             "collisions_per_shot_step": g["shot_collisions"] / g["shot_steps"],
                             "kernel_s": g["kernel_s"], "repeats": len(g["kernel_all"]),
                             "steps": g["steps"], "shots": g["shots"]})
                if not finished:
                    break
    off = {(r["dimension"], r["target"]): r for r in rows
           if not r["collisions"] and "in_flight" in r}
    for r in rows:  # the excess cost of the collisions, per collision
        base = off.get((r["dimension"], r["target"]))
        if r["collisions"] and "in_flight" in r and base and r["collisions_per_shot_step"] > 0:
            r["us_per_collision"] = ((r["ns_per_shot_step"] - base["ns_per_shot_step"])
                                     / r["collisions_per_shot_step"] / 1e3)
    fits = _scaling_fits(rows)
    figures = []
    if out_dir is not None:
        figures.append(_scaling_plot(rows, fits, Path(out_dir) / "scaling.png"))
    table = []
    for r in rows:
        if "timed_out_s" in r:
            table.append([r["series"], f"{r['target']:.0e}", "-", f"> {r['timed_out_s']:.0f} s "
                          "(timed out; larger sizes skipped)", "-", "-", "-", "-"])
        else:
            table.append([r["series"], f"{r['target']:.0e}", f"{r['in_flight']:.3g}",
                          f"{r['us_per_step']:.3g}", f"{r['ns_per_shot_step']:.0f}",
                          f"{r['collisions_per_shot_step']:.3g}",
                          f"{r['us_per_collision']:.0f}" if "us_per_collision" in r else "-",
                          r["repeats"]])
    fit_lines = [f"- {series}: slope {f['slope']:.2f} over {f['points']} points "
                 f"({f['low']:.3g} to {f['high']:.3g} shots in flight); from 1e3 up: "
                 + (f"{f['slope_1e3']:.2f}" if f["slope_1e3"] is not None else "n/a")
                 for series, f in fits.items()]
    body = "\n".join([
        f"Clouds of 1e2 to 1e5 shots at the reference jet's density in flight (3D: "
        f"{CLOUD_DENSITY[3] / 1e6:g} per cm3; 2D: {CLOUD_DENSITY[2] / 1e4:g} per cm2 of the "
        f"planar section), released at once in a slab {CLOUD_SLAB_M[0] * 1e3:.0f}-"
        f"{CLOUD_SLAB_M[1] * 1e3:.0f} mm above the plate, falling at 28 m/s with a 7 m/s "
        f"spread through the reference jet's air, for {sim_time * 1e3:g} ms "
        f"({sim_time / (SCALING_STEP_US * 1e-6):.0f} steps of {SCALING_STEP_US:g} us: most "
        f"reach the plate, rebound and collide); the "
        f"cloud widens with its size, its density does not (2D stops where the plate would "
        f"pass the schema's {PLATE_HALF_WIDTH_MAX_M:g} m). Each point in a fresh process "
        f"after a warm-up run; median kernel time of up to {repeats} runs (fewer when a run is "
        f"long). Cost per step = kernel time / steps; shots in flight = shot-steps / steps.",
        "",
        _table(["series", "target in flight", "mean in flight", "us per step",
                "ns per shot-step", "collisions per shot-step",
                "us per collision (excess over collisions off)", "runs"], table),
        "",
        "Log-log slope of the cost per step against the shots in flight (1 is linear):",
        "",
        *fit_lines,
        "",
        "At a fixed density the candidates per shot, and so the cost per shot-step, stay "
        "flat: the contact search is linear. A denser jet (a higher emission rate, or a wide "
        "nozzle whose shots pile up in the wall jet) costs more per shot-step because it holds "
        "more contacts, which is physics: compare the collisions per shot-step.",
    ])
    return Section("scaling", "Cost per step against shots in flight", body, rows, figures)


def _log_slope(x: Sequence[float], y: Sequence[float]) -> float:
    """The power p of y ~ x^p: the least-squares slope of log y against log x."""
    return float(np.polyfit(np.log10(x), np.log10(y), 1)[0])


def _scaling_fits(rows: list[dict]) -> dict[str, dict]:
    fits = {}
    for series in dict.fromkeys(r["series"] for r in rows):
        pts = [r for r in rows if r["series"] == series and "in_flight" in r]
        if len(pts) < 2:
            continue
        x = [r["in_flight"] for r in pts]
        y = [r["us_per_step"] for r in pts]
        slope = _log_slope(x, y)
        big = [(a, b) for a, b in zip(x, y, strict=True) if math.log10(a) >= 3.0 - 0.1]
        slope_big = _log_slope(*zip(*big, strict=True)) if len(big) >= 2 else None
        fits[series] = {"slope": slope, "slope_1e3": slope_big, "points": len(pts),
                        "low": min(x), "high": max(x)}
    return fits


def _scaling_plot(rows: list[dict], fits: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for series in dict.fromkeys(r["series"] for r in rows):
        pts = [r for r in rows if r["series"] == series and "in_flight" in r]
        if not pts:
            continue
        slope = fits.get(series, {}).get("slope")
        label = series + (f" (slope {slope:.2f})" if slope is not None else "")
        ax.loglog([r["in_flight"] for r in pts], [r["us_per_step"] for r in pts], "o-",
                  label=label)
    done = [r for r in rows if "in_flight" in r]
    if done:
        x0 = min(r["in_flight"] for r in done)
        x1 = max(r["in_flight"] for r in done)
        y0 = min(r["us_per_step"] for r in done)
        ax.loglog([x0, x1], [y0, y0 * x1 / x0], "k:", label="slope 1 (linear)")
    ax.set_xlabel("mean shots in flight")
    ax.set_ylabel("kernel time per step [us] (median)")
    ax.set_title("Cost per step against shots in flight (clouds at the jet's density)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def bench_study(runs_per_level: int = 10, shots: int = 250) -> dict:
    """A study of 4 x runs_per_level runs of the reference scene (restitution 0.4..0.7)."""
    return {"name": "bench_study", "base": {"dimension": 2, "shots": shots},
            "factors": {"C_R": {"path": "plate.restitution", "levels": [0.4, 0.5, 0.6, 0.7]}},
            "design": {"type": "full_factorial"}, "replicates": runs_per_level, "seed": 1}


TABLE2_STUDY = Path(__file__).resolve().parent.parent / "studies" / "table2.yaml"


def study_part(repeats: int = 3, sizes: Sequence[int] = (10, 100, 400), shots: int = 250,
               workers: Sequence[int] = (1, 2), capacity_seconds: float = 5.0,
               table2: bool = True) -> Section:
    """Wall time of run_study on 1 and 2 workers, interleaved, and of its runs' phase alone:
    studies of 4 x size runs of the reference scene, and the main job, studies/table2.yaml.

    The reference studies pass ``model=simulate``: run_study then skips the base scene's
    figures (it draws them only for the default model). table2.yaml runs as `peen-doe run`
    runs it, figures included. Workers are forked from this process, which has run the scenes
    (and drawn the figures) once already, so they start compiled.
    """
    from doe import runner
    from doe.study import load_study

    cases = [(f"reference scene, {4 * size} runs", load_study(bench_study(size, shots)),
              simulate) for size in sizes]
    if table2 and TABLE2_STUDY.is_file():
        cases.append(("studies/table2.yaml (its figures too)", load_study(TABLE2_STUDY), None))
    rows, table, notes = [], [], []
    capacity = parallel_capacity(capacity_seconds) if capacity_seconds > 0 else None
    for label, study, model in cases:
        simulate(study.runs[0].scene)  # warm this process: the forked workers inherit it
        if model is None:
            with tempfile.TemporaryDirectory() as tmp:
                runner.write_base_figures(study, Path(tmp))
        phase_model = model or runner._default_model()
        walls = {w: [] for w in workers}
        phases = {w: [] for w in workers}
        run_times = []
        for _ in range(repeats):
            for w in workers:
                with tempfile.TemporaryDirectory() as tmp:
                    start = time.perf_counter()
                    ds = runner.run_study(study, workers=w, out_dir=tmp, model=model,
                                          progress="off")
                    walls[w].append(time.perf_counter() - start)
                run_times.extend(float(v) for v in ds["wall_time_s"].values)
                execute = runner._serial if w == 1 else runner._process_pool
                start = time.perf_counter()
                for _run, _record in execute(list(study.runs), phase_model, w, None):
                    pass
                phases[w].append(time.perf_counter() - start)
        n = len(study.runs)
        for w in workers:
            wall, phase = statistics.median(walls[w]), statistics.median(phases[w])
            rows.append({"study": label, "runs": n, "workers": w, "wall_s": wall,
                         "runs_phase_s": phase, "runs_per_s": n / wall, "wall_all": walls[w],
                         "phase_all": phases[w], "median_run_s": statistics.median(run_times)})
            table.append([label, n, w, f"{wall:.2f} s", f"{n / wall:.1f}", f"{phase:.2f} s",
                          f"{n / phase:.1f}", _ms(statistics.median(run_times))])
        if 1 in workers and 2 in workers:
            ratio = statistics.median(walls[1]) / statistics.median(walls[2])
            ratio_phase = statistics.median(phases[1]) / statistics.median(phases[2])
            rows.append({"study": label, "runs": n, "workers": "ratio", "wall_ratio": ratio,
                         "phase_ratio": ratio_phase})
            notes.append(f"- {label}: {ratio:.2f}x for the whole study, {ratio_phase:.2f}x "
                         f"for the runs phase (aim >= {STUDY_RATIO_TARGET}x: "
                         f"{_verdict(ratio >= STUDY_RATIO_TARGET)})")
    body_lines = [
        "`doe.run_study` on studies of the reference scene (restitution 0.4 to 0.7, replicated; "
        "base-scene figures skipped) and on studies/table2.yaml (25 design points, its base "
        "figures drawn by a worker beside the runs), fresh output folder each time; 'runs "
        "phase' is the runner's executor alone (no run store, no dataset, no figures). Medians "
        f"of {repeats} interleaved repeats.",
        "",
        _table(["study", "runs", "workers", "wall time", "runs/s", "runs phase",
                "runs/s (runs phase)", "median time of one run"], table),
    ]
    if capacity is not None:
        rows.append({"workers": "capacity", **capacity})
        notes.append(f"- the machine's own bound, measured just before: two independent "
                     f"processes each running the reference scene take "
                     f"{capacity['pair_s'] * 1e3:.1f} ms per scene against "
                     f"{capacity['alone_s'] * 1e3:.1f} ms for one alone (medians over "
                     f"{capacity_seconds:g} s, twice): {capacity['capacity']:.2f} cores' worth of "
                     f"work for two processes, so no 2-worker study can exceed "
                     f"{capacity['capacity']:.2f}x here")
    if notes:
        body_lines += ["", "Speed-up on 2 workers:", "", *notes, "",
                       "Against the ratio: the serial part (loading the study, writing the run "
                       "records and the netCDF dataset), starting the pool, and the other "
                       "engineers' load on the 2 shared cores (see the load average above)."]
    return Section("study", "Study throughput on 1 and 2 workers", "\n".join(body_lines), rows)


def warmup_part(repeats: int = 3) -> Section:
    """JIT warm-up of a fresh process, cold and cached, median of `repeats` fresh caches."""
    got = [jit_warmup() for _ in range(repeats)]
    cold = statistics.median(g["cold"] for g in got)
    cached = statistics.median(g["cached"] for g in got)
    rows = [{"cold_s": g["cold"], "cached_s": g["cached"]} for g in got]
    body = (f"A fresh process imports the solver and runs a 1-shot scene: cold (empty numba "
            f"cache, so it compiles the kernel) {cold:.1f} s, cached {cached:.2f} s (medians of "
            f"{repeats}, each with a new cache folder). Each other combination of switches "
            f"compiles on first use (then is cached). A study's workers load the cache, or are "
            f"forked from a parent that has run the base scene.")
    return Section("warmup", "JIT warm-up, cold and cached", body, rows)


# --------------------------------------------------------------------------------------------
# The baseline a user would otherwise write: solve_ivp per shot with the series flow
# --------------------------------------------------------------------------------------------


BASELINE_FLOWS = ("series", "table")


def baseline_shots(scene: Mapping, shots: int, rtol: float = 1e-3, atol: float = 1e-6,
                   flow: str = "series") -> list[dict]:
    """Integrate eq. (2) for the first `shots` shots of the scene's nozzle with scipy's
    ``solve_ivp`` (RK45), until the shot reaches the plate; collisions ignored. The air velocity
    at one point per right-hand-side call: flow "series" sums the series
    (``solver.flow.air_velocity``, numpy); "table" interpolates the solver's own flow table
    (``solver.flow.interpolate``, numba), as a user who tabulated the field would.

    2D integrates (x, z, vx, vz), 3D (x, y, z, vx, vy, vz). Returns per shot: the first-impact
    time and normal velocity, right-hand-side calls and wall seconds.
    """
    from scipy.integrate import solve_ivp

    from solver.drag import drag_rate, effective_gravity, inertia_factor
    from solver.flow import DEFAULT_TERMS, air_velocity, interpolate
    from solver.nozzle import Nozzle
    from solver.scene import load_scene
    from solver.simulation import scene_flow_table

    if flow not in BASELINE_FLOWS:
        raise ValueError(f"flow must be one of {', '.join(BASELINE_FLOWS)}; got {flow!r}")
    sc = load_scene(scene)
    nozzle = Nozzle(sc)
    times, states = nozzle.sample(shots)
    radius_n = sc.nozzle_radius
    k, wc = nozzle.k, nozzle.centreline_velocity
    terms = sc.flow_terms or DEFAULT_TERMS  # air_velocity's default: what a user would call
    table, table_length = scene_flow_table(sc, nozzle) if flow == "table" else (None, 1.0)
    table = None if table is None else table.arrays()
    factor = inertia_factor(sc.density_ratio, sc.added_mass)
    g = effective_gravity(sc.gravity, sc.density_ratio, sc.added_mass)
    d, rho, mu, ratio = sc.shot_diameter, sc.air_density, sc.air_viscosity, sc.density_ratio
    planar = sc.dimension == 2
    calls = [0]

    def air(x, y, z):
        r = math.hypot(x, y)
        if table is None:
            ur, uz = air_velocity(np.array([r / radius_n]), np.array([max(z, 0.0) / radius_n]),
                                  k, sc.standoff / radius_n, sc.wall_jet, terms)
            ur, uz = float(ur[0]) * wc, float(uz[0]) * wc
        else:
            ur, uz = interpolate(table, r / table_length, z / table_length)
            ur, uz = ur * wc, uz * wc
        if r > 0.0:
            return ur * x / r, ur * y / r, uz
        return 0.0, 0.0, uz

    def rhs(t, s):
        calls[0] += 1
        if planar:
            x, z, vx, vz = s
            y = vy = 0.0
        else:
            x, y, z, vx, vy, vz = s
        fx, fy, fz = air(x, y, z) if sc.jet else (0.0, 0.0, 0.0)
        wx, wy, wz = fx - vx, fy - vy, fz - vz
        rate = drag_rate(math.sqrt(wx * wx + wy * wy + wz * wz), d, rho, mu, factor, ratio) \
            if sc.drag else 0.0
        ax, ay, az = wx * rate + g[0], wy * rate + g[1], wz * rate + g[2]
        return [vx, vz, ax, az] if planar else [vx, vy, vz, ax, ay, az]

    zi = 1 if planar else 2

    def plate(t, s):
        return s[zi] - 0.5 * d

    def leaves(t, s):  # beyond the plate's edge: it never reaches the plate
        return sc.half_width - (abs(s[0]) if planar else math.hypot(s[0], s[1]))

    plate.terminal, plate.direction = True, -1.0
    leaves.terminal = True
    out = []
    for i in range(len(times)):
        s0 = states[i, [0, 2, 3, 5]] if planar else states[i]
        calls[0] = 0
        with warnings.catch_warnings():  # RK45's trial points may stray beyond the plate
            warnings.simplefilter("ignore", RuntimeWarning)
            start = time.perf_counter()
            sol = solve_ivp(rhs, (0.0, 1.0), s0, method="RK45", rtol=rtol, atol=atol,
                            events=(plate, leaves))
            seconds = time.perf_counter() - start
        hit = len(sol.t_events[0]) > 0
        vz = float(sol.y_events[0][0][zi + (2 if planar else 3)]) if hit else math.nan
        out.append({"shot": i, "t_impact": float(sol.t_events[0][0]) if hit else math.nan,
                    "vz_impact": vz, "rhs_calls": calls[0], "seconds": seconds})
    return out


def baseline_part(shots: int = 20, repeats: int = 9, solver_shots: int = 250,
                  dimensions: Sequence[int] = (2, 3),
                  tolerances: Sequence[tuple[float, float]] = ((1e-3, 1e-6), (1e-6, 1e-9)),
                  flows: Sequence[str] = BASELINE_FLOWS) -> Section:
    """solve_ivp per shot, the air from the series and from the solver's table, against the
    solver, per shot, in the same run (interleaved)."""
    from solver.flow import DEFAULT_TERMS

    variants = [(tol, flow) for tol in tolerances for flow in flows]
    rows, table = [], []
    for dimension in dimensions:
        # with the impact table, as the baseline gives each shot's impact
        ref = _with({**REFERENCE, "dimension": dimension, "shots": solver_shots},
                    outputs={"events": True})
        nocoll = _with(ref, physics={"shot_collisions": False})
        first = simulate(nocoll).impacts
        first = first[first["first"]].set_index("shot")["vz"]
        base_times = {variant: [] for variant in variants}
        solver_times = {"no collisions": [], "full": []}
        for scene in (ref, nocoll):
            simulate(scene)
        for flow in flows:  # each flow's first call compiles or loads its numba code: untimed
            baseline_shots(ref, 1, flow=flow)
        base_rows = {}
        for _ in range(repeats):
            for tol, flow in variants:
                got = baseline_shots(ref, shots, *tol, flow=flow)
                base_times[tol, flow].append(sum(g["seconds"] for g in got) / len(got))
                base_rows[tol, flow] = got
            for label, scene in (("no collisions", nocoll), ("full", ref)):
                start = time.perf_counter()
                simulate(scene)
                solver_times[label].append((time.perf_counter() - start) / solver_shots)
        solver_med = {label: statistics.median(v) for label, v in solver_times.items()}
        for tol, flow in variants:
            per_shot = statistics.median(base_times[tol, flow])
            got = base_rows[tol, flow]
            errors = [abs(g["vz_impact"] - first.get(g["shot"], math.nan)) for g in got]
            err = max(errors) if errors else math.nan
            rhs = statistics.median(g["rhs_calls"] for g in got)
            row = {"dimension": dimension, "flow": flow, "rtol": tol[0], "atol": tol[1],
                   "baseline_s_per_shot": per_shot, "rhs_calls_per_shot": rhs,
                   "solver_nocoll_s_per_shot": solver_med["no collisions"],
                   "solver_full_s_per_shot": solver_med["full"],
                   "ratio_nocoll": per_shot / solver_med["no collisions"],
                   "ratio_full": per_shot / solver_med["full"],
                   "max_first_impact_vz_difference": err}
            rows.append(row)
            table.append([f"{dimension}D", flow, f"{tol[0]:g} / {tol[1]:g}",
                          f"{per_shot * 1e3:.2f} ms", f"{rhs:.0f}",
                          f"{solver_med['no collisions'] * 1e6:.1f} us",
                          f"{row['ratio_nocoll']:.0f}x",
                          f"{solver_med['full'] * 1e6:.1f} us", f"{row['ratio_full']:.0f}x",
                          f"{err:.1e}"])
    body = "\n".join([
        f"The baseline: each of the first {shots} shots of the reference scene's nozzle "
        f"integrated alone by `scipy.integrate.solve_ivp` (RK45; rtol 1e-3 / atol 1e-6 are "
        f"Matlab ode45's defaults, the paper's approach) until it reaches the plate (or leaves "
        f"beyond the plate's edge); collisions ignored. The air at one point per "
        f"right-hand-side call, two ways: `series` sums `solver.flow.air_velocity` (its "
        f"default {DEFAULT_TERMS} terms, numpy), as the paper's model reads; `table` "
        f"interpolates the solver's own flow table (`solver.flow.interpolate`, numba, ~1 us a "
        f"call), as a user who tabulated the field would, so that its ratio is solve_ivp's "
        f"cost against the solver's on the same air. The solver's time per shot is its whole "
        f"{solver_shots}-shot scene (every shot until it leaves: rebounds and sliding "
        f"included, more than the baseline does) divided by the shots, collisions off (the "
        f"same physics as the baseline) and on (the full scene). Medians of {repeats} "
        f"interleaved repeats. The last column checks that both integrate the same model: the "
        f"largest difference of the first-impact normal velocity between the baseline and the "
        f"solver (collisions off) over those shots.",
        "",
        _table(["scene", "air", "rtol / atol", "solve_ivp per shot", "RHS calls per shot",
                "solver per shot (no collisions)", "ratio", "solver per shot (full)", "ratio",
                "max |dv_z| at first impact [m/s]"], table),
        "",
        "For orientation (not measured here): LAMMPS's granular chute benchmark runs about "
        "1.2e7 particle-steps/s per core with soft-sphere contacts; compare the shot-steps/s "
        "of the `scene` part.",
    ])
    return Section("baseline", "Against the baseline a user would write (solve_ivp per shot)",
                   body, rows)


# --------------------------------------------------------------------------------------------
# Opt-in: the contact search's choice
# --------------------------------------------------------------------------------------------


def search_scenes(quick: bool = False) -> dict[str, dict]:
    """The search part's scenes: clouds at the jet's density (the scaling part's), the dense jet
    and Table 1 in 2D and 3D, the jets at the default step and finer ones."""
    steps = SEARCH_STEPS_US[:2] if quick else SEARCH_STEPS_US
    scenes = {}
    for dimension in (3, 2):
        for target in ((300, 1000) if quick else (300, 1000, 3000, 10000)):
            cloud = scaling_scene(dimension, target, True)
            if cloud is not None:
                scenes[f"cloud {dimension}D, {target} shots"] = cloud
    for step in steps:
        scenes[f"dense jet 3D, step {step:g} us"] = _with(
            large_scene(1000 if quick else 8000, dense=True), solver={"step_us": step})
    for dimension, shots in ((3, 3000), (2, 1500)):
        for step in steps:
            scenes[f"Table 1 {dimension}D, step {step:g} us"] = _with(
                {"dimension": dimension, "shots": 300 if quick else shots, "seed": 1},
                solver={"step_us": step})
    return scenes


def _search_settings(costs: Sequence[float]) -> dict[str, tuple[int | None, float]]:
    """Each setting of the search part: (ALL_PAIRS_MAX for both dimensions, or None for the
    default; CELL_COST): the cells forced, every pair forced, the choice at each cost."""
    return {"cells": (0, 0.0), "every pair": (None, math.inf),
            **{f"cost {c:g}": (None, c) for c in costs}}


def search_part(costs: Sequence[float] = SEARCH_COSTS, repeats: int = 5,
                quick: bool = False) -> Section:
    """Kernel time of each search setting on each scene, medians of interleaved runs, and how
    far each cost leaves the kernel from the faster of the two searches forced."""
    from solver import simulation

    settings = _search_settings(costs)
    default_pairs = dict(simulation.ALL_PAIRS_MAX)
    default_cost = simulation.CELL_COST

    def run(scene: Mapping, setting: tuple[int | None, float]):
        pairs_max, cost = setting
        simulation.ALL_PAIRS_MAX.update(default_pairs if pairs_max is None
                                        else dict.fromkeys(default_pairs, pairs_max))
        simulation.CELL_COST = cost
        try:
            return simulate(scene)
        finally:
            simulation.ALL_PAIRS_MAX.update(default_pairs)
            simulation.CELL_COST = default_cost

    rows, table = [], []
    for label, scene in search_scenes(quick).items():
        warm = _with(scene, solver={"max_time_s": 4e-4})  # (its kernel, compiled or loaded)
        for setting in settings.values():
            run(warm, setting)
        kernels = {name: [] for name in settings}
        collisions = {}
        for _ in range(repeats):
            for name, setting in settings.items():
                result = run(scene, setting)
                kernels[name].append(result.timings["kernel"])
                collisions[name] = result.metrics["shot_collisions"]
        medians = {name: statistics.median(k) for name, k in kernels.items()}
        faster = min(medians["cells"], medians["every pair"])
        m = result.metrics
        row = {"scene": label, "in_flight": m["shot_steps"] / max(m["steps"], 1.0),
               "shot_collisions": collisions["every pair"],
               "same_collisions": len(set(collisions.values())) == 1,
               **{f"{name}_s": v for name, v in medians.items()},
               **{f"{name}_ratio": v / faster for name, v in medians.items()}}
        rows.append(row)
        table.append([label, f"{row['in_flight']:.0f}"]
                     + [f"{_ms(medians[name])} ({medians[name] / faster:.2f})"
                        for name in settings] + ["yes" if row["same_collisions"] else "**no**"])
    worst = {name: max(r[f"{name}_ratio"] for r in rows) for name in settings}
    current = f"cost {default_cost:g}"
    body = "\n".join([
        "The drift chooses its contact search: every pair's boxes (sorted and swept on x, each "
        "shot rescanned against every box after a contact) up to `ALL_PAIRS_MAX` shots in "
        f"flight ({default_pairs[2]} in 2D, {default_pairs[3]} in 3D), above it whichever is "
        "cheaper by its estimate, "
        "`CELL_COST` times the cells' candidates against half the pairs "
        "(`solver/simulation.py`). Each scene's kernel time with the cells forced, every pair "
        "forced and the choice at each cost; in brackets, against the faster of the two forced "
        f"searches. Medians of {repeats} interleaved runs in one process; the searches find the "
        "same contacts (the last column: the same collision count in every setting).",
        "",
        _table(["scene", "mean in flight", *settings, "same collisions"], table),
        "",
        "Worst ratio over the scenes: " + ", ".join(f"{name} {v:.2f}" for name, v in
                                                      worst.items())
        + (f"; the default ({current}) {worst[current]:.2f}." if current in worst else "."),
    ])
    return Section("search", "The contact search's choice, against each search forced", body,
                   rows)


# --------------------------------------------------------------------------------------------
# Opt-in: the large scene and the Sobol study
# --------------------------------------------------------------------------------------------


def large_scene(shots: int, events: bool = False, dense: bool = False,
                mass_flow: float | None = None, collisions: bool = True) -> dict:
    """Table 1 in 3D (5 kg/min of 1.18 mm shot) with `shots` shots; events only when asked.
    dense: the DENSE_JET, ten times the mass flow on a wider nozzle and plate (mass_flow: its
    geometry at this flow, kg/min, instead). collisions: False turns shot-shot contacts off."""
    scene = _with({"dimension": 3, "shots": int(shots), "seed": 1}, outputs={"events": events})
    if not collisions:
        scene = _with(scene, physics={"shot_collisions": False})
    if not dense:
        return scene
    scene = _with(scene, **DENSE_JET)
    return scene if mass_flow is None else _with(scene, nozzle={"mass_flow_kg_min": mass_flow})


def _kernel_per_shot_step(run: Mapping) -> float:
    """A memory child's kernel seconds per shot-step."""
    return run["kernel_s"] / max(run["shot_steps"], 1.0)


def large_part(shots: Sequence[int] = LARGE_SHOTS, repeats: int = 3,
               timeout: float = 1800.0, dense_flows: Sequence[float] = DENSE_FLOWS,
               shots_per_kg_min: int = DENSE_SHOTS_PER_KG_MIN) -> Section:
    """Wall time and peak memory of 3D Table 1 scenes of growing size, each in a fresh process
    (after a warm-up run of the same specialisation); events off, and on for the middle size;
    then the dense jet's geometry (DENSE_JET) at dense_flows, shots_per_kg_min shots per kg/min,
    and the power of the shots in flight that its cost per step grows as; each dense flow also
    with shot-shot contacts off, so that what the contacts cost per collision is the difference
    (the search for them, the pair tests, the events and the collisions themselves)."""
    rows = []
    cases = [(n, False, None) for n in shots]
    if len(shots) > 1:
        cases.append((shots[len(shots) // 2], True, None))
    cases += [(int(shots_per_kg_min * flow), False, flow) for flow in dense_flows]

    def timed(scenes: Sequence[tuple[dict, dict]], runs: int) -> list[list[dict]]:
        """Each (scene, warm-up) runs times, the scenes in turn (a drift of the machine's
        speed moves them alike); the runs of each, up to the first that timed out."""
        results: list[list[dict]] = [[] for _ in scenes]
        for _ in range(runs):
            for (scene, warm), done in zip(scenes, results, strict=True):
                got, finished = _python_child("memory", {"scene": scene, "warm": warm},
                                              timeout)
                if not got:
                    return [r[:min(map(len, results))] for r in results]
                done.append(got[0])
        return results

    for n, events, flow in cases:
        dense = flow is not None
        scenes = [(large_scene(n, events, dense, flow), large_scene(10, events, dense, flow))]
        if dense:  # the same flow without contacts: what the rest of the kernel costs
            scenes.append((large_scene(n, False, True, flow, collisions=False),
                           large_scene(10, False, True, flow, collisions=False)))
        results, *twin = timed(scenes, repeats if n < max(shots) or repeats < 3
                               else max(2, repeats - 1))
        jet = f"dense geometry, {flow:g} kg/min" if dense else "Table 1"
        if not results:
            rows.append({"jet": jet, "mass_flow_kg_min": flow, "shots": n, "events": events,
                         "timed_out_s": timeout})
            continue
        med = {key: statistics.median(r[key] for r in results)
               for key in ("total_s", "kernel_s", "peak_rss_mb", "rss_before_mb")}
        first = results[0]
        rows.append({"jet": jet, "mass_flow_kg_min": flow, "shots": n, "events": events, **med,
                     "repeats": len(results),
                     "shots_per_s": n / med["total_s"],
                     "shot_steps_per_s": first["shot_steps"] / med["kernel_s"],
                     "in_flight": first["shot_steps"] / max(first["steps"], 1.0),
                     "ns_per_shot_step": med["kernel_s"] / max(first["shot_steps"], 1.0) * 1e9,
                     "collisions_per_shot_step": first["shot_collisions"]
                     / max(first["shot_steps"], 1.0),
                     "us_per_step": med["kernel_s"] / max(first["steps"], 1.0) * 1e6,
                     "collisions_per_step": first["shot_collisions"] / max(first["steps"], 1.0),
                     "status": first["status"], "totals": [r["total_s"] for r in results],
                     "shot_collisions": first["shot_collisions"]})
        if twin and twin[0] and first["shot_collisions"] > 0:  # priced run by run: the
            # median of each pair's difference (run in turn), over the collisions
            row = rows[-1]
            row["ns_per_shot_step_no_contacts"] = statistics.median(
                map(_kernel_per_shot_step, twin[0])) * 1e9
            row["us_per_collision"] = statistics.median(
                (_kernel_per_shot_step(on) - _kernel_per_shot_step(off))
                / row["collisions_per_shot_step"] * 1e6
                for on, off in zip(results, twin[0], strict=True))
    table = []
    for r in rows:
        if "timed_out_s" in r:
            table.append([r["jet"], f"{r['shots']:.0e}", "on" if r["events"] else "off",
                          f"> {r['timed_out_s']:.0f} s"] + ["-"] * 9)
            continue
        has_price = "us_per_collision" in r
        table.append([r["jet"], f"{r['shots']:.0e}", "on" if r["events"] else "off",
                      f"{r['total_s']:.1f} s", f"{r['shots_per_s']:.3g}",
                      f"{r['in_flight']:.0f}", f"{r['ns_per_shot_step']:.0f}",
                      f"{r['collisions_per_shot_step']:.3f}",
                      f"{r['ns_per_shot_step_no_contacts']:.0f}" if has_price else "-",
                      f"{r['us_per_collision']:.1f}" if has_price else "-",
                      f"{r['rss_before_mb']:.0f} MB", f"{r['peak_rss_mb']:.0f} MB",
                      r["repeats"]])
    scaling = ""
    dense_rows = [r for r in rows if r["mass_flow_kg_min"] is not None and "total_s" in r]
    if len(dense_rows) > 1:
        in_flight = [r["in_flight"] for r in dense_rows]
        cost = _log_slope(in_flight, [r["us_per_step"] for r in dense_rows])
        meets = _log_slope(in_flight, [max(r["collisions_per_step"], 1e-9)
                                       for r in dense_rows])
        scaling = (f"The dense geometry from {dense_rows[0]['mass_flow_kg_min']:g} to "
                   f"{dense_rows[-1]['mass_flow_kg_min']:g} kg/min: the cost per step grows as the "
                   f"shots in flight to the power {cost:.2f} (least squares on the logs; linear "
                   f"is 1: {_verdict(cost <= 1.1)}), the collisions per step as its power "
                   f"{meets:.2f}. A step's swept boxes are its travel long, so the every-pair "
                   "search that such a jet takes reads every shot's box after each contact.")
        priced = [r for r in dense_rows if r.get("us_per_collision", 0.0) > 0.0]
        if len(priced) > 1:
            per = _log_slope([r["in_flight"] for r in priced],
                             [r["us_per_collision"] for r in priced])
            bare = [r["ns_per_shot_step_no_contacts"] for r in priced]
            scaling += (f" Without contacts the kernel costs {min(bare):.0f}-{max(bare):.0f} "
                        "ns a shot-step at these flows. What the contacts cost (the difference "
                        "to the same flow without them: the searches, including those after "
                        "plate impacts, the pair tests, the events, the collisions), over the "
                        "collisions, goes from "
                        f"{priced[0]['us_per_collision']:.1f} to "
                        f"{priced[-1]['us_per_collision']:.1f} us a collision, as the shots in "
                        f"flight to the power {per:.2f}; 0 would be a constant cost per "
                        "collision, the best a search can do while the collisions per step grow "
                        "faster than the shots.")
    million = [r for r in rows if r["shots"] == max(shots) and not r["events"]
               and r["jet"] == "Table 1" and "total_s" in r]
    verdict = ""
    if million:
        m = million[0]
        verdict = (f"Target: a 3D scene of {max(shots):.0e} shots in at most "
                   f"{LARGE_TARGET_S:.0f} s on one core: "
                   f"{_verdict(m['total_s'] <= LARGE_TARGET_S)} ({m['total_s']:.1f} s: a scene "
                   f"runs in one process).")
    body = "\n".join([
        "Table 1 in 3D (5 kg/min of 1.18 mm shot, about 12,400 shots/s from the nozzle), "
        "histograms on, per-shot events off unless marked; each scene in a fresh process after "
        "a warm-up run; wall time of simulate() and the process's peak resident memory "
        "(VmHWM on Linux, else getrusage ru_maxrss), before the scene (after import and "
        "warm-up) and at the end. Medians of the runs in the last column. The dense geometry: "
        f"a {DENSE_JET['nozzle']['diameter_mm']:g} mm nozzle onto a plate "
        f"{2 * DENSE_JET['plate']['half_width_mm']:g} mm wide, so that the exit passes up to "
        f"ten times Table 1's flow and more ({DENSE_JET['nozzle']['mass_flow_kg_min']:g} "
        f"kg/min is the dense jet), {shots_per_kg_min} shots per kg/min: each flow emits for "
        "the same time, so the shots in flight grow with the flow, not with the run's length.",
        "",
        _table(["jet", "shots", "events", "time per scene", "shots/s", "mean in flight",
                "ns per shot-step (kernel)", "collisions per shot-step",
                "ns per shot-step, contacts off", "us per collision (the difference)",
                "peak RSS before the scene", "peak RSS after", "runs"], table),
        "",
        verdict,
        "",
        scaling,
    ])
    return Section("large", "A million shots in 3D, and memory against shots", body, rows)


def sobol_study(N: int = 256, shots: int = 250, second_order: bool = True) -> dict:
    """Table 2's factors over their bounds, Saltelli-Sobol, on table2.yaml's base scene."""
    return {
        "name": "bench_sobol",
        "base": {"dimension": 2, "shots": shots, "nozzle": {"rate_shots_s": 1951.5}},
        "factors": {
            "d": {"path": "shot.diameter_mm", "bounds": [0.5, 3.35]},
            "D": {"path": "nozzle.diameter_mm", "bounds": [6.4, 15.9]},
            "H": {"path": "nozzle.standoff_mm", "bounds": [60, 180]},
            "C_R": {"path": "plate.restitution", "bounds": [0.1, 0.9]},
            "v_n": {"path": "nozzle.exit_velocity_m_s", "bounds": [7.78, 47.78]},
        },
        "design": {"type": "sobol", "N": N, "calc_second_order": second_order},
        "replicates": 1,
        "seed": 2026,
    }


def sobol_part(N: int = 256, shots: int = 250, workers: int = 2, executor: str = "process",
               progress: str | None = "lines") -> Section:
    """Wall time of the Sobol study on `workers` workers (one timing: the study is the
    repetition, thousands of runs), and what bounds it: the slowest runs."""
    from doe import runner
    from doe.study import load_study

    study = load_study(sobol_study(N, shots))
    simulate(study.runs[0].scene)  # forked workers start compiled
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        ds = runner.run_study(study, workers=workers, executor=executor, out_dir=tmp,
                              model=simulate, progress=progress)
        wall = time.perf_counter() - start
    n = len(study.runs)
    run_times = np.sort(np.asarray(ds["wall_time_s"].values, dtype=float))[::-1]
    failed = int((ds["status"].values != "success").sum()) if "status" in ds else 0
    busy = float(run_times.sum())
    top = max(1, n // 100)
    values = {name: np.asarray(ds[name].values) for name in ("d", "v_n") if name in ds.coords}
    slow_idx = np.argsort(np.asarray(ds["wall_time_s"].values, dtype=float))[::-1][:5]
    slow = ", ".join(
        f"{float(ds['wall_time_s'].values[i]):.2f} s (" + ", ".join(
            f"{name} {values[name][i]:.3g}" for name in values) + ")" for i in slow_idx)
    rows = [{"runs": n, "workers": workers, "wall_s": wall, "runs_per_s": n / wall,
             "sum_run_s": busy, "median_run_s": float(np.median(run_times)),
             "slowest_1pc_share": float(run_times[:top].sum() / busy), "failed": failed}]
    body = "\n".join([
        f"A {n}-run Saltelli-Sobol study over Table 2's bounds (N = {N}, second order; base "
        f"scene of table2.yaml: 2D, {shots} shots, 1951.5 shots/s) through `doe.run_study` on "
        f"{workers} workers ({executor} pool), base-scene figures skipped: one timing (the "
        f"study is thousands of runs). Its runs' own times: sum {busy:.0f} s, median "
        f"{np.median(run_times) * 1e3:.1f} ms; the slowest 1 % of the runs take "
        f"{run_times[:top].sum() / busy:.0%} of it; slowest: {slow}. Failed runs: {failed}.",
        "",
        _table(["runs", "workers", "wall time", "runs/s", "sum of run times / workers"],
               [[n, workers, f"{wall:.1f} s", f"{n / wall:.1f}", f"{busy / workers:.1f} s"]]),
        "",
        f"Target: under {SOBOL_TARGET_S:.0f} s on 2 cores: {_verdict(wall < SOBOL_TARGET_S)}.",
    ])
    return Section("sobol", "A 3072-run Sobol study over Table 2", body, rows)


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def _environment() -> str:
    import numba

    from doe.dataset import measured_stamp

    load = "/".join(f"{v:.2f}" for v in os.getloadavg())
    return (f"{measured_stamp()}, {os.cpu_count()} cores ({cpu_model()}), load average {load} "
            f"(1/5/15 min) at the start, Python {platform.python_version()}, numba "
            f"{numba.__version__}")


def cpu_model() -> str:
    """The processor, as Linux names it (model name, family, model and clock), else as the
    platform module does: the same code ran 1.8-3.7x slower on one machine than on another, so
    a figure is only comparable with its machine's."""
    try:
        info = dict(line.split(":", 1) for line in
                    Path("/proc/cpuinfo").read_text().splitlines() if ":" in line)
    except OSError:
        return platform.processor() or platform.machine()
    info = {key.strip(): value.strip() for key, value in info.items()}
    parts = [f"family {info['cpu family']}, model {info['model']}" if "cpu family" in info
             and "model" in info else "", f"{float(info['cpu MHz']):.0f} MHz"
             if "cpu MHz" in info else ""]
    details = ", ".join(part for part in parts if part)
    name = info.get("model name", platform.processor() or platform.machine())
    return f"{name}, {details}" if details else name


# the against part's child: only `solver.simulate` and its timings, which every version has, run
# from the checkout given in argv[1] (first on sys.path): one JSON line of medians per scene
AGAINST_CHILD = """
import json, statistics, sys, time
sys.path.insert(0, sys.argv[1])
from solver import simulate
runs, scenes = int(sys.argv[2]), json.loads(sys.argv[3])
for scene in scenes:
    simulate(scene)
for scene in scenes:
    whole, kernel = [], []
    for _ in range(runs):
        start = time.perf_counter()
        result = simulate(scene)
        whole.append(time.perf_counter() - start)
        kernel.append(result.timings["kernel"])
    print(json.dumps({"whole_s": statistics.median(whole), "kernel_s": statistics.median(kernel),
                      "kernel_min_s": min(kernel), "shots": result.metrics["shots"]}))
"""


def _checkout_name(root: Path) -> str:
    """A checkout's commit (and whether it has changes) and its path."""
    from doe.dataset import git_state

    commit, dirty = git_state(root)
    if commit is None:
        return str(root)
    return f"{commit[:7]}{' with uncommitted changes' if dirty else ''} ({root})"


# rounds and runs of the against part: on a shared machine a process may run 1.3x slower than
# the next for the whole of its life (the same code, one process after another, kernel and
# Python alike), so many short rounds (processes) steady the median better than a few long
# ones (6 rounds of 40 runs gave 1.21x, and the next invocation 1.02x, for the same checkouts)
AGAINST_ROUNDS, AGAINST_RUNS = 16, 20


def against_part(other: Path, rounds: int = AGAINST_ROUNDS, runs: int = AGAINST_RUNS) -> Section:
    """The reference scenes (2D, 3D) by this checkout and by another, each round one process of
    each at once, pinned one per core and swapping cores the next round, so that both see the
    machine's drift alike (where pinning is not possible: one after the other, swapping the
    order each round).
    Per scene: the medians over rounds of each side's median, and of the per-round ratios."""
    other = Path(other).resolve()
    from doe.dataset import HERE

    scenes = list(REFERENCE_SCENES.values())
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pinned = len(cores) >= 2  # (the cores this process may use: a container may allow others)
    got: dict[str, list[list[dict]]] = {"this": [], "other": []}
    for r in range(rounds):
        sides = [("this", HERE), ("other", other)][::1 if r % 2 == 0 else -1]
        running, done = [], {}
        for k, (side, root) in enumerate(sides):
            cmd = [sys.executable, "-c", AGAINST_CHILD, str(root), str(runs), json.dumps(scenes)]
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
            if pinned:
                os.sched_setaffinity(proc.pid, {cores[k]})
                running.append((side, proc))
            else:
                done[side] = (proc, *proc.communicate())
        for side, proc in running:
            done[side] = (proc, *proc.communicate())
        for side, (proc, out, err) in done.items():  # (both have ended: none is left behind)
            if proc.returncode != 0:
                raise RuntimeError(f"bench against: the {side} checkout's run failed:\n"
                                   f"{err[-3000:]}")
            got[side].append([json.loads(line) for line in out.splitlines()
                              if line.startswith("{")])
    rows, table = [], []
    for n, label in enumerate(REFERENCE_SCENES):
        this = [run[n] for run in got["this"]]
        that = [run[n] for run in got["other"]]
        row = {"scene": label, "shots": this[0]["shots"]}
        for key in ("whole_s", "kernel_s", "kernel_min_s"):
            row[f"this_{key}"] = statistics.median(x[key] for x in this)
            row[f"other_{key}"] = statistics.median(x[key] for x in that)
            row[f"speedup_{key}"] = statistics.median(y[key] / x[key]
                                                      for x, y in zip(this, that, strict=True))
        rows.append(row)
        table.append([label, _ms(row["other_whole_s"]), _ms(row["this_whole_s"]),
                      f"{row['speedup_whole_s']:.3f}", f"{row['speedup_kernel_s']:.3f}",
                      f"{row['speedup_kernel_min_s']:.3f}", f"{row['shots']:.0f}"])
    how = ("one process of each at once, pinned one per core, swapping cores each round" if pinned
           else "one process after the other, swapping the order each round")
    body = "\n".join([
        f"This code: {_checkout_name(HERE)}. Against: {_checkout_name(other)}. {rounds} rounds, "
        f"{how}; each process runs each scene {runs} times after a warm-up run. 'time per "
        "scene' is the median over rounds of each process's median; a speedup is the median over "
        "rounds of the round's ratio (the other's time over this one's: above 1, this code is "
        "faster), of the whole simulate() call, the kernel's median and the kernel's minimum.",
        "",
        _table(["scene", "against: time per scene", "this: time per scene", "speedup (whole)",
                "speedup (kernel)", "speedup (kernel minimum)", "shots"], table),
    ])
    return Section("against", "This code against another checkout", body, rows)


def profile_part(seconds: float = 10.0, top: int = 14) -> Section:
    """The reference scenes (2D, 3D) sampled by perf (doe.profile): the stages that take the
    most of a run, each with its share, its time per run and per shot-step."""
    from doe import profile

    if not profile.perf_usable():
        raise InputError("bench part 'profile' needs Linux perf, allowed to sample this user's "
                         "processes (kernel.perf_event_paranoid at most 2)")
    rows, body = [], []
    for label, scene in REFERENCE_SCENES.items():
        got = profile.profile(scene, seconds)
        kernel = sum(s["share"] for s in got["stages"] if s["stage"].startswith("solver."))
        table = [[s["stage"], f"{100 * s['share']:.1f}%", f"{s['ms_per_run']:.3f}",
                  f"{s['ns_per_shot_step']:.0f}"] for s in got["stages"][:top]]
        rest = got["stages"][top:]
        if rest:
            table.append([f"the other {len(rest)}", f"{100 * sum(s['share'] for s in rest):.1f}%",
                          f"{sum(s['ms_per_run'] for s in rest):.3f}",
                          f"{sum(s['ns_per_shot_step'] for s in rest):.0f}"])
        body += [f"**{label}**: {got['runs']} runs in {seconds:g} s, a run {_ms(got['whole_s'])} "
                 f"(median), {got['shot_steps']:.0f} shot-steps; the kernel's functions "
                 f"(solver.*) {100 * kernel:.0f}% of the samples, {got['symbols']} named.", "",
                 _table(["function or library", "samples", "ms per run", "ns per shot-step"],
                        table), ""]
        rows += [{"scene": label, **s} for s in got["stages"]]
    intro = (f"perf samples each scene's process at {profile.SAMPLE_HZ} Hz while it runs the "
             "scene again and again, after compiling every function afresh so that perf can "
             "name it; a function's samples include what is inlined into it, and libm's are the "
             "drag law's exp and log as well as Python's. The share of a run's time is the share "
             "of its samples; ms and ns are that share of the median run.")
    return Section("profile", "Where a run's time goes, sampled", "\n".join([intro, "", *body]),
                   rows)


def _run_part(part: str, quick: bool, repeats: int | None, out_dir: Path,
              against: Path | None = None) -> Section:
    rep = repeats
    if part == "scene":
        return scene_part(rep or (3 if quick else INTERLEAVED_REPEATS))
    if part == "switches":
        return switches_part(rep or (3 if quick else INTERLEAVED_REPEATS))
    if part == "floors":
        return floors_part(rep or (3 if quick else INTERLEAVED_REPEATS))
    if part == "scaling":
        if quick:
            return scaling_part(targets=(1e2, 1e3, 1e4), repeats=rep or 1, dimensions=(3,),
                                point_timeout=30.0, out_dir=out_dir)
        return scaling_part(repeats=rep or 3, out_dir=out_dir)
    if part == "study":
        return study_part(rep or (1 if quick else 3), sizes=(10,) if quick else (10, 100, 400),
                          table2=not quick)
    if part == "warmup":
        return warmup_part(rep or (1 if quick else 3))
    if part == "baseline":
        # (a part of seconds: 9 interleaved repeats steady its medians on a shared machine)
        return baseline_part(shots=5 if quick else 20, repeats=rep or (1 if quick else 9))
    if part == "search":
        return search_part(repeats=rep or (1 if quick else 5), quick=quick)
    if part == "large":
        if quick:
            return large_part(shots=(10_000, 100_000), repeats=rep or 1,
                              dense_flows=(5.0, 20.0, 50.0), shots_per_kg_min=400)
        return large_part(repeats=rep or 3)
    if part == "sobol":
        return sobol_part(N=32 if quick else 256)
    if part == "against":  # (run_bench checks that against is given)
        return against_part(against, rounds=2 if quick else AGAINST_ROUNDS,
                            runs=rep or (5 if quick else AGAINST_RUNS))
    if part == "profile":
        return profile_part(seconds=2.0 if quick else 10.0)
    raise ValueError(f"unknown bench part {part!r}; parts: {', '.join(PARTS)}")


def run_bench(parts: Sequence[str] | None = None, out_dir: str | Path = "results/bench",
              quick: bool = False, repeats: int | None = None,
              note: Callable[[str], None] = print, against: str | Path | None = None) -> Path:
    """Run the parts (default: all but the opt-in ones; with ``against``, another checkout,
    only the ``against`` part), write ``<out>/<part>.md`` (+ .csv, figures) and
    ``<out>/summary.md`` with the latest of every part. Returns summary's path."""
    import pandas as pd

    out_dir = Path(out_dir)
    parts = list(parts or (["against"] if against is not None else DEFAULT_PARTS))
    if against is not None and "against" not in parts:
        parts.append("against")
    if "against" in parts and against is None:
        raise InputError("bench part 'against' needs --against PATH (another checkout)")
    out_dir.mkdir(parents=True, exist_ok=True)
    command = "peen-doe bench" + (" --quick" if quick else "") + (
        f" --repeats {repeats}" if repeats else "") + (
        "" if parts == list(DEFAULT_PARTS) else " " + " ".join(f"--only {p}" for p in parts)
    ) + (f" --against {against}" if against is not None else "")
    for part in parts:
        env = _environment()
        note(f"bench {part} ...")
        start = time.perf_counter()
        section = _run_part(part, quick, repeats, out_dir,
                            None if against is None else Path(against))
        section.seconds = time.perf_counter() - start
        load = "/".join(f"{v:.2f}" for v in os.getloadavg())
        figs = "".join(f"\n\n![{p.stem}]({p.name})" for p in section.figures)
        text = (f"## {section.title}\n\n_`{command}` (part `{part}`{', quick' if quick else ''})"
                f": {env}; load {load} at the end; the part took {section.seconds:.0f} s._\n\n"
                f"{section.body}{figs}\n")
        (out_dir / f"{part}.md").write_text(text)
        if section.rows:
            pd.DataFrame(section.rows).to_csv(out_dir / f"{part}.csv", index=False)
        note(text)
    summary = ["# peen-doe bench", "",
               "Medians of repeated runs on a shared machine; each section says how and when it "
               "was measured. Regenerate a part with `peen-doe bench --only PART`.", ""]
    for part in PARTS:
        path = out_dir / f"{part}.md"
        if path.exists():
            summary += [path.read_text(), ""]
    target = out_dir / "summary.md"
    target.write_text("\n".join(summary))
    return target


def report(repeats: int = 7) -> str:
    """The scene and switches tables as markdown (the first ``peen-doe bench``'s output)."""
    return "\n\n".join(s.body for s in (scene_part(repeats), switches_part(repeats)))
