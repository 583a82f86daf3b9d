"""Error against run time of the solver's step (``peen-doe verify convergence``).

The reference is the same scene at a much finer step; shot-shot collisions are off in this curve
because they make a scene chaotic (a tiny change reorders every later collision), so only
statistical comparisons are meaningful with them on.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from solver import simulate

STEPS_US = (25.0, 50.0, 100.0, 200.0, 400.0, 800.0)
REFERENCE_STEP_US = 5.0
HEADLINE = ("first_impact_velocity_m_s", "energy_to_plate_J", "impact_spread_mm")


def _with_step(scene: Mapping, step_us: float) -> dict:
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in scene.items()}
    out.setdefault("solver", {})["step_us"] = step_us
    out.setdefault("physics", {})["shot_collisions"] = False
    return out


def step_convergence(scene: Mapping | None = None, repeats: int = 5) -> pd.DataFrame:
    """One row per step: the error of each headline metric against the reference step, and
    the median wall time of the scene (with its shot-shot collisions on) at that step."""
    scene = dict(scene or {})
    reference = simulate(_with_step(scene, REFERENCE_STEP_US)).metrics
    rows = []
    for step in STEPS_US:
        got = simulate(_with_step(scene, step)).metrics
        timed = {**scene, "solver": {**scene.get("solver", {}), "step_us": step}}
        simulate(timed)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            simulate(timed)
            times.append(time.perf_counter() - start)
        row = {"step_us": step, "seconds": statistics.median(times)}
        for name in HEADLINE:
            row[f"{name}_error"] = abs(got[name] - reference[name])
            row[f"{name}_relative"] = abs(got[name] / reference[name] - 1)
        rows.append(row)
    return pd.DataFrame(rows)


def write_convergence(out_dir: Path, repeats: int = 5) -> Path:
    """Write the table (csv) and the work-precision plot (png); returns the csv's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    table = step_convergence(repeats=repeats)
    path = out_dir / "step_convergence.csv"
    table.to_csv(path, index=False)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in HEADLINE:
        ax.loglog(table.seconds, table[f"{name}_relative"], "o-", label=name)
    default = table[table.step_us == 200.0]
    ax.scatter(default.seconds, default["first_impact_velocity_m_s_relative"], s=150,
               facecolors="none", edgecolors="k", label="default step (200 us)")
    ax.set_xlabel("wall time per reference scene [s] (median)")
    ax.set_ylabel(f"relative error against a {REFERENCE_STEP_US:g} us run")
    ax.set_title("Time step: error against run time (reference scene)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "step_convergence.png", dpi=120)
    plt.close(fig)
    return path
