"""Calibration (doe/calibrate.py): planted functions with a known answer and the closed form of
linear least squares as references, the solver recovering an exit velocity it was run at, and
bad calibration files as one-line errors before any run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from doe.calibrate import CalibrationError, calibrate, load_calibration
from doe.cli import main
from doe.runner import FunctionModel
from solver import simulate

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "studies" / "calibrate_exit_velocity.yaml"
NOISE = 0.3


def _noise(seed: int) -> float:
    return NOISE * float(np.random.default_rng(seed).standard_normal())


def speed(v: float, mf: float, seed: int) -> dict:
    """A planted 'shot speed': linear in the exit velocity, falling with the mass flow."""
    return {"speed": 0.8 * v - 0.5 * mf + _noise(seed)}


def line(slope: float, offset_mm: float, mf: float, seed: int) -> dict:
    """y = slope * mf + offset_mm / 100 + noise: linear in both parameters, with different
    sensitivities at each condition (so both are determined)."""
    return {"y": slope * mf + offset_mm / 100 + _noise(seed)}


SPEED = FunctionModel(speed, {"v": "nozzle.exit_velocity_m_s",
                              "mf": "nozzle.mass_flow_kg_min", "seed": "seed"})
LINE = FunctionModel(line, {"slope": "nozzle.exit_velocity_m_s",
                            "offset_mm": "nozzle.standoff_mm", "mf": "nozzle.mass_flow_kg_min",
                            "seed": "seed"})


def spec(**changes: object) -> dict:
    base = {"name": "t", "base": {"shots": 5},
            "parameters": {"v": {"path": "nozzle.exit_velocity_m_s", "bounds": [10, 60]}},
            "measurements": [{"nozzle.mass_flow_kg_min": mf, "metric": "speed",
                              "value": 0.8 * 30.0 - 0.5 * mf, "std": 0.2} for mf in (3, 6)],
            "replicates": 8, "seed": 4}
    return {**base, **changes}


def test_one_parameter_matches_weighted_least_squares_in_closed_form():
    """speed = 0.8 v - 0.5 mf + e: the fit is linear, so Gauss-Newton's answer and covariance
    are exact: v = mean over measurements of (y_i + 0.5 mf_i - e_i) / 0.8 (equal weights), and
    std(v) = 1 / (0.8 sqrt(sum 1/sigma_i^2)), sigma_i^2 = std^2 + the replicates' se^2."""
    calibration = load_calibration(spec())
    (fit,) = calibrate(calibration, SPEED)
    rows = calibration.measurements
    # the replicates' mean noise of each measurement, as the fit's common random numbers see it
    from doe.study import run_seed

    offsets, ses = [], []
    for index in rows.index:
        e = [_noise(run_seed(4, int(index), r)) for r in range(8)]
        offsets.append(np.mean(e))
        ses.append(np.std(e, ddof=1) / np.sqrt(8))
    sigma2 = 0.2**2 + np.square(ses)
    w = 1 / sigma2
    estimates = (rows["value"] + 0.5 * rows["nozzle.mass_flow_kg_min"] - offsets) / 0.8
    expected = float(np.sum(w * estimates) / np.sum(w))
    row = fit.parameters.iloc[0]
    assert fit.success
    assert row["value"] == pytest.approx(expected, abs=0.02)  # xtol: 0.1 % of the range, 0.05
    assert row["std"] == pytest.approx(1 / (0.8 * np.sqrt(np.sum(w))), rel=1e-6)
    assert row["ci_low"] < 30.0 < row["ci_high"]
    assert not fit.scaled and fit.dof == 1


def test_two_parameters_without_std_match_ordinary_least_squares():
    """No std given: unit weights and the covariance scaled by the residual variance, as OLS
    gives it; the reference is numpy's least squares on the noise-corrected data."""
    truth_slope, truth_offset = 2.0, 0.4
    mfs = [1.0, 2.0, 4.0, 7.0, 9.0]
    rng = np.random.default_rng(11)  # measurement error, beside the replicates' noise
    measured = [truth_slope * mf + truth_offset + rng.normal(0, 0.5) for mf in mfs]
    calibration = load_calibration(spec(
        parameters={"slope": {"path": "nozzle.exit_velocity_m_s", "bounds": [1, 5], "start": 3},
                    "offset": {"path": "nozzle.standoff_mm", "bounds": [10, 200]}},
        measurements=[{"nozzle.mass_flow_kg_min": mf, "metric": "y", "value": y}
                      for mf, y in zip(mfs, measured, strict=True)]))
    (fit,) = calibrate(calibration, LINE)
    from doe.study import run_seed

    offsets = [np.mean([_noise(run_seed(4, i, r)) for r in range(8)]) for i in range(len(mfs))]
    design = np.column_stack([mfs, np.full(len(mfs), 0.01)])  # offset in mm
    target = np.array(measured) - offsets
    coef, residual, *_ = np.linalg.lstsq(design, target, rcond=None)
    cov = residual[0] / (len(mfs) - 2) * np.linalg.inv(design.T @ design)
    got = fit.parameters.set_index("parameter")
    assert fit.scaled and fit.dof == 3
    # the fit stops within STOP_TOLERANCE (0.1 %) of the parameters' ranges, 4 and 190 mm
    assert got.loc["slope", "value"] == pytest.approx(coef[0], abs=4e-3)
    assert got.loc["offset", "value"] == pytest.approx(coef[1], abs=0.19)
    assert got.loc["slope", "std"] == pytest.approx(np.sqrt(cov[0, 0]), rel=0.02)
    assert got.loc["offset", "std"] == pytest.approx(np.sqrt(cov[1, 1]), rel=0.02)


def test_grouped_fits_give_the_parameter_per_condition():
    """group_by: one fit per mass flow, each recovering the value that made its measurement."""
    truth = {2.0: 35.0, 5.0: 30.0, 8.0: 25.0}
    calibration = load_calibration(spec(
        group_by="nozzle.mass_flow_kg_min",
        measurements=[{"nozzle.mass_flow_kg_min": mf, "metric": "speed",
                       "value": 0.8 * v - 0.5 * mf, "std": 0.2} for mf, v in truth.items()]))
    fits = calibrate(calibration, SPEED)
    assert [f.group for f in fits] == list(truth)
    for fit in fits:
        row = fit.parameters.iloc[0]
        assert row["ci_low"] < truth[fit.group] < row["ci_high"]


solver_runs = pytest.mark.usefixtures("compiled_kernels")


@solver_runs
def test_the_solver_recovers_the_exit_velocity_it_was_run_at():
    """'Measurements' from the solver at 28 m/s (seeds the fit does not use), fitted back."""
    base = {"dimension": 2, "shots": 100}
    rows = []
    for mf in (3.0, 7.0):
        speeds = [simulate({**base, "seed": 900 + s,
                            "nozzle": {"exit_velocity_m_s": 28.0, "mass_flow_kg_min": mf}}
                           ).metrics["first_impact_velocity_m_s"] for s in range(8)]
        rows.append({"nozzle.mass_flow_kg_min": mf, "metric": "first_impact_velocity_m_s",
                     "value": float(np.mean(speeds)),
                     "std": float(np.std(speeds, ddof=1) / np.sqrt(8))})
    (fit,) = calibrate(spec(base=base, measurements=rows, replicates=8))
    row = fit.parameters.iloc[0]
    # the two sides' sampling errors: the interval holds the truth at these seeds, and the
    # estimate is within 3 of its standard deviations (about 0.3 m/s)
    assert row["ci_low"] < 28.0 < row["ci_high"]
    assert abs(row["value"] - 28.0) < 3 * row["std"]


@solver_runs
def test_the_shipped_example_recovers_its_known_answers(tmp_path, capsys):
    """studies/calibrate_exit_velocity.yaml: its illustrative measurements were made at 32, 30,
    28 and 26 m/s (its comment); the command gives each within its sampling error."""
    assert main(["calibrate", str(EXAMPLE), "--out", str(tmp_path)]) == 0
    import pandas as pd

    table = pd.read_csv(tmp_path / "exit_velocity" / "parameters.csv")
    made_at = {2.0: 32.0, 4.0: 30.0, 6.0: 28.0, 8.0: 26.0}
    assert len(table) == len(made_at)
    # four fits at once: each row's own 95 % interval misses one of four about a fifth of the
    # time for a correct fit (and any change to the solver's last bits redraws them), so the
    # four together are held at 99 % (Bonferroni: each within 3.02 of its standard deviations)
    z = stats.norm.ppf(1 - 0.01 / (2 * len(made_at)))
    for row in table.itertuples():
        assert abs(row.value - made_at[row._1]) < z * row.std
    assert (tmp_path / "exit_velocity" / "calibration.png").stat().st_size > 10_000


BAD = [
    (dict(parameters={"v": {"path": "nozzle.exit_velocity", "bounds": [1, 2]}}),
     "calibration.parameters.v.path: unknown scene key"),
    (dict(parameters={"v": {"path": "nozzle.exit_velocity_m_s", "bounds": [60, 10]}}),
     "calibration.parameters.v.bounds: must be [low, high]"),
    (dict(parameters={"v": {"path": "nozzle.exit_velocity_m_s", "bounds": [10, 60],
                            "start": 70}}), "calibration.parameters.v.start"),
    (dict(parameters={"v": {"path": "nozzle.exit_velocity_m_s"}}),
     "calibration.parameters.v.bounds: missing"),
    (dict(group_by="nozzle.diameter_mm"), "calibration.group_by: 'nozzle.diameter_mm' is not"),
    (dict(replicates=1), "calibration.replicates: must be an integer >= 2"),
    (dict(measurements=[{"nozzle.mass_flow_kg_min": 3, "metric": "speed", "value": 1.0,
                         "std": 0.0}] * 2), "calibration.measurements[0].std: must be > 0"),
    (dict(measurements=[{"nozzle.mass_flow_kg_min": 3, "metric": "speed", "value": "fast"}]),
     "calibration.measurements[0].value: must be a finite number"),
    (dict(measurements=[{"nozzle.mass_flow_kg_min": 3, "metric": "speed", "value": 1.0}]),
     "1 measurement(s) for 1 parameter(s)"),
    (dict(measurements=[{"nozzle.mass_flow_kg_min": -3, "metric": "speed", "value": 1.0,
                         "std": 1.0}]), "calibration.measurements[0]: scene key "
                                        "'nozzle.mass_flow_kg_min' must be"),
    (dict(measurements=[{"nozzle.mas_flow_kg_min": 3, "metric": "speed", "value": 1.0,
                         "std": 1.0}]), "calibration.measurements.nozzle.mas_flow_kg_min: "
                                        "unknown scene key"),
    (dict(measurements=[{"nozzle.exit_velocity_m_s": 3, "metric": "speed", "value": 1.0,
                         "std": 1.0}]), "is a fitted parameter's path"),
    (dict(measurements={"file": "nowhere.csv"}), "calibration.measurements.file:"),
    (dict(tolerance=1), "calibration.tolerance: unknown key"),
]


@pytest.mark.parametrize(("changes", "message"), BAD)
def test_bad_calibrations_are_one_line_errors_naming_the_field(tmp_path, capsys, changes,
                                                               message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"calibration": spec(**changes)}))
    assert main(["calibrate", str(path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: ") and message in err and err.count("\n") == 1


def test_an_unknown_solver_metric_is_named_before_any_run(tmp_path):
    bad = spec(measurements=[{"nozzle.mass_flow_kg_min": 3, "metric": "first_impact_speed",
                              "value": 1.0, "std": 1.0}])
    with pytest.raises(CalibrationError, match=r"measurements\[0\].metric: 'first_impact_speed'"
                                               r" is not a solver metric; did you mean"):
        calibrate(bad)  # the solver model: no run happens before this is known


def test_a_metric_the_model_does_not_give_is_named():
    bad = spec(measurements=[{"nozzle.mass_flow_kg_min": 3, "metric": "sped", "value": 1.0,
                              "std": 1.0}])
    with pytest.raises(CalibrationError, match=r"'sped' is not a metric of the runs"):
        calibrate(bad, SPEED)
