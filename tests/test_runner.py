"""The runner: determinism across executors, resume (also after a real kill), failures, CLI."""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from doe.cli import main
from doe.runner import FunctionModel, execute_run, model_identity, run_study, summary
from doe.study import load_study

# the solver's kernels, compiled once for the session (tests/conftest.py)
real_solver = pytest.mark.usefixtures("compiled_kernels")

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


# Models: module-level functions so that the process pool and Dask can pickle them.


def noisy(scene: dict) -> dict:
    """A seed-dependent stand-in for the solver: a determinism check that means something."""
    rng = np.random.default_rng(scene["seed"])
    d, h = scene["shot"]["diameter_mm"], scene["nozzle"]["standoff_mm"]
    return {"absorbed_energy_J": d * h + rng.normal(), "shot_collisions": float(rng.poisson(3))}


def flaky(scene: dict) -> dict:
    d, h = scene["shot"]["diameter_mm"], scene["nozzle"]["standoff_mm"]
    if d == 2.0 and h == 180:
        raise RuntimeError("the jet went sideways")
    out = noisy(scene)
    out["collision_height_mm"] = float("nan")  # undefined without collisions: still a success
    if d == 0.5 and h == 60:
        out["absorbed_energy_J"] = float("inf")
    return out


def logged(scene: dict) -> dict:
    """``noisy``, slowed down, appending its seed to a log file on every call."""
    time.sleep(float(os.environ.get("PEEN_DOE_TEST_SLEEP", "0")))
    with open(os.environ["PEEN_DOE_TEST_LOG"], "a") as log:
        log.write(f"{scene['seed']}\n")
    return noisy(scene)


def additive(d: float, H: float) -> float:
    return d + 0.01 * H


def comparable(ds: xr.Dataset) -> xr.Dataset:
    """The dataset without what legitimately differs between sessions (times, creation)."""
    out = ds.drop_vars(["wall_time_s", "timings"])
    out.attrs = {k: v for k, v in ds.attrs.items() if k != "provenance"}
    return out


def calls(log: Path) -> list[int]:
    return [int(line) for line in log.read_text().split()] if log.exists() else []


@pytest.fixture
def call_log(tmp_path, monkeypatch) -> Path:
    log = tmp_path / "calls.log"
    monkeypatch.setenv("PEEN_DOE_TEST_LOG", str(log))
    monkeypatch.setenv("PEEN_DOE_TEST_SLEEP", "0")
    return log


def test_one_and_two_workers_give_the_same_dataset(tmp_path, tiny_study):
    one = run_study(tiny_study, workers=1, out_dir=tmp_path / "one", model=noisy, progress="off")
    two = run_study(tiny_study, workers=2, out_dir=tmp_path / "two", model=noisy, progress="off")
    xr.testing.assert_identical(comparable(one), comparable(two))
    assert one.sizes["run"] == 18 and set(one["status"].values) == {"success"}


def test_dask_gives_the_same_dataset_as_the_pool(tmp_path, tiny_study):
    distributed = pytest.importorskip("distributed")
    pool = run_study(tiny_study, workers=2, out_dir=tmp_path / "pool", model=noisy,
                     progress="off")
    local = run_study(tiny_study, workers=2, executor="dask-local", out_dir=tmp_path / "local",
                      model=noisy, progress="off")
    xr.testing.assert_identical(comparable(pool), comparable(local))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:  # "a user's cluster"
        remote = run_study(tiny_study, executor="dask", scheduler=cluster.scheduler_address,
                           out_dir=tmp_path / "remote", model=noisy, progress="off")
    xr.testing.assert_identical(comparable(pool), comparable(remote))


def test_dask_counts_runs_while_the_side_task_draws(tiny_study):
    # the base figures are drawn in the client, beside the cluster's runs: the runs finishing
    # meanwhile come back as they finish (the meter counts them), the note once, after them
    pytest.importorskip("distributed")
    from doe.runner import _dask

    runs = load_study(tiny_study).runs

    def slow_figures() -> str:
        time.sleep(3.0)
        return "drawn"

    items = list(_dask(runs, noisy, 2, None, slow_figures))
    assert [record for run, record in items if run is None] == ["drawn"]
    assert items[0][0] is not None  # a run first: not held back behind the drawing
    assert sorted(run.index for run, _ in items if run is not None) == list(range(len(runs)))


def test_resume_and_edit_recompute_only_what_changed(tmp_path, tiny_study, call_log):
    first = run_study(tiny_study, workers=1, out_dir=tmp_path, model=logged, progress="off")
    assert len(calls(call_log)) == 18
    again = run_study(tiny_study, workers=2, out_dir=tmp_path, model=logged, progress="off")
    assert len(calls(call_log)) == 18  # nothing recomputed
    xr.testing.assert_identical(comparable(first), comparable(again))
    tiny_study["factors"]["H"]["levels"] = [60, 120, 170]  # 3 of 9 points change
    run_study(tiny_study, workers=2, out_dir=tmp_path, model=logged, progress="off")
    assert len(calls(call_log)) == 18 + 6
    tiny_study["replicates"] = 3  # one more replicate: 9 new runs, the rest kept
    edited = run_study(tiny_study, workers=2, out_dir=tmp_path, model=logged, progress="off")
    assert len(calls(call_log)) == 18 + 6 + 9
    assert edited.sizes["run"] == 27



def test_a_torn_record_is_recomputed(tmp_path, tiny_study, call_log):
    # Records are not fsynced: what a power cut could leave (empty or cut-off files) must read
    # as absent and be recomputed, never as a result.
    first = run_study(tiny_study, workers=1, out_dir=tmp_path, model=logged, progress="off")
    records = sorted((tmp_path / "tiny" / "runs").glob("*.json"))
    records[0].write_bytes(b"")
    records[1].write_bytes(records[1].read_bytes()[:40])
    again = run_study(tiny_study, workers=1, out_dir=tmp_path, model=logged, progress="off")
    assert len(calls(call_log)) == 18 + 2
    xr.testing.assert_identical(comparable(first), comparable(again))

def test_a_killed_study_resumes_where_it_stopped(tmp_path, write_study, tiny_study, call_log):
    path = write_study(tiny_study)
    out = tmp_path / "results"
    command = [sys.executable, "-m", "doe.cli", "run", str(path), "--out", str(out),
               "--model", "test_runner:logged", "--no-report", "--progress", "off"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(ROOT)]),
           "PEEN_DOE_TEST_SLEEP": "0.15"}
    runs = out / "tiny" / "runs"
    with subprocess.Popen(command, env=env, cwd=tmp_path, start_new_session=True,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) as process:
        deadline = time.monotonic() + 60
        while len(list(runs.glob("*.json"))) < 4:
            assert process.poll() is None, process.stderr.read().decode()
            assert time.monotonic() < deadline, "no run finished in time"
            time.sleep(0.01)
        os.killpg(process.pid, signal.SIGKILL)  # the CLI and its pool workers, mid-study
    stored = {p.stem for p in runs.glob("*.json")}
    assert 4 <= len(stored) < 18 and not (out / "tiny" / "study.nc").exists()
    subprocess.run(command, env=env, cwd=tmp_path, check=True, timeout=120,
                   capture_output=True)
    resumed = load_study(path)
    ds = xr.open_dataset(out / "tiny" / "study.nc", engine="scipy").load()
    seeds = calls(call_log)
    stored_seeds = [int(s) for s, k in zip(ds["seed"].values, ds["key"].values, strict=True)
                    if k in stored]
    assert all(seeds.count(s) == 1 for s in stored_seeds)  # finished runs: never rerun
    assert set(seeds) == {r.seed for r in resumed.runs}
    assert len(seeds) <= 18 + 2  # at most the runs in flight at the kill ran twice
    fresh = run_study(tiny_study, workers=1, out_dir=tmp_path / "fresh", model=logged,
                      progress="off")
    killed = comparable(ds).drop_vars("key")
    xr.testing.assert_equal(killed, comparable(fresh).drop_vars("key"))


def test_failed_runs_are_recorded_and_the_study_completes(tmp_path, tiny_study):
    ds = run_study(tiny_study, workers=2, out_dir=tmp_path, model=flaky, progress="off")
    status = ds["status"].values
    raised = (ds["d"] == 2.0) & (ds["H"] == 180)
    infinite = (ds["d"] == 0.5) & (ds["H"] == 60)
    assert list(status[raised.values]) == ["failed"] * 2
    assert list(status[infinite.values]) == ["failed"] * 2
    assert (status == "success").sum() == 14
    assert "RuntimeError: the jet went sideways" in ds["message"].values[raised.values][0]
    assert "non-finite metrics: absorbed_energy_J" in ds["message"].values[infinite.values][0]
    assert np.isnan(ds["absorbed_energy_J"].values[~(status == "success")]).all()
    text = summary(ds)
    assert "4 failed" in text and text.count("failed run") == 4
    retried = run_study(tiny_study, workers=1, out_dir=tmp_path, model=flaky, progress="off",
                        retry_failed=True)
    assert (retried["status"].values == "failed").sum() == 4


def test_execute_run_never_raises():
    record = execute_run(flaky, load_study({
        "base": {"shot": {"diameter_mm": 2.0}, "nozzle": {"standoff_mm": 180}},
        "name": "x", "factors": {"C_R": {"path": "plate.restitution", "levels": [0.5]}},
        "design": {"type": "full_factorial"}}).runs[0].scene)
    assert record["status"] == "failed" and "Traceback" in record["traceback"]
    assert record["wall_time_s"] >= 0


def test_function_model(tmp_path, tiny_study):
    study = load_study(tiny_study)
    model = FunctionModel(additive, study.paths)
    assert model_identity(model) == (
        "test_runner:additive(H=nozzle.standoff_mm, d=shot.diameter_mm)")
    assert model_identity(noisy) == "test_runner:noisy"
    ds = run_study(study, workers=2, out_dir=tmp_path, model=model, progress="off")
    np.testing.assert_allclose(ds["y"], ds["d"] + 0.01 * ds["H"])


def test_plain_progress_lines(tmp_path, tiny_study, capsys):
    run_study(tiny_study, workers=1, out_dir=tmp_path, model=noisy, progress="lines")
    err = capsys.readouterr().err
    assert "\r" not in err and "18/18" in err and "0 already stored" in err


def test_cli_run_prints_a_summary(tmp_path, write_study, tiny_study, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["run", str(write_study(tiny_study)), "--model", "test_runner:flaky",
                 "--workers", "1", "--no-report", "--progress", "off"])
    out = capsys.readouterr().out
    assert code == 0
    assert "tiny: 18 runs (14 success, 4 failed)" in out
    assert "RuntimeError: the jet went sideways" in out
    assert (tmp_path / "results" / "tiny" / "study.nc").is_file()
    assert (tmp_path / "results" / "tiny" / "runs.csv").is_file()


def test_cli_rejects_a_bad_study_before_any_run(tmp_path, write_study, tiny_study, capsys):
    tiny_study["factors"]["H"]["levels"] = [-1, 60]
    code = main(["run", str(write_study(tiny_study)), "--out", str(tmp_path / "r")])
    assert code == 2
    assert "study.factors.H.levels[0]:" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_bad_executor_settings(tiny_study, tmp_path):
    with pytest.raises(ValueError, match="scheduler"):
        run_study(tiny_study, executor="dask", model=noisy, out_dir=tmp_path)
    with pytest.raises(ValueError, match="workers"):
        run_study(tiny_study, workers=0, model=noisy, out_dir=tmp_path)


@real_solver
def test_real_solver_tiny_study(tmp_path, tiny_study):
    if not hasattr(importlib.import_module("solver"), "simulate"):
        pytest.skip("solver.simulate has not landed")
    tiny_study["factors"]["H"]["levels"] = [60, 120]
    tiny_study["replicates"] = 1
    ds = run_study(tiny_study, workers=2, out_dir=tmp_path, progress="off")
    assert ds.sizes["run"] == 6
    assert set(ds["status"].values) <= {"success", "max_time"}
    assert (ds["shots"] == 5).all()
    assert ds["impact_x"].dims == ("run", "impact_x_bin")
    np.testing.assert_allclose(ds["impact_x"].sum("impact_x_bin"), ds["plate_impacts"])
    assert list((tmp_path / "tiny" / "base").glob("*.png"))  # the base scene's figures
    again = run_study(tiny_study, workers=1, out_dir=tmp_path / "again", progress="off")
    xr.testing.assert_identical(comparable(ds), comparable(again))
    # drawn by a pool worker (2 workers) and in this process (1), the same four figures
    names = {p.name for p in (tmp_path / "tiny" / "base").glob("*.png")}
    assert names == {p.name for p in (tmp_path / "again" / "tiny" / "base").glob("*.png")}
    assert len(names) == 4


def _no_figures(result, directory):
    raise RuntimeError("no display")


@real_solver
@pytest.mark.parametrize("workers", [1, 2])
def test_failed_base_figures_are_noted_and_the_study_goes_on(tmp_path, tiny_study, monkeypatch,
                                                               capsys, workers):
    from solver import figures

    monkeypatch.setattr(figures, "write_scene_figures", _no_figures)  # the forked workers too
    tiny_study["replicates"] = 1
    ds = run_study(tiny_study, workers=workers, out_dir=tmp_path, progress="lines")
    assert set(ds["status"].values) <= {"success", "max_time"}
    assert "base scene figures skipped: RuntimeError: no display" in capsys.readouterr().err
    assert not (tmp_path / "tiny" / "base" / "scene.json").exists()  # drawn next time


@real_solver
def test_stored_runs_are_reused_only_by_the_same_solver(tmp_path, tiny_study, monkeypatch):
    import solver

    run_study(tiny_study, workers=1, out_dir=tmp_path, progress="off")
    records = sorted((tmp_path / "tiny" / "runs").glob("*.json"))
    assert records and all(solver.SOURCE_HASH in r.read_text() for r in records)
    stamp = tmp_path / "tiny" / "base" / "scene.json"
    drawn = stamp.read_text()
    monkeypatch.setattr(solver, "SOURCE_HASH", "another-solver")  # the sources changed
    run_study(tiny_study, workers=1, out_dir=tmp_path, progress="off")
    again = sorted((tmp_path / "tiny" / "runs").glob("*.json"))
    assert len(again) == 2 * len(records)  # recomputed under new keys, the old ones kept
    assert stamp.read_text() != drawn  # and the base figures drawn again


def test_kernels_compile_once_each_before_the_runs_and_the_meter(tmp_path, tiny_study,
                                                                 monkeypatch, capsys):
    """The solver's study compiles each kernel specialisation it needs (its runs', and the base
    figures' with trajectories and events) once, as a step of its own, before any run and
    before the progress meter starts (so the meter's rate and ETA count the runs alone); a
    study with nothing left to run compiles nothing."""
    import solver
    from doe import runner
    from solver import figures
    from solver.simulation import kernel_variant

    events = []

    def compile_kernels(scenes):
        events.extend(("compile", kernel_variant(scene)) for scene in scenes)
        return len(scenes)

    class Meter(runner.Progress):
        def __post_init__(self):
            events.append(("meter", None))
            super().__post_init__()

    monkeypatch.setattr(runner, "compile_kernels", compile_kernels)
    monkeypatch.setattr(runner, "Progress", Meter)
    monkeypatch.setattr(solver, "simulate", lambda scene: events.append(("run", None)) or {
        "y": 1.0})
    monkeypatch.setattr(figures, "write_scene_figures", lambda result, directory: {})
    study = load_study(tiny_study)
    run_study(study, workers=1, out_dir=tmp_path, progress="lines")
    kinds = [kind for kind, _ in events]
    base = study.base_scene(runner.BASE_OUTPUTS)
    assert kinds[:3] == ["compile", "compile", "meter"] and set(kinds[3:]) == {"run"}
    assert {v for kind, v in events if kind == "compile"} == {
        kernel_variant(study.runs[0].scene), kernel_variant(base)}
    err = capsys.readouterr().err
    where = [err.find(text) for text in ("solver kernels", "done in", "18/18")]
    assert -1 < where[0] < where[1] < where[2], err
    events.clear()
    run_study(study, workers=1, out_dir=tmp_path, progress="off")  # runs and figures stored
    assert [kind for kind, _ in events] == ["meter"]


def test_kernel_scenes_one_per_specialisation(tiny_study):
    from doe.runner import BASE_OUTPUTS, kernel_scenes

    study = load_study(tiny_study)
    still = study.base_scene({"physics.shot_collisions": False})
    figures = study.base_scene(BASE_OUTPUTS)
    scenes = [run.scene for run in study.runs] + [still, figures, still]
    assert kernel_scenes(scenes) == [study.runs[0].scene, still, figures]


def test_runs_carry_their_scenes_kernel_variant(tiny_study):
    # the runner groups runs by the variant the study found when it checked each scene; a
    # factor may change it (here the trajectories: a kernel with the path log)
    from doe.runner import kernel_scenes
    from solver.simulation import kernel_variant

    tiny_study["factors"]["paths"] = {"path": "outputs.trajectories", "levels": [0, 2]}
    runs = load_study(tiny_study).runs
    assert all(run.kernel == kernel_variant(run.scene) for run in runs)
    assert len({run.kernel for run in runs}) == 2
    scenes = [run.scene for run in runs]
    assert kernel_scenes(scenes, [run.kernel for run in runs]) == kernel_scenes(scenes)
