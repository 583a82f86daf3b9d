"""A study is data: a base scene, factors (scene paths and levels or bounds), a design, replicates.

:func:`load_study` reads and checks a study file (or mapping) completely before any run: every
run's scene is built and validated by the solver's own ``load_scene``, so a level the solver
rejects, an unknown factor path or a design that cannot take the factors fails up front with a
:class:`StudyError` naming the field (``study.factors.C_R.levels[0]: ...``).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from doe.designs import SAMPLING, DesignError, FactorSpace, build_design
from solver.inputs import InputError, closest, did_you_mean, read_yaml
from solver.result import DERIVED_HISTOGRAMS, HISTOGRAMS, METRICS
from solver.scene import (
    SCHEMA,
    STUDY_ONLY_KEYS,
    SceneError,
    SceneWarning,
    load_scene,
    unknown_key_hint,
    with_paths,
)
from solver.simulation import kernel_switches


class StudyError(InputError):
    """A study that cannot run; the message starts with the file (if any), then the field."""


EXAMPLE = "studies/table2.yaml"  # the study file error messages point at
SCENE_TOP_KEYS = frozenset(path.split(".")[0] for path in SCHEMA)


STUDY_KEYS = ("name", "base", "factors", "design", "replicates", "seed", "sensitivity")
# A study's optional second design over the same factors (e.g. a Sobol sample beside an
# orthogonal array), run into results/<name>/<SENSITIVITY_NAME>/ with its own run store.
SENSITIVITY_KEYS = ("design", "replicates", "seed", "base")
SENSITIVITY_NAME = "sobol"
FACTOR_KEYS = ("path", "levels", "bounds")
# Scene keys that fix the histograms' bins: runs varying them would not stack into one dataset.
BIN_KEYS = ("plate.half_width_mm", "outputs.bins", "outputs.velocity_max_m_s",
            "outputs.height_max_mm", "outputs.dent_max_mm")
# Names the dataset uses for its own coordinates and variables.
RESERVED = {"run", "point", "replicate", "seed", "status", "message", "key", "sweep",
            "wall_time_s", "timings"} | set(METRICS) | set(HISTOGRAMS) | set(DERIVED_HISTOGRAMS)
# The unit a scene key carries in its name; the longest matching suffix wins.
UNIT_SUFFIXES = {"_mm": "mm", "_mm_s": "mm/s", "_m_s": "m/s", "_m_s2": "m/s2", "_deg": "deg",
                 "_kg_m3": "kg/m3", "_kg_min": "kg/min", "_shots_s": "1/s", "_pa_s": "Pa s",
                 "_us": "us", "_s": "s"}


@dataclass(frozen=True)
class Factor:
    name: str
    path: str  # dotted scene key, e.g. "shot.diameter_mm"
    levels: tuple[float, ...] | None
    bounds: tuple[float, float] | None
    units: str


@dataclass(frozen=True)
class Run:
    """One run: a design point's scene with its replicate's seed."""

    index: int  # position in (point, replicate) order
    point: int
    replicate: int
    seed: int
    values: dict[str, float]  # factor name -> value
    scene: dict  # the full normalised scene mapping (file units), seed included
    sweep: str | None = None  # one-at-a-time designs: the factor this point sweeps
    kernel: tuple | None = None  # its scene's solver kernel (solver.simulation.kernel_variant),
    # found as the study checked the scene: the runner groups runs by it without a second check


@dataclass(frozen=True)
class Study:
    name: str
    base: dict  # the base scene as given
    factors: tuple[Factor, ...]
    design: str
    options: dict
    replicates: int
    seed: int
    sha256: str  # of the study file's bytes (of the normalised spec for a mapping)
    path: str | None  # the study file, if any
    runs: tuple[Run, ...]
    warnings: tuple[str, ...] = ()  # likely unit slips, each warned once at load
    sensitivity: Study | None = None  # the second design, a study of its own (same factors)

    @property
    def parts(self) -> tuple[Study, ...]:
        """The study and its sensitivity part, if any (``run_study_parts`` runs them together)."""
        return (self,) if self.sensitivity is None else (self, self.sensitivity)

    @property
    def paths(self) -> dict[str, str]:
        """Factor name -> scene path."""
        return {f.name: f.path for f in self.factors}

    @property
    def points(self) -> int:
        return len(self.runs) // self.replicates

    @property
    def spec(self) -> dict:
        """The normalised study, as JSON-able data."""
        factors = {}
        for f in self.factors:
            entry: dict[str, Any] = {"path": f.path}
            if f.levels is not None:
                entry["levels"] = list(f.levels)
            if f.bounds is not None:
                entry["bounds"] = list(f.bounds)
            entry["units"] = f.units
            factors[f.name] = entry
        spec = {
            "name": self.name,
            "base": self.base,
            "factors": factors,
            "design": {"type": self.design, **self.options},
            "replicates": self.replicates,
            "seed": self.seed,
        }
        if self.sensitivity is not None:
            part = self.sensitivity.spec
            spec["sensitivity"] = {k: part[k] for k in ("design", "replicates", "seed", "base")}
        return spec

    def base_scene(self, assignments: Mapping[str, Any] | None = None) -> dict:
        """The base scene, normalised, with the study seed and any dotted paths set."""
        return with_paths(_normalised_base(self.base), {"seed": self.seed, **(assignments or {})})


def run_seed(study_seed: int, point: int, replicate: int) -> int:
    """The run's scene seed, from the study seed and the run's place (numpy SeedSequence).

    Keyed by (point, replicate) rather than the flat run index so that raising the replicates
    keeps every existing run's seed (and its stored result). 31 bits: netCDF3 stores int32.
    """
    sequence = np.random.SeedSequence(study_seed, spawn_key=(point, replicate))
    return int(sequence.generate_state(1, np.uint32)[0]) >> 1


def units_of(path: str) -> str:
    suffixes = sorted((s for s in UNIT_SUFFIXES if path.endswith(s)), key=len, reverse=True)
    return UNIT_SUFFIXES[suffixes[0]] if suffixes else "1"


def load_study(study: Mapping | str | Path) -> Study:
    """Read and check a study (YAML path or mapping) and build all its runs' scenes.

    A scene value that looks like a unit slip (solver.scene.PLAUSIBLE) is a SceneWarning, once
    per field and value however many runs share it, before any run; ``Study.warnings`` lists
    them. Errors from a file start with the file's name."""
    where = None if isinstance(study, Mapping) else str(study)
    try:
        loaded = _load(*_read(study))
    except StudyError as error:
        if where is None or str(error).startswith(where):
            raise
        raise StudyError(f"{where}: {error}") from None
    for message in loaded.warnings:
        warnings.warn(f"{where}: {message}" if where else message, SceneWarning, stacklevel=2)
    return loaded


def _load(raw: dict, sha256: str | None, path: str | None) -> Study:
    _check_keys(raw, STUDY_KEYS, "study")
    name = _name(raw.get("name", Path(path).stem if path else None))
    base = raw.get("base") or {}
    if not isinstance(base, Mapping):
        raise StudyError("study.base: must be a mapping (a scene section)")
    base = copy.deepcopy(dict(base))
    if "seed" in base:
        raise StudyError("study.base.seed: each run's seed comes from study.seed; remove it")
    try:
        base_scene = load_scene(copy.deepcopy(base), warn=False)
    except SceneError as error:
        raise StudyError(f"study.base: {error}") from None
    base_source = base_scene.source
    notes = {f"study.base: {message}": None for message in base_scene.warnings}
    design_spec = raw.get("design", {"type": "orthogonal_array"})
    if not isinstance(design_spec, Mapping) or "type" not in design_spec:
        raise StudyError("study.design: must be a mapping with a 'type' (e.g. orthogonal_array)")
    design = design_spec["type"]
    if not isinstance(design, str):
        raise StudyError(f"study.design.type: must be a design's name (e.g. orthogonal_array), "
                         f"got {design!r}")
    options = {k: v for k, v in design_spec.items() if k != "type"}
    replicates = _integer(raw.get("replicates", 1), "study.replicates", low=1)
    seed = _integer(raw.get("seed", 0), "study.seed", low=0)
    factors = _factors(raw.get("factors"), design)
    for factor in factors:
        notes.update(dict.fromkeys(_check_factor_values(factor, base_source, base_scene.warnings)))
    spaces = [_space(f, base_source) for f in factors]
    try:
        points = build_design(design, spaces, seed, options)
    except DesignError as error:
        where = error.field if error.field.startswith("factors") else f"design.{error.field}"
        raise StudyError(f"study.{where}: {error}") from None
    values = _rounded(points.values, factors)
    runs = _runs(values, points.sweep, factors, base_source, replicates, seed)
    if sha256 is None:
        spec = {"name": name, "base": base, "factors": raw.get("factors"),
                "design": dict(design_spec), "replicates": replicates, "seed": seed,
                "sensitivity": raw.get("sensitivity")}
        sha256 = hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()
    sensitivity = (None if raw.get("sensitivity") is None else
                   _sensitivity(raw["sensitivity"], raw, base, seed, sha256, path))
    return Study(name, base, tuple(factors), design, options, replicates, seed, sha256, path,
                 tuple(runs), tuple(notes), sensitivity)


def _sensitivity(spec: Any, raw: dict, base: dict, seed: int, sha256: str,
                 path: str | None) -> Study:
    """The sensitivity part: the same factors under a second design (bounds default to the
    levels' range), with its own replicates, seed and base overrides; named SENSITIVITY_NAME so
    that it runs into results/<name>/sobol/ (its own dataset and run store)."""
    field = "study.sensitivity"
    if not isinstance(spec, Mapping) or "design" not in spec:
        raise StudyError(f"{field}: must be a mapping with a 'design' (e.g. {{type: sobol, N: "
                         "512}) and optional replicates, seed, base")
    _check_keys(spec, SENSITIVITY_KEYS, field)
    overrides = spec.get("base") or {}
    if not isinstance(overrides, Mapping):
        raise StudyError(f"{field}.base: must be a mapping (scene keys overriding study.base)")
    part = {"name": SENSITIVITY_NAME, "base": _merged(base, overrides),
            "factors": raw.get("factors"), "design": spec["design"],
            "replicates": spec.get("replicates", 1), "seed": spec.get("seed", seed)}
    try:  # _load, not load_study: the main part already warned of the base's unit slips
        return _load(part, sha256, path)
    except StudyError as error:
        raise StudyError(str(error).replace("study.", f"{field}.", 1)) from None


def _merged(base: Mapping, overrides: Mapping) -> dict:
    """``base`` with ``overrides`` merged in, section by section."""
    out = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read(study: Mapping | str | Path) -> tuple[dict, str | None, str | None]:
    if isinstance(study, Mapping):
        data = study
        sha256 = path = None
    else:
        data, content = read_yaml(study, "study", EXAMPLE, StudyError)
        path = str(study)
        sha256 = hashlib.sha256(content).hexdigest()  # of the bytes parsed, read once
    where = path or "study"
    if isinstance(data, Mapping) and "study" not in data and _is_scene(data):
        if path is None:
            raise StudyError("study: this is a scene (it has a scene's keys): use solver.simulate")
        raise StudyError(f"{path}: is a scene file, not a study: use `peen-doe simulate {path}`")
    if isinstance(data, Mapping) and "study" in data:
        data = data["study"]
    if not isinstance(data, Mapping):
        raise StudyError(f"{where}: must hold a mapping with a 'study:' section (see {EXAMPLE}), "
                         f"got a {type(data).__name__}")
    return dict(data), sha256, path


def _is_scene(data: Mapping) -> bool:
    """A scene file's mapping: a 'scene:' section, or scene keys and none of a study's own."""
    keys = set(map(str, data))
    return "scene" in keys or (bool(keys & (SCENE_TOP_KEYS - {"seed"}))
                               and not keys & STUDY_ONLY_KEYS)


def _check_keys(mapping: Mapping, allowed: tuple[str, ...], field: str) -> None:
    for key in mapping:
        if key not in allowed:
            hint = did_you_mean(closest(str(key), allowed)) or f" (keys: {', '.join(allowed)})"
            raise StudyError(f"{field}.{key}: unknown key{hint}")


def _name(name: Any) -> str:
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise StudyError(
            f"study.name: must be a folder name (letters, digits, _ . -), got {name!r}"
        )
    return name


def _integer(value: Any, field: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise StudyError(f"{field}: must be an integer >= {low}, got {value!r}")
    return value


def _number_list(value: Any, field: str) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or not value:
        raise StudyError(f"{field}: must be a non-empty list of numbers, got {value!r}")
    for i, item in enumerate(value):
        ok = isinstance(item, int | float) and not isinstance(item, bool)
        if not ok or not math.isfinite(item):
            raise StudyError(f"{field}[{i}]: must be a finite number, got {item!r}")
    return tuple(float(v) for v in value)


def _factors(spec: Any, design: str) -> list[Factor]:
    if not isinstance(spec, Mapping) or not spec:
        raise StudyError("study.factors: must map factor names to {path, levels or bounds}")
    factors = [_factor(str(name), entry, design) for name, entry in spec.items()]
    seen: dict[str, str] = {}
    for f in factors:
        if f.path in seen:
            raise StudyError(
                f"study.factors.{f.name}.path: {f.path!r} is already factor {seen[f.path]!r}"
            )
        seen[f.path] = f.name
    return factors


def _factor(name: str, entry: Any, design: str) -> Factor:
    field = f"study.factors.{name}"
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name) or name in RESERVED:
        raise StudyError(f"{field}: a factor name must be an identifier not used by the "
                         f"dataset (reserved: run, point, replicate, seed, status, metrics)")
    if not isinstance(entry, Mapping):
        raise StudyError(f"{field}: must be a mapping {{path, levels or bounds}}")
    _check_keys(entry, FACTOR_KEYS, field)
    path = _factor_path(entry.get("path"), f"{field}.path")
    levels = entry.get("levels")
    bounds = entry.get("bounds")
    if levels is None and bounds is None:
        raise StudyError(f"{field}: needs levels (or bounds, for sampling designs)")
    if levels is not None:
        levels = _number_list(levels, f"{field}.levels")
        if len(set(levels)) != len(levels):
            raise StudyError(f"{field}.levels: repeats a level: {list(levels)}")
    if bounds is not None:
        bounds = _number_list(bounds, f"{field}.bounds")
        if len(bounds) != 2 or not bounds[0] < bounds[1]:
            raise StudyError(f"{field}.bounds: must be [low, high] with low < high, "
                             f"got {list(bounds)}")
    elif design in SAMPLING:
        bounds = (min(levels), max(levels))
    return Factor(name, path, levels, bounds, units_of(path))


def _factor_path(path: Any, field: str) -> str:
    if not isinstance(path, str) or path not in SCHEMA:
        raise StudyError(f"{field}: unknown scene key {path!r}{unknown_key_hint(str(path))}")
    if path == "seed":
        raise StudyError(f"{field}: the seed is set per run from study.seed, not a factor")
    if SCHEMA[path].kind not in (int, float) or SCHEMA[path].choices is not None:
        raise StudyError(f"{field}: scene key {path!r} is not numeric ({SCHEMA[path].describe()})")
    if path in BIN_KEYS:
        raise StudyError(f"{field}: {path!r} sets the histogram bins, which all runs must share")
    return path


def _normalised_base(base: dict) -> dict:
    return load_scene(copy.deepcopy(base), warn=False).source


def _scene_value(source: dict, path: str) -> Any:
    node: Any = source
    for key in path.split("."):
        node = node[key]
    return node


def _check_factor_values(factor: Factor, base: dict, base_notes: tuple[str, ...]) -> list[str]:
    """Each level (and bound) alone on the base scene must be a scene the solver accepts; the
    likely unit slips it adds to the base scene's, each naming its level. Every run's scene is
    the base with one such value per factor, and each slip concerns one key, so these are all
    the study's slips."""
    notes = []
    for kind, values in (("levels", factor.levels), ("bounds", factor.bounds)):
        for i, value in enumerate(values or ()):
            field = f"study.factors.{factor.name}.{kind}[{i}]"
            try:
                scene = load_scene(with_paths(base, {factor.path: value}), warn=False)
            except SceneError as error:
                raise StudyError(f"{field}: {error}") from None
            notes += [f"{field}: {m}" for m in scene.warnings if m not in base_notes]
    return notes


def _space(factor: Factor, base: dict) -> FactorSpace:
    value = _scene_value(base, factor.path)
    bounds = factor.bounds or (min(factor.levels), max(factor.levels))
    return FactorSpace(factor.name, factor.levels, bounds,
                       float(value) if isinstance(value, int | float) else float("nan"))


def _rounded(values: np.ndarray, factors: list[Factor]) -> np.ndarray:
    """Integer scene keys (e.g. shots) take whole values, also when a sampler draws them."""
    values = np.array(values, dtype=float)
    for j, f in enumerate(factors):
        if SCHEMA[f.path].kind is int:
            values[:, j] = np.rint(values[:, j])
    return values


def _runs(
    values: np.ndarray,
    sweep: tuple[str, ...] | None,
    factors: list[Factor],
    base: dict,
    replicates: int,
    seed: int,
) -> list[Run]:
    runs = []
    for point, row in enumerate(values):
        assignment = {f.name: (int(v) if SCHEMA[f.path].kind is int else float(v))
                      for f, v in zip(factors, row, strict=True)}
        scene = with_paths(base, {f.path: assignment[f.name] for f in factors})
        try:
            checked = load_scene(scene, warn=False)
        except SceneError as error:
            shown = ", ".join(f"{k}={v:g}" for k, v in assignment.items())
            raise StudyError(f"study.design: point {point} ({shown}): {error}") from None
        scene, kernel = checked.source, kernel_switches(checked)
        for replicate in range(replicates):
            run_scene_seed = run_seed(seed, point, replicate)
            runs.append(Run(
                index=len(runs),
                point=point,
                replicate=replicate,
                seed=run_scene_seed,
                values=assignment,
                # replicates share the point's (read-only) sections: a deep copy each was
                # half of loading the main job's 3984 runs
                scene={**scene, "seed": run_scene_seed},
                sweep=None if sweep is None else sweep[point],
                kernel=kernel,
            ))
    return runs
