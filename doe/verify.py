"""Verification of the solver: error against run time of every numerical default
(``peen-doe verify convergence``) and stability far outside Table 2 (``peen-doe verify
stability``). Both write tables (csv), plots (png) and a markdown summary under
``results/verify/``.

Convergence curves, each against an independent or much finer reference:

* time integration, single shots: the shots of the reference scene's nozzle injected one by one
  (collisions off) against :func:`reference_impact`, an independent ``solve_ivp`` integration
  (DOP853, rtol 1e-10) of PHYSICS.md's equations with the flow summed from the series (not the
  table), in still air and through the jet, for each integrator; the observed orders are
  least-squares slopes;
* time integration, full scene: the reference scene against a 2.5 us kdk run (shot-shot
  collisions off: they make a scene chaotic, a tiny change reorders every later collision, so
  with them on only statistical comparisons mean something; the collision counts are shown
  against their replicate spread);
* the flow: table resolution and series terms, against a many-term series evaluation, in the
  field itself and in the impact velocities the shots see;
* the rebound threshold ``plate.rest_speed_m_s``, against a threshold 50 times lower;
* statistics: the replicate spread of each metric against the shots per run (a study run
  through :func:`doe.run_study`), and the shots x replicates a target interval needs.

Stability: :func:`stability_matrix` (Table 2's 32 corners and the extreme scenes of the issue),
each run through :func:`check_scene`, which checks the invariants listed in
:data:`INVARIANTS` and reports pass or fail with the invariant that failed.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import statistics
import time
import warnings
from collections.abc import Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from doe.dataset import measured_stamp
from solver import simulate
from solver.flow import JET_TABLE_NR, JET_TABLE_NZ
from solver.scene import with_paths
from solver.sizes import sphere_mass
from solver.step import DEFAULT_TOLERANCE, STEP_PER_DRAG_TIME

STEPS_US = (25.0, 50.0, 100.0, 200.0, 400.0, 800.0)
SHOT_STEPS_US = (6.25, 12.5, 25.0, 50.0, 100.0, 200.0, 400.0, 800.0)
REFERENCE_STEP_US = 2.5
HEADLINE = ("first_impact_velocity_m_s", "absorbed_energy_J", "impact_spread_mm")
EXPECTED_ORDER = {"kdk": 2, "euler": 1}
REFERENCE_RTOL = 1e-10

# PHYSICS.md's constants, restated here so that the reference does not import the solver's
RHO_AIR, MU_AIR, GRAVITY = 1.204, 1.81e-5, 9.81


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

def _merge(base: Mapping, extra: Mapping) -> dict:
    """Nested copy of base updated by extra (sections merged, not replaced)."""
    out = {k: (_merge(v, {}) if isinstance(v, Mapping) else v) for k, v in base.items()}
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _with_step(scene: Mapping, step_us: float, collisions: bool = False,
               integrator: str = "kdk") -> dict:
    return _merge(scene, {"solver": {"step_us": step_us, "integrator": integrator},
                          "physics": {"shot_collisions": collisions}})


def _injected(scene: Mapping, states: np.ndarray) -> dict:
    """The scene with these shots injected at t = 0 instead of the nozzle's, and its impact
    table on: the checks compare each shot's first impact."""
    return _merge(scene, {"injection": {"initial_states": states.tolist()},
                          "outputs": {"events": True}})


def _timed(scene: Mapping, repeats: int) -> float:
    """Median wall time of simulate(scene) after one warm-up run."""
    simulate(scene)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        simulate(scene)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def default_step_us(scene: Mapping | None = None) -> float:
    """The step ``solver.tolerance`` chooses for a scene (default: the reference scene) [us]."""
    from solver.scene import load_scene

    return load_scene(dict(scene or {})).step * 1e6


def observed_order(steps, errors) -> float:
    """Least-squares slope of log(error) against log(step); NaN with fewer than 2 points."""
    steps, errors = np.asarray(steps, float), np.asarray(errors, float)
    keep = (errors > 0) & np.isfinite(errors)
    if keep.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(steps[keep]), np.log(errors[keep]), 1)[0])


@contextlib.contextmanager
def flow_table_resolution(nr: int, nz: int, table: str = "jet") -> Iterator[None]:
    """Within the block, simulate() in this process tabulates the flow at nr x nz nodes: the
    jet table that scenes share (``table="jet"``), or, with ``table="own"``, each scene's own
    table over its plate and stand-off (nozzle radii; the floors of the integrator studies).

    The table resolution is not a scene key; this swaps what ``solver.simulation`` calls (and
    restores it), for the resolution curves only.
    """
    import solver.simulation as simulation

    saved = simulation.flow_table_for, simulation.jet_table_covers, simulation.jet_table_arguments
    original, _, jet_arguments = saved

    def resized(*args, **kwargs):
        return original(*args, **{**kwargs, "nr": nr, "nz": nz})

    simulation.flow_table_for = resized
    if table == "own":
        simulation.jet_table_covers = lambda r_max, z_max: False
    elif table == "jet":
        def jet_resized():
            args, kwargs = jet_arguments()
            return args, {**kwargs, "nr": nr, "nz": nz}
        simulation.jet_table_arguments = jet_resized
    else:
        raise ValueError(f"table must be 'jet' or 'own', got {table!r}")
    try:
        yield
    finally:
        (simulation.flow_table_for, simulation.jet_table_covers,
         simulation.jet_table_arguments) = saved


# --------------------------------------------------------------------------------------------
# the independent reference: PHYSICS.md's equations by solve_ivp
# --------------------------------------------------------------------------------------------

def perry_green_cd(re: float) -> float:
    """C_d(Re) as solver/PHYSICS.md gives it: the references' own copy, not solver.drag's."""
    if re < 0.1:
        return 24.0 / re
    if re < 1000.0:
        return 24.0 / re * (1.0 + 0.14 * re**0.7)
    return 0.445


def reference_impact(scene: Mapping, state, rtol: float = REFERENCE_RTOL) -> dict:
    """First plate contact of one 2D shot [x, z, vx, vz] (SI) by ``solve_ivp`` (DOP853).

    Eq. (2) of solver/PHYSICS.md with added mass, buoyancy and Perry-Green drag; the air from the
    Gaussian impinging jet's series (``solver.flow.air_velocity``, converged to 1e-12 W_c, with
    the scene's ``air.wall_jet``), not the solver's table, or still air when ``physics.jet`` is
    false. Returns t, x, vx, vz at
    z = d/2 (the event is located to rtol).
    """
    from scipy.integrate import solve_ivp

    from solver.flow import air_velocity
    from solver.nozzle import jet_parameters
    from solver.scene import load_scene

    sc = load_scene(scene)
    d, ratio = sc.shot_diameter, sc.air_density / sc.shot_density
    factor = 2.0 / (2.0 + ratio) if sc.added_mass else 1.0
    g = -sc.gravity[2]
    k, wc = jet_parameters(sc)
    radius = sc.nozzle_radius
    jet = sc.jet and sc.drag

    def rhs(_, y):
        x, z, vx, vz = y
        fx = fz = 0.0
        if jet:  # trial stages may step just below the plate: read the wall's value there
            ur, uz = air_velocity(np.array([abs(x) / radius]), np.array([max(z, 0.0) / radius]),
                                  k, sc.standoff / radius, sc.wall_jet)
            fx, fz = float(ur[0]) * wc * math.copysign(1.0, x), float(uz[0]) * wc
        wx, wz = fx - vx, fz - vz
        slip = math.hypot(wx, wz)
        re = sc.air_density * slip * d / sc.air_viscosity
        drag = 0.75 * ratio / d * perry_green_cd(re) * slip if (re > 0 and sc.drag) else 0.0
        return [vx, vz, factor * drag * wx, factor * ((1.0 - ratio) * -g + drag * wz)]

    def plate(_, y):
        return y[1] - 0.5 * d

    plate.terminal, plate.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 10.0), list(state), method="DOP853", rtol=rtol,
                    atol=rtol * 1e-4, events=plate)
    if not sol.t_events[0].size:
        raise RuntimeError(f"reference shot {state} did not reach the plate within 10 s")
    x, _, vx, vz = sol.y_events[0][0]
    return {"t": float(sol.t_events[0][0]), "x": float(x), "vx": float(vx), "vz": float(vz)}


def nozzle_states(scene: Mapping, count: int) -> np.ndarray:
    """The first count shots the scene's nozzle emits, as injection rows [x, z, vx, vz]."""
    from solver.nozzle import Nozzle
    from solver.scene import load_scene

    _, states = Nozzle(load_scene(scene)).sample(count)
    return states[:, [0, 2, 3, 5]]


def _reference_job(args):
    scene, state = args
    return reference_impact(scene, state)


def _map(function, items, workers: int):
    if workers <= 1:
        return [function(item) for item in items]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(function, items))


# --------------------------------------------------------------------------------------------
# convergence: time integration
# --------------------------------------------------------------------------------------------

SINGLE_SHOT_CASES = {"still air": {"physics": {"jet": False}}, "through the jet": {}}


def single_shot_convergence(shots: int = 12, steps=SHOT_STEPS_US, integrators=("kdk", "euler"),
                            cases=tuple(SINGLE_SHOT_CASES), workers: int = 2,
                            repeats: int = 3, table: tuple[int, int] | None = None
                            ) -> pd.DataFrame:
    """Error of single shots against :func:`reference_impact`, per case, integrator and step.

    The first ``shots`` shots of the reference scene's nozzle are injected at t = 0 with shot-
    shot collisions off, so each flies alone. Errors are rms over the shots: normal impact
    velocity [m/s], impact position x [m] and absorbed energy (relative). ``seconds`` is the
    median wall time of the run of all the shots. ``table``: (nr, nz) of a table of the scene's
    own instead of the shared jet table (whose interpolation error floors the errors at ~3e-6
    m/s).
    """
    from solver.scene import load_scene

    states = nozzle_states({}, shots)
    mass = load_scene({}).shot_mass
    rows = []
    for case in cases:
        base = _merge(_injected(SINGLE_SHOT_CASES[case], states),
                      {"physics": {"shot_collisions": False}})
        refs = _map(_reference_job, [(base, list(s)) for s in states], workers)
        ref_vz = np.array([r["vz"] for r in refs])
        ref_x = np.array([r["x"] for r in refs])
        ref_energy = 0.5 * mass * ref_vz**2 * (1 - 0.5**2)
        for integrator, step in itertools.product(integrators, steps):
            scene = _with_step(base, step, integrator=integrator)
            with (flow_table_resolution(*table, table="own") if table
                  else contextlib.nullcontext()):
                res = simulate(scene)
            first = res.impacts[res.impacts["first"]].sort_values("shot")
            index = first.shot.to_numpy()
            if len(index) != shots:
                raise RuntimeError(f"{case}, {integrator}, {step} us: {len(index)} of {shots} "
                                   f"shots reached the plate")
            rows.append({
                "case": case, "integrator": integrator, "step_us": step,
                "seconds": _timed(scene, repeats),
                "impact_velocity_error_m_s": _rms(first.vz.to_numpy() - ref_vz[index]),
                "impact_position_error_m": _rms(first.x.to_numpy() - ref_x[index]),
                "energy_relative_error": _rms(first.absorbed_energy.to_numpy()
                                              / ref_energy[index] - 1),
            })
    return pd.DataFrame(rows)


def _rms(values) -> float:
    values = np.asarray(values, float)
    return float(np.sqrt(np.mean(values**2)))


def orders_table(table: pd.DataFrame, quantities: tuple[str, ...], group=("case", "integrator"),
                 fine: int = 3) -> pd.DataFrame:
    """Observed order per group and quantity: over all steps, and over the ``fine`` smallest
    (the asymptotic regime); beside the integrator's expected order."""
    rows = []
    for keys, part in table.groupby(list(group), sort=False):
        part = part.sort_values("step_us")
        for quantity in quantities:
            rows.append({**dict(zip(group, keys, strict=True)), "quantity": quantity,
                         "expected": EXPECTED_ORDER[dict(zip(group, keys, strict=True))[
                             "integrator"]],
                         "observed": observed_order(part.step_us, part[quantity]),
                         "observed_fine": observed_order(part.step_us[:fine],
                                                         part[quantity][:fine]),
                         "fine_steps_us": f"{part.step_us.iloc[0]:g}-"
                                          f"{part.step_us.iloc[fine - 1]:g}"})
    return pd.DataFrame(rows)


SCENE_QUANTITIES = ("first_impact_velocity_m_s", "absorbed_energy_J", "impact_spread_mm",
                    "plate_impacts")


def step_convergence(scene: Mapping | None = None, repeats: int = 5, steps=STEPS_US,
                     integrators=("kdk", "euler")) -> pd.DataFrame:
    """One row per integrator and step: the error of each headline metric against a
    ``REFERENCE_STEP_US`` kdk run (shot-shot collisions off), the collision count's change
    with them on, and the median wall time of the scene with its collisions on."""
    scene = dict(scene or {})
    reference = simulate(_with_step(scene, REFERENCE_STEP_US)).metrics
    reference_on = simulate(_with_step(scene, REFERENCE_STEP_US, collisions=True)).metrics
    rows = []
    for integrator, step in itertools.product(integrators, steps):
        got = simulate(_with_step(scene, step, integrator=integrator)).metrics
        timed = _with_step(scene, step, collisions=True, integrator=integrator)
        on = simulate(timed).metrics
        row = {"integrator": integrator, "step_us": step, "seconds": _timed(timed, repeats)}
        for name in SCENE_QUANTITIES:
            row[f"{name}_error"] = abs(got[name] - reference[name])
            row[f"{name}_relative"] = abs(got[name] / reference[name] - 1)
        row["shot_collisions_change"] = abs(on["shot_collisions"] - reference_on["shot_collisions"])
        rows.append(row)
    return pd.DataFrame(rows)


# Table 2's corners where the step's error is largest and smallest: fast small shots through a
# narrow short jet, fast large shots, and slow small shots through a wide long one (Table 2's
# fixed emission rate, as studies/table2.yaml)
STEP_CORNERS = {
    "fast small (d 0.5, D 6.4, H 60, v 47.78, C_R 0.9)": {
        "shot": {"diameter_mm": 0.5}, "plate": {"restitution": 0.9},
        "nozzle": {"diameter_mm": 6.4, "standoff_mm": 60.0, "exit_velocity_m_s": 47.78}},
    "fast large (d 3.35, D 6.4, H 60, v 47.78, C_R 0.9)": {
        "shot": {"diameter_mm": 3.35}, "plate": {"restitution": 0.9},
        "nozzle": {"diameter_mm": 6.4, "standoff_mm": 60.0, "exit_velocity_m_s": 47.78}},
    "slow small (d 0.5, D 15.9, H 180, v 7.78, C_R 0.1)": {
        "shot": {"diameter_mm": 0.5}, "plate": {"restitution": 0.1},
        "nozzle": {"diameter_mm": 15.9, "standoff_mm": 180.0, "exit_velocity_m_s": 7.78}},
}
TABLE2_RATE = {"nozzle": {"rate_shots_s": 1951.5}}


def corner_step_errors(corners: Mapping[str, Mapping] = STEP_CORNERS,
                       steps=(100.0, 200.0, 400.0, 800.0), replicates: int = 12) -> pd.DataFrame:
    """Per corner and step: each headline metric's relative error against a 2.5 us run
    (collisions off, as ``tolerance_check``), the relative replicate spread of a 250-shot run
    (``replicates`` seeds at the default step) and their ratio: the step's bias in units of the
    noise a study averages away."""
    rows = []
    for name, extra in corners.items():
        scene = _merge(TABLE2_RATE, extra)
        table = _corners_table({name: scene}, (2,), _fixed_steps(steps), 250, 1,
                               REFERENCE_STEP_US, 0)
        spread = {}
        values = [simulate(_merge(scene, {"seed": 100 + k})).metrics for k in range(replicates)]
        for q in HEADLINE:
            got = [v[q] for v in values]
            spread[q] = statistics.stdev(got) / abs(statistics.mean(got))
        for record in table.to_dict("records"):
            row = {"corner": name, "step_us": record["step_us"]}
            for q in HEADLINE:
                row[f"{q}_relative"] = record[f"{q}_relative"]
                row[f"{q}_spread"] = spread[q]
                row[f"{q}_bias_per_spread"] = record[f"{q}_relative"] / spread[q]
            rows.append(row)
    return pd.DataFrame(rows)


# Table 2's extreme levels (studies/table2.yaml), for the 32 corners the tolerance is checked at
CORNER_LEVELS = {"d": ("shot", "diameter_mm", (0.5, 3.35)),
                 "D": ("nozzle", "diameter_mm", (6.4, 15.9)),
                 "H": ("nozzle", "standoff_mm", (60.0, 180.0)),
                 "C_R": ("plate", "restitution", (0.1, 0.9)),
                 "v": ("nozzle", "exit_velocity_m_s", (7.78, 47.78))}
TOLERANCES = (1e-4, 3e-4, 1e-3)
CALIBRATION_STEPS_US = (100.0, 200.0, 400.0, 800.0, 1600.0, 3200.0, 6400.0)
# the corners closest to their tolerance (fast small shots; slow ones, small and large, at the
# step's cap)
BINDING_CORNERS = ("d 0.5, D 15.9, H 60, C_R 0.9, v 7.78", "d 0.5, D 15.9, H 60, C_R 0.9, v 47.78",
                   "d 3.35, D 6.4, H 60, C_R 0.1, v 7.78")


def table2_corners() -> dict[str, dict]:
    """Table 2's 32 corners at its fixed emission rate, named by their levels."""
    corners = {}
    for levels in itertools.product(*(values for *_, values in CORNER_LEVELS.values())):
        extra = _merge(TABLE2_RATE, {})
        for (section, key, _), level in zip(CORNER_LEVELS.values(), levels, strict=True):
            extra = _merge(extra, {section: {key: level}})
        corners[", ".join(f"{f} {v:g}" for f, v in zip(CORNER_LEVELS, levels, strict=True))] = extra
    return corners


def _corner_job(args) -> list[dict]:
    """One corner in one dimension: the headline metrics' relative errors against a
    reference-step kdk run (collisions off) for each of ``settings``, (label, solver section)
    pairs; with ``repeats``, the median wall time of the scene with its collisions on."""
    name, extra, dimension, settings, shots, reference_step, repeats = args
    scene = _merge(extra, {"dimension": dimension, "shots": shots,
                           "physics": {"shot_collisions": False},
                           "outputs": {"events": False, "trajectories": 0}})
    reference = simulate(_with_step(scene, reference_step)).metrics
    rows = []
    for label, solver in settings:
        varied = _merge(scene, {"solver": solver})
        got = simulate(varied).metrics
        row = {"corner": name, "dimension": dimension, "step_us": default_step_us(varied),
               **label}  # (a fixed step's label keeps its own value, free of round-off)
        if repeats:
            row["seconds"] = _timed(_merge(varied, {"physics": {"shot_collisions": True}}),
                                    repeats)
        for q in HEADLINE:
            row[f"{q}_relative"] = abs(got[q] / reference[q] - 1)
        row["worst_relative"] = max(row[f"{q}_relative"] for q in HEADLINE)
        rows.append(row)
    return rows


def _fixed_steps(steps) -> list[tuple[dict, dict]]:
    """_corner_job's settings for fixed steps: each labelled by its own value."""
    return [({"step_us": step}, {"step_us": step}) for step in steps]


def _corners_table(corners, dimensions, settings, shots, workers, reference_step_us,
                   repeats) -> pd.DataFrame:
    corners = table2_corners() if corners is None else corners
    jobs = [(name, extra, dim, settings, shots, reference_step_us, repeats)
            for dim in dimensions for name, extra in corners.items()]
    return pd.DataFrame([row for rows in _map(_corner_job, jobs, workers) for row in rows])


def tolerance_check(corners: Mapping[str, Mapping] | None = None, dimensions=(2, 3),
                    tolerances=TOLERANCES, shots: int = 250, workers: int = 2,
                    reference_step_us: float = REFERENCE_STEP_US,
                    repeats: int = 3) -> pd.DataFrame:
    """Per corner, dimension and ``solver.tolerance``: the step it chooses, each headline
    metric's relative error against a ``reference_step_us`` kdk run (collisions off, as
    ``step_convergence``), the worst of them over the tolerance (at most 1 where the rule
    holds), and the median wall time of the scene with its collisions on."""
    settings = [({"tolerance": t}, {"tolerance": t}) for t in tolerances]
    table = _corners_table(corners, dimensions, settings, shots, workers, reference_step_us,
                           repeats)
    return table.assign(worst_per_tolerance=table.worst_relative / table.tolerance)


def drag_time_sweep(corners: Mapping[str, Mapping] | None = None, dimensions=(2, 3),
                    steps=CALIBRATION_STEPS_US, shots: int = 250, workers: int = 2,
                    reference_step_us: float = REFERENCE_STEP_US) -> pd.DataFrame:
    """The data ``solver.step``'s rule was calibrated on: per corner, dimension and fixed
    step, each headline metric's relative error (as ``tolerance_check``) and h / tau, tau the
    shot's drag time at a slip of its exit speed."""
    from solver.scene import load_scene
    from solver.step import drag_time

    table = _corners_table(corners, dimensions, _fixed_steps(steps), shots, workers,
                           reference_step_us, 0)
    corners = table2_corners() if corners is None else corners
    tau = {}
    for name, extra in corners.items():
        sc = load_scene(extra)
        tau[name] = drag_time(sc.exit_velocity, sc.shot_diameter, sc.shot_density,
                              sc.air_density, sc.air_viscosity, sc.added_mass)
    return table.assign(drag_time_s=table.corner.map(tau),
                        h_over_tau=table.step_us * 1e-6 / table.corner.map(tau))


def tolerance_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per dimension and tolerance: the worst corner and its error over the tolerance, the
    steps chosen, and the corners' total run time (collisions on)."""
    rows = []
    for (dim, tolerance), part in table.groupby(["dimension", "tolerance"]):
        worst = part.loc[part.worst_per_tolerance.idxmax()]
        rows.append({"dimension": dim, "tolerance": tolerance,
                     "worst_per_tolerance": worst.worst_per_tolerance,
                     "worst_corner": worst.corner, "step_us_min": part.step_us.min(),
                     "step_us_max": part.step_us.max(), "seconds_all_corners": part.seconds.sum()})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# convergence: the flow
# --------------------------------------------------------------------------------------------

TABLE_SIZES = ((256, 40), (512, 80), (1024, 160), (2048, 320), (4096, 640))  # the jet table's
FLOW_SCENES = {"reference": {},
               "worst corner (d 0.5, D 6.4, H 60)": {"shot": {"diameter_mm": 0.5},
                                                    "nozzle": {"diameter_mm": 6.4,
                                                               "standoff_mm": 60.0}}}


def _table_args(scene: Mapping) -> tuple[float, float, float, float]:
    from solver.nozzle import jet_parameters
    from solver.scene import load_scene

    sc = load_scene(scene)
    k, _ = jet_parameters(sc)
    r = sc.nozzle_radius
    return k, sc.half_width / r, 0.5 * sc.shot_diameter / r, sc.standoff / r


def table_convergence(sizes=TABLE_SIZES, samples: int = 3000, shots: int = 12,
                      step_us: float = 25.0) -> pd.DataFrame:
    """The jet table's resolution: the field's error against a 6000-term series
    (``table_error``), the build time, and the change of each scene's single shots' impact
    velocities against the finest table (same shots and step, so the step error cancels)."""
    from solver.flow import build_flow_table, jet_table_arguments, table_error

    rows = []
    args, jet_kwargs = jet_table_arguments()
    grading = jet_kwargs["grading"]
    for name, extra in FLOW_SCENES.items():
        states = nozzle_states(extra, shots)
        scene = _with_step(_injected(extra, states), step_us)
        velocities = {}
        for nr, nz in sizes:
            with flow_table_resolution(nr, nz):
                res = simulate(scene)
            first = res.impacts[res.impacts["first"]].sort_values("shot")
            velocities[nr, nz] = first.set_index("shot").vz
        finest = velocities[sizes[-1]]
        for nr, nz in sizes:
            build = {"nr": nr, "nz": nz, "grading": grading}
            build_flow_table(*args, **build)  # warm
            seconds = min(build_flow_table(*args, **build).build_seconds for _ in range(3))
            error = table_error(build_flow_table(*args, **build), samples=samples)
            change = (velocities[nr, nz] - finest).dropna()
            rows.append({"scene": name, "nr": nr, "nz": nz, "build_seconds": seconds,
                         "max_error_wc": error["max"], "rms_error_wc": error["rms"],
                         "near_plate_max_wc": error["max_near_plate"],
                         "impact_velocity_change_m_s": _rms(change) if (nr, nz) != sizes[-1]
                         else np.nan})
    return pd.DataFrame(rows)


def table_kernel_times(sizes=TABLE_SIZES, rounds: int = 5, runs: int = 20) -> pd.DataFrame:
    """The reference scenes' kernel time per jet table size, in 2D and 3D: medians over rounds
    of each round's medians of ``runs`` runs (bench.interleaved, the two scenes interleaved),
    the sizes in turn in every round (one process). What the table's size costs a run: the
    lookups are the kernel's one scattered memory access, so a table that outgrows the cache
    slows every run."""
    from doe.bench import REFERENCE, REFERENCE_3D, interleaved

    scenes = {2: REFERENCE, 3: REFERENCE_3D}
    kernel, whole = {}, {}
    for _ in range(rounds):
        for size in sizes:
            with flow_table_resolution(*size):
                got = interleaved(scenes, runs)  # (after a warm-up run of each at this size)
            for d in scenes:
                kernel.setdefault((d, size), []).append(got[d]["kernel_s"])
                whole.setdefault((d, size), []).append(got[d]["seconds"])
    return pd.DataFrame([{"dimension": d, "nr": size[0], "nz": size[1],
                          "kernel_ms": 1e3 * float(np.median(kernel[d, size])),
                          "whole_ms": 1e3 * float(np.median(whole[d, size])),
                          "default": size == (JET_TABLE_NR, JET_TABLE_NZ)}
                         for d, size in kernel])


TERMS = (25, 50, 100, 150, 200, 300, 500, 1000)


def terms_convergence(terms=TERMS, reference_terms: int = 6000, shots: int = 12,
                      step_us: float = 25.0, samples: int = 2000) -> pd.DataFrame:
    """Series terms: the tabulated field's error against ``reference_terms`` (smooth and plain
    partial sums) at random points, the table's build time, and the change of the single shots'
    impact velocities against a table of ``reference_terms`` terms (scene key
    ``solver.flow_terms``)."""
    from solver.flow import build_flow_table, jet_velocity, required_terms

    rng = np.random.default_rng(0)
    rows = []
    for name, extra in FLOW_SCENES.items():
        k, r_max, z_min, z_max = _table_args(extra)
        r = rng.uniform(0.0, r_max, samples)
        z = np.concatenate([rng.uniform(z_min, z_max, samples // 2),
                            rng.uniform(z_min, z_min + 1.0, samples - samples // 2)])
        ur_ref, uz_ref = jet_velocity(r, z, k, reference_terms)
        states = nozzle_states(extra, shots)
        scene = _with_step(_injected(extra, states), step_us)

        def impact_vz(n, scene=scene):
            res = simulate(_merge(scene, {"solver": {"flow_terms": n}}))
            return res.impacts[res.impacts["first"]].set_index("shot").vz

        ref_vz = impact_vz(reference_terms)
        default = required_terms(k, r_max)
        for n in sorted(set(terms) | {default}):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                errors = {}
                for taper, label in ((0.25, "smooth"), (0.0, "plain")):
                    ur, uz = jet_velocity(r, z, k, n, taper)
                    errors[label] = float(max(np.abs(ur - ur_ref).max(),
                                              np.abs(uz - uz_ref).max()))
                build_flow_table(k, r_max, z_min, z_max, terms=n)
                seconds = min(build_flow_table(k, r_max, z_min, z_max, terms=n).build_seconds
                              for _ in range(3))
                change = (impact_vz(n) - ref_vz).dropna()
            rows.append({"scene": name, "terms": n, "default": n == default,
                         "build_seconds": seconds, "max_error_wc": errors["smooth"],
                         "plain_sum_max_error_wc": errors["plain"],
                         "impact_velocity_change_m_s": _rms(change)})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# convergence: rebound threshold
# --------------------------------------------------------------------------------------------

REST_SPEEDS = (0.5, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005)
REST_REFERENCE = 0.001
REST_SCENES = {"reference (C_r 0.5)": {}, "C_r 0.1": {"plate": {"restitution": 0.1}}}
REST_QUANTITIES = ("absorbed_energy_J", "impact_velocity_m_s", "plate_impacts",
                   "first_impact_velocity_m_s")


def rest_speed_convergence(speeds=REST_SPEEDS, repeats: int = 5) -> pd.DataFrame:
    """``plate.rest_speed_m_s``: metrics against a ``REST_REFERENCE`` m/s threshold (collisions
    off: deterministic), and the median wall time with collisions on."""
    rows = []
    for name, extra in REST_SCENES.items():
        def scene(speed, collisions=False, extra=extra):
            return _merge(extra, {"plate": {"rest_speed_m_s": speed},
                                  "physics": {"shot_collisions": collisions}})

        reference = simulate(scene(REST_REFERENCE)).metrics
        for speed in speeds:
            got = simulate(scene(speed)).metrics
            row = {"scene": name, "rest_speed_m_s": speed,
                   "seconds": _timed(scene(speed, True), repeats)}
            for q in REST_QUANTITIES:
                row[f"{q}_relative"] = abs(got[q] / reference[q] - 1)
            rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# convergence: statistics (a study)
# --------------------------------------------------------------------------------------------

SHOTS_LEVELS = (50, 100, 250, 500, 1000, 2000)
STAT_METRICS = ("first_impact_velocity_m_s", "absorbed_energy_per_shot_J", "impact_spread_mm",
                "collisions_per_shot", "impacts_per_shot")


def statistics_study(levels=SHOTS_LEVELS, replicates: int = 12, seed: int = 2026) -> dict:
    """The study behind the statistics curve: the reference scene at each shots-per-run level,
    ``replicates`` seeds each."""
    return {"name": "verify_statistics", "base": {"dimension": 2},
            "factors": {"N": {"path": "shots", "levels": list(levels)}},
            "design": {"type": "full_factorial"}, "replicates": replicates, "seed": seed}


def statistics_convergence(out_dir: Path, levels=SHOTS_LEVELS, replicates: int = 12,
                           workers: int = 2) -> pd.DataFrame:
    """Replicate spread (standard deviation over seeds) of each metric against the shots per
    run, its fitted exponent (expected -1/2) and the replicates a target interval needs."""
    from doe import run_study, run_table

    ds = run_study(statistics_study(levels, replicates), workers=workers, out_dir=out_dir,
                   progress="off")
    runs = run_table(ds)
    runs = runs[runs.status == "success"].copy()
    runs["collisions_per_shot"] = runs.shot_collisions / runs.shots
    runs["impacts_per_shot"] = runs.plate_impacts / runs.shots
    rows = []
    for shots, part in runs.groupby("N"):
        row = {"shots": int(shots), "replicates": len(part),
               "seconds_per_run": float(part.wall_time_s.median())}
        for m in STAT_METRICS:
            row[f"{m}_mean"] = float(part[m].mean())
            row[f"{m}_sd"] = float(part[m].std(ddof=1))
        rows.append(row)
    return pd.DataFrame(rows)


def spread_exponents(table: pd.DataFrame) -> dict[str, float]:
    """Fitted exponent p of sd ~ shots^p per metric (1/sqrt(N) statistics: p = -1/2)."""
    return {m: observed_order(table.shots, table[f"{m}_sd"]) for m in STAT_METRICS}


def sizing(table: pd.DataFrame, target_relative: float = 0.01, level: float = 0.95) -> pd.DataFrame:
    """Shot-runs (shots per run x replicates) for a confidence interval of +-target_relative of
    each metric's mean, from the fitted sd ~ c / sqrt(N) (normal quantile, large samples)."""
    from scipy.stats import norm

    z = norm.ppf(0.5 + level / 2)
    rows = []
    for m in STAT_METRICS:
        c = float(np.median(table[f"{m}_sd"] * np.sqrt(table.shots)))
        mean = float(table[f"{m}_mean"].iloc[-1])
        shot_runs = (z * c / (target_relative * abs(mean))) ** 2
        rows.append({"metric": m, "sd_times_sqrt_shots": c, "mean": mean,
                     f"shots_x_replicates_for_{target_relative:g}": shot_runs,
                     "replicates_at_250_shots": math.ceil(shot_runs / 250)})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# writing the convergence results
# --------------------------------------------------------------------------------------------

def _markdown(table: pd.DataFrame, fmt: str = ".3g") -> str:
    """A pipe table (no tabulate dependency)."""
    def cell(v):
        if isinstance(v, float | np.floating):
            return "nan" if math.isnan(v) else format(v, fmt)
        return str(v)

    lines = ["| " + " | ".join(map(str, table.columns)) + " |",
             "|" + "---|" * len(table.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |"
              for row in table.itertuples(index=False)]
    return "\n".join(lines)


def _plot(path: Path, title: str, xlabel: str, ylabel: str, series, marks=(),
          log_x: bool = True) -> None:
    """series: (label, x, y); marks: (label, x, y) circled points (the defaults); log_x: False
    for an axis that spans less than a decade (a run time that a setting moves by tens of %)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for label, x, y in series:
        (ax.loglog if log_x else ax.semilogy)(x, y, "o-", label=label, ms=4)
    for label, x, y in marks:
        ax.scatter(x, y, s=150, facecolors="none", edgecolors="k", zorder=5, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_convergence(out_dir: Path, repeats: int = 5, workers: int = 2,
                      quick: bool = False) -> Path:
    """Every convergence curve: csv + png per knob, and ``convergence.md`` (returned) with the
    orders and the defaults' error and cost. ``quick``: fewer points (for tests)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md = ["# Error against run time (`peen-doe verify convergence`)", "",
          f"_Measured {measured_stamp()}, by `peen-doe verify convergence"
          f"{' --quick' if quick else ''} --repeats {repeats} --workers {workers}`._", ""]

    # time integration, single shots against solve_ivp
    shots = 4 if quick else 12
    default = default_step_us()  # the reference scene's, marked on its curves
    steps = (12.5, 25.0, 50.0, 100.0, 200.0) if quick else SHOT_STEPS_US
    steps = tuple(sorted({*steps, default}))
    single = single_shot_convergence(shots, steps, workers=workers, repeats=repeats)
    single.to_csv(out_dir / "single_shot_convergence.csv", index=False)
    orders = orders_table(single, ("impact_velocity_error_m_s", "impact_position_error_m"))
    orders.to_csv(out_dir / "orders.csv", index=False)
    series, marks = [], []
    for (case, integrator), part in single.groupby(["case", "integrator"], sort=False):
        series.append((f"{case}, {integrator}", part.seconds, part.impact_velocity_error_m_s))
        d = part[part.step_us == default]
        if integrator == "kdk":
            marks.append((f"default {default:.0f} us ({case})", d.seconds,
                          d.impact_velocity_error_m_s))
    _plot(out_dir / "single_shot_convergence.png",
          f"Time step, {shots} single shots against solve_ivp (rtol 1e-10, series flow)",
          "wall time of the run [s] (median)", "rms normal impact velocity error [m/s]",
          series, marks)
    md += ["## Time integration: single shots against `solve_ivp` (rtol 1e-10, series flow)", "",
           f"{shots} shots of the reference nozzle, each alone; rms over the shots.", "",
           _markdown(single, ".3g"), "",
           "Observed orders (least-squares slope of log error against log step; `observed_fine`"
           " over the three smallest steps):", "",
           _markdown(orders, ".2f"), ""]

    # time integration, full scene
    scene_steps = tuple(sorted({*((50.0, 100.0, 200.0, 400.0) if quick else STEPS_US),
                                default}))
    table = step_convergence(repeats=repeats, steps=scene_steps)
    table.to_csv(out_dir / "step_convergence.csv", index=False)
    scene_orders = orders_table(table.assign(case="reference scene"),
                                tuple(f"{q}_error" for q in SCENE_QUANTITIES))
    series, marks = [], []
    for integrator, part in table.groupby("integrator", sort=False):
        for name in HEADLINE:
            series.append((f"{name} ({integrator})", part.seconds, part[f"{name}_relative"]))
    d = table[(table.step_us == default) & (table.integrator == "kdk")]
    marks.append((f"default (kdk, {default:.0f} us)", d.seconds,
                  d["first_impact_velocity_m_s_relative"]))
    _plot(out_dir / "step_convergence.png",
          "Time step: reference scene (collisions off) against a 2.5 us kdk run",
          "wall time per reference scene, collisions on [s] (median)", "relative error",
          series, marks)
    md += ["## Time integration: the reference scene against a 2.5 us kdk run", "",
           "Shot-shot collisions off for the errors (with them on the scene is chaotic); "
           "`shot_collisions_change` is the count's change with them on, to be read against "
           "its replicate spread (statistics below).", "",
           _markdown(table, ".3g"), "",
           _markdown(scene_orders, ".2f"), ""]

    # time integration at Table 2's corners
    corners = (dict(list(STEP_CORNERS.items())[:1]) if quick else STEP_CORNERS)
    corner_table = corner_step_errors(corners, steps=(200.0, 400.0) if quick else
                                      (100.0, 200.0, 400.0, 800.0),
                                      replicates=4 if quick else 12)
    corner_table.to_csv(out_dir / "step_corners.csv", index=False)
    md += ["## Time integration at Table 2's corners", "",
           "Relative error of each headline metric against a 2.5 us kdk run (collisions off), "
           "the relative replicate spread of a 250-shot run at the default step (seeds "
           "100-111), and their ratio (`bias_per_spread`): the step's bias in units of one "
           "run's noise. A study of R replicates per point averages that noise down by "
           "sqrt(R); a bias below a tenth of the resulting standard error is invisible in it.",
           "", _markdown(corner_table, ".3g"), ""]

    # what the default step's rule was calibrated on: fixed steps at all 32 corners
    corners = ({k: v for k, v in table2_corners().items() if k in BINDING_CORNERS} if quick
               else None)
    sweep = drag_time_sweep(corners, dimensions=(2,) if quick else (2, 3),
                            steps=(200.0, 800.0) if quick else CALIBRATION_STEPS_US,
                            shots=60 if quick else 250, workers=workers)
    sweep.to_csv(out_dir / "drag_time_sweep.csv", index=False)
    sweep = sweep.assign(d=sweep.corner.str.extract(r"^d ([\d.]+)")[0],
                         v=sweep.corner.str.extract(r"v ([\d.]+)$")[0])
    grouped = sweep.groupby(["dimension", "d", "v", "step_us"], as_index=False).agg(
        h_over_tau=("h_over_tau", "first"), worst_relative=("worst_relative", "max"))
    series = [(f"{dim}D, d {d} mm, v {v} m/s", part.h_over_tau, part.worst_relative)
              for (dim, d, v), part in grouped.groupby(["dimension", "d", "v"])]
    marks = [(f"the rule at tolerance {DEFAULT_TOLERANCE:g}", [STEP_PER_DRAG_TIME],
              [DEFAULT_TOLERANCE])]
    _plot(out_dir / "drag_time_sweep.png",
          "Step error at Table 2's corners against h / tau (collisions off, vs 2.5 us)",
          "h / tau (tau: drag time at the exit speed)",
          "worst relative error (headline metrics; max over D, H, C_R)", series, marks)
    md += ["## The default step's rule: the error against h / tau at Table 2's corners", "",
           "Each corner at fixed steps against a 2.5 us kdk run (collisions off); tau is the "
           "shot's drag time at a slip of its exit speed. Least-squares slope of log(worst "
           f"headline error) against log(h / tau) over every corner and step: "
           f"{observed_order(sweep.h_over_tau, sweep.worst_relative):.2f}. `solver.step` "
           f"takes h = {STEP_PER_DRAG_TIME:g} tau at the default tolerance; every corner and "
           "step: `drag_time_sweep.csv`, the plot `drag_time_sweep.png`.", ""]

    # the default step: solver.tolerance at all 32 corners (or the binding ones, as above)
    tolerance = tolerance_check(corners, dimensions=(2,) if quick else (2, 3),
                                tolerances=(DEFAULT_TOLERANCE,) if quick else TOLERANCES,
                                shots=60 if quick else 250, workers=workers)
    tolerance.to_csv(out_dir / "tolerance_corners.csv", index=False)
    summary = tolerance_summary(tolerance)
    summary.to_csv(out_dir / "tolerance_summary.csv", index=False)
    series = [(f"{dim}D worst corner", part.seconds_all_corners, part.worst_per_tolerance
               * part.tolerance) for dim, part in summary.groupby("dimension")]
    at = summary[summary.tolerance == DEFAULT_TOLERANCE]
    marks = [(f"default tolerance {DEFAULT_TOLERANCE:g}", at.seconds_all_corners,
              at.worst_per_tolerance * at.tolerance)]
    _plot(out_dir / "tolerance_convergence.png",
          f"solver.tolerance at Table 2's {len(tolerance.corner.unique())} corners",
          "wall time of all the corners' scenes, collisions on [s]",
          "worst relative error (headline metrics)", series, marks)
    md += ["## The default step: `solver.tolerance` at Table 2's corners", "",
           "Unless `solver.step_us` is given, the step is a fraction (module `solver.step`) of the "
           "shot's drag time, capped, both scaled by the tolerance. Per dimension and tolerance: "
           "the worst corner's headline error against a 2.5 us kdk run (collisions off) over "
           "the tolerance (at most 1 where the rule holds), the steps chosen, and the run "
           "time of all the corners with collisions on.", "",
           _markdown(summary, ".3g"), "",
           "Every corner: `tolerance_corners.csv`.", ""]

    # the flow
    sizes = TABLE_SIZES[:4] if quick else TABLE_SIZES
    tables = table_convergence(sizes, samples=1000 if quick else 3000, shots=shots)
    tables.to_csv(out_dir / "flow_table_convergence.csv", index=False)
    series = [(f"{s} field max", p.build_seconds, p.max_error_wc)
              for s, p in tables.groupby("scene", sort=False)]
    marks = [(f"default {JET_TABLE_NR} x {JET_TABLE_NZ}", p[p.nr == JET_TABLE_NR].build_seconds,
              p[p.nr == JET_TABLE_NR].max_error_wc)
             for _, p in tables.groupby("scene", sort=False)][:1]
    _plot(out_dir / "flow_table_convergence.png",
          "Flow table resolution against a 6000-term series", "table build time [s]",
          "max |u - u_series| [W_c]", series, marks)
    times = table_kernel_times(sizes, rounds=2 if quick else 5, runs=5 if quick else 20)
    times = times.merge(tables[tables.scene == "reference"][
        ["nr", "nz", "max_error_wc", "impact_velocity_change_m_s"]], on=["nr", "nz"])
    times.to_csv(out_dir / "flow_table_kernel_time.csv", index=False)
    series = [(f"reference {d}D", p.kernel_ms, p.max_error_wc)
              for d, p in times.groupby("dimension")]
    marks = [(f"default {JET_TABLE_NR} x {JET_TABLE_NZ} ({d}D)", p[p.default].kernel_ms,
              p[p.default].max_error_wc) for d, p in times.groupby("dimension")]
    _plot(out_dir / "flow_table_kernel_time.png",
          "Flow table resolution: its error against the kernel's time",
          "reference scene's kernel time [ms]", "max |u - u_series| [W_c]", series, marks,
          log_x=False)
    terms = terms_convergence((50, 100, 300, 1000) if quick else TERMS, shots=shots,
                              reference_terms=3000 if quick else 6000,
                              samples=600 if quick else 2000)
    terms.to_csv(out_dir / "flow_terms_convergence.csv", index=False)
    series = [(f"{s} ({kind})", p.build_seconds, p[col])
              for s, p in terms.groupby("scene", sort=False)
              for kind, col in (("smooth sum", "max_error_wc"),
                                ("plain sum", "plain_sum_max_error_wc"))]
    marks = [("default terms", p[p.default].build_seconds, p[p.default].max_error_wc)
             for _, p in terms.groupby("scene", sort=False)]
    _plot(out_dir / "flow_terms_convergence.png", "Series terms against a many-term series",
          "table build time [s]", "max |u - u_reference| [W_c]", series, marks)
    md += ["## The flow: table resolution against a 6000-term series", "",
           f"Field error at random points (a third within one radius of the plate); "
           f"`impact_velocity_change_m_s`: rms change of {shots} single shots' impact velocity "
           "against the finest table, same step (25 us).", "",
           _markdown(tables, ".3g"), "",
           "What each size costs a run: the reference scenes' kernel time (250 shots; medians of "
           "interleaved rounds in one process, `flow_table_kernel_time.csv`). The jet table "
           f"({JET_TABLE_NR} x {JET_TABLE_NZ}) is the size past which a finer table costs "
           "kernel time (it outgrows the cache) while its effect on the impact velocities "
           "stays a thousandth of the default step's error budget or less.", "",
           _markdown(times, ".3g"), "",
           "## The flow: series terms", "",
           _markdown(terms, ".3g"), ""]

    # rebound threshold
    rest = rest_speed_convergence(REST_SPEEDS[1:5] if quick else REST_SPEEDS, repeats)
    rest.to_csv(out_dir / "rest_speed_convergence.csv", index=False)
    series = [(f"{s}: {q}", p.rest_speed_m_s, p[f"{q}_relative"].clip(lower=1e-17))
              for s, p in rest.groupby("scene", sort=False) for q in REST_QUANTITIES[:3]]
    marks = [("default 0.05 m/s", p[p.rest_speed_m_s == 0.05].rest_speed_m_s,
              p[p.rest_speed_m_s == 0.05].impact_velocity_m_s_relative)
             for _, p in rest.groupby("scene", sort=False)]
    _plot(out_dir / "rest_speed_convergence.png",
          f"Rebound threshold against {REST_REFERENCE} m/s (collisions off)",
          "plate.rest_speed_m_s [m/s]", "relative change", series, marks)
    md += [f"## Rebound threshold against {REST_REFERENCE} m/s", "",
           _markdown(rest, ".3g"), ""]

    # statistics
    levels = (50, 100, 250) if quick else SHOTS_LEVELS
    stats = statistics_convergence(out_dir / "studies", levels, 4 if quick else 12, workers)
    stats.to_csv(out_dir / "statistics_convergence.csv", index=False)
    exponents = spread_exponents(stats)
    size = sizing(stats)
    size.to_csv(out_dir / "statistics_sizing.csv", index=False)
    series = [(f"{m} (p = {exponents[m]:.2f})", stats.shots,
               stats[f"{m}_sd"] / stats[f"{m}_mean"].abs()) for m in STAT_METRICS]
    d = stats[stats.shots == 250]
    marks = [("default 250 shots", d.shots,
              d["absorbed_energy_per_shot_J_sd"] / d["absorbed_energy_per_shot_J_mean"])]
    _plot(out_dir / "statistics_convergence.png",
          "Run-to-run spread against shots per run (reference scene)", "shots per run",
          "replicate sd / mean", series, marks)
    md += ["## Statistics: run-to-run spread against shots per run", "",
           _markdown(stats, ".3g"), "",
           "Fitted exponent p of sd ~ shots^p (1/sqrt(N) statistics: -0.5): "
           + ", ".join(f"{m} {p:.2f}" for m, p in exponents.items()), "",
           "Shots x replicates for a 95 % interval of +-1 % of the mean (the interval of a "
           "mean over R replicates of N shots is 1.96 sd(N) / sqrt(R), sd(N) ~ c / sqrt(N)):",
           "", _markdown(size, ".3g"), ""]
    path = out_dir / "convergence.md"
    path.write_text("\n".join(md) + "\n")
    return path


# --------------------------------------------------------------------------------------------
# stability
# --------------------------------------------------------------------------------------------

INVARIANTS = {
    "finite": "every metric and every recorded value finite (means over no events may be NaN)",
    "above_plate": "no shot centre over the plate below d/2 (beyond 1e-12 relative) at any "
                   "recorded time (past the edge a shot falls on)",
    "no_overlap": "no two shots closer than d (1 - 1e-9) at a step end",
    "collisions": "each shot-shot collision, on the kernel's recorded velocities before and "
                  "after it, conserves momentum, and energy less the normal restitution's share "
                  "(all of it when elastic), to 1e-12 relative",
    "plate_energy": "no energy gained at a plate impact: 0 <= absorbed <= the normal energy, "
                    "and it is m vz^2 (1 - C_r^2) / 2 (all of it when the shot comes to rest)",
    "step_halving": "headline metrics at half the step within 4 standard errors of the "
                    "difference of the two runs (paired by shot: same seed) + 0.1 %",
    "run_ends": "status success, no events-per-step limit hit (no inelastic collapse, no stall)",
    "scene_check": "the scene's own check (analytic answer, symmetry, or that it reaches its "
                   "regime)",
}
OVERLAP_TOLERANCE = 1e-9  # relative to d; contacts are resolved exactly, so only round-off
CONSERVATION_TOLERANCE = 1e-12
# The step-halving band: |a - b| <= 4 sigma + 0.1 % |b|. sigma is the standard error of the
# difference of the two runs, from their shots' paired differences (same seed, same shots).
# Over 48 seeds of four Table 2 scenes (reference, fast small and slow corners) z = (a - b) /
# sigma had an rms of 0.3-1.1 per metric and |z| <= 3.0 (PHYSICS.md, "Verification"); 4 sigma
# then keeps the chance of a false alarm among the matrix's ~220 comparisons (44 scenes, 5
# metrics) to a few per cent even at rms 1.1 (2.4e-4 each). The floor is for the deterministic
# scenes (injected shots, sigma ~ 0): a step change of 3x the default tolerance (3e-4), which
# is calibrated at Table 2's corners only.
STEP_HALVING_SIGMAS = 4.0
STEP_HALVING_FLOOR = 1e-3
STALL_SECONDS = 60.0
TABLE2_BASE = {"dimension": 2, "shots": 250, "nozzle": {"rate_shots_s": 1951.5}}
TABLE2_LOW_HIGH = {"shot.diameter_mm": (0.5, 3.35), "nozzle.diameter_mm": (6.4, 15.9),
                   "nozzle.standoff_mm": (60.0, 180.0), "plate.restitution": (0.1, 0.9),
                   "nozzle.exit_velocity_m_s": (7.78, 47.78)}


def _force_free_cluster(dimension: int, count: int = 48, seed: int = 5) -> dict:
    """Shots on a grid 1.5 d apart with random velocities, no drag, no gravity, an elastic
    plate: every velocity change is a recorded event, so each collision's outgoing velocities
    are the next event's incoming ones."""
    rng = np.random.default_rng(seed)
    d = 1.18e-3
    side = math.ceil(count ** (1 / dimension)) + 1
    rows = []
    for cell in itertools.product(range(side), repeat=dimension):
        if len(rows) == count:
            break
        p = 1.5 * d * np.array(cell, float)
        v = rng.normal(0.0, 5.0, dimension)
        if dimension == 2:
            rows.append([p[0], 0.02 + p[1], v[0], v[1]])
        else:
            rows.append([p[0], p[1], 0.02 + p[2], v[0], v[1], v[2]])
    return {"dimension": dimension, "injection": {"initial_states": rows},
            "physics": {"drag": False, "gravity": False}, "plate": {"restitution": 1.0},
            "nozzle": {"standoff_mm": 200.0}}


def _terminal_velocity(d: float, rho_p: float = 7850.0) -> float:
    """Speed at which drag balances weight minus buoyancy (PHYSICS.md's law), by a root find."""
    from scipy.optimize import brentq

    ratio = RHO_AIR / rho_p

    def balance(v):
        re = RHO_AIR * v * d / MU_AIR
        return 0.75 * ratio / d * perry_green_cd(re) * v * v - (1 - ratio) * GRAVITY

    return float(brentq(balance, 1e-9, 1e3, xtol=1e-15, rtol=1e-15))


def stability_matrix() -> dict[str, dict]:
    """name -> {"scene": mapping, "check": name of a scene-specific check or None}."""
    matrix = {}
    for levels in itertools.product((0, 1), repeat=5):
        flat = {path: TABLE2_LOW_HIGH[path][i] for path, i in zip(TABLE2_LOW_HIGH, levels,
                                                                  strict=True)}
        name = "corner " + " ".join(f"{label}={v:g}" for label, v in
                                    zip(("d", "D", "H", "C_R", "v"), flat.values(), strict=True))
        matrix[name] = {"scene": with_paths(TABLE2_BASE, flat), "check": None}
    weak = {"seed": 458761563, "shot": {"diameter_mm": 0.5}, "plate": {"restitution": 0.1},
            "nozzle": {"diameter_mm": 6.4, "standoff_mm": 60.0, "exit_velocity_m_s": 7.78}}
    matrix["corner d=0.5 D=6.4 H=60 C_R=0.1 v=7.78, seed 458761563"] = {
        "scene": _merge(TABLE2_BASE, weak), "check": None}
    beyond = {
        "0.1 mm shots": {"shot": {"diameter_mm": 0.1}},
        "6 mm shots": {"shot": {"diameter_mm": 6.0}},
        "exit velocity 100 m/s": {"nozzle": {"exit_velocity_m_s": 100.0}},
        "restitution 0.01": {"plate": {"restitution": 0.01}},
        "restitution 0.99": {"plate": {"restitution": 0.99}},
        "ten times the mass flow": {"nozzle": {"mass_flow_kg_min": 50.0}},
        "stand-off 20 mm": {"nozzle": {"standoff_mm": 20.0}},
        "3D, ten times the mass flow": {"dimension": 3, "nozzle": {"mass_flow_kg_min": 50.0}},
        # unequal shots (masses 1 : 2.8 : 8) in a dense jet: contacts at r_i + r_j
        "mixed sizes 0.85-1.7 mm, ten times the mass flow": {
            "shot": {"diameter_mm": {"sieve": [[0.85, 0.3], [1.18, 0.4], [1.7, 0.3]]}},
            "nozzle": {"mass_flow_kg_min": 50.0}},
    }
    for name, scene in beyond.items():
        matrix[name] = {"scene": scene, "check": None}
    matrix["Re above 35000 (4 mm, 100 m/s, C_r 0.9)"] = {
        "scene": {"shot": {"diameter_mm": 4.0}, "nozzle": {"exit_velocity_m_s": 100.0},
                  "plate": {"restitution": 0.9}}, "check": "reynolds"}
    # 0.05 mm: relaxation time ~0.05 s, so 2 m of fall leave exp(-80) of the start; at rest on
    # the plate in still air it never leaves, so the run ends at its time limit by design
    matrix["drop from rest in still air (0.05 mm, 2 m)"] = {
        "scene": {"shot": {"diameter_mm": 0.05}, "physics": {"jet": False},
                  "nozzle": {"standoff_mm": 2000.0}, "solver": {"max_time_s": 6.0},
                  "injection": {"initial_states": [[0.0, 2.0, 0.0, 0.0]]}},
        "check": "terminal", "status": "max_time"}
    matrix["head-on pair at equal speed (still air)"] = {
        "scene": {"physics": {"jet": False},
                  "injection": {"initial_states": [[-0.01, 0.05, 20.0, 0.0],
                                                   [0.01, 0.05, -20.0, 0.0]]}},
        "check": "head_on"}
    matrix["force-free elastic cluster 2D"] = {"scene": _force_free_cluster(2),
                                               "check": "force_free"}
    matrix["force-free elastic cluster 3D"] = {"scene": _force_free_cluster(3),
                                               "check": "force_free"}
    return matrix


CI_SUBSET = ("corner d=0.5 D=6.4 H=60 C_R=0.9 v=47.78", "corner d=3.35 D=6.4 H=180 C_R=0.1 v=7.78",
             "0.1 mm shots", "restitution 0.01", "ten times the mass flow",
             "Re above 35000 (4 mm, 100 m/s, C_r 0.9)",
             "drop from rest in still air (0.05 mm, 2 m)",
             "head-on pair at equal speed (still air)",
             "force-free elastic cluster 2D", "force-free elastic cluster 3D")


def _coords(frame: pd.DataFrame, dimension: int, suffix: str = "") -> np.ndarray:
    names = ("x", "y", "z") if dimension == 3 else ("x", "z")
    return frame[[f"{n}{suffix}" for n in names]].to_numpy()


def _velocities(frame: pd.DataFrame, dimension: int, suffix: str = "") -> np.ndarray:
    names = ("vx", "vy", "vz") if dimension == 3 else ("vx", "vz")
    return frame[[f"{n}{suffix}" for n in names]].to_numpy()


def shot_influences(result) -> pd.DataFrame:
    """Each shot's share of the step-halving metrics (rows: shots 0..N-1): its first-order
    influence, so that metric ~ its expectation + the column's sum. A total's influence is the
    shot's own contribution (energy, impacts, the collisions it is the first of); a mean's over
    first impacts (q_i - mean) / k for the k shots with one (0 for the others); the spread's
    (the sd s of the first impacts' x) ((x_i - mean)^2 - s^2) / (2 s k)."""
    n = max(int(result.metrics["shots"]), 1)
    im = result.impacts
    first = im[im["first"]].set_index("shot")
    k = len(first)

    def per_shot(values, index):
        return pd.Series(np.asarray(values, float), index=np.asarray(index)).groupby(
            level=0).sum().reindex(range(n), fill_value=0.0).to_numpy()

    out = {f"{energy}_J": per_shot(im[energy], im.shot)
           for energy in ("incident_energy", "absorbed_energy")}
    out["plate_impacts"] = per_shot(np.ones(len(im)), im.shot)
    speed = -first.vz.to_numpy()
    out["first_impact_velocity_m_s"] = per_shot((speed - speed.mean()) / k if k else [],
                                                first.index)
    x = first.x.to_numpy() * 1e3
    s2 = float(np.mean((x - x.mean()) ** 2)) if k else 0.0
    out["impact_spread_mm"] = per_shot(((x - x.mean()) ** 2 - s2) / (2 * math.sqrt(s2) * k)
                                       if s2 > 0 else np.zeros(k), first.index)
    c = result.collisions  # each collision is its first shot's: counted once, as a change of
    # it changes the total by one (half to each shot would count it as two independent halves)
    out["shot_collisions"] = (per_shot(np.ones(len(c)), np.minimum(c.shot_i, c.shot_j))
                              if c is not None else np.zeros(n))
    return pd.DataFrame(out)


def _spread_of_sum(influences: pd.DataFrame) -> dict[str, float]:
    """Standard error of each column's sum over independent shots: sqrt(n / (n - 1)
    sum (I_i - mean I)^2); 0 with fewer than 2 shots."""
    n = len(influences)
    if n < 2:
        return {name: 0.0 for name in influences}
    centred = influences - influences.mean()
    return {name: float(math.sqrt(n / (n - 1) * (centred[name] ** 2).sum()))
            for name in influences}


def standard_errors(result) -> dict[str, float]:
    """Statistical error of a run's step-halving metrics from its own per-shot spread, as if
    its shots were independent (:func:`shot_influences`)."""
    return _spread_of_sum(shot_influences(result))


def paired_standard_errors(result, other) -> dict[str, float]:
    """Statistical error of each metric's difference between two runs of the same shots (the
    same seed: the nozzle emits the same shots in both), from the per-shot differences of
    their influences: a shot whose history the change leaves alone adds nothing."""
    return _spread_of_sum(shot_influences(result) - shot_influences(other))


def _check(checks: dict, invariant: str, ok: bool, detail: str) -> None:
    """Record an invariant's outcome; a later failure of the same invariant keeps the first."""
    if invariant not in checks or checks[invariant][0]:
        checks[invariant] = (bool(ok), detail)


def check_invariants(result, halved=None, expect_status: str = "success"
                     ) -> dict[str, tuple[bool, str]]:
    """invariant -> (passed, detail) for one run (and its run at half the step).

    expect_status: "max_time" for a scene that cannot end (a shot at rest on a frictionless
    plate in still air stays there)."""
    from solver.result import UNDEFINED_WHEN_EMPTY

    sc = result.scene
    dim = sc.dimension
    checks: dict[str, tuple[bool, str]] = {}

    bad = [k for k, v in result.metrics.items()
           if not math.isfinite(v) and not (k in UNDEFINED_WHEN_EMPTY and math.isnan(v))]
    tables = {"impacts": result.impacts, "collisions": result.collisions,
              "trajectories": result.trajectories}
    bad += [name for name, t in tables.items()
            if t is not None and len(t) and not np.isfinite(t.to_numpy(float)).all()]
    _check(checks, "finite", not bad, "non-finite: " + ", ".join(bad) if bad else "all finite")

    path = result.trajectories
    if path is not None and len(path):
        over = (_lateral(path, dim) <= sc.half_width).to_numpy()
        lowest = float(np.min(path.z[over] / _diameters(path, sc)[over]))
        _check(checks, "above_plate", lowest >= 0.5 * (1 - 1e-12),
               f"lowest centre {lowest * 2:.15g} d/2")
        _check(checks, "no_overlap", *_overlaps(path, dim, _diameters(path, sc), sc.standoff,
                                                 sc.half_width, sc.step))

    c = result.collisions
    if c is not None and len(c):
        _check(checks, "collisions", *_collisions_conserve(c, dim, sc, sc.shot_restitution))
    im = result.impacts
    if im is not None and len(im):
        normal = 0.5 * _masses(im, sc) * im.vz.to_numpy() ** 2
        expected = np.where(im.resting, normal, normal * (1 - sc.restitution**2))
        got = im.absorbed_energy.to_numpy()
        worst = float(np.max(np.abs(got - expected) / np.maximum(normal, 1e-300)))
        faults = {"absorbed < 0": int(np.sum(got < 0)),
                  "absorbed > normal energy": int(np.sum(got > normal * (1 + 1e-12))),
                  "mismatch > 1e-12": int(np.sum(np.abs(got - expected) > 1e-12 * normal)),
                  "impact moving away from the plate (vz > 0)": int(np.sum(im.vz.to_numpy()
                                                                           > 0)),
                  "incident < absorbed": int(np.sum(im.incident_energy.to_numpy()
                                                    < got * (1 - 1e-12)))}
        bad = {k: v for k, v in faults.items() if v}
        detail = f"{len(im)} impacts, worst relative mismatch {worst:.1e}"
        if bad:
            away = im[im.vz > 0]
            detail += "; " + ", ".join(f"{v} {k}" for k, v in bad.items())
            if len(away):
                detail += (f" (largest vz {away.vz.max():.2g} m/s, shot {int(away.shot.iloc[0])}"
                           f" at t = {away.t.iloc[0]:.6g} s, resting {bool(away.resting.iloc[0])})")
        _check(checks, "plate_energy", not bad, detail)

    if halved is not None:
        _check(checks, "step_halving", *_step_halving(result, halved))

    limit = any("events-per-step limit" in w for w in result.warnings)
    ok = result.status == expect_status and not limit
    detail = result.status + ("; events-per-step limit hit" if limit else "")
    _check(checks, "run_ends", ok, detail + f"; {result.metrics['simulated_time_s']:.3g} s "
                                            f"simulated, {result.timings['total']:.2f} s wall")
    if result.timings["total"] > STALL_SECONDS:
        _check(checks, "run_ends", False, f"stall: {result.timings['total']:.0f} s wall")
    return checks


def _diameters(frame: pd.DataFrame, sc) -> np.ndarray:
    """Each row's shot diameter [m]: its own with mixed sizes (the tables' diameter_mm)."""
    if "diameter_mm" in frame:
        return frame.diameter_mm.to_numpy() * 1e-3
    return np.full(len(frame), sc.shot_diameter)


def _masses(frame: pd.DataFrame, sc, suffix: str = "") -> np.ndarray:
    """Each row's shot mass [kg] (of shot{suffix}): its own with mixed sizes."""
    column = f"diameter{suffix}_mm"
    if column not in frame:
        return np.full(len(frame), sc.shot_mass)
    return sphere_mass(sc.shot_density, frame[column].to_numpy() * 1e-3)


def _lateral(path: pd.DataFrame, dim: int) -> pd.Series:
    """Each recorded centre's distance from the axis (|x| in 2D)."""
    return np.hypot(path.x, path.y) if dim == 3 else path.x.abs()


def _overlaps(path: pd.DataFrame, dim: int, d: np.ndarray, standoff: float, half_width: float,
              step: float) -> tuple[bool, str]:
    """Pairs in the scene closer than (d_i + d_j) / 2 (1 - tolerance) at a recorded time (d:
    each row's diameter); how many involve a shot born at the nozzle within the last step (the
    nozzle placing a shot on one still at the exit). A shot's record beyond the scene (above the
    nozzle plane or past the plate's edge) is the step end at which it left: it is no longer in
    the scene there."""
    from scipy.spatial import cKDTree

    worst, where, count, newborn = 1.0, None, 0, 0
    birth = path.groupby("shot").t.min()
    inside = ((path.z <= standoff) & (_lateral(path, dim) <= half_width)).to_numpy()
    path = path.assign(d=d)[inside]
    limit = float(d.max()) * (1 - OVERLAP_TOLERANCE)
    for t, frame in path.groupby("t", sort=False):
        if len(frame) < 2:
            continue
        xyz = _coords(frame, dim)
        pairs = cKDTree(xyz).query_pairs(limit, output_type="ndarray")
        if len(pairs):
            sizes = frame.d.to_numpy()
            gaps = (np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1)
                    / (0.5 * (sizes[pairs[:, 0]] + sizes[pairs[:, 1]])))
            pairs = pairs[gaps < 1 - OVERLAP_TOLERANCE]
            gaps = gaps[gaps < 1 - OVERLAP_TOLERANCE]
        if len(pairs):
            count += len(pairs)
            shots = frame.shot.to_numpy()[pairs]
            young = (t - birth.reindex(shots.ravel()).to_numpy().reshape(shots.shape)
                     <= step * (1 + 1e-9)).any(axis=1)
            newborn += int(young.sum())
            if gaps.min() < worst:
                worst, where = float(gaps.min()), float(t)
    if count == 0:
        return True, f"no pair closer than d (1 - {OVERLAP_TOLERANCE:g})"
    return False, (f"{count} overlapping pairs at recorded times, {newborn} of them with a shot "
                   f"born at the nozzle within the step before; closest {worst:.4g} d at "
                   f"t = {where:.6g} s")




def _collisions_conserve(c: pd.DataFrame, dim: int, sc, e: float) -> tuple[bool, str]:
    """Every recorded collision from the kernel's own velocities just before (v) and just after
    (u) it: momentum conserved, the pair approaching along the line the impulse acts on (its
    direction n, from shot j's velocity change), and kinetic energy after = before less the
    (1 - e^2) mu u_n^2 / 2 the restitution takes from the normal approach u_n (nothing at e = 1).

    Errors are relative to the pair's momentum scale (sum of m |v|) and kinetic energy; the
    kernel's impulse is a few float operations on each component, so only round-off
    (~1e-16) is allowed: CONSERVATION_TOLERANCE."""
    mi, mj = _masses(c, sc, "_i")[:, None], _masses(c, sc, "_j")[:, None]
    vi, vj = _velocities(c, dim, "_i"), _velocities(c, dim, "_j")
    ui, uj = _velocities(c, dim, "_i_out"), _velocities(c, dim, "_j_out")
    scale = (mi * np.abs(vi) + mj * np.abs(vj)).sum(1)
    momentum = np.abs(mi * ui + mj * uj - mi * vi - mj * vj).max(1) / scale
    kick = np.linalg.norm(uj - vj, axis=1)
    n = (uj - vj) / np.where(kick > 0, kick, 1.0)[:, None]
    approach = ((vj - vi) * n).sum(1)  # < 0: closing along n
    reduced = (mi * mj / (mi + mj))[:, 0]
    ke_before = 0.5 * (mi * vi**2 + mj * vj**2).sum(1)
    ke_after = 0.5 * (mi * ui**2 + mj * uj**2).sum(1)
    lost = 0.5 * (1.0 - e * e) * reduced * approach**2
    energy = np.abs(ke_after - (ke_before - lost)) / ke_before
    faults = {"without an impulse": int(np.sum(kick == 0)),
              "separating along the impulse": int(np.sum(approach >= 0))}
    bad = {k: v for k, v in faults.items() if v}
    worst_p, worst_e = float(momentum.max()), float(energy.max())
    ok = not bad and worst_p < CONSERVATION_TOLERANCE and worst_e < CONSERVATION_TOLERANCE
    detail = (f"{len(c)} collisions, recorded before/after: momentum {worst_p:.1e}, energy "
              f"{worst_e:.1e} relative (e = {e:g})")
    if not ok:
        worst = int(np.argmax(np.maximum(momentum, energy)))
        detail += (f"; worst at t = {c.t.iloc[worst]:.6g} s (shots {int(c.shot_i.iloc[worst])}, "
                   f"{int(c.shot_j.iloc[worst])})")
        detail += "".join(f", {v} {k}" for k, v in bad.items())
    return ok, detail


def step_halving_bands(result, halved) -> dict[str, tuple[float, float, float]]:
    """metric -> (value, value at half the step, the change allowed): STEP_HALVING_SIGMAS
    standard errors of the difference of the two runs (:func:`paired_standard_errors`: they
    share the seed) + STEP_HALVING_FLOOR of the value. Metrics undefined in both are left out."""
    se = paired_standard_errors(result, halved)
    out = {}
    for name, sigma in se.items():
        a, b = result.metrics[name], halved.metrics[name]
        if not (math.isnan(a) and math.isnan(b)):
            out[name] = (a, b, STEP_HALVING_SIGMAS * sigma + STEP_HALVING_FLOOR * abs(b))
    return out


def _step_halving(result, halved) -> tuple[bool, str]:
    worst, parts, widths = 0.0, [], []
    for name, (a, b, allowed) in step_halving_bands(result, halved).items():
        ratio = abs(a - b) / allowed if allowed > 0 else (0.0 if a == b else math.inf)
        worst = max(worst, ratio)
        if b:
            widths.append(allowed / abs(b))
        if not ratio <= 1.0:
            parts.append(f"{name} {a:.6g} vs {b:.6g} (allowed {allowed:.3g})")
    band = (f"; bands {100 * min(widths):.2g}-{100 * max(widths):.2g} % of the values"
            if widths else "")
    return not parts, ("; ".join(parts) if parts else f"worst |change| / allowed {worst:.2f}"
                       ) + band


def _scene_check(kind: str, result) -> tuple[bool, str]:
    sc = result.scene
    if kind == "terminal":
        v = _terminal_velocity(sc.shot_diameter, sc.shot_density)
        got = -float(result.impacts.vz.iloc[0])
        err = abs(got / v - 1)
        return err < 1e-6, f"impact speed {got:.9g} m/s, analytic terminal {v:.9g} (rel {err:.1e})"
    if kind == "head_on":
        c, path = result.collisions, result.trajectories
        ok = len(c) == 1 and abs(c.x.iloc[0]) < 1e-12 and c.vx_i.iloc[0] == -c.vx_j.iloc[0]
        ok = ok and c.vz_i.iloc[0] == c.vz_j.iloc[0]
        # equal masses meeting head on exchange their velocities (to the impulse's round-off)
        v = _velocities(c, sc.dimension, "_i")[0], _velocities(c, sc.dimension, "_j")[0]
        u = (_velocities(c, sc.dimension, "_i_out")[0],
             _velocities(c, sc.dimension, "_j_out")[0])
        swap = float(max(np.abs(u[0] - v[1]).max(), np.abs(u[1] - v[0]).max())
                     / np.abs(v[0]).max())
        ok = ok and swap < CONSERVATION_TOLERANCE
        a = path[path.shot == 0].set_index("t")
        b = path[path.shot == 1].set_index("t")
        both = a.index.intersection(b.index)
        mirror = float(max((a.x[both] + b.x[both]).abs().max(),
                           (a.z[both] - b.z[both]).abs().max()))
        ok = ok and len(both) >= 3 and mirror < 1e-12  # (3: at the default 2.5 ms step)
        return ok, (f"{len(c)} collision at x = {c.x.iloc[0]:.2e} m with mirrored incoming "
                    f"velocities, exchanged to {swap:.1e} relative; the paths mirror to "
                    f"{mirror:.1e} m over {len(both)} steps")
    if kind == "reynolds":
        ok = any("Reynolds number reached" in w for w in result.warnings)
        return ok, "Newton-regime warning " + ("given" if ok else "missing: Re < 35000")
    if kind == "force_free":
        return _force_free_conservation(result)
    raise ValueError(kind)


def _force_free_conservation(result) -> tuple[bool, str]:
    """From the event logs alone: without forces, every shot keeps the velocity an event left
    it with (a collision's recorded outgoing velocity; -C_r v_z at a plate impact) until its
    next event, whose recorded incoming velocity must be the same to round-off. Events of a
    shot at the same instant are skipped (their order in the two logs is not defined)."""
    dim = result.scene.dimension
    c, im = result.collisions, result.impacts
    events = []  # (t, shot, incoming velocity, outgoing velocity, what)
    for side in ("_i", "_j"):
        for t, shot, v, u in zip(c.t, c[f"shot{side}"], _velocities(c, dim, side),
                                 _velocities(c, dim, f"{side}_out"), strict=True):
            events.append((t, shot, v, u, "collision"))
    bounce = np.ones(dim)
    bounce[-1] = -result.scene.restitution
    for t, shot, v in zip(im.t, im.shot, _velocities(im, dim), strict=True):
        events.append((t, shot, v, v * bounce, "impact"))
    events.sort(key=lambda e: (e[1], e[0]))
    worst, checked, after_collision = 0.0, 0, 0
    for prev, nxt in itertools.pairwise(events):
        if prev[1] != nxt[1] or not nxt[0] > prev[0]:
            continue
        worst = max(worst, float(np.abs(nxt[2] - prev[3]).max() / np.abs(prev[3]).max()))
        checked += 1
        after_collision += prev[4] == "collision"
    ok = after_collision > 10 and worst < CONSERVATION_TOLERANCE
    return ok, (f"{checked} flights between events ({after_collision} after a collision) from the "
                f"logs: velocity kept to {worst:.1e} relative")


def scene_runs(entry: Mapping) -> tuple:
    """A matrix scene's run (every shot's trajectory and the event tables recorded) and its
    half-step twin."""
    from solver.scene import load_scene
    from solver.simulation import compile_kernel

    scene = entry["scene"]
    shots = load_scene(scene).shots  # (the nozzle's count, or the injected rows)
    recorded = _merge(scene, {"outputs": {"trajectories": shots, "events": True}})
    compile_kernel(recorded)  # (first: the run's wall time, which the stall check reads, is then
    # the run's own, not numba's compile of its specialisation, a minute on a slow machine)
    result = simulate(recorded)
    step = result.scene.step * 1e6
    halved = simulate(_merge(scene, {"solver": {"step_us": step / 2},
                                     "outputs": {"events": True}}))  # standard_errors needs them
    return result, halved


def scene_checks(entry: Mapping, result, halved) -> dict[str, tuple[bool, str]]:
    """invariant -> (passed, detail) of a matrix scene's runs: the invariants and its own check."""
    checks = check_invariants(result, halved, entry.get("status", "success"))
    if entry.get("check"):
        try:
            outcome = _scene_check(entry["check"], result)
        except Exception as error:  # a check that cannot even be evaluated has failed
            outcome = (False, f"{type(error).__name__}: {error}")
        _check(checks, "scene_check", *outcome)
    return checks


def check_scene(name: str, entry: Mapping) -> dict:
    """Run one matrix scene and its half-step twin and check them; returns a row: name, passed,
    failed invariants, details, seconds."""
    start = time.perf_counter()
    result, halved = scene_runs(entry)
    checks = scene_checks(entry, result, halved)
    failed = [k for k, (ok, _) in checks.items() if not ok]
    return {"scene": name, "passed": not failed, "failed": ", ".join(failed),
            "details": " | ".join(f"{k}: {detail}" for k, (_, detail) in checks.items()
                                  if k in failed) or "; ".join(
                f"{k}: {detail}" for k, (_, detail) in checks.items()),
            "checks": {k: {"passed": ok, "detail": detail} for k, (ok, detail) in checks.items()},
            "shots": result.scene.shots, "warnings": result.warnings,
            "seconds": time.perf_counter() - start}


def _check_job(item):
    return check_scene(*item)


def run_stability(names=None, workers: int = 2) -> list[dict]:
    matrix = stability_matrix()
    names = list(matrix) if names is None else list(names)
    return _map(_check_job, [(n, matrix[n]) for n in names], workers)


def write_stability(out_dir: Path, workers: int = 2, names=None) -> Path:
    """Run the matrix; write ``stability.csv``, ``stability.json`` (every invariant's detail)
    and ``stability.md`` (returned)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = run_stability(names, workers)
    (out_dir / "stability.json").write_text(json.dumps(rows, indent=1, default=str) + "\n")
    table = pd.DataFrame([{k: r[k] for k in ("scene", "passed", "failed", "seconds", "details")}
                          for r in rows])
    table.to_csv(out_dir / "stability.csv", index=False)
    passed = int(table.passed.sum())
    md = ["# Stability matrix (`peen-doe verify stability`)", "",
          f"_Measured {measured_stamp()}"
          f"{'' if names is None else ', on a subset of the matrix'}._", "",
          f"{passed} of {len(table)} scenes pass every invariant.", "", "Invariants:", ""]
    md += [f"- `{k}`: {v}" for k, v in INVARIANTS.items()]
    md += ["", _markdown(table, ".2f"), ""]
    path = out_dir / "stability.md"
    path.write_text("\n".join(md) + "\n")
    return path
