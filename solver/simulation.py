"""``simulate(scene)``: the one entry point of the solver."""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from solver import coverage as C
from solver import kernel as K
from solver import metrics as M
from solver import raster as R
from solver import surface as S
from solver.drag import RE_TABLE_MAX, effective_gravity, inertia_factor
from solver.flow import (
    FlowTable,
    flow_table_for,
    jet_length,
    jet_table_arguments,
    jet_table_covers,
)
from solver.nozzle import Nozzle
from solver.queue import new_queue
from solver.result import DERIVED_HISTOGRAMS, HISTOGRAMS, Histogram, SimulationResult
from solver.scene import Scene, load_scene
from solver.step import path_error

CHUNK_SHOTS = 65536  # shots sampled per chunk: bounds memory whatever the shots per run
MAX_CELLS_PER_SHOT = 8
# shots in flight up to which every pair is tested without a look at the cells, and what a
# candidate of the cells' sweep costs against a pair's box test in the every-pair loop: above
# the first, each drift sweeps the cells where that cost times their candidates is less than
# the pairs'. The cost from `peen-doe bench --only search` (each scene with either search
# forced, and the choice at costs 4 to 96; README): at 48 every scene ran within 1.01-1.04 of
# the faster search (clouds of 300-10,000 shots in flight in 2D and 3D, the dense jet and
# Table 1's at steps of 2500-156 us). The cost of 4 it replaced, calibrated before the every-
# pair search's sort and sweep, took the cells where every pair was 2-3x faster: the 3D clouds
# of 300-1000 shots, and the dense jet at steps of 312 us and less
ALL_PAIRS_MAX = {2: 64, 3: 160}
CELL_COST = 48.0
# s beyond the last emission before a run is cut (status max_time): a slow shot bouncing at
# C_r 0.9 far from the axis, where the wall jet is weak, takes about 3 s to settle and slide out
DEFAULT_TIME_MARGIN = 10.0


def simulate(scene: Mapping | str | Path | Scene) -> SimulationResult:
    """Simulate one scene (a mapping, a YAML path, or a Scene) and report what reached the plate.

    Bad scenes raise :class:`solver.scene.SceneError` before any work; a value that looks like a
    unit slip warns (:class:`solver.scene.SceneWarning`) and is listed in ``warnings``. The
    result's ``status`` is ``"success"`` when every shot left the scene, ``"max_time"`` when the
    time limit came first.
    """
    clock_start = time.perf_counter()
    sc = load_scene(scene)
    nozzle = Nozzle(sc)
    on = kernel_switches(sc)
    k = kernel_inputs(sc, nozzle, on)
    params, flow, drag, contacts, counters, hist, ranges = (
        k.params, k.flow, k.drag, k.contacts, k.counters, k.hist, k.ranges)
    impact_log, collision_log, trajectory_log = k.impact_log, k.collision_log, k.trajectory_log
    sizes, state, queue = k.sizes, k.state, k.queue
    times, states = nozzle.sample(CHUNK_SHOTS)
    tables = on.impact_log or on.trajectory_log
    shot_classes = [states[:, 6]] if on.sizes and tables else []  # each shot's, for the tables
    setup_done = time.perf_counter()
    while True:
        code, queue = K.run(K.fields(state), times, states, nozzle.emitted < sc.shots,
                            K.fields(params), flow, K.fields(drag), K.fields(contacts), queue,
                            counters, hist, ranges, impact_log, collision_log, trajectory_log,
                            sc.trajectories, sc.trajectory_stride, K.fields(sizes))
        if code == K.NEED_ROOM:
            state = K.grow_state(state, 2 * len(state.kin))
            if sizes is not None:
                sizes = K.grow_sizes(sizes, len(state.kin))
        elif code == K.NEED_SHOTS:
            times, states = nozzle.sample(CHUNK_SHOTS)
            state.clock[K.NEXT] = 0
            if shot_classes:
                shot_classes.append(states[:, 6])
        else:
            break
    kernel_done = time.perf_counter()

    metrics = M.summarise(counters)
    metrics["simulated_time_s"] = float(state.clock[K.T])
    result = SimulationResult(
        status="success" if code == K.DONE else "max_time",
        message=("every shot left the scene" if code == K.DONE else
                 f"stopped at the time limit, {params.max_time:g} s, with "
                 f"{int(state.clock[K.ACTIVE])} shots still in flight"),
        scene=sc,
        metrics=metrics,
        histograms={**_histograms(hist, ranges),
                    **(_size_histograms(sizes, ranges, sc.diameters) if sizes is not None
                       and hist is not None else {})},
        impacts=_table(impact_log, M.IMPACT_COLUMNS, sc.dimension, drop=("z",)),
        collisions=_table(collision_log, M.COLLISION_COLUMNS, sc.dimension),
        trajectories=_paths(_table(trajectory_log, M.TRAJECTORY_COLUMNS, sc.dimension)),
        size_classes=(None if sizes is None else
                      M.summarise_sizes(sizes.counters, sc.diameters, sc.size_fractions)),
        warnings=_warnings(sc, counters, code),
    )
    if shot_classes:
        _add_diameters(result, sc.diameters[np.concatenate(shot_classes).astype(np.int64)])
    if sc.dents:
        _add_dents(result, sc)
    if sc.coverage or sc.impact_maps:
        _add_maps(result, sc)
    result.timings = {
        "setup": setup_done - clock_start,
        "kernel": kernel_done - setup_done,
        "total": time.perf_counter() - clock_start,
    }
    return result


class KernelInputs(NamedTuple):
    """kernel.run's arguments that do not come from the nozzle, for one scene: what simulate()
    passes, and what solver.warmup types the kernel's functions by."""

    params: K.Params
    flow: tuple | None
    drag: K.Drag | None
    contacts: K.Contacts | None
    counters: np.ndarray
    hist: np.ndarray | None
    ranges: np.ndarray
    impact_log: object
    collision_log: object
    trajectory_log: object
    sizes: K.Sizes | None
    state: K.State
    queue: tuple


def kernel_inputs(sc: Scene, nozzle: Nozzle, on: KernelSwitches) -> KernelInputs:
    """The kernel's inputs for scene sc (fresh arrays, empty logs), those ``on`` asks for."""
    flow, flow_length = scene_flow_table(sc, nozzle) if on.flow else (None, 1.0)
    drag = None
    if on.drag:
        drag = K.Drag(sc.shot_diameter, sc.air_density, sc.air_viscosity,
                      inertia_factor(sc.density_ratio, sc.added_mass), sc.density_ratio)
    contacts = K.Contacts(sc.shot_restitution, MAX_CELLS_PER_SHOT, ALL_PAIRS_MAX[sc.dimension],
                          CELL_COST) if on.contacts else None
    state = K.new_state(min(sc.shots, 1024))
    return KernelInputs(
        params=_params(sc, nozzle, flow_length),
        flow=None if flow is None else flow.arrays(),
        drag=drag,
        contacts=contacts,
        counters=np.zeros(M.N_COUNTERS),
        hist=np.zeros((len(HISTOGRAMS), sc.bins)) if on.histograms else None,
        ranges=M.histogram_ranges(sc.half_width, sc.velocity_max, sc.height_max),
        impact_log=M.new_log() if on.impact_log else None,
        collision_log=M.new_log() if on.collision_log else None,
        trajectory_log=M.new_log() if on.trajectory_log else None,
        sizes=_sizes(sc, len(state.kin), on.histograms) if on.sizes else None,
        state=state,
        queue=new_queue(1024),
    )


def scene_flow_table(sc: Scene, nozzle: Nozzle) -> tuple[FlowTable, float]:
    """(table, length [m]): the flow table a scene's run interpolates, with positions in units
    of length. Cached: the jet table, in the jet's own unit R sqrt(k), serves every inviscid
    scene it covers; other scenes get their own table in nozzle radii, shared by their runs."""
    unit = jet_length(sc.nozzle_radius, nozzle.k)
    if (sc.wall_jet == "inviscid" and sc.flow_terms is None
            and jet_table_covers(sc.half_width / unit, sc.standoff / unit)):
        args, kwargs = jet_table_arguments()
        return flow_table_for(*args, **kwargs), unit
    return flow_table_for(nozzle.k, sc.half_width / sc.nozzle_radius,
                          0.5 * sc.diameters[0] / sc.nozzle_radius,  # the smallest shot
                          sc.standoff / sc.nozzle_radius, terms=sc.flow_terms,
                          wall_jet=sc.wall_jet), sc.nozzle_radius


class KernelSwitches(NamedTuple):
    """Which optional kernel arguments a scene passes (the others are None, and numba prunes
    the code they guard): simulate() builds each one that is on, and the combination is the
    compiled specialisation the scene runs."""

    flow: bool
    drag: bool
    contacts: bool
    histograms: bool
    impact_log: bool
    collision_log: bool
    trajectory_log: bool
    sizes: bool


def kernel_switches(sc: Scene) -> KernelSwitches:
    return KernelSwitches(flow=sc.drag and sc.jet, drag=sc.drag, contacts=sc.shot_collisions,
                          histograms=sc.histograms, impact_log=sc.events,
                          collision_log=sc.events and sc.shot_collisions,
                          trajectory_log=sc.trajectories > 0, sizes=sc.sized)


def kernel_variant(scene: Mapping | str | Path | Scene) -> KernelSwitches:
    """Which compiled specialisation of the kernel a scene runs (numba compiles each once)."""
    return kernel_switches(load_scene(scene, warn=False))  # a question, not a run: no warning


def kernels_cached() -> bool:
    """Whether numba's on-disk cache holds a kernel for the current sources: a guess at whether
    compile_kernel will only load (a specialisation new to the cache still compiles)."""
    try:
        return bool(K.run._cache._cache_file._load_index())  # numba internals: only a guess
    except Exception:
        return False


def compile_kernel(scene: Mapping) -> bool:
    """Compile the kernel specialisation of ``scene`` (a full scene mapping), or load it from
    numba's on-disk cache, by running a one-shot copy of it for a millisecond. True if it had
    to compile (numba's cache had no entry for it)."""
    before = sum(K.run.stats.cache_misses.values())
    tiny = {**scene, "solver": {**(scene.get("solver") or {}), "max_time_s": 1e-3}}
    if (scene.get("injection") or {}).get("initial_states") is None:
        tiny["shots"] = 1
    simulate(load_scene(tiny, warn=False))  # a probe: its scene's slips are the runs' to tell
    return sum(K.run.stats.cache_misses.values()) > before


def _params(sc: Scene, nozzle: Nozzle, flow_length: float) -> K.Params:
    gx, gy, gz = effective_gravity(sc.gravity, sc.density_ratio, sc.added_mass)
    emission_end = 0.0 if sc.initial_states is not None else sc.shots / nozzle.rate
    return K.Params(
        step=sc.step,
        order=2 if sc.integrator == "kdk" else 1,
        radius=0.5 * sc.diameters[-1],  # the largest: the contact search's reach (K.Sizes)
        mass=sc.shot_mass,
        half_width=sc.half_width,
        standoff=sc.standoff,
        inv_flow_length=1.0 / flow_length,
        centreline_velocity=nozzle.centreline_velocity,
        gx=gx, gy=gy, gz=gz,
        restitution=sc.restitution,
        rest_speed=sc.rest_speed,
        max_time=sc.max_time if sc.max_time is not None else emission_end + DEFAULT_TIME_MARGIN,
        path_error=path_error(sc.tolerance, sc.exit_velocity),
    )


def _sizes(sc: Scene, capacity: int, histograms: bool) -> K.Sizes:
    """The kernel's per-class sizes of a mixed-size scene, with room for capacity rows."""
    classes = len(sc.diameters)
    return K.Sizes(of_row=np.zeros(capacity, np.int64), radius=0.5 * sc.diameters,
                   mass=sc.class_masses, diameter=sc.diameters.copy(),
                   counters=np.zeros((classes, M.N_SIZE_COUNTERS)),
                   hist=np.zeros((classes, sc.bins)) if histograms else None)


def _size_histograms(sizes: K.Sizes, ranges: np.ndarray, diameters: np.ndarray
                     ) -> dict[str, Histogram]:
    """Each size class's impact velocity histogram, named by its diameter (impact_velocity_
    1_18mm: the 1.18 mm shots), on the bins of the histogram of all shots."""
    quantity, units, weight = HISTOGRAMS["impact_velocity"]
    row = M.HIST_NAMES.index("impact_velocity")
    edges = _edges(float(ranges[row, 0]), float(ranges[row, 1]), sizes.hist.shape[1])
    out = {}
    for k, d in enumerate(diameters):
        name = size_histogram_name(d)
        out[name] = Histogram(name, edges, sizes.hist[k].copy(),
                              f"{quantity}, {d * 1e3:.4g} mm shots", units, weight)
    return out


def size_histogram_name(diameter: float) -> str:
    """The name of a size class's impact velocity histogram: impact_velocity_1_18mm for the
    class of 1.18 mm shots (diameter in m)."""
    return "impact_velocity_" + f"{diameter * 1e3:.4g}mm".replace(".", "_")


def _add_diameters(result: SimulationResult, diameter_of_shot: np.ndarray) -> None:
    """The event tables' shot diameters (mm), from the emission number of each shot."""
    for table in (result.impacts, result.trajectories):
        if table is not None:
            table["diameter_mm"] = diameter_of_shot[table["shot"]] * 1e3
    if result.collisions is not None:
        for side in ("i", "j"):
            shots = result.collisions[f"shot_{side}"]
            result.collisions[f"diameter_{side}_mm"] = diameter_of_shot[shots] * 1e3


def _histograms(hist: np.ndarray | None, ranges: np.ndarray) -> dict[str, Histogram]:
    if hist is None:
        return {}
    counts = hist.copy()  # one copy, a row per histogram
    limits = ranges.tolist()  # (Python floats: numpy's scalar reads cost half of this)
    out = {}
    for row, (name, (quantity, units, weight)) in enumerate(HISTOGRAMS.items()):
        edges = _edges(limits[row][0], limits[row][1], hist.shape[1])
        out[name] = Histogram(name, edges, counts[row], quantity, units, weight)
    return out


@functools.lru_cache(maxsize=256)
def _edges(low: float, high: float, bins: int) -> np.ndarray:
    """A histogram's bin edges, read-only and shared by the runs of a study (np.linspace cost
    each run 40 us for its seven histograms)."""
    edges = np.linspace(low, high, bins + 1)
    edges.flags.writeable = False
    return edges


def _speed_histograms(result: SimulationResult, sc: Scene) -> list[tuple[float, Histogram]]:
    """(shot diameter, its normal impact speed histogram): one per size class when sizes vary
    (_size_histograms' names), else the one of all shots."""
    if not sc.sized:
        return [(sc.shot_diameter, result.histograms["impact_velocity"])]
    return [(d, result.histograms[size_histogram_name(d)]) for d in sc.diameters]


def _add_dents(result: SimulationResult, sc: Scene) -> None:
    """The dents (solver/surface.py): the impact table's dent_diameter_mm column, the dent
    metrics and histogram. From the impact table, exact, when the scene keeps it; otherwise
    from the normal-speed histogram, within its binning error (PHYSICS.md, "Dents")."""
    edges = np.linspace(0.0, sc.dent_max, sc.bins + 1)
    impacts = result.impacts
    if impacts is not None:
        diameter = (impacts["diameter_mm"].to_numpy() * 1e-3 if "diameter_mm" in impacts
                    else sc.shot_diameter)  # each shot's own, when sizes vary
        dents = S.dent_diameter_from_energy(impacts["absorbed_energy"].to_numpy(),
                                            diameter, sc.dynamic_hardness)
        impacts["dent_diameter_mm"] = dents * 1e3
        summary, counts = S.dent_summary(dents), np.histogram(dents, edges)[0].astype(float)
    else:
        speeds = [(d, h.edges, h.counts) for d, h in _speed_histograms(result, sc)]
        law = (sc.shot_density, sc.dynamic_hardness, sc.restitution)
        summary = S.dent_summary_from_speeds(speeds, *law)
        counts = S.dent_histogram_from_speeds(edges, speeds, *law)
    result.metrics.update(summary)
    name = "dent_diameter"
    result.histograms[name] = Histogram(name, edges * 1e3, counts, *DERIVED_HISTOGRAMS[name])
    beyond = result.metrics["plate_impacts"] - counts.sum()
    if beyond > 0.5:
        result.warnings.append(f"{beyond:.0f} dents fell outside the dent histogram's range "
                               f"(outputs.dent_max_mm, or impacts beyond "
                               f"outputs.velocity_max_m_s)")


def _add_maps(result: SimulationResult, sc: Scene) -> None:
    """Coverage and impact velocity and angle over the plate (solver/coverage.py): the maps,
    their metrics and the impact angle histogram."""
    result.maps, metrics, angle = C.surface_maps(sc, result.impacts)
    result.metrics.update(metrics)
    if sc.raster is not None:
        result.maps["panel"], panel_metrics = R.panel_maps(sc, result.maps)
        result.metrics.update(panel_metrics)
    if sc.impact_maps:
        name = "impact_angle"
        edges = np.linspace(0.0, 90.0, sc.bins + 1)
        result.histograms[name] = Histogram(name, edges, np.histogram(angle, edges)[0] * 1.0,
                                            *DERIVED_HISTOGRAMS[name])


INTEGER_COLUMNS = {"shot": np.int64, "shot_i": np.int64, "shot_j": np.int64, "first": bool,
                   "resting": bool}


def _table(log, columns: tuple[str, ...], dimension: int, drop: tuple[str, ...] = ()):
    """The log as a DataFrame of the columns this scene has (no y in 2D), built column by
    column: a frame-wide astype and drop cost more than the run of a small scene."""
    if log is None:
        return None
    rows = M.log_to_array(log, len(columns))
    keep = [c for c in columns
            if c not in drop and not (dimension == 2 and c.startswith(("y", "vy")))]
    return pd.DataFrame({c: rows[:, columns.index(c)].astype(INTEGER_COLUMNS.get(c, np.float64))
                         for c in keep}, copy=False)  # fresh columns: a quarter faster


def _paths(table: pd.DataFrame | None) -> pd.DataFrame | None:
    """The trajectory table with one row per shot and time: a shot in two contacts at one
    instant (touching two others, or another and the plate) was logged at each."""
    if table is None or not table.duplicated(["shot", "t"]).any():
        return table
    return table.drop_duplicates(["shot", "t"]).reset_index(drop=True)


def _warnings(sc: Scene, counters: np.ndarray, code: int) -> list[str]:
    c = counters.tolist()  # (Python floats: read faster than numpy scalars)
    out = list(sc.warnings)  # the likely unit slips, also warned (SceneWarning) at load
    if c[M.MAX_REYNOLDS] > RE_TABLE_MAX:
        out.append(f"particle Reynolds number reached {c[M.MAX_REYNOLDS]:.3g}, beyond the "
                   f"drag law's range (35000): C_d = 0.445 (Newton regime) was kept")
    outside = _outside_bins(c)
    if outside:
        out.append(f"histogram entries fell outside the bin ranges: {outside}")
    if c[M.EVENT_LIMIT_HITS]:
        out.append("a contact cluster exceeded the events-per-step limit (inelastic collapse?); "
                   "its remaining contacts in that step were skipped")
    if c[M.SLOW_CONTACTS]:
        out.append(f"{c[M.SLOW_CONTACTS]:.0f} shot-shot contacts slower than "
                   f"plate.rest_speed_m_s (shots resting against each other) were resolved but "
                   f"not counted as collisions")
    if c[M.WAITED]:
        out.append(f"shots waited {c[M.WAITED] * sc.step * 1e3:.3g} ms in all at the nozzle "
                   f"for a clear exit spot: the emission rate is more than the exit passes "
                   f"(and such a queue makes every step slower)")
    if code == K.TIME_LIMIT:
        out.append("the run hit its time limit (solver.max_time_s) before every shot left")
    return out


def _outside_bins(c: list[float]) -> str:
    """Which histograms lost entries beyond their range, and the setting each range is from
    ("" if none did)."""
    return ", ".join(f"{name} {c[M.OUTSIDE_BINS + row]:.0f} (range: {setting})"
                     for row, (name, setting) in enumerate(zip(M.HIST_NAMES, M.RANGE_SETTINGS,
                                                               strict=True))
                     if c[M.OUTSIDE_BINS + row])
