"""Run a study: every run's scene through the model, on a process pool or a Dask cluster.

Each finished run is stored at once, atomically, as ``results/<name>/runs/<key>.json`` where the
key hashes the run's full scene (seed included) and the model's identity: a killed study resumes
by skipping stored runs, and an edited study recomputes only the runs whose scene changed. The
records are then gathered into ``study.nc`` and ``runs.csv`` (doe/dataset.py).

A model is any picklable callable ``model(scene_mapping) -> result``; the default is
``solver.simulate``. The result has the attributes of ``solver.result.SimulationResult``
(``status``, ``message``, ``metrics``, ``histograms``, ``timings``), or is a plain mapping of
metric name -> value, which counts as a success. :class:`FunctionModel` wraps a function of the
factor values, e.g. a known-answer function standing in for the solver in tests.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import xarray as xr
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from doe.dataset import atomic_write, build_dataset, write_dataset
from doe.study import Run, Study, load_study
from solver.raster import footprint_record
from solver.result import UNDEFINED_WHEN_EMPTY
from solver.scene import SceneWarning

EXECUTORS = ("process", "dask", "dask-local")
PROGRESS = ("bar", "lines", "off")
MAX_BATCH = 16  # runs per process-pool task
BASE_OUTPUTS = {"outputs.trajectories": 100, "outputs.events": True}  # what the figures need


@dataclass(frozen=True)
class FunctionModel:
    """A model from a function of the factor values: ``fn(**values) -> {metric: value}``.

    ``paths`` maps each argument name to its scene path (``Study.paths``). ``fn`` must be a
    module-level function for the process pool to pickle it. A bare number is metric ``y``.
    """

    fn: Callable[..., Mapping[str, float] | float]
    paths: Mapping[str, str]

    def __call__(self, scene: Mapping) -> Mapping[str, float]:
        values = {name: _scene_value(scene, path) for name, path in self.paths.items()}
        out = self.fn(**values)
        return out if isinstance(out, Mapping) else {"y": out}

    @property
    def identity(self) -> str:
        paths = ", ".join(f"{name}={path}" for name, path in sorted(self.paths.items()))
        return f"{_qualified_name(self.fn)}({paths})"


def _scene_value(scene: Mapping, path: str) -> Any:
    node: Any = scene
    for key in path.split("."):
        node = node[key]
    return node


def _qualified_name(fn: Any) -> str:
    return f"{getattr(fn, '__module__', '?')}:{getattr(fn, '__qualname__', type(fn).__name__)}"


def model_identity(model: Callable) -> str:
    """What distinguishes one model's stored results from another's."""
    return getattr(model, "identity", None) or _qualified_name(model)


def run_key(scene: Mapping, identity: str) -> str:
    """The store key of a run: a hash of its full scene (seed included) and the model."""
    text = json.dumps({"scene": scene, "model": identity}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def execute_run(model: Callable, scene: Mapping) -> dict:
    """Run one scene; never raises: an exception or a non-finite metric is a failed record."""
    start = time.perf_counter()
    try:
        record = _record_of(model(scene))
    except Exception as error:  # the study goes on; the record says what happened
        record = {"status": "failed", "message": f"{type(error).__name__}: {error}",
                  "metrics": {}, "histograms": {}, "timings": {}, "warnings": [],
                  "traceback": traceback.format_exc()}
    record["wall_time_s"] = time.perf_counter() - start
    return record


def _record_of(result: Any) -> dict:
    """A JSON-able record of a model's result."""
    if isinstance(result, Mapping):
        status, message, metrics, histograms, timings, warnings = (
            "success", "", result, {}, {}, [])
    else:
        status, message = result.status, result.message
        metrics, histograms = result.metrics, result.histograms
        timings, warnings = getattr(result, "timings", {}), getattr(result, "warnings", [])
    metrics = {name: float(value) for name, value in metrics.items()}
    bad = [name for name, value in metrics.items() if math.isinf(value)
           or (math.isnan(value) and name not in UNDEFINED_WHEN_EMPTY)]
    if bad:
        status, message = "failed", f"non-finite metrics: {', '.join(bad)}" + (
            f" ({message})" if message else "")
    record = {
        "status": status,
        "message": message,
        "metrics": metrics,
        "histograms": {name: _histogram_record(h) for name, h in histograms.items()},
        "timings": {name: float(value) for name, value in timings.items()},
        "warnings": list(warnings),
    }
    maps = getattr(result, "maps", None) or {}
    if "panel" in maps:  # a path: the report sweeps this footprint to draw the run's panel
        record["footprint"] = footprint_record(result.scene, maps)
    return record


def _histogram_record(h: Any) -> dict:
    return {"edges": [float(e) for e in h.edges], "counts": [float(c) for c in h.counts],
            "quantity": h.quantity, "units": h.units, "weight": h.weight}


@dataclass(frozen=True)
class RunStore:
    """Finished runs, one JSON file per run key."""

    directory: Path

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def read(self, key: str) -> dict | None:
        try:
            return json.loads(self.path(key).read_text())
        except (OSError, ValueError):
            return None  # absent (or unreadable: recomputed)

    def read_all(self, keys: Iterable[str]) -> dict[str, dict]:
        """The readable stored records among ``keys``; one directory listing, not a failed
        open per absent run."""
        present = ({path.stem for path in self.directory.glob("*.json")}
                   if self.directory.is_dir() else set())
        records = {key: self.read(key) for key in dict.fromkeys(keys) if key in present}
        return {key: record for key, record in records.items() if record is not None}

    def write(self, key: str, record: dict) -> None:
        # Compact JSON: json's C encoder serves only indent=None (3.5x faster here).
        atomic_write(self.path(key), json.dumps(record).encode(), durable=False)


# Executors: each takes the pending runs and yields (run, record) as runs finish, and, given a
# side task (a picklable callable returning a note or None: the base scene's figures), runs it
# too and yields (None, its note). The process pool hands it to a worker before the runs, so it
# overlaps them instead of delaying them (one worker draws while the other runs). Given kernel
# scenes (one per solver kernel specialisation the runs and the side task need), an executor
# first compiles those kernels, or loads them from numba's on-disk cache, where the runs will
# execute, and yields (None, KernelsReady) before anything else: no run's time includes a JIT
# compile, and the progress bar starts after it. ``side_kernel``: the last kernel scene is the
# side task's alone, which the process pool on 2 workers lets the side task compile beside the
# runs (see _compile_on_pool); the other executors compile it with the rest.
SideTask = Callable[[], str | None]


@dataclass(frozen=True)
class KernelsReady:
    """The compile step's outcome: kernel specialisations needed, how many compiles it took (0:
    all came from numba's cache; Dask workers without a shared filesystem each compile their
    own), and the step's wall time."""

    kernels: int
    compiled: int
    seconds: float


def kernel_scenes(scenes: Iterable[Mapping], variants: Iterable | None = None) -> list[Mapping]:
    """One scene for each distinct kernel specialisation among ``scenes`` (the first seen).
    ``variants``: each scene's ``kernel_variant`` where already known (None: find it here)."""
    from solver.scene import SceneError
    from solver.simulation import kernel_variant

    scenes = list(scenes)
    variants = [None] * len(scenes) if variants is None else list(variants)
    out: dict[tuple, Mapping] = {}
    for scene, variant in zip(scenes, variants, strict=True):
        try:
            out.setdefault(kernel_variant(scene) if variant is None else variant, scene)
        except SceneError:  # its run fails on its own, with the message in its record
            pass
    return list(out.values())


def compile_kernels(scenes: Iterable[Mapping]) -> int:
    """Compile (or load from numba's cache) in this process the kernel of each scene; how many
    had to compile. Module-level: the process pool and Dask ship it to their workers."""
    from solver.simulation import compile_kernel

    compiled = 0
    for scene in scenes:
        try:
            compiled += compile_kernel(scene)
        except Exception:  # nothing lost: the runs that need it compile it, or fail, themselves
            pass
    return compiled


def _serial(runs: list[Run], model: Callable, workers: int, scheduler: str | None,
            side_task: SideTask | None = None, kernels: list[Mapping] = (),
            side_kernel: bool = False) -> Iterator:
    if kernels:
        start = time.perf_counter()
        compiled = compile_kernels(kernels)
        yield None, KernelsReady(len(kernels), compiled, time.perf_counter() - start)
    if side_task is not None:
        yield None, side_task()
    for run in runs:
        yield run, execute_run(model, run.scene)


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_POLL_S = 0.5  # how often a worker looks whether its parent is still there
_BARRIER: Any = None  # a pool worker's copy of the pool's barrier (see _prepare_worker)
BARRIER_TIMEOUT_S = 900.0  # a worker lost while compiling must not hang the others forever


def _init_worker(limit_blas: bool, barrier: Any = None) -> None:
    global _BARRIER
    _BARRIER = barrier
    # Ctrl-C reaches the whole process group; the parent alone handles it and stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()
    if limit_blas:  # a worker that was not forked from the limited parent (see _process_pool)
        threadpool_limits(limits=1, user_api="blas")


def _exit_with_parent() -> None:
    """A parent killed outright (SIGKILL, the OOM killer) cannot stop its pool, and the workers
    then wait on their task queue forever, holding 150-270 MB each: end this worker with it.

    Linux: the kernel kills the worker when its parent goes (prctl PR_SET_PDEATHSIG). Elsewhere,
    and as a second guard, a daemon thread sees the parent go by the worker being re-parented
    (getppid changes). The parent is the OS one: the main process, or the fork server, which
    exits with it. (PDEATHSIG follows the parent's thread that started the worker: the pool's
    workers start in the thread that runs the study, which outlives the pool.)"""
    parent = os.getppid()
    _parent_death_signal()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="exit-with-parent").start()


def _parent_death_signal() -> bool:
    """Ask the kernel for SIGKILL when the parent exits; whether it was granted."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL) == 0
    except (OSError, AttributeError):  # no libc prctl (musl static, sandboxes)
        return False


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # nothing to clean up: the parent stores every record, and it is gone


def _execute_batch(model: Callable, scenes: list[Mapping]) -> list[dict]:
    return [execute_run(model, scene) for scene in scenes]


def _batches(runs: list[Run], workers: int) -> list[list[Run]]:
    """Runs in batches of up to MAX_BATCH, at least 8 batches per worker: a task's round trip
    (pickling, the pool's bookkeeping) costs about as much as a small scene, so one task per
    run kept 2 workers near 1.65x; a batch pays it once. As many batches for each worker, of
    sizes differing by at most one: 25 batches on 2 workers left one idle for a whole batch."""
    per_worker = max(8, math.ceil(len(runs) / (workers * MAX_BATCH)))
    count = max(1, min(len(runs), workers * per_worker))
    edges = [round(k * len(runs) / count) for k in range(count + 1)]
    return [runs[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _prepare_worker(kernels: list[Mapping], worker: int, workers: int,
                    load_others: bool = True) -> int:
    """A pool worker's part of the compile step, in three stages between barriers: its share of
    the first kernel's large callees (solver.warmup: the shares run on all cores at once, and
    the kernel's compile then loads them from numba's on-disk cache), then its own kernels
    (every workers-th), then the others' kernels, which it loads from that cache, so that no
    run's time includes a compile or a load (``load_others``: the last stage; without it the
    worker's next task loads what it needs). The barriers also make the pool hand one such
    task to each worker. How many kernels it compiled."""
    from solver.warmup import compile_share

    if workers > 1:
        compile_share(kernels[0], worker)
        _wait_for_the_other_workers()
    compiled = compile_kernels(kernels[worker::workers])
    if not load_others:
        return compiled
    _wait_for_the_other_workers()
    return compiled + compile_kernels(kernels)


def _side_task_then_load(side_task: SideTask, kernels: list[Mapping]) -> str | None:
    """The side task (it compiles its own kernel as it goes), then the runs' kernels loaded
    from numba's cache, before this worker's first run."""
    note = side_task()
    compile_kernels(kernels)
    return note


def _wait_for_the_other_workers() -> None:
    try:
        _BARRIER.wait(BARRIER_TIMEOUT_S)
    except threading.BrokenBarrierError:
        pass  # the study still runs; a run that lacks a kernel compiles or loads it itself


def _compile_on_pool(pool: ProcessPoolExecutor, workers: int, kernels: list[Mapping],
                     side_task: SideTask | None = None) -> tuple[KernelsReady, Future | None]:
    """Each worker compiles its share of the first kernel's callees, then every workers-th
    kernel (2 specialisations on 2 workers: both cores at once), then loads the rest.

    Given the side task whose kernel is the last of ``kernels`` alone, on 2 workers with one
    kernel for the runs: the first worker compiles the runs' kernel while the second draws the
    side task (compiling its kernel, which loads the callees they share), so the runs start on
    the first as soon as their kernel is there, not once both are (on top of the shared
    callees the runs' kernel compiles in about half the other's time). Returns the side task's
    future then.
    """
    start = time.perf_counter()
    side = None
    if side_task is not None and workers == 2 and len(kernels) == 2:
        futures = [pool.submit(_prepare_worker, kernels[:1], k, workers, False)
                   for k in range(workers)]
        side = pool.submit(_side_task_then_load, side_task, kernels[:1])  # the free worker's
        kernels = kernels[:1]
    else:
        futures = [pool.submit(_prepare_worker, kernels, k, workers) for k in range(workers)]
    compiled = sum(future.result() for future in futures)
    return KernelsReady(len(kernels), compiled, time.perf_counter() - start), side


def _process_pool(runs: list[Run], model: Callable, workers: int, scheduler: str | None,
                  side_task: SideTask | None = None, kernels: list[Mapping] = (),
                  side_kernel: bool = False) -> Iterator:
    # One BLAS thread per worker (the flow table's products): OpenBLAS's idle threads spin,
    # and each worker's took the other's core, so Table 2 ran slower on 2 workers than on 1.
    # Set here, forked workers inherit it; set in each one instead, it cost each 70 ms. (Dask's
    # nanny starts its workers with OPENBLAS_NUM_THREADS=1 already.)
    context = multiprocessing.get_context()
    with threadpool_limits(limits=1, user_api="blas"):
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                   initializer=_init_worker,
                                   initargs=(context.get_start_method() != "fork",
                                             context.Barrier(workers)))
        finished = False
        try:
            side = None
            if kernels:
                ready, side = _compile_on_pool(pool, workers, list(kernels),
                                               side_task if side_kernel else None)
                yield None, ready
            futures = {} if side_task is None else {side or pool.submit(side_task): None}  # first
            futures.update({pool.submit(_execute_batch, model, [run.scene for run in batch]):
                            batch for batch in _batches(runs, workers)})
            for future in as_completed(futures):
                batch = futures[future]
                if batch is None:
                    yield None, future.result()
                else:
                    yield from zip(batch, future.result(), strict=True)
            finished = True
        finally:
            if not finished:
                # Python 3.14 has pool.terminate_workers(); before it, end the workers directly
                # so an interrupted study stops now rather than after the runs in flight.
                for process in list(getattr(pool, "_processes", {}).values()):
                    process.terminate()
            pool.shutdown(wait=finished, cancel_futures=True)


def _compile_on_dask(client: Any, kernels: list[Mapping]) -> KernelsReady:
    """Compile the first kernel's callees in shares on several workers (solver/warmup.py), then
    each kernel on one worker, all at once (numba writes them to its on-disk cache beside the
    solver's sources), then have every worker load them all: on one machine or a
    shared filesystem each worker loads them from that cache in well under a second instead of
    compiling them itself. Workers that do not share the filesystem compile what they lack
    here, in parallel with each other, still before any run starts."""
    from solver.warmup import SHARES, compile_share

    start = time.perf_counter()
    client.wait_for_workers(1)
    workers = list(client.scheduler_info()["workers"])
    if len(workers) > 1:  # the first kernel's callees in shares, on as many workers at once,
        # as on the process pool (solver/warmup.py); then its compile loads them
        client.gather([client.submit(compile_share, kernels[0], k, pure=False, workers=[worker],
                                     allow_other_workers=False)
                       for k, worker in enumerate(workers[:len(SHARES)])])
    futures = [client.submit(compile_kernels, [scene], pure=False) for scene in kernels]
    compiled = sum(client.gather(futures))
    # as tasks, one per worker (client.run would block each worker's event loop meanwhile)
    futures = [client.submit(compile_kernels, kernels, pure=False, workers=[worker],
                             allow_other_workers=False) for worker in workers]
    compiled += sum(client.gather(futures))
    return KernelsReady(len(kernels), compiled, time.perf_counter() - start)


def _dask(runs: list[Run], model: Callable, workers: int, scheduler: str | None,
          side_task: SideTask | None = None, kernels: list[Mapping] = (),
          side_kernel: bool = False) -> Iterator:
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError:
        raise RuntimeError(
            "the dask executors need the 'dask' extra: pip install 'peen-doe[dask]'") from None
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
    client = Client(cluster if cluster is not None else scheduler)
    try:
        if kernels:
            yield None, _compile_on_dask(client, kernels)
        # in batches, as on the process pool: one task per run ran Table 2 at 80 runs/s on a
        # local 2-worker cluster, its scheduling costing more than the runs
        cluster_workers = max(1, len(client.scheduler_info()["workers"]))
        futures = {client.submit(_execute_batch, model, [run.scene for run in batch],
                                 pure=False): batch for batch in _batches(runs, cluster_workers)}
        # the side task here (a cluster's workers need not share our disk), in a thread, so
        # that the runs finishing meanwhile are counted as they finish, not all after it
        with ThreadPoolExecutor(1) as thread:
            side = None if side_task is None else thread.submit(side_task)
            for future in dask_completed(futures):
                yield from zip(futures[future], future.result(), strict=True)
                if side is not None and side.done():
                    yield None, side.result()
                    side = None
            if side is not None:
                yield None, side.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _executor(executor: str, scheduler: str | None) -> Callable[..., Iterator]:
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if executor == "dask" and not scheduler:
        raise ValueError("executor 'dask' needs a scheduler address (--scheduler tcp://...)")
    if executor == "dask-local" and scheduler:
        raise ValueError("executor 'dask-local' starts its own cluster: give no scheduler")
    return _process_pool if executor == "process" else _dask


def _mode(progress: str | None) -> str:
    mode = progress if progress is not None else "bar" if sys.stderr.isatty() else "lines"
    if mode not in PROGRESS:
        raise ValueError(f"progress must be one of {', '.join(PROGRESS)}, got {mode!r}")
    return mode


class Step:
    """A timed step outside the runs (compiling the kernels, drawing the report) on a line of
    its own: "label ..." then "label ... done in X s". On a terminal ("bar") the line counts
    the seconds meanwhile, so a long first compile does not look like a hang."""

    def __init__(self, label: str, progress: str | None = None) -> None:
        self.label, self.mode = label, _mode(progress)
        self.outcome = ""  # appended to "done in X s", e.g. what the step found
        self._start = time.monotonic()
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def __enter__(self) -> Step:
        self._start = time.monotonic()
        if self.mode == "bar":
            self._ticker = threading.Thread(target=self._tick, daemon=True)
            self._ticker.start()
        elif self.mode == "lines":
            print(f"{self.label} ...", file=sys.stderr, flush=True)
        return self

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            print(f"\r{self.label} ... {time.monotonic() - self._start:.0f} s", end="",
                  file=sys.stderr, flush=True)

    def __exit__(self, kind: Any, error: Any, trace: Any) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        if self.mode == "off":
            return
        end = "failed" if kind is not None else f"done in {time.monotonic() - self._start:.1f} s"
        prefix = "\r" if self.mode == "bar" else ""
        print(f"{prefix}{self.label} ... {end}{self.outcome}", file=sys.stderr, flush=True)


@dataclass
class Progress:
    """A tqdm bar on a terminal; plain lines (tqdm's meter text) in logs; or nothing."""

    total: int
    done: int
    mode: str | None = None  # None: a bar when stderr is a terminal, else lines
    label: str = ""
    failed: int = 0
    _bar: Any = field(default=None, repr=False)
    _start: float = field(default_factory=time.monotonic, repr=False)
    _last: float = field(default=0.0, repr=False)
    _initial: int = field(default=0, repr=False)

    def __post_init__(self) -> None:
        self.mode = _mode(self.mode)
        self._initial = self.done
        if self.mode == "bar":
            self._bar = tqdm(total=self.total, initial=self.done, desc=self.label, unit="run",
                             file=sys.stderr, dynamic_ncols=True)

    def note(self, text: str) -> None:
        if self.mode == "bar":
            self._bar.write(text, file=sys.stderr)
        elif self.mode == "lines":
            print(text, file=sys.stderr, flush=True)

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        if self.mode == "bar":
            self._bar.update(1)
            if self.failed:
                self._bar.set_postfix(failed=self.failed)
            return
        now = time.monotonic()
        step = max(1, self.total // 20)
        if self.mode == "lines" and (self.done % step == 0 or now - self._last > 30
                                     or self.done == self.total):
            self._last = now
            elapsed = now - self._start
            rate = (self.done - self._initial) / elapsed if elapsed > 0 else None
            meter = tqdm.format_meter(self.done, self.total, elapsed, prefix=self.label,
                                      unit="run", rate=rate, initial=self._initial, ncols=0)
            tail = f", {self.failed} failed" if self.failed else ""
            self.note(meter + tail)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


@dataclass(frozen=True)
class SolverModel:
    """``solver.simulate``, identified by the hash of the solver's sources: a study resumed
    after the solver changed recomputes its runs instead of mixing two solvers' results."""

    identity: str

    def __call__(self, scene: Mapping) -> Any:
        return _simulate_quietly(scene)


def _simulate_quietly(scene: Mapping) -> Any:
    """``solver.simulate`` without its unit-slip warnings: load_study gave each once, before
    the runs (the results still list them)."""
    from solver import simulate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        return simulate(scene)


def _default_model() -> Callable:
    import solver

    return SolverModel(f"solver.simulate@{solver.SOURCE_HASH}")


@dataclass
class _Part:
    """One design of a study on its way through the executor: where it goes, its run keys, the
    records stored or computed so far, and the runs still to compute."""

    study: Study
    folder: Path
    keys: list[str]
    records: dict[str, dict]
    pending: dict[str, Run]

    @property
    def store(self) -> RunStore:
        return RunStore(self.folder / "runs")


def part_folder(study: Study, part: Study, out_dir: str | Path) -> Path:
    """Where a part of ``study`` writes: ``<out>/<name>`` for the main design, a folder of its
    own inside it for the sensitivity part (``<out>/<name>/sobol``)."""
    folder = Path(out_dir) / study.name
    return folder if part is study else folder / part.name


def _part(study: Study, folder: Path, identity: str, retry_failed: bool) -> _Part:
    keys = [run_key(run.scene, identity) for run in study.runs]
    records = RunStore(folder / "runs").read_all(keys)
    return _Part(study, folder, keys, records, _pending(study.runs, keys, records, retry_failed))


def run_study(study: Study | str | Path | Mapping, **options: Any) -> xr.Dataset:
    """Run every run of a study not stored yet, then gather them into ``<out>/<name>/study.nc``;
    a sensitivity part runs on the same workers into ``<out>/<name>/sobol/``. The options are
    :func:`run_study_parts`'s. Returns the main design's dataset."""
    return run_study_parts(study, **options)[0]


def run_study_parts(
    study: Study | str | Path | Mapping,
    *,
    workers: int = 2,
    executor: str = "process",
    scheduler: str | None = None,
    out_dir: str | Path = "results",
    model: Callable | None = None,
    progress: str | None = None,
    retry_failed: bool = False,
    base_figures: bool = True,
) -> list[xr.Dataset]:
    """Run every run of every part of a study (``Study.parts``: the main design, then its
    sensitivity part) not stored yet, then gather each part into its ``study.nc``
    (:func:`part_folder`); one dataset per part, in that order. One compile step and one pool
    serve all their runs, so the base scene's figures are drawn beside every run and the
    workers start once.

    ``workers`` processes (1: in this process) or Dask workers; ``executor`` "process",
    "dask" (with ``scheduler``, a cluster's address) or "dask-local". ``model`` replaces
    ``solver.simulate`` (then the base scene's figures are skipped). ``progress``: "bar",
    "lines", "off", or None to choose by whether stderr is a terminal. ``retry_failed`` reruns
    stored failures. ``base_figures=False`` skips the base scene's figures.
    """
    if not isinstance(study, Study):
        study = load_study(study)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    execute = _executor(executor, scheduler)
    if execute is _process_pool and workers == 1:
        execute = _serial
    _mode(progress)  # a bad value fails before any work
    folder = Path(out_dir) / study.name
    custom = model is not None
    model = model if custom else _default_model()
    identity = model_identity(model)
    parts = [_part(part, part_folder(study, part, out_dir), identity, retry_failed)
             for part in study.parts]
    for part in parts:
        stored = len(part.keys) - len(part.pending)
        _note(progress, f"{part.study.name}: {len(part.keys)} runs, {stored} already stored, "
              f"{len(part.pending)} to compute ({executor}, {workers} workers) -> {part.folder}")
    drawn = base_figures and not custom
    figures = partial(write_base_figures, study, folder / "base") if drawn else None
    base = _base_figures_scene(study, folder / "base") if drawn else None
    owner = {id(run): part for part in parts for run in part.pending.values()}
    runs = [run for part in parts for run in part.pending.values()]
    kernels = [] if custom else kernel_scenes(
        [run.scene for run in runs] + ([base] if base is not None else []),
        [run.kernel for run in runs] + ([None] if base is not None else []))
    items = execute(runs, model, workers, scheduler, figures, kernels,
                    side_kernel=_last_is_base_alone(kernels, base))
    total = sum(len(part.keys) for part in parts)
    meter = None
    try:
        if kernels:
            _compile_step(items, progress)
        # the meter starts now: its rate and ETA count the runs alone, not the compile
        meter = Progress(total, total - len(runs), progress, study.name)
        for run, record in items:
            if run is None:  # the figures' outcome
                if record:
                    meter.note(record)
                continue
            part = owner[id(run)]  # the executors hand back the Run objects they were given
            record.update(model=identity, scene=run.scene)
            part.store.write(part.keys[run.index], record)
            part.records[part.keys[run.index]] = record
            meter.update(record["status"] == "failed")
    finally:
        if meter is not None:
            meter.close()
        items.close()  # an interrupted compile step: the executor stops its workers
    datasets = []
    for part in parts:
        ds = build_dataset(part.study, [part.records[key] for key in part.keys], part.keys)
        write_dataset(ds, part.folder)
        datasets.append(ds)
    return datasets


def _last_is_base_alone(kernels: list[Mapping], base: Mapping | None) -> bool:
    """Whether the last kernel scene is the base figures' and no run shares its kernel: it is
    in kernel_scenes' list, given last, only if no run's scene came with its kernel first."""
    return base is not None and bool(kernels) and kernels[-1] is base


def _note(progress: str | None, text: str) -> None:
    if _mode(progress) != "off":
        print(text, file=sys.stderr, flush=True)


def _compile_step(items: Iterator, progress: str | None) -> None:
    """Let the executor compile the kernels (its first item), as a step of its own."""
    from solver.simulation import kernels_cached

    label = ("loading solver kernels" if kernels_cached()
             else "compiling solver kernels (first run only)")
    with Step(label, progress) as step:
        _, ready = next(items)
        kernels = f"{ready.kernels} kernel{'s' if ready.kernels != 1 else ''}"
        if ready.compiled:
            step.outcome = (f" ({kernels}, {ready.compiled} compiled; later runs load them from "
                            f"numba's cache)")
        else:
            step.outcome = f" ({kernels} from numba's cache)"


def _pending(runs: Iterable[Run], keys: list[str], stored: Mapping[str, dict],
             retry_failed: bool) -> dict[str, Run]:
    """Runs without a stored record (or with a stored failure, when retrying); one per key."""
    pending: dict[str, Run] = {}
    for run, key in zip(runs, keys, strict=True):
        record = stored.get(key)
        if record is None or (retry_failed and record["status"] == "failed"):
            pending.setdefault(key, run)
    return pending


def _figures_key(scene: Mapping) -> str:
    """The base figures' stamp: their scene and the solver's sources (figures drawn by another
    version of the solver are drawn again, as its runs are recomputed)."""
    import solver

    return run_key(scene, f"solver.figures.write_scene_figures@{solver.SOURCE_HASH}")


def _base_figures_scene(study: Study, directory: Path) -> dict | None:
    """The base scene of the study's figures, or None if they are drawn already (their stamp
    holds its key)."""
    scene = study.base_scene(BASE_OUTPUTS)
    try:
        if json.loads((directory / "scene.json").read_text()).get("key") == _figures_key(scene):
            return None
    except (OSError, ValueError):
        pass
    return scene


def write_base_figures(study: Study, directory: Path) -> str | None:
    """The paper's Figs. 2-5 for the study's base scene, once per base scene; never fails: it
    returns why it skipped them, or None.

    run_study hands it to the executor as its side task: about 2 s of matplotlib, on a scene
    that records trajectories and events (a kernel of its own, which the runs do not share),
    so drawing it beside the runs costs them nothing on 2 workers.
    """
    scene = _base_figures_scene(study, directory)
    if scene is None:
        return None
    try:
        result = _simulate_quietly(scene)
        from solver import figures  # a submodule: imported only when needed

        figures.write_scene_figures(result, directory)
        atomic_write(directory / "scene.json",
                     json.dumps({"key": _figures_key(scene), "scene": scene}, indent=1).encode())
    except Exception as error:  # figures are a bonus: the study itself must go on
        return f"base scene figures skipped: {type(error).__name__}: {error}"
    return None


def summary(ds: xr.Dataset, wall_time_s: float | None = None, folder: Path | None = None) -> str:
    """A few lines on a finished study: runs, failures and their messages, time, where."""
    status = ds["status"].values
    failed = [i for i, s in enumerate(status) if s == "failed"]
    order = dict.fromkeys(["success", "max_time", "failed", *status])
    counts = {s: int((status == s).sum()) for s in order if (status == s).any()}
    lines = [f"{ds.attrs['name']}: {len(status)} runs ("
             + ", ".join(f"{n} {s}" for s, n in counts.items()) + ")"]
    for i in failed[:20]:
        lines.append(f"  failed run {i} (point {int(ds['point'][i])}, replicate "
                     f"{int(ds['replicate'][i])}): {ds['message'].values[i]}")
    if len(failed) > 20:
        lines.append(f"  ... and {len(failed) - 20} more failures (see runs.csv)")
    if wall_time_s is not None:
        lines.append(f"wall time {wall_time_s:.1f} s")
    if folder is not None:
        lines.append(f"dataset: {Path(folder) / 'study.nc'} (and runs.csv); "
                     f"in Python: doe.load({str(folder)!r})")
    return "\n".join(lines)
