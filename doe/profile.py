"""Where a run's time goes, sampled: Linux perf's profile of simulate() on a scene, by function.

`doe.floors` counts the kernel's work and prices each stage alone; what it cannot price (control
flow, memory, waiting on results) is left as one remainder, most of a kernel. Sampling sees all
of it: perf records where the CPU is while a process runs the scene again and again, and the
samples are summed per function. numba's compiled functions have no symbols perf can read, so the
profiled process writes them, as perf's map of JIT code (/tmp/perf-<pid>.map): the address and
size of every function of the solver's compiled libraries. Those are known only for functions
compiled in the process, not loaded from numba's cache, so the process compiles afresh, into a
cache directory of its own (a minute or more per scene on a slow machine). Inlined functions are
part of their callers. Needs `perf` that may profile this user's processes
(kernel.perf_event_paranoid <= 2).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

SAMPLE_HZ = 4999  # (prime: no lockstep with a periodic part of the run)
# the shared objects outside the kernel, by the name perf gives them, and what runs there
OUTSIDE = (("libpython", "Python (the scene check, the nozzle's draws, the result)"),
           ("_multiarray_umath", "NumPy"), ("_generator", "NumPy's random generator"),
           ("bit_generator", "NumPy's random generator"), ("_philox", "NumPy's random generator"),
           ("_common", "NumPy's random generator"), ("libm", "libm (exp, log, sin, cos)"),
           ("libc", "libc (memory, copies)"), ("_dispatcher", "numba's dispatch"),
           ("_nrt_python", "numba's runtime (reference counts, allocation)"),
           ("_helperlib", "numba's runtime (reference counts, allocation)"))
CHILD = """
import json, os, signal, subprocess, sys, time
sys.path.insert(0, sys.argv[1])
from doe.profile import jit_symbols
from solver import simulate
scene, seconds, data = json.loads(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
for _ in range(3):
    result = simulate(scene)
symbols = jit_symbols()
with open(f"/tmp/perf-{os.getpid()}.map", "w") as f:
    for address, size, name in symbols:
        f.write(f"{address:x} {size:x} {name}\\n")
perf = subprocess.Popen(["perf", "record", "-q", "-F", sys.argv[5], "-p", str(os.getpid()),
                         "-o", data], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
time.sleep(0.5)  # (perf attaches)
runs, whole, start = 0, [], time.perf_counter()
while time.perf_counter() - start < seconds:
    t0 = time.perf_counter()
    result = simulate(scene)
    whole.append(time.perf_counter() - t0)
    runs += 1
perf.send_signal(signal.SIGINT)
perf.wait()
whole.sort()
print(json.dumps({"pid": os.getpid(), "runs": runs, "symbols": len(symbols),
                  "whole_s": whole[len(whole) // 2], "shot_steps": result.metrics["shot_steps"],
                  "kernel_s": result.timings["kernel"]}))
"""


def perf_usable() -> bool:
    """Whether perf is installed and may sample this user's processes."""
    if shutil.which("perf") is None:
        return False
    with tempfile.TemporaryDirectory() as tmp:
        probe = subprocess.run(["perf", "record", "-q", "-o", str(Path(tmp) / "probe.data"),
                                "true"], capture_output=True, check=False)
    return probe.returncode == 0


def jit_symbols() -> list[tuple[int, int, str]]:
    """(address, size, name) of every function compiled in this process for the solver's numba
    dispatchers (and the callees linked into their libraries), sorted by address; a function's
    size is the gap to the next one, at most 1 MB."""
    from numba.core.dispatcher import Dispatcher

    found: dict[int, str] = {}
    seen: set[int] = set()
    for module in list(sys.modules.values()):
        if not getattr(module, "__name__", "").startswith("solver"):
            continue
        for value in list(vars(module).values()):
            if not isinstance(value, Dispatcher) or id(value) in seen:
                continue
            seen.add(id(value))
            for compiled in value.overloads.values():
                library = compiled.library
                try:
                    functions = library.get_defined_functions()
                except (AttributeError, RuntimeError):  # (loaded from the cache: no module)
                    continue
                for function in functions:
                    address = library.get_pointer_to_function(function.name)
                    if address:
                        found[address] = function.name
    addresses = sorted(found)
    ends = addresses[1:] + [addresses[-1] + (1 << 20)] if addresses else []
    return [(a, min(end - a, 1 << 20), found[a]) for a, end in zip(addresses, ends, strict=True)]


def function_name(symbol: str) -> str:
    """A numba function's dotted name from its mangled symbol ('solver.kernel.schedule'), or the
    symbol as it is: numba mangles as _ZN<len><part>...<len><name>B<abi tags>... (Itanium)."""
    if not symbol.startswith("_ZN"):
        return symbol
    parts, rest = [], symbol[3:]
    while rest and rest[0].isdigit():
        digits = re.match(r"\d+", rest).group()
        size = int(digits)
        parts.append(rest[len(digits):len(digits) + size])
        rest = rest[len(digits) + size:]
    return ".".join(parts).replace("_3clocals_3e", "<locals>") if parts else symbol


def stage_of(dso: str, symbol: str) -> str:
    """What a sample's function is part of: the kernel's function by name, else its library."""
    if dso.startswith("[JIT]"):
        return function_name(symbol)
    for key, label in OUTSIDE:
        if key in dso:
            return label
    return f"other ({dso})"


def shares(report: str) -> dict[str, float]:
    """Share of the samples per stage, from `perf report --sort dso,sym -t ';'` text."""
    out: dict[str, float] = {}
    for line in report.splitlines():
        fields = [f.strip() for f in line.split(";")]
        if len(fields) < 3 or not fields[0].endswith("%"):
            continue
        share = float(fields[0].rstrip("%")) / 100.0
        symbol = re.sub(r"^\[[.k]\]\s*", "", fields[2])
        stage = stage_of(fields[1], symbol)
        out[stage] = out.get(stage, 0.0) + share
    return dict(sorted(out.items(), key=lambda item: -item[1]))


def profile(scene: Mapping, seconds: float = 10.0, hz: int = SAMPLE_HZ) -> dict:
    """Sample simulate(scene) run again and again for ``seconds`` in a fresh process (its numba
    cache its own, so every function is compiled there and named): per stage, its share of the
    samples and the time per run and per shot-step it stands for."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        data = str(Path(tmp) / "perf.data")
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba")}
        run = subprocess.run([sys.executable, "-c", CHILD, str(root), json.dumps(dict(scene)),
                              str(seconds), data, str(hz)], capture_output=True, text=True,
                             env=env, check=False)
        if run.returncode != 0:
            raise RuntimeError(f"profile: the sampled process failed:\n{run.stderr[-3000:]}")
        info = json.loads(run.stdout.strip().splitlines()[-1])
        try:
            report = subprocess.run(["perf", "report", "-i", data, "--no-children", "--sort",
                                     "dso,sym", "--stdio", "-q", "-t", ";"],
                                    capture_output=True, text=True, check=True).stdout
        finally:
            Path(f"/tmp/perf-{info['pid']}.map").unlink(missing_ok=True)
    per_run = info["whole_s"]
    return {**info, "stages": [{"stage": stage, "share": share, "ms_per_run": 1e3 * share * per_run,
                                "ns_per_shot_step": 1e9 * share * per_run / info["shot_steps"]}
                               for stage, share in shares(report).items()]}
