"""The scene schema: defaults (the paper's Table 1), units converted once, errors that name the key.

A scene file holds a ``scene:`` section (or is the section itself). Keys carry their unit in the
name (``diameter_mm``); inside the solver everything is SI. ``load_scene`` validates the whole
mapping before any work starts and returns a frozen :class:`Scene`.
"""

from __future__ import annotations

import copy
import functools
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from solver.flow import WALL_JETS
from solver.inputs import InputError, InputWarning, closest, did_you_mean, read_yaml
from solver.materials import DEFAULT_MATERIAL, MATERIALS, MPA, Material
from solver.sizes import injected_classes, size_classes, sphere_mass
from solver.step import DEFAULT_TOLERANCE, default_step
from solver.surface import dynamic_hardness

EXAMPLE = "studies/reference.yaml"  # the scene file error messages point at


class SceneError(InputError):
    """A scene that the solver cannot run; the message names the key and what is allowed."""


class SceneWarning(InputWarning):
    """A scene value the solver runs but that is far outside shot peening: likely a unit slip."""


@dataclass(frozen=True)
class Field:
    """One scene key: its default, type and allowed range (bounds in the key's own unit)."""

    default: Any
    kind: type | tuple = float
    low: float | None = None  # inclusive unless low_open
    high: float | None = None  # inclusive unless high_open
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    optional: bool = False  # default None allowed
    distribution: bool = False  # a mapping allowed too: a size distribution (solver.sizes)
    doc: str = ""

    def describe(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if self.low_open or self.low is None else "["
        right = ")" if self.high_open or self.high is None else "]"
        kind = "an integer" if self.kind is int else "a number"
        return f"{kind} in {left}{lo}, {hi}{right}"


# Flat schema: dotted path -> Field. Defaults are Table 1 of the paper (PHYSICS.md).
SCHEMA: dict[str, Field] = {
    "dimension": Field(2, int, choices=(2, 3), doc="2: the paper's planar section; 3: full jet"),
    "shots": Field(250, int, 1, 1e9, doc="shots emitted by the nozzle"),
    "seed": Field(1, int, 0, 2**63 - 1, doc="seed of the nozzle sampling"),
    "shot.diameter_mm": Field(1.18, float, 0, 20, low_open=True, distribution=True,
                              doc="one size, or a distribution (solver.sizes): {sieve: [[mm, "
                                  "mass_fraction], ...]} or {distribution: lognormal, "
                                  "median_mm, gsd}"),
    "shot.density_kg_m3": Field(7850.0, float, 0, 30000, low_open=True),
    "nozzle.diameter_mm": Field(9.5, float, 0, 500, low_open=True),
    "nozzle.standoff_mm": Field(120.0, float, 0, 2000, low_open=True),
    "nozzle.exit_velocity_m_s": Field(28.0, float, 0, 500, low_open=True,
                                      doc="mean shot speed over the exit"),
    "nozzle.opening_angle_deg": Field(45.0, float, 0, 180, high_open=True),
    "nozzle.mass_flow_kg_min": Field(5.0, float, 0, 1000, low_open=True),
    "nozzle.rate_shots_s": Field(None, float, 0, 1e9, low_open=True, optional=True,
                                 doc="emission rate of this scene's section; replaces mass flow"),
    "nozzle.spread_edge_deg": Field(None, float, 0, 90, optional=True,
                                    doc="half-normal scale of the polar angle at the exit "
                                        "edge; default alpha/4"),
    "nozzle.divergence_edge_deg": Field(0.0, float, -90, 90,
                                        doc="mean direction angle at the exit edge"),
    "nozzle.speed_jitter": Field(0.0, float, 0, 1, doc="relative Gaussian jitter of shot speed"),
    "plate.restitution": Field(0.5, float, 0, 1, low_open=True),
    "plate.half_width_mm": Field(100.0, float, 0, 10000, low_open=True),
    "plate.rest_speed_m_s": Field(0.05, float, 0, 10,
                                  doc="rebound speed below which a shot rests on the plate"),
    # the plate's metal (solver/materials.py) and the pressure its dents form at (surface.py)
    "plate.material": Field(DEFAULT_MATERIAL, str, choices=tuple(MATERIALS),
                            doc="the plate's alloy; the paper names none: 2024-T3 assumed"),
    "plate.yield_strength_MPa": Field(None, float, 0, 10000, low_open=True, optional=True,
                                      doc="0.2 % proof stress; default the material's"),
    "plate.dynamic_hardness_MPa": Field(None, float, 0, 30000, low_open=True, optional=True,
                                        doc="mean pressure under a dent; default 3 x yield"),
    "air.density_kg_m3": Field(1.204, float, 0, 100),
    "air.viscosity_pa_s": Field(1.81e-5, float, 0, 1, low_open=True),
    "air.wall_jet": Field("inviscid", str, choices=WALL_JETS,
                          doc="inviscid: the paper's jet; decaying: a turbulent radial wall jet "
                              "beyond 0.22 H (Poreh et al. 1967; PHYSICS.md)"),
    "gravity_m_s2": Field(9.81, float, -1000, 1000,
                          doc="along -z (towards the plate); negative points away from it"),
    "physics.drag": Field(True, bool),
    "physics.jet": Field(True, bool, doc="false: still air (drag against air at rest)"),
    "physics.gravity": Field(True, bool),
    "physics.added_mass": Field(True, bool),
    "physics.shot_collisions": Field(True, bool),
    "physics.shot_restitution": Field(1.0, float, 0, 1, low_open=True,
                                      doc="shot-shot restitution; 1 is elastic"),
    "solver.integrator": Field("kdk", str, choices=("kdk", "euler"),
                               doc="kdk: 2nd-order kick-drift-kick; euler: 1st-order"),
    "solver.step_us": Field(None, float, 0, 1e5, low_open=True, optional=True,
                            doc="time step; default: chosen from solver.tolerance and the "
                                "shot's drag time (contacts are exact at any step)"),
    "solver.tolerance": Field(DEFAULT_TOLERANCE, float, 1e-4, 1e-3,
                              doc="relative step error aimed at on the plate metrics; sets the "
                                  "step unless step_us is given (the range verify checks)"),
    "solver.max_time_s": Field(None, float, 0, 1e6, low_open=True, optional=True,
                               doc="simulated time limit; default: emission time + 10 s"),
    "solver.flow_terms": Field(None, int, 1, 200000, optional=True,
                               doc="series terms of the flow table; default from solver.flow"),
    "outputs.trajectories": Field(0, int, 0, 100000, doc="record the paths of the first N shots "
                                  "(their release, steps, contacts and exit)"),
    "outputs.trajectory_stride": Field(1, int, 1, 100000, doc="keep every N-th step of a path "
                                       "(and every contact)"),
    # off unless asked for: the tables grow with the shots (29 MB more at 1e5 shots in 3D,
    # so about 300 MB at 1e6), and their pandas frames cost a sixth of a reference run
    "outputs.events": Field(False, bool, doc="per-impact and per-collision tables"),
    "outputs.histograms": Field(True, bool),
    "outputs.bins": Field(40, int, 2, 10000),
    "outputs.velocity_max_m_s": Field(60.0, float, 0, 1000, low_open=True,
                                      doc="range of the velocity histograms"),
    "outputs.dents": Field(False, bool, doc="dent diameters (solver/surface.py): metrics, "
                                            "histogram, and a column of the impact table"),
    "outputs.dent_max_mm": Field(2.0, float, 0, 100, low_open=True,
                                 doc="range of the dent histogram"),
    # coverage and impact maps (solver/coverage.py): from the impact table, so outputs.events
    "outputs.coverage": Field(False, bool, doc="coverage against exposure time over the plate "
                                               "(dent area rate, 98 % and 200 % times); "
                                               "needs outputs.events, computes the dents"),
    "outputs.impact_maps": Field(False, bool, doc="mean normal impact velocity and impact angle "
                                                  "over the plate; needs outputs.events"),
    "outputs.map_half_width_mm": Field(None, float, 0, 10000, low_open=True, optional=True,
                                       doc="half width of the maps (and the radial profile's "
                                           "range); default 50 mm or the plate's half width"),
    "outputs.map_bins": Field(40, int, 2, 1000, doc="cells along each side of the 3D maps, and "
                                                    "rings of the radial profile"),
    "outputs.height_max_mm": Field(200.0, float, 0, 10000, low_open=True,
                                   doc="range of the collision height histogram"),
    # a nozzle moving over a panel (solver/raster.py): the footprint of outputs.coverage swept
    "path.traverse_speed_mm_s": Field(None, float, 0, 1e5, low_open=True, optional=True,
                                      doc="nozzle speed along a raster line; set: the scene "
                                          "also gives a panel swept by a raster"),
    "path.step_over_mm": Field(10.0, float, 0, 1000, low_open=True,
                               doc="spacing of the raster's lines"),
    "path.passes": Field(1, int, 1, 1000, doc="times the raster is run over the panel"),
    "path.panel_length_mm": Field(200.0, float, 0, 10000, low_open=True,
                                  doc="panel along the raster's lines (x)"),
    "path.panel_width_mm": Field(100.0, float, 0, 10000, low_open=True,
                                 doc="panel across the lines (y), stepped over"),
    "path.overrun_mm": Field(0.0, float, 0, 10000, doc="how far the raster runs on beyond "
                                                       "the panel on every side"),
    "injection.initial_states": Field(None, list, optional=True,
                                      doc="one row per shot, SI: [x, z, vx, vz] (2D), "
                                          "[x, z, vx, vz, d] for shots of their own sizes"),
}


@dataclass(frozen=True)
class Plausible:
    """Where a key's values lie in shot peening, to catch a unit slip (about x1000) that the
    schema's wide bounds let through. Outside it is a warning, not an error: research scenes
    may go beyond."""

    low: float | None  # warn below (exclusive)
    high: float | None  # warn above (exclusive)
    usual: str  # what the practice is, for the message
    slip: str  # the unit the value was likely given in


# Sources: SAE J444 (cast shot S70-S930, 0.18-2.8 mm) and J1173 (cut wire), glass and ceramic
# beads down to about 0.1 mm; air-blast nozzles of 3-20 mm bore at 50-300 mm stand-off and
# 1-20 kg/min (Table 2 of the paper spans 6.4-15.9 mm, 60-180 mm, 8-48 m/s); default steps of
# 0.7-5.6 ms at Table 2's corners, verify's finest 2.5 us. Each bound sits well inside the gap
# between the practice and its x1000 (or kg/s: x60) slip.
PLAUSIBLE: dict[str, Plausible] = {
    "shot.diameter_mm": Plausible(0.05, None, "shot peening media are 0.1-6 mm", "metres"),
    "shot.density_kg_m3": Plausible(
        500, None, "peening media are 1100-16000 kg/m3 (plastic to tungsten carbide)", "g/cm3"),
    "nozzle.diameter_mm": Plausible(0.5, None, "blast nozzles are 3-20 mm", "metres"),
    "nozzle.standoff_mm": Plausible(5, None, "stand-offs are 50-300 mm", "metres"),
    "nozzle.exit_velocity_m_s": Plausible(
        1, None, "peening nozzles give 20-100 m/s", "km/s"),
    "nozzle.mass_flow_kg_min": Plausible(
        0.1, None, "blast nozzles pass 1-20 kg/min", "kg/s or t/min"),
    "plate.half_width_mm": Plausible(1, None, "peened plates are 10-1000 mm wide", "metres"),
    "plate.yield_strength_MPa": Plausible(
        20, None, "peened metals yield at 70-2000 MPa (annealed aluminium to spring steel)",
        "GPa"),
    "plate.dynamic_hardness_MPa": Plausible(
        60, None, "dents form at 200-6000 MPa (3 x the yield strength)", "GPa"),
    "air.density_kg_m3": Plausible(0.1, None, "air is 1.2 kg/m3", "g/cm3"),
    "air.viscosity_pa_s": Plausible(None, 2e-3, "air is 1.8e-5 Pa s (water 1e-3)", "mPa s"),
    "solver.step_us": Plausible(0.01, None, "steps here are 1-6000 us", "seconds"),
}


def unit_slips(values: Mapping[str, Any]) -> tuple[str, ...]:
    """One message per value outside its key's :data:`PLAUSIBLE` range."""
    out = []
    for path, plausible in PLAUSIBLE.items():
        value = values.get(path)
        if not isinstance(value, int | float) or value == 0:  # unset (or a distribution), or 0:
            # an exact choice (still air), not a slip
            continue
        if ((plausible.low is not None and value < plausible.low)
                or (plausible.high is not None and value > plausible.high)):
            out.append(f"{path} = {value:g}: {plausible.usual}; did you give {plausible.slip}?")
    return tuple(out)


def default_scene() -> dict:
    """The nested default scene (Table 1), in the file's units."""
    nested: dict = {}
    for path, field in SCHEMA.items():
        _set(nested, path, copy.deepcopy(field.default))
    return nested


def _set(tree: dict, path: str, value: Any) -> None:
    *parents, leaf = path.split(".")
    for key in parents:
        tree = tree.setdefault(key, {})
    tree[leaf] = value


def _copied(value: Any) -> Any:
    """A deep copy of a scene value: lists, mappings and arrays (distributions, states) are
    copied; the scalars that are most of a scene are immutable already (a deepcopy of each
    cost a study's scene checks a third of their time)."""
    return value if type(value) in _IMMUTABLE else copy.deepcopy(value)


_IMMUTABLE = frozenset((type(None), bool, int, float, str))  # (exact types: one set lookup)


def with_paths(scene: Mapping, assignments: Mapping[str, Any]) -> dict:
    """A deep copy of a nested scene mapping with dotted paths (``shot.diameter_mm``) set."""
    out = copy.deepcopy(dict(scene))
    for path, value in assignments.items():
        _set(out, path, copy.deepcopy(value))
    return out


SCHEMA_ORDER = {path: place for place, path in enumerate(SCHEMA)}
# every proper prefix of a schema key ("nozzle", "outputs", ...): the keys that are sections
SECTIONS = frozenset(key.rsplit(".", k)[0] for key in SCHEMA for k in range(1, key.count(".") + 1))


def _flatten(tree: Mapping, prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if not isinstance(key, str):
            raise SceneError(f"scene key {path!r} must be a string")
        if path in SECTIONS:  # (first: the Mapping test is an ABC's, slow, and most keys are
            # not sections)
            if isinstance(value, Mapping):
                flat.update(_flatten(value, path + "."))
                continue
            if path not in SCHEMA:
                raise SceneError(f"scene key {path!r} is a section and must be a mapping")
        flat[path] = value
    return flat


def _children(parent: str) -> set[str]:
    """The names one level below a section ("" for the top): its keys and subsections."""
    prefix = f"{parent}." if parent else ""
    return {path[len(prefix):].split(".")[0] for path in SCHEMA if path.startswith(prefix)}


def unknown_key_hint(path: str) -> str:
    """What to say after "unknown scene key 'x'": the key meant, at the same level (a typo), or
    elsewhere (a key in the wrong section); "" when nothing is close."""
    parent, _, leaf = path.rpartition(".")
    prefix = f"{parent}." if parent else ""
    guesses = [prefix + name for name in closest(leaf, _children(parent))]  # a typo
    guesses += [key for key in SCHEMA if key.rsplit(".", 1)[-1] == leaf]  # in the wrong section
    guesses = list(dict.fromkeys(guesses or closest(path, SCHEMA)))[:3]
    units = ""
    if len(guesses) == 1 and "_" in path and guesses[0].rsplit("_", 1)[0] == path.rsplit("_", 1)[0]:
        units = " (the unit is part of the key name)"
    return did_you_mean(guesses) + units


def _check_value(path: str, value: Any, field: Field) -> Any:
    if value is None:
        if field.optional:
            return None
        raise SceneError(f"scene key {path!r} must be set: {field.describe()}")
    if field.kind is bool:
        if not isinstance(value, bool):
            raise SceneError(f"scene key {path!r} must be true or false, got {value!r}")
        return value
    if field.kind is str:
        if value not in field.choices:
            hint = did_you_mean(closest(value, field.choices)) if isinstance(value, str) else ""
            raise SceneError(f"scene key {path!r} must be {field.describe()}, got {value!r}{hint}")
        return value
    if field.kind is list:
        return value  # checked with the geometry it depends on
    if field.distribution and isinstance(value, Mapping):
        return dict(value)  # checked by solver.sizes
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise SceneError(f"scene key {path!r} must be {field.describe()}, got {value!r}")
    if not math.isfinite(value):  # before int(), which cannot take nan or inf
        raise SceneError(f"scene key {path!r} must be finite, got {value!r}")
    if field.kind is int:
        if float(value) != int(value):
            raise SceneError(f"scene key {path!r} must be {field.describe()}, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    if field.choices is not None and value not in field.choices:
        raise SceneError(f"scene key {path!r} must be {field.describe()}, got {value!r}")
    low_bad = field.low is not None and (
        value <= field.low if field.low_open else value < field.low
    )
    high_bad = field.high is not None and (
        value >= field.high if field.high_open else value > field.high
    )
    if low_bad or high_bad:
        raise SceneError(f"scene key {path!r} must be {field.describe()}, got {value!r}")
    return value


@dataclass(frozen=True)
class Raster:
    """A serpentine raster over a panel centred on the nozzle's axis, SI."""

    speed: float  # m/s along a line
    step_over: float  # m between lines
    passes: int
    length: float  # m, along the lines (x)
    width: float  # m, across them (y)
    overrun: float  # m the raster runs on beyond the panel on every side


@dataclass(frozen=True)
class Scene:
    """A validated scene in SI units. Build it with :func:`load_scene`."""

    dimension: int
    shots: int
    seed: int
    shot_diameter: float  # m
    shot_density: float  # kg/m3
    nozzle_diameter: float  # m
    standoff: float  # m
    exit_velocity: float  # m/s, mean shot speed over the exit
    opening_angle: float  # rad
    mass_flow: float  # kg/s
    rate: float | None  # shots/s of this scene's section, overrides mass_flow
    spread_edge: float  # rad
    divergence_edge: float  # rad
    speed_jitter: float
    restitution: float
    half_width: float  # m
    rest_speed: float  # m/s
    material: Material  # the plate's, with a yield strength given in the scene applied
    dynamic_hardness: float  # Pa, mean pressure under a dent
    air_density: float
    air_viscosity: float
    wall_jet: str  # "inviscid" or "decaying" (solver.flow.WALL_JETS)
    gravity: tuple[float, float, float]  # m/s2, vector
    drag: bool
    jet: bool
    added_mass: bool
    shot_collisions: bool
    shot_restitution: float
    integrator: str
    step: float  # s: solver.step_us, or the one solver.tolerance asks for
    tolerance: float  # relative
    max_time: float | None  # s
    flow_terms: int | None
    trajectories: int
    trajectory_stride: int
    events: bool
    histograms: bool
    bins: int
    velocity_max: float  # m/s
    dents: bool
    dent_max: float  # m
    height_max: float  # m
    coverage: bool  # coverage maps and metrics (solver/coverage.py)
    impact_maps: bool  # impact velocity and angle maps
    map_half_width: float  # m
    map_bins: int
    raster: Raster | None  # a nozzle moving over a panel, or None: stationary
    initial_states: np.ndarray | None  # (shots, 2*dimension), SI
    source: dict  # the normalised nested mapping in file units, for provenance
    warnings: tuple[str, ...] = ()  # values that look like a unit slip (see PLAUSIBLE)
    # mixed sizes (solver.sizes), None when every shot has shot_diameter (then shot_diameter is
    # the diameter of the mean shot mass): the classes' diameters (m, ascending), their mass
    # fractions, and the class of each injected row
    size_diameters: np.ndarray | None = None
    size_fractions: np.ndarray | None = None
    initial_classes: np.ndarray | None = None

    @property
    def nozzle_radius(self) -> float:
        return 0.5 * self.nozzle_diameter

    @property
    def sized(self) -> bool:
        """Whether the shots have more than one size (the kernel's size arrays are passed)."""
        return self.size_diameters is not None

    @property
    def diameters(self) -> np.ndarray:
        """The shot diameters [m], ascending: the size classes, or the one diameter."""
        return self.size_diameters if self.sized else np.array([self.shot_diameter])

    @property
    def class_masses(self) -> np.ndarray:
        """The mass [kg] of a shot of each size class (of `diameters`)."""
        return np.array([sphere_mass(self.shot_density, float(d)) for d in self.diameters])

    @property
    def number_fractions(self) -> np.ndarray:
        """The share of the shots in each size class: f_k / m_k, normalised (mass fractions f)."""
        if not self.sized:
            return np.ones(1)
        per_kg = self.size_fractions / self.class_masses
        return per_kg / per_kg.sum()

    @property
    def shot_mass(self) -> float:
        """The mean mass of a shot (over the number of shots): mass flow / this = shots/s."""
        if self.sized:
            return float(np.sum(self.number_fractions * self.class_masses))
        return sphere_mass(self.shot_density, self.shot_diameter)

    @property
    def density_ratio(self) -> float:
        """rho* = rho_f / rho_p of eq. (2)."""
        return self.air_density / self.shot_density


# top-level keys that only a study file has: a scene loader given one says to use `run`
STUDY_ONLY_KEYS = frozenset({"study", "factors", "base", "design", "replicates"})


def read_scene_mapping(scene: Mapping | str | Path) -> dict:
    """The raw ``scene:`` mapping of a YAML file, or the mapping itself."""
    where = "scene"
    if isinstance(scene, str | Path):
        where = str(scene)
        data, _ = read_yaml(scene, "scene", EXAMPLE, SceneError)
    else:
        data = scene
    if not isinstance(data, Mapping):
        raise SceneError(f"{where}: must hold a mapping with a 'scene:' section (see {EXAMPLE}), "
                         f"got a {type(data).__name__}")
    if STUDY_ONLY_KEYS & set(data) and "scene" not in data:
        if where == "scene":
            raise SceneError("scene: this is a study (it has a study's keys): use doe.run_study")
        raise SceneError(f"{where}: is a study file, not a scene: use `peen-doe run {where}`")
    if "scene" in data:
        if set(data) != {"scene"}:
            extra = ", ".join(repr(k) for k in data if k != "scene")
            raise SceneError(f"{where}: unknown key {extra} beside 'scene:'; put every scene key "
                             "under 'scene:'")
        data = data["scene"]
        if data is None:
            raise SceneError(f"{where}: the 'scene:' section is empty; give its keys (see "
                             f"{EXAMPLE}), or write `scene: {{}}` for the defaults")
    if not isinstance(data, Mapping):
        raise SceneError(f"{where}: the 'scene:' section must be a mapping of keys, "
                         f"got {data!r:.40}")
    return dict(data)


def load_scene(scene: Mapping | str | Path | Scene, warn: bool = True) -> Scene:
    """Validate a scene (mapping, YAML path, or Scene) against the schema; SI units out.

    A value the schema allows but shot peening does not use (a unit slip, see
    :data:`PLAUSIBLE`) is a :class:`SceneWarning` (unless ``warn`` is false) and is listed in
    ``Scene.warnings``. Errors from a file start with the file's name."""
    if isinstance(scene, Scene):
        return scene
    try:
        loaded = _validated(read_scene_mapping(scene))
    except SceneError as error:
        where = str(scene) if isinstance(scene, str | Path) else None
        if where is None or str(error).startswith(where):
            raise
        raise SceneError(f"{where}: {error}") from None
    if warn:
        prefix = f"{scene}: " if isinstance(scene, str | Path) else ""
        for message in loaded.warnings:
            warnings.warn(prefix + message, SceneWarning, stacklevel=2)
    return loaded


def _validated(given_tree: Mapping) -> Scene:
    given = _flatten(given_tree)
    for path in given:
        if path not in SCHEMA:
            raise SceneError(f"unknown scene key {path!r}{unknown_key_hint(path)}")
    default_values, default_source = _checked_defaults()
    # a value that restates its default (of the same type; NaN never does) has the default's
    # check and its place in the source already: a study's runs give every key (normalised
    # scenes), and checking each again was most of their load_scene (540 us a run)
    changed = [path for path, value in given.items()
               if not (type(value) is type(default_values[path])
                       and value == default_values[path])]
    values = dict(default_values)
    source = {key: dict(part) if type(part) is dict else part
              for key, part in default_source.items()}
    for path in sorted(changed, key=SCHEMA_ORDER.__getitem__):  # in the schema's order: a
        # scene's first error is the same every time
        values[path] = _check_value(path, given[path], SCHEMA[path])
        _set(source, path, _copied(values[path]))
    # the given values' slips: no default is one (_checked_defaults)
    return _build(values, source, unit_slips({path: values[path] for path in changed}))


@functools.cache
def _checked_defaults() -> tuple[dict[str, Any], dict]:
    """(path -> value, the nested source mapping) of the schema's defaults, checked once: most
    of a scene's values are defaults, and checking them again was half of a load_scene. Every
    default is an immutable scalar, and no path is deeper than a section, so a copy of each
    section is a deep copy of the source."""
    values = {path: _check_value(path, field.default, field) for path, field in SCHEMA.items()}
    assert all(type(value) in _IMMUTABLE for value in values.values())
    assert not unit_slips(values)  # so a scene's slips are among its given values
    source: dict = {}
    for path, value in values.items():
        _set(source, path, value)
    return values, source


def _build(v: dict[str, Any], source: dict, slips: tuple[str, ...]) -> Scene:
    mm = 1e-3
    distribution = v["shot.diameter_mm"] if isinstance(v["shot.diameter_mm"], dict) else None
    sizes = None if distribution is None else size_classes(distribution, SceneError)
    d = float(sizes[0][-1]) if sizes else v["shot.diameter_mm"] * mm  # the largest, for now
    nozzle_d = v["nozzle.diameter_mm"] * mm
    standoff = v["nozzle.standoff_mm"] * mm
    half_width = v["plate.half_width_mm"] * mm
    if nozzle_d > 2 * half_width:
        raise SceneError(
            f"scene key 'nozzle.diameter_mm' must not exceed the plate's width "
            f"(2 * plate.half_width_mm = {2 * v['plate.half_width_mm']:g}), "
            f"got {v['nozzle.diameter_mm']:g}"
        )
    if standoff <= d:
        raise SceneError(
            f"scene key 'nozzle.standoff_mm' must exceed the shot diameter "
            f"({d / mm:g} mm{', the largest' if sizes else ''}), got {v['nozzle.standoff_mm']:g}"
        )
    alpha = math.radians(v["nozzle.opening_angle_deg"])
    spread = v["nozzle.spread_edge_deg"]
    spread_edge = alpha / 4.0 if spread is None else math.radians(spread)
    dimension = v["dimension"]
    states, injected = _check_injection(v["injection.initial_states"], dimension, d, standoff,
                                        half_width)
    initial_classes = None
    if states is not None and injected is None and sizes is not None:
        raise SceneError("scene key 'shot.diameter_mm' is a distribution, drawn at the nozzle: "
                         "injected shots give theirs (injection.initial_states' last column, d)")
    if injected is not None:
        if sizes is not None:
            raise SceneError("scene key 'shot.diameter_mm' is a distribution while "
                             "injection.initial_states give each shot's d: give one")
        diameters, initial_classes = injected
        counts = np.bincount(initial_classes, minlength=len(diameters))
        sizes = (diameters, counts * diameters**3 / np.sum(counts * diameters**3))
    if sizes is not None:
        d = float(sizes[0][0])  # the smallest: the shortest drag time sets the step
    shots = v["shots"] if states is None else len(states)
    g = v["gravity_m_s2"] if v["physics.gravity"] else 0.0
    if states is not None:
        source["shots"] = shots
    drag = v["physics.drag"] and v["air.density_kg_m3"] > 0
    speed = (v["nozzle.exit_velocity_m_s"] if states is None else  # the fastest start
             float(np.max(np.linalg.norm(states[:, dimension:], axis=1))))
    step = (v["solver.step_us"] * 1e-6 if v["solver.step_us"] is not None else
            default_step(v["solver.tolerance"], speed, d,
                         v["shot.density_kg_m3"], v["air.density_kg_m3"],
                         v["air.viscosity_pa_s"], v["physics.added_mass"], drag,
                         v["solver.integrator"]))
    diameter = d
    if sizes is not None and len(sizes[0]) == 1:  # one size: the plain scene
        sizes, initial_classes = None, None
    elif sizes is not None:
        diameter = _mean_mass_diameter(*sizes)
    return frozen_instance(
        Scene,
        dimension=dimension,
        shots=shots,
        seed=v["seed"],
        shot_diameter=diameter,
        shot_density=v["shot.density_kg_m3"],
        nozzle_diameter=nozzle_d,
        standoff=standoff,
        exit_velocity=v["nozzle.exit_velocity_m_s"],
        opening_angle=alpha,
        mass_flow=v["nozzle.mass_flow_kg_min"] / 60.0,
        rate=v["nozzle.rate_shots_s"],
        spread_edge=spread_edge,
        divergence_edge=math.radians(v["nozzle.divergence_edge_deg"]),
        speed_jitter=v["nozzle.speed_jitter"],
        restitution=v["plate.restitution"],
        half_width=half_width,
        rest_speed=v["plate.rest_speed_m_s"],
        **_plate_material(v),
        air_density=v["air.density_kg_m3"],
        air_viscosity=v["air.viscosity_pa_s"],
        wall_jet=v["air.wall_jet"],
        gravity=(0.0, 0.0, -g),
        drag=drag,
        jet=v["physics.jet"],
        added_mass=v["physics.added_mass"],
        shot_collisions=v["physics.shot_collisions"],
        shot_restitution=v["physics.shot_restitution"],
        integrator=v["solver.integrator"],
        step=step,
        tolerance=v["solver.tolerance"],
        max_time=v["solver.max_time_s"],
        flow_terms=v["solver.flow_terms"],
        trajectories=v["outputs.trajectories"],
        trajectory_stride=v["outputs.trajectory_stride"],
        events=v["outputs.events"],
        histograms=v["outputs.histograms"],
        bins=v["outputs.bins"],
        velocity_max=v["outputs.velocity_max_m_s"],
        dents=_dents_asked(v) or v["outputs.coverage"],  # coverage is made of dents
        dent_max=v["outputs.dent_max_mm"] * mm,
        height_max=v["outputs.height_max_mm"] * mm,
        **_maps_asked(v, states is not None),
        raster=_raster(v),
        initial_states=states,
        source=source,
        warnings=slips,
        size_diameters=None if sizes is None else sizes[0],
        size_fractions=None if sizes is None else sizes[1],
        initial_classes=initial_classes,
    )


def frozen_instance(cls: type, **fields: Any) -> Any:
    """cls(**fields) for a frozen dataclass without a __post_init__, given every field: its
    generated __init__ sets each field by object.__setattr__ (a Scene's 53 took 36 us, three
    times a plain class's), this fills the instance's dict at once. The object is the same, and
    as frozen; a field left out would read its class default, so none is."""
    missing = cls.__dataclass_fields__.keys() - fields.keys()
    if missing:
        raise TypeError(f"{cls.__name__}: missing fields {sorted(missing)}")
    instance = object.__new__(cls)
    instance.__dict__.update(fields)
    return instance


def _plate_material(v: dict[str, Any]) -> dict[str, Any]:
    """The scene's plate alloy with its overrides, and the pressure its dents form at."""
    material = MATERIALS[v["plate.material"]]
    if v["plate.yield_strength_MPa"] is not None:
        material = replace(material, yield_strength=v["plate.yield_strength_MPa"] * MPA,
                           source=f"{material.source}; yield strength given by the scene")
    hardness = v["plate.dynamic_hardness_MPa"]
    return {"material": material, "dynamic_hardness": (
        dynamic_hardness(material.yield_strength) if hardness is None else hardness * MPA)}


def _dents_asked(v: dict[str, Any]) -> bool:
    """outputs.dents, if the scene keeps what the dents are computed from."""
    if v["outputs.dents"] and not (v["outputs.events"] or v["outputs.histograms"]):
        raise SceneError("scene key 'outputs.dents' needs outputs.events or outputs.histograms: "
                         "the dents come from the impact table or the normal-speed histogram")
    return v["outputs.dents"]


DEFAULT_MAP_HALF_WIDTH_MM = 50.0  # the reference footprint's 98 % of dents lie within ~30 mm


def _maps_asked(v: dict[str, Any], injected: bool) -> dict[str, Any]:
    """outputs.coverage and outputs.impact_maps, if the scene keeps the impact table they are
    made of (and, for coverage, emits at a rate), with the maps' extent."""
    for key in ("outputs.coverage", "outputs.impact_maps"):
        if v[key] and not v["outputs.events"]:
            raise SceneError(f"scene key {key!r} needs outputs.events: true (the maps are made "
                             f"from the impact table)")
    if v["outputs.coverage"] and injected:
        raise SceneError("scene key 'outputs.coverage' needs shots from the nozzle: "
                         "injection.initial_states leave all at t = 0, with no emission rate")
    plate = v["plate.half_width_mm"]
    width = v["outputs.map_half_width_mm"]
    if width is not None and width > plate:
        raise SceneError(f"scene key 'outputs.map_half_width_mm' must not exceed "
                         f"plate.half_width_mm ({plate:g}), got {width:g}")
    width = min(DEFAULT_MAP_HALF_WIDTH_MM, plate) if width is None else width
    return {"coverage": v["outputs.coverage"], "impact_maps": v["outputs.impact_maps"],
            "map_half_width": width * 1e-3, "map_bins": v["outputs.map_bins"]}


def _raster(v: dict[str, Any]) -> Raster | None:
    """The scene's raster path, if path.traverse_speed_mm_s is set; it sweeps the footprint of
    outputs.coverage."""
    if v["path.traverse_speed_mm_s"] is None:
        return None
    if not v["outputs.coverage"]:
        raise SceneError("scene key 'path.traverse_speed_mm_s' needs outputs.coverage: true "
                         "(the raster sweeps the stationary coverage footprint)")
    mm = 1e-3
    return Raster(speed=v["path.traverse_speed_mm_s"] * mm, step_over=v["path.step_over_mm"] * mm,
                  passes=v["path.passes"], length=v["path.panel_length_mm"] * mm,
                  width=v["path.panel_width_mm"] * mm, overrun=v["path.overrun_mm"] * mm)


def _mean_mass_diameter(diameters: np.ndarray, mass_fractions: np.ndarray) -> float:
    """The diameter of a shot of the mean shot mass (over the number of shots)."""
    per_kg = mass_fractions / diameters**3  # shots per unit mass, up to a constant
    return float((np.sum(per_kg * diameters**3) / np.sum(per_kg)) ** (1.0 / 3.0))


def _check_injection(
    rows: Any, dimension: int, d: float, standoff: float, half_width: float
) -> tuple[np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]:
    """(states, (class diameters, class of each row) or None) of the injected rows; a row's
    diameter is d unless the rows have a last column, each shot's own d (m)."""
    key = "injection.initial_states"
    if rows is None:
        return None, None
    width = 2 * dimension
    layout = "[x, z, vx, vz]" if dimension == 2 else "[x, y, z, vx, vy, vz]"
    if not isinstance(rows, list | tuple) or len(rows) == 0:
        raise SceneError(f"scene key {key!r} must be a non-empty list of rows {layout} (SI)")
    if isinstance(rows[0], list | tuple) and len(rows[0]) == width + 1:  # each shot's own d
        width += 1
        layout = layout[:-1] + ", d]"
    for i, row in enumerate(rows):
        ok = isinstance(row, list | tuple) and len(row) == width and all(
            isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c)
            for c in row
        )
        if not ok:
            raise SceneError(
                f"scene key {key!r}, row {i}: must be {width} finite numbers {layout} "
                f"in m and m/s for dimension {dimension}, got {row!r}"
            )
    states = np.asarray(rows, dtype=np.float64)
    injected = None
    if width > 2 * dimension:
        injected = injected_classes(states[:, -1], SceneError)
        states = states[:, :-1]
    row_d = np.full(len(states), d) if injected is None else injected[0][injected[1]]
    z = states[:, dimension - 1]
    lateral = np.abs(states[:, 0]) if dimension == 2 else np.hypot(states[:, 0], states[:, 1])
    for i in range(len(states)):
        if not (0.5 * row_d[i] <= z[i] <= standoff):
            raise SceneError(
                f"scene key {key!r}, row {i}: z = {z[i]:g} m must lie in "
                f"[d/2, standoff] = [{0.5 * row_d[i]:g}, {standoff:g}] m"
            )
        if lateral[i] > half_width:
            raise SceneError(
                f"scene key {key!r}, row {i}: the shot starts beyond the plate's half width "
                f"({half_width:g} m)"
            )
    return states, injected
