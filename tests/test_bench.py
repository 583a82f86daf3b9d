"""Smoke test: the benchmark parts run on tiny inputs and write their files (no timings)."""

from __future__ import annotations

import functools
import math

import pytest

from doe import bench, floors
from doe.cli import build_parser
from solver import simulate

# the solver's kernels, compiled once for the session (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("compiled_kernels")


def test_scene_switches_baseline_parts_run_on_tiny_inputs():
    scene = bench.scene_part(repeats=1, shots=5)
    assert len(scene.rows) == 8 and all(r["seconds"] > 0 for r in scene.rows)
    pooled = [r for r in scene.rows if r["scenes"] > 1]  # the seeds of one scene, pooled
    assert [r["scenes"] for r in pooled] == [len(bench.POOLED_SEEDS)] * 2
    assert all(r["shots"] == 5 for r in pooled)
    # every switch row runs the real kernel (its specialisation is in conftest's WARM_SCENES)
    switches = bench.switches_part(repeats=1, shots=5)
    assert "where a shot-step's time goes" in switches.body.lower()
    assert len(switches.rows) == 13
    base = bench.baseline_part(shots=2, repeats=1, solver_shots=5, dimensions=(2,),
                               tolerances=((1e-6, 1e-9),))
    assert [row["flow"] for row in base.rows] == list(bench.BASELINE_FLOWS)
    for row in base.rows:
        # the baseline integrates the solver's model, on the series or on the solver's table:
        # the same first-impact velocity to the solver's step error (6.5e-4 m/s at the default
        # step, verify's single-shot curve) plus the table's (3e-4 W_c, ~0.01 m/s)
        assert row["max_first_impact_vz_difference"] < 0.05
        assert row["rhs_calls_per_shot"] > 0


def test_floors_count_the_kernels_work():
    section = bench.floors_part(repeats=1, shots=20)
    for label, reference in (("reference 2D", bench.REFERENCE),
                             ("reference 3D", bench.REFERENCE_3D)):
        rows = [r for r in section.rows if r["scene"] == label]
        calls = {r["function"]: r["calls"] for r in rows
                 if r["stage"] in floors.COUNTED.values()}
        # the counted calls are the kernel's own events: as many as the metrics say
        metrics = simulate({**reference, "shots": 20}).metrics
        assert calls["plate_impact"] == metrics["plate_impacts"] > 0
        assert calls["shot_collision"] == metrics["shot_collisions"]
        assert calls["pop"] == calls["push"] > 0  # every queued event is taken (the run ends)
        assert calls["interpolate"] > metrics["shot_steps"]  # a lookup per kick, and more
        priced = [r for r in rows if r.get("ns_per_call_alone") is not None]
        assert {r["function"] for r in priced} == set(floors.PRICED)
        assert all(r["ns_per_call_alone"] > 0 and r["floor_ns_per_shot_step"] > 0
                   for r in priced)
    assert "the rest" in section.body


def test_baseline_reaches_the_plate_in_3d():
    got = bench.baseline_shots({"dimension": 3, "shots": 2}, 2)
    assert all(g["vz_impact"] < 0 and math.isfinite(g["t_impact"]) for g in got)


# The parts that run fresh interpreters, one test each, so that pytest-xdist spreads them
# over its workers (together they took 30 s on one)


def test_scaling_part(tmp_path):
    scaling = bench.scaling_part(targets=(10,), repeats=1, dimensions=(2,),
                                 point_timeout=120, sim_time=0.004, out_dir=tmp_path)
    assert [(r["target"], r["collisions"]) for r in scaling.rows] == [(10, False), (10, True)]
    assert all(r["in_flight"] > 0 for r in scaling.rows)
    assert (tmp_path / "scaling.png").exists()


def test_study_part(monkeypatch):
    # (one alone-and-pair round of the capacity probe, not two: three fresh interpreters fewer)
    monkeypatch.setattr(bench, "parallel_capacity",
                        functools.partial(bench.parallel_capacity, repeats=1))
    study = bench.study_part(repeats=1, sizes=(1,), shots=3, capacity_seconds=0.2, table2=False)
    assert study.rows[-1]["capacity"] > 0
    assert [r["workers"] for r in study.rows] == [1, 2, "ratio", "capacity"]


def test_search_part_times_each_search_and_they_find_the_same_collisions():
    from solver import simulation

    before = (dict(simulation.ALL_PAIRS_MAX), simulation.CELL_COST)
    search = bench.search_part(costs=(48.0,), repeats=1, quick=True)
    assert (dict(simulation.ALL_PAIRS_MAX), simulation.CELL_COST) == before  # restored
    assert [r["scene"] for r in search.rows] == list(bench.search_scenes(quick=True))
    # the two searches, and the choice between them, find as many collisions on every scene
    assert all(r["same_collisions"] for r in search.rows)
    assert min(r["shot_collisions"] for r in search.rows) > 0
    assert all(r["cost 48_s"] > 0 for r in search.rows)
    assert "Worst ratio over the scenes" in search.body


def test_large_part():
    large = bench.large_part(shots=(20, 40), repeats=1, dense_flows=(5.0, 50.0),
                             shots_per_kg_min=4)
    assert [(r["jet"], r["shots"], r["events"]) for r in large.rows] == [
        ("Table 1", 20, False), ("Table 1", 40, False), ("Table 1", 40, True),
        ("dense geometry, 5 kg/min", 20, False), ("dense geometry, 50 kg/min", 200, False)]
    assert all(r["peak_rss_mb"] > 0 and r["in_flight"] > 0 for r in large.rows)
    dense = large.rows[-2:]
    assert dense[1]["in_flight"] > 3 * dense[0]["in_flight"]  # (the same emission time)
    assert "to the power" in large.body
    # each dense flow's twin without contacts prices a collision: the denser flow's contacts
    # cost about twice the rest of its kernel (20 shots at 5 kg/min are too few to be sure of)
    assert all("us_per_collision" in r for r in dense if r["collisions_per_shot_step"] > 0)
    assert dense[1]["ns_per_shot_step_no_contacts"] > 0 and dense[1]["us_per_collision"] > 0
    assert "per collision" in large.body


def test_sobol_part():
    sobol = bench.sobol_part(N=2, shots=3, workers=1, progress="off")
    assert sobol.rows[0]["runs"] == 2 * (2 * 5 + 2)


def test_run_bench_writes_summary_and_cli_parses(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "_run_part", lambda part, quick, repeats, out, against:
                        bench.Section(part, f"title {part}", "body", [{"x": 1}]))
    path = bench.run_bench(["scene", "large"], tmp_path, note=lambda text: None)
    text = path.read_text()
    assert "title scene" in text and "title large" in text
    assert (tmp_path / "scene.csv").exists()
    args = build_parser().parse_args(["bench", "--quick", "--only", "scaling", "--only", "study"])
    assert args.only == ["scaling", "study"] and args.quick


FAKE_SOLVER = """
import time
from types import SimpleNamespace

def simulate(scene):  # a stand-in checkout: fixed kernel times, 1 and 2 ms by dimension
    kernel = 1e-3 * (scene["dimension"] - 1)
    time.sleep(kernel)
    return SimpleNamespace(timings={"kernel": kernel}, metrics={"shots": scene["shots"]})
"""


def test_the_against_part_runs_each_side_from_its_own_checkout(tmp_path):
    other = tmp_path / "other"
    (other / "solver").mkdir(parents=True)
    (other / "solver" / "__init__.py").write_text(FAKE_SOLVER)
    section = bench.against_part(other, rounds=2, runs=2)
    two, three = section.rows
    # the other side's figures are the stand-in's own, this side's the real solver's
    assert (two["other_kernel_min_s"], three["other_kernel_min_s"]) == (1e-3, 2e-3)
    assert two["this_kernel_min_s"] not in (1e-3, 2e-3) and two["shots"] == 250
    assert two["speedup_kernel_min_s"] == pytest.approx(1e-3 / two["this_kernel_min_s"],
                                                        rel=0.5)
    assert str(other) in section.body


def test_a_failing_side_of_the_against_part_is_named(tmp_path):
    other = tmp_path / "other"
    (other / "solver").mkdir(parents=True)
    (other / "solver" / "__init__.py").write_text("raise ImportError('an old checkout')")
    with pytest.raises(RuntimeError, match="the other checkout's run failed:(.|\n)*an old"):
        bench.against_part(other, rounds=1, runs=1)


def test_the_against_part_needs_another_checkout(tmp_path, capsys):
    from doe.cli import main

    assert main(["bench", "--only", "against", "--out", str(tmp_path)]) == 2
    assert "--against PATH" in capsys.readouterr().err
    assert main(["bench", "--against", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "not a peen-doe checkout" in capsys.readouterr().err
    with pytest.raises(ValueError, match="needs --against"):
        bench.run_bench(["against"], tmp_path, note=lambda text: None)


def test_the_profile_names_the_kernels_functions_and_sums_samples_by_stage():
    from doe import profile

    # numba's mangled names (Itanium, its ABI tags after B) back to dotted ones
    assert profile.function_name(
        "_ZN6solver6kernel8scheduleB4v115B46c8tJTIeFIjxB2IKSgI4CrvSCKg1MMbCQQPKkLTj8NAE_3dE5Ar"
        ) == "solver.kernel.schedule"
    assert profile.function_name("_ZN6solver6kernel15_drift_for_logs12_3clocals_3e4callB3v37"
                                 ) == "solver.kernel._drift_for_logs.<locals>.call"
    assert profile.function_name("PyEval_EvalFrameDefault") == "PyEval_EvalFrameDefault"
    # perf report's lines (overhead;dso;symbol), summed per stage: a kernel function by its
    # name, a library by what runs there, the rest by its library
    report = "\n".join([
        "    40.00%;[JIT] tid 7;[.] _ZN6solver6kernel4kickB4v215B46c8tJ",
        "    10.00%;[JIT] tid 7;[.] _ZN6solver6kernel4kickB4v216B46c8tJ",  # (a second copy)
        "    30.00%;libpython3.11.so.1.0;[.] _PyEval_EvalFrameDefault",
        "    15.00%;libm.so.6;[.] __ieee754_log_fma",
        "     5.00%;libfoo.so;[.] bar",
        "# a comment line", ""])
    got = profile.shares(report)
    assert list(got) == ["solver.kernel.kick", profile.OUTSIDE[0][1], "libm (exp, log, sin, cos)",
                         "other (libfoo.so)"]
    assert got["solver.kernel.kick"] == pytest.approx(0.5)
    assert sum(got.values()) == pytest.approx(1.0)


def test_jit_symbols_name_the_functions_compiled_in_this_process():
    from doe import profile
    from solver.jit import njit

    @njit(cache=False)
    def _probe(x):  # (not cached: compiled here, so numba knows its code's address)
        return x + 1.0

    _probe(1.0)
    import solver.jit as jit

    jit._probe_for_test = _probe  # (jit_symbols reads the solver's modules' dispatchers)
    try:
        symbols = profile.jit_symbols()
    finally:
        del jit._probe_for_test
    names = [profile.function_name(name) for _, _, name in symbols]
    assert any(name.endswith("_probe") for name in names)
    addresses = [a for a, _, _ in symbols]
    assert addresses == sorted(addresses) and all(size > 0 for _, size, _ in symbols)
