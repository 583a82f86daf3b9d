"""Benchmarks of the solver, run on demand (``peen-doe bench``); never timed in unit tests.

Medians of repeated runs, because the machines are shared and noisy; JIT warm-up is measured in
fresh processes, once with an empty numba cache (cold) and once with the cache it left (cached).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping

from solver import simulate

REFERENCE = {"dimension": 2, "shots": 250, "seed": 1}


def scene_speed(scene: Mapping, repeats: int = 7) -> dict[str, float]:
    """Median wall time of simulate(scene) after one warm-up call, and the rates it implies."""
    simulate(scene)
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = simulate(scene)
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    m = result.metrics
    return {
        "seconds": median,
        "shots_per_s": m["shots"] / median,
        "shot_steps_per_s": m["shot_steps"] / median,
        "shot_steps": m["shot_steps"],
        "spread": (max(times) - min(times)) / median,
    }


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


def report(repeats: int = 7) -> str:
    """The figures the README quotes, as a markdown table."""
    rows = []
    for label, scene in [
        ("reference 2D (Table 1, 250 shots)", REFERENCE),
        ("reference 3D", {**REFERENCE, "dimension": 3}),
        ("2D, no shot-shot collisions", {**REFERENCE, "physics": {"shot_collisions": False}}),
        ("2D, no drag", {**REFERENCE, "physics": {"drag": False}}),
        ("2D, no events or histograms",
         {**REFERENCE, "outputs": {"events": False, "histograms": False}}),
    ]:
        s = scene_speed(scene, repeats)
        rows.append(f"| {label} | {s['seconds'] * 1e3:.1f} ms | {s['shots_per_s']:.3g} | "
                    f"{s['shot_steps_per_s']:.3g} | {s['spread']:.0%} |")
    warm = jit_warmup()
    lines = ["| scene | time per scene (median) | shots/s (1 core) | shot-steps/s | "
             "spread (max-min)/median |", "|---|---|---|---|---|", *rows, "",
             f"JIT warm-up of a fresh process (import + 1-shot scene): cold {warm['cold']:.1f} s, "
             f"cached {warm['cached']:.2f} s"]
    return "\n".join(lines)
