"""The CI subset of `peen-doe verify`: observed orders against solve_ivp, the flow's error curves,
the 1/sqrt(N) statistics, the stability invariants on a subset of the matrix, and checkers that
do catch a violation."""

from __future__ import annotations

import copy
import functools
import math

import numpy as np
import pandas as pd
import pytest

from doe import verify
from doe.cli import main
from solver import flow, simulate
from solver.flow import build_flow_table, jet_velocity, table_error

# the solver's kernels, compiled once for the session (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("compiled_kernels")


def test_reference_matches_the_analytic_terminal_velocity():
    # the independent reference itself: a 0.05 mm shot dropped 2 m in still air lands at the
    # force balance's speed (relaxation time 0.05 s, ~80 of them: exp(-80) of the start left)
    scene = {"shot": {"diameter_mm": 0.05}, "physics": {"jet": False},
             "nozzle": {"standoff_mm": 2000.0}}
    hit = verify.reference_impact(scene, [0.0, 2.0, 0.0, 0.0])
    # (rtol 1e-10 per step, accumulated over ~80 relaxation times: 2e-9 measured)
    assert -hit["vz"] == pytest.approx(verify._terminal_velocity(0.05e-3), rel=1e-8)


@pytest.mark.parametrize("integrator", ["kdk", "euler"])
def test_single_shots_in_still_air_converge_at_the_integrators_order(integrator):
    table = verify.single_shot_convergence(
        shots=3, steps=(25.0, 50.0, 100.0, 200.0, 400.0), integrators=(integrator,),
        cases=("still air",), workers=1, repeats=1)
    orders = verify.orders_table(table, ("impact_velocity_error_m_s", "impact_position_error_m"))
    # least squares over a 16x range of steps; the error's phase within a step scatters single
    # ratios, not the slope: within 0.3 of the order (measured 2.0-2.2 and 1.00)
    for observed in orders.observed:
        assert abs(observed - verify.EXPECTED_ORDER[integrator]) < 0.3, orders


def test_single_shots_through_the_jet_reach_second_order_below_25_us():
    # through the jet kdk's impact velocity error falls only ~h^1.3 at 100-400 us (the
    # stagnation layer above the plate, ~1 mm, is crossed within one step) and ~h^2 once the
    # step resolves it; a 2048 x 1024 table keeps the interpolation floor (~3e-6 m/s at the
    # default 512 x 256) below the errors measured here
    table = verify.single_shot_convergence(
        shots=12, steps=(6.25, 12.5, 25.0, 200.0), integrators=("kdk",),
        cases=("through the jet",), workers=2, repeats=1, table=(2048, 1024))
    part = table.sort_values("step_us")
    fine = verify.observed_order(part.step_us[:3], part.impact_velocity_error_m_s[:3])
    assert fine > 1.6, part  # measured 1.77
    # positions converge at second order throughout (measured 1.8 over 6.25-200 us)
    assert verify.observed_order(part.step_us, part.impact_position_error_m) > 1.6, part
    default = part[part.step_us == 200.0].impact_velocity_error_m_s.iloc[0]
    assert default < 2e-3  # m/s, of ~28 (measured 6.5e-4)


def test_flow_table_error_falls_at_second_order_with_resolution():
    args = verify._table_args({})
    errors = [table_error(build_flow_table(*args, nr=nr, nz=nz), samples=1500)["max"]
              for nr, nz in ((128, 64), (256, 128), (512, 256))]
    order = verify.observed_order([1, 0.5, 0.25], errors)
    assert 1.6 < order < 2.4, errors  # bilinear interpolation: 2
    assert errors[-1] < 3e-4  # the default's documented bound (W_c)


def test_table_kernel_times_run_each_size_in_the_scenes_it_names():
    # the flow table's cost curve: every size in 2D and 3D, the jet table's own size marked,
    # and each size really in use while it is timed (a coarser table reads other air)
    sizes = ((128, 24), (flow.JET_TABLE_NR, flow.JET_TABLE_NZ))
    times = verify.table_kernel_times(sizes, rounds=1, runs=1)
    assert sorted(times[["dimension", "nr"]].itertuples(index=False, name=None)) == [
        (2, 128), (2, 1024), (3, 128), (3, 1024)]
    assert list(times[times.default].nr) == [flow.JET_TABLE_NR] * 2
    assert (times.kernel_ms > 0).all() and (times.whole_ms >= times.kernel_ms).all()
    speeds = {}
    for size in sizes:
        with verify.flow_table_resolution(*size):
            speeds[size] = simulate({"shots": 20}).metrics["impact_velocity_m_s"]
    assert speeds[sizes[0]] != speeds[sizes[1]]


def test_default_series_terms_are_converged_and_the_plain_sum_is_not():
    k, r_max, z_min, _ = verify._table_args({})
    rng = np.random.default_rng(1)
    r, z = rng.uniform(0, r_max, 400), rng.uniform(z_min, z_min + 1.0, 400)
    reference = np.array(jet_velocity(r, z, k, 6000))
    smooth = np.array(jet_velocity(r, z, k, 300))
    plain = np.array(jet_velocity(r, z, k, 300, taper=0.0))
    assert np.abs(smooth - reference).max() < 1e-12
    assert np.abs(plain - reference).max() > 1e-4


def test_replicate_spread_falls_as_one_over_root_shots_and_matches_the_run_errors():
    seeds = range(16)
    events = {"outputs": {"events": True}}  # standard_errors needs the impact table
    runs = {n: [simulate({"shots": n, "seed": s, **events}) for s in seeds] for n in (50, 800)}
    sd = {n: np.std([r.metrics["absorbed_energy_per_shot_J"] for r in rs], ddof=1)
          for n, rs in runs.items()}
    # expected ratio sqrt(16) = 4; with 16 replicates each sd is uncertain by ~18 %, so the ratio
    # lies in [1.8, 8.8] at 3 sigma
    assert 1.8 < sd[50] / sd[800] < 8.8, sd
    # a run's own standard error (its shots taken as independent) is conservative: elastic
    # collisions move energy from one shot to another, so shots' energies anticorrelate and
    # the replicate spread is below the independent-shots estimate (measured 2.1x); it must
    # not be below the spread (16 replicates: sd uncertain by 18 %). (The step-halving band
    # uses the paired error of two runs' difference instead: the test below)
    per_run = np.mean([verify.standard_errors(r)["absorbed_energy_J"] for r in runs[800]])
    spread = np.std([r.metrics["absorbed_energy_J"] for r in runs[800]], ddof=1)
    assert 0.7 < per_run / spread < 4.0, (per_run, spread)


def test_sizing_inverts_the_interval_formula():
    shots = np.array([100, 400, 1600])
    table = pd.DataFrame({"shots": shots})
    for m in verify.STAT_METRICS:
        table[f"{m}_mean"] = 2.0
        table[f"{m}_sd"] = 3.0 / np.sqrt(shots)
    size = verify.sizing(table, target_relative=0.01)
    # 1.96 * 3 / sqrt(N R) = 0.02  ->  N R = (1.96 * 3 / 0.02)^2
    expected = (1.959964 * 3 / 0.02) ** 2
    assert np.allclose(size["shots_x_replicates_for_0.01"], expected, rtol=1e-6)
    assert verify.spread_exponents(table)["absorbed_energy_per_shot_J"] == pytest.approx(-0.5)


@pytest.mark.parametrize("name", verify.CI_SUBSET)
def test_stability_subset_passes_every_invariant(name):
    checks = verify.scene_checks(verify.stability_matrix()[name], *_matrix_runs(name))
    assert not [k for k, (ok, _) in checks.items() if not ok], checks
    assert set(checks) >= {"finite", "run_ends", "step_halving"}


# scenes that once failed an invariant, kept as regressions
FIXED = {
    # a cluster of 0.5 mm shots resting against each other and the plate hit the events-per-step
    # limit (velocities at contacts rebuilt from a stale acceleration kept it chattering)
    "corner d=0.5 D=6.4 H=60 C_R=0.1 v=7.78, seed 458761563": "run_ends",
    # a plate contact was recorded with the instantaneous vz > 0 (moving away from the plate)
    "corner d=3.35 D=15.9 H=180 C_R=0.1 v=7.78": "plate_energy",
    # the nozzle placed a 3.35 mm shot on one still at the 6.4 mm exit (shots now wait there)
    "corner d=3.35 D=6.4 H=60 C_R=0.1 v=7.78": "no_overlap",
}


@pytest.mark.parametrize("name", list(FIXED))
def test_formerly_failing_scenes_pass_every_invariant(name):
    row = verify.check_scene(name, verify.stability_matrix()[name])
    assert row["passed"], row["details"]


@pytest.fixture(scope="module")
def checked_run():
    """A real 40-shot run with every table (13 collisions, 40 impacts) that passes every
    invariant: the planted violations below corrupt copies of it."""
    result = simulate({"shots": 40, "outputs": {"trajectories": 40, "events": True}})
    assert len(result.collisions) > 5 and len(result.impacts) > 20
    assert not [k for k, (ok, _) in verify.check_invariants(result).items() if not ok]
    return result


def _at(table: pd.DataFrame, column: str, row: int, value: float) -> None:
    table.loc[row, column] = value


def _scale(table: pd.DataFrame, column: str, factor: float) -> None:
    table[column] *= factor


def _outgoing_scaled_about_the_centre_of_mass(c: pd.DataFrame, factor: float) -> None:
    """Each pair's outgoing velocities moved away from its centre-of-mass velocity (equal
    masses: their mean) by factor: momentum kept, energy not."""
    for v in ("vx", "vz"):
        centre = 0.5 * (c[f"{v}_i_out"] + c[f"{v}_j_out"])
        for side in ("_i_out", "_j_out"):
            c[v + side] = centre + factor * (c[v + side] - centre)


def _random_outgoing(c: pd.DataFrame) -> None:
    """What re-applying collide() to the incoming velocities could not see: outgoing
    velocities unrelated to the incoming ones."""
    rng = np.random.default_rng(0)
    for column in ("vx_i_out", "vz_i_out", "vx_j_out", "vz_j_out"):
        c[column] = rng.normal(0.0, 20.0, len(c))


def _no_impulse(c: pd.DataFrame) -> None:
    for column in ("vx_i", "vz_i", "vx_j", "vz_j"):
        c[f"{column}_out"] = c[column]


def _overlapping_twin(r) -> None:
    path, d = r.trajectories, r.scene.shot_diameter
    first = path.index[0]
    twin = path.loc[[first]].assign(shot=999, x=path.x[first] + 0.5 * d)
    r.trajectories = pd.concat([path, twin], ignore_index=True)


# 1e-9 relative, where a value is nudged: invisible in any plot, 1000 times the tolerance
PLANTED = {  # name: (the invariant it breaks, how: a copy of checked_run is corrupted in place)
    "a metric infinite": ("finite", lambda r: r.metrics.update(absorbed_energy_J=math.inf)),
    "a recorded value NaN": ("finite", lambda r: _at(r.impacts, "incident_energy", 3, math.nan)),
    "a centre below d/2": ("above_plate", lambda r: _at(r.trajectories, "z", 5,
                                                         0.49 * r.scene.shot_diameter)),
    "two shots overlapping": ("no_overlap", _overlapping_twin),
    "an outgoing velocity nudged": ("collisions",
                                    lambda r: _scale(r.collisions, "vx_i_out", 1 + 1e-9)),
    "energy gained, momentum kept": (
        "collisions", lambda r: _outgoing_scaled_about_the_centre_of_mass(r.collisions,
                                                                          1 + 1e-9)),
    "momentum reversed, energy kept": (
        "collisions", lambda r: [_scale(r.collisions, f"vx{s}_out", -1.0) for s in ("_i", "_j")]),
    "random outgoing velocities": ("collisions", lambda r: _random_outgoing(r.collisions)),
    "no impulse exchanged": ("collisions", lambda r: _no_impulse(r.collisions)),
    "plate energy nudged": ("plate_energy",
                            lambda r: _scale(r.impacts, "absorbed_energy", 1 + 1e-9)),
    "an impact moving away from the plate": ("plate_energy",
                                             lambda r: _at(r.impacts, "vz", 0, 0.1)),
    "the run stopped at its time limit": ("run_ends",
                                          lambda r: setattr(r, "status", "max_time")),
    "the events-per-step limit hit": ("run_ends", lambda r: r.warnings.append(
        "a contact cluster exceeded the events-per-step limit (inelastic collapse?)")),
}


@pytest.mark.parametrize("plant", list(PLANTED))
def test_a_planted_violation_fails_its_invariant_and_only_it(checked_run, plant):
    invariant, corrupt = PLANTED[plant]
    broken = copy.deepcopy(checked_run)
    corrupt(broken)
    checks = verify.check_invariants(broken)
    assert {k for k, (ok, _) in checks.items() if not ok} == {invariant}, checks


def _halved(result):
    """The run of result's scene at half its step (same seed: the same shots)."""
    return simulate(verify._merge(result.scene.source, {
        "solver": {"step_us": result.scene.step * 1e6 / 2}}))


def test_step_halving_catches_a_metric_moved_just_beyond_its_band(checked_run):
    halved = _halved(checked_run)
    assert verify._step_halving(checked_run, halved)[0]
    for name, (_, b, allowed) in verify.step_halving_bands(checked_run, halved).items():
        for factor, caught in ((0.95, False), (1.05, True)):
            moved = copy.deepcopy(checked_run)
            moved.metrics[name] = b + factor * allowed
            assert verify._step_halving(moved, halved)[0] is not caught, (name, factor)


def test_the_paired_standard_error_matches_the_step_halving_differences_over_seeds():
    # the band's sigma against what it stands for: the spread over seeds of (a - b) / sigma,
    # a and b a 250-shot run at the default step and at half of it. Measured (48 seeds) rms
    # 0.3-1.0 per metric here (energy and impacts below 1: collisions pass energy from shot to
    # shot, so the shots' differences anticorrelate); 12 seeds estimate an rms to ~20 %, so
    # 1.8 is 3 of those above 1.1. The old sigma (the two runs' own errors, root-sum-squared as
    # if independent) gave 0.17-0.69 here and 0.06-0.33 at the fast small corner
    z = {}
    for seed in range(12):
        a = simulate({"seed": 500 + seed, "outputs": {"events": True}})
        b = _halved(a)
        for name, sigma in verify.paired_standard_errors(a, b).items():
            z.setdefault(name, []).append((a.metrics[name] - b.metrics[name]) / sigma)
    rms = {name: float(np.sqrt(np.mean(np.square(v)))) for name, v in z.items()}
    assert all(r < 1.8 for r in rms.values()), rms
    pooled = float(np.sqrt(np.mean(np.square(np.concatenate(list(z.values()))))))
    assert pooled > 0.3, rms  # not needlessly wide either (measured 0.69)


SCENE_PLANTS = {  # matrix scene with its own check: (a corruption, the invariants it fails)
    "drop from rest in still air (0.05 mm, 2 m)": (  # 1e-5 off the analytic terminal speed
        # (its recorded absorbed energy is then not the new vz's either)
        lambda r: _scale(r.impacts, "vz", 1 + 1e-5), {"scene_check", "plate_energy"}),
    "head-on pair at equal speed (still air)": (  # they pass through each other
        lambda r: _no_impulse(r.collisions), {"scene_check", "collisions"}),
    "force-free elastic cluster 2D": (  # an outgoing velocity not the one the shot flies on
        lambda r: _at(r.collisions, "vz_j_out", 7, r.collisions.vz_j_out[7] * (1 + 1e-9)),
        {"scene_check", "collisions"}),
    "Re above 35000 (4 mm, 100 m/s, C_r 0.9)": (  # the Newton-regime warning missing
        lambda r: r.warnings.clear(), {"scene_check"}),
}


@functools.cache
def _matrix_runs(name: str) -> tuple:
    """A CI-subset scene's two runs, shared by the subset's test and the planted ones."""
    return verify.scene_runs(verify.stability_matrix()[name])


@pytest.mark.parametrize("name", list(SCENE_PLANTS))
def test_each_scene_check_catches_a_planted_violation(name):
    entry = verify.stability_matrix()[name]
    result, halved = map(copy.deepcopy, _matrix_runs(name))
    assert not [k for k, (ok, _) in verify.scene_checks(entry, result, halved).items() if not ok]
    corrupt, expected = SCENE_PLANTS[name]
    corrupt(result)
    checks = verify.scene_checks(entry, result, halved)
    assert {k for k, (ok, _) in checks.items() if not ok} == expected, checks


def test_verify_stability_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(verify, "CI_SUBSET", ("head-on pair at equal speed (still air)",
                                              "force-free elastic cluster 2D"))
    assert main(["verify", "stability", "--quick", "--workers", "1", "--out",
                 str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 scenes pass" in out
    table = pd.read_csv(tmp_path / "stability.csv")
    assert table.passed.all() and len(table) == 2
    assert "Invariants" in (tmp_path / "stability.md").read_text()


def test_the_default_step_meets_its_tolerance_at_the_binding_corners():
    # the corners nearest the rule's limit (fast small shots at 1.4 ms, slow small and large
    # ones at the 2.5 ms cap), 60 shots against 10 us runs, whose own error (5e-6 at the fast
    # small corners) is below 2 % of the tolerance
    corners = {k: v for k, v in verify.table2_corners().items() if k in verify.BINDING_CORNERS}
    table = verify.tolerance_check(corners, dimensions=(2,), tolerances=(3e-4, 1e-3), shots=60,
                                   reference_step_us=10.0, repeats=1)
    assert len(table) == 6 and (table.worst_per_tolerance <= 1.0).all(), table
    # calibrated, not needlessly fine: the small shots' corners use much of it
    fast = table[table.corner.str.startswith("d 0.5,")]
    assert (fast.worst_per_tolerance > 0.25).all(), table


def test_step_bias_at_the_worst_table2_corner_is_far_below_a_runs_noise():
    corners = dict(list(verify.STEP_CORNERS.items())[:1])  # fast small shots: the worst corner
    table = verify.corner_step_errors(corners, steps=(200.0, 400.0), replicates=4)
    at = table.set_index("step_us")
    for q in verify.HEADLINE[:2]:  # the step converges, and its bias is a few % of the noise
        assert at.loc[400.0, f"{q}_relative"] > at.loc[200.0, f"{q}_relative"] > 0
        assert at.loc[200.0, f"{q}_bias_per_spread"] < 0.1
