"""The study dataset: every run's record gathered into one xarray Dataset (study.nc, runs.csv).

Layout: a ``run`` dimension; the design point, replicate, factor values,
seed, status and message as coordinates on it; every scalar metric and ``wall_time_s`` as
variables; each histogram as ``(run, <name>_bin)`` with its bin centres and ``<name>_edges``;
structured attributes (design, factors, study, provenance) as JSON strings, so netCDF3 (the scipy
engine, no extra dependency) holds them.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import tempfile
import warnings
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from doe.study import Study
from solver.inputs import InputError
from solver.result import METRICS

NETCDF_ENGINE = "scipy"  # netCDF3: no extra dependency; int64 is stored as int32 (seeds fit)
DEPENDENCIES = ("numpy", "numba", "scipy", "xarray", "SALib", "pydoe")
# what load and the analysis need of a study.nc: without them, an older layout (or not ours)
LAYOUT_COORDS = ("point", "replicate", "seed", "status")
LAYOUT_ATTRS = ("name", "design", "factors", "replicates")


class DatasetError(InputError, FileNotFoundError):
    """No study dataset where one was asked for (absent, not netCDF, an older layout); a
    FileNotFoundError too, as before it had its own class."""


def _file_mode() -> int:
    """What open() would give a new file: 0666 less the process's umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


FILE_MODE = _file_mode()


def atomic_write(path: Path, data: bytes, durable: bool = True) -> None:
    """Write a file so that it is either absent, the old one, or complete (rename over it).

    ``durable`` also fsyncs it before the rename, so that it survives a power cut, not only a
    killed process. Run records skip that: a record torn by a power cut does not parse, and
    the store recomputes it, while the fsync cost a sixth of a reference run.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(handle, FILE_MODE)  # mkstemp's 0600 would hide results from other users
        with os.fdopen(handle, "wb") as file:
            file.write(data)
            if durable:
                file.flush()
                os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def build_dataset(study: Study, records: Sequence[dict], keys: Sequence[str]) -> xr.Dataset:
    """One Dataset from the study's runs and their stored records (same order as study.runs)."""
    runs = study.runs
    status = np.array([r["status"] for r in records], dtype=object)
    coords: dict = {
        "point": ("run", np.array([r.point for r in runs], dtype=np.int64)),
        "replicate": ("run", np.array([r.replicate for r in runs], dtype=np.int64)),
    }
    for f in study.factors:
        values = np.array([r.values[f.name] for r in runs], dtype=float)
        coords[f.name] = ("run", values, {"path": f.path, "units": f.units})
    coords["seed"] = ("run", np.array([r.seed for r in runs], dtype=np.int64))
    coords["status"] = ("run", status)
    coords["message"] = ("run", np.array([r["message"] for r in records], dtype=object))
    coords["key"] = ("run", np.array(keys, dtype=object), {"long_name": "file under runs/"})
    if runs and runs[0].sweep is not None:
        sweep = np.array([r.sweep for r in runs], dtype=object)
        coords["sweep"] = ("run", sweep, {"long_name": "factor swept at this point"})
    ok = status != "failed"
    data: dict = {}  # gathered first: one Dataset built at once, not one merge per variable
    for name in _metric_names(records):
        values = np.array([r["metrics"].get(name, np.nan) for r in records], dtype=float)
        units, long_name = METRICS.get(name, ("", name))
        data[name] = ("run", np.where(ok, values, np.nan), {"units": units, "long_name": long_name})
    wall = np.array([r["wall_time_s"] for r in records], dtype=float)
    data["wall_time_s"] = ("run", wall, {"units": "s", "long_name": "wall time of the run"})
    timings = [json.dumps(r.get("timings", {}), sort_keys=True) for r in records]
    data["timings"] = ("run", np.array(timings, dtype=object), {"long_name": "JSON, seconds"})
    for name in _histogram_names(records):
        _add_histogram(data, coords, name, records, ok)
    return xr.Dataset(data, coords=coords, attrs={
        "name": study.name,
        "design": json.dumps({"type": study.design, **study.options}),
        "factors": json.dumps(study.spec["factors"]),
        "study": json.dumps(study.spec),
        "provenance": json.dumps(_provenance(study, records)),
        "replicates": study.replicates,
    })


def _ordered_union(names_per_record: Sequence[Sequence[str]], first: Sequence[str]) -> list[str]:
    seen = dict.fromkeys(n for names in names_per_record for n in names)
    return [n for n in first if n in seen] + [n for n in seen if n not in first]


def _metric_names(records: Sequence[dict]) -> list[str]:
    return _ordered_union([list(r["metrics"]) for r in records], list(METRICS))


def _histogram_names(records: Sequence[dict]) -> list[str]:
    return _ordered_union([list(r.get("histograms", {})) for r in records], [])


def _add_histogram(data: dict, coords: dict, name: str, records: Sequence[dict],
                   ok: np.ndarray) -> None:
    given = [r["histograms"].get(name) for r in records]
    reference = next(h for h in given if h is not None)
    edges = np.asarray(reference["edges"], dtype=float)
    if any(h is not None and not np.array_equal(h["edges"], edges) for h in given):
        warnings.warn(f"histogram {name!r} has different bins across runs; left out",
                      stacklevel=3)
        return
    counts = np.full((len(records), len(edges) - 1), np.nan)
    for i, h in enumerate(given):
        if h is not None and ok[i]:
            counts[i] = h["counts"]
    units = reference["units"]
    coords[f"{name}_bin"] = (f"{name}_bin", 0.5 * (edges[1:] + edges[:-1]), {"units": units})
    data[name] = (("run", f"{name}_bin"), counts, {"quantity": reference["quantity"],
                                                   "units": units, "weight": reference["weight"]})
    data[f"{name}_edges"] = (f"{name}_edge", edges, {"units": units})


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


HERE = Path(__file__).resolve().parent.parent  # this checkout


def _git(*args: str, root: Path = HERE) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                              timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def git_state(root: Path = HERE) -> tuple[str | None, bool | None]:
    """(commit, dirty) of a checkout (default: this one): the full hash of HEAD and whether
    tracked files differ from it; (None, None) outside a git checkout."""
    commit = _git("rev-parse", "HEAD", root=root)
    dirty = _git("status", "--porcelain", "--untracked-files=no", root=root) if commit else None
    return commit, None if dirty is None else bool(dirty)


def measured_stamp() -> str:
    """When and from which code a figure was measured, for the files bench and verify write:
    ``2026-12-16 09:30 UTC, commit 3b86d77`` (``with uncommitted changes`` when tracked files
    differ from it)."""
    commit, dirty = git_state()
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    code = f"commit {commit[:7]}" if commit else "no git commit (not a git checkout)"
    return f"{when}, {code}{' with uncommitted changes' if dirty else ''}"


def _provenance(study: Study, records: Sequence[dict]) -> dict:
    commit, dirty = git_state()
    return {
        "package": "peen-doe",
        "version": _version("peen-doe"),
        "git_commit": commit,
        "git_dirty": dirty,
        "study_file": study.path,
        "study_sha256": study.sha256,
        "study_seed": study.seed,
        "seeds": "run seed = SeedSequence(study_seed, spawn_key=(point, replicate))"
                 ".generate_state(1, uint32)[0] >> 1",
        "model": records[0].get("model") if records else None,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "dependencies": {name: _version(name) for name in DEPENDENCIES},
    }


def write_dataset(ds: xr.Dataset, folder: Path | str) -> Path:
    """Write study.nc and runs.csv into ``folder`` atomically; the .nc path."""
    folder = Path(folder)
    path = folder / "study.nc"
    atomic_write(path, bytes(ds.to_netcdf(engine=NETCDF_ENGINE)))
    atomic_write(folder / "runs.csv", run_table(ds).to_csv().encode())
    return path


def load(path: Path | str) -> xr.Dataset:
    """The study dataset of ``results/<name>`` (or of the .nc file itself), in memory.

    Raises :class:`DatasetError`, saying what to run, for anything but a study dataset."""
    path = Path(path)
    if path.is_dir():
        path = path / "study.nc"
    if not path.is_file():
        raise DatasetError(f"{path}: no study dataset here; run `peen-doe run` first (it "
                           "writes results/<name>/study.nc)")
    if path.suffix in (".yaml", ".yml"):
        raise DatasetError(f"{path}: is a study file, not its results: run it with "
                           f"`peen-doe run {path}`, then give its folder (results/<name>)")
    try:
        with xr.open_dataset(path, engine=NETCDF_ENGINE) as ds:
            ds = ds.load()
    except (OSError, ValueError, TypeError) as error:  # what xarray and scipy raise for it
        raise DatasetError(f"{path}: not a study dataset (the netCDF3 file `peen-doe run` "
                           f"writes): {' '.join(str(error).split())[:120]}") from None
    missing = [n for n in LAYOUT_COORDS if n not in ds.coords]
    missing += [f"attribute {n}" for n in LAYOUT_ATTRS if n not in ds.attrs]
    if missing:
        shown = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
        raise DatasetError(f"{path}: an older (or foreign) layout, without {shown}; run its "
                           "study again with `peen-doe run` to rewrite it")
    # netCDF3 has no int64: restore the in-memory types the contract promises.
    for name in ("point", "replicate", "seed"):
        ds.coords[name] = ds[name].astype(np.int64)
    ds.attrs["replicates"] = int(ds.attrs["replicates"])
    return ds


def run_table(ds: xr.Dataset) -> pd.DataFrame:
    """One row a run: point, replicate, factors, seed, status, message, metrics, wall time."""
    names = [name for name in [*ds.coords, *ds.data_vars] if ds[name].dims == ("run",)]
    return ds.reset_coords()[names].to_dataframe()[names]
