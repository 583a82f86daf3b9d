"""The solver against independent references: scipy's solve_ivp on the same equations, the drag
law as printed in physics.md, conservation laws, and the invariants of the contact model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import solver.simulation as simulation
from doe.verify import perry_green_cd
from solver import SceneError, simulate
from solver.contacts import collide
from solver.drag import drag_coefficient, drag_rate, drag_rate_near, relax_factor
from solver.flow import jet_velocity
from solver.nozzle import jet_parameters
from solver.scene import Scene, frozen_instance, load_scene
from solver.step import (
    EULER_STEP_PER_DRAG_TIME,
    MAX_STEP,
    STEP_PER_DRAG_TIME,
    TOLERANCE_EXPONENT,
)

# the solver's kernels, compiled once for the session (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("compiled_kernels")

D = 1.18e-3
RHO_P, RHO_F, MU, G = 7850.0, 1.204, 1.81e-5, 9.81
EVENTS = {"outputs": {"events": True}}  # the per-event tables, off by default
# Each switch combination is a kernel compiled apart (tests/conftest.py): single-shot tests
# whose physics does not care keep shot-shot collisions on (nothing to meet) and the events
# on, to share a kernel with the other no-drag tests instead of compiling one of their own.
NO_DRAG_SHARED_KERNEL = {"drag": False, "gravity": False, "shot_collisions": True}


def one_shot(state, **scene):
    """A scene of one injected 2D shot, no collisions, with events."""
    base = {"injection": {"initial_states": [state]}, "physics": {"shot_collisions": False},
            "outputs": {"events": True}}
    for key, value in scene.items():
        base.setdefault(key, {}).update(value) if isinstance(value, dict) else base.update(
            {key: value})
    return base


def reference_impact(state, air, standoff=0.12, diameter=D):
    """solve_ivp (DOP853, rtol 1e-11) of eq. (2) to the first plate contact z = d/2."""
    ratio = RHO_F / RHO_P
    factor = 2 / (2 + ratio)

    def rhs(_, y):
        x, z, vx, vz = y
        fx, fz = air(x, z)
        wx, wz = fx - vx, fz - vz
        slip = math.hypot(wx, wz)
        re = RHO_F * slip * diameter / MU
        cd_slip = perry_green_cd(re) * slip if re > 0 else 0.0
        k = 0.75 * ratio / diameter * cd_slip
        return [vx, vz, factor * k * wx, factor * ((1 - ratio) * -G + k * wz)]

    def plate(_, y):
        return y[1] - 0.5 * diameter

    plate.terminal, plate.direction = True, -1
    sol = solve_ivp(rhs, (0, 1.0), state, method="DOP853", rtol=1e-11, atol=1e-14,
                    events=plate)
    t = sol.t_events[0][0]
    return t, sol.y_events[0][0]


def first_impact(result):
    row = result.impacts.iloc[0]
    return row.t, np.array([row.x, row.vx, row.vz])


def test_drag_law_regimes_and_switch_points():
    for re in [1e-3, 0.05, 0.0999, 0.1, 0.5, 10, 500, 999.9, 1000, 5000, 34999, 1e5]:
        assert drag_coefficient(re) == pytest.approx(perry_green_cd(re), rel=1e-13)
    # the documented jumps at the switches: 2.8 % at Re = 0.1 and 0.4 % at Re = 1000
    assert drag_coefficient(0.1) / drag_coefficient(0.1 - 1e-12) - 1 == pytest.approx(0.0279,
                                                                                      abs=5e-4)
    assert 1 - drag_coefficient(1000.0) / drag_coefficient(1000 - 1e-9) == pytest.approx(
        0.0043, abs=5e-4)


def test_the_nearby_drag_rate_is_the_drag_law():
    # drag_rate_near's series (the kick's midpoint) against the law at the slip itself: in
    # every range, at the ranges' ends and at the series' edge (|d| 1e-2, then the law)
    diameter, rho, mu, ratio = 0.3e-3, 1.2, 1.8e-5, 1.2 / 7800
    shot = (diameter, rho, mu, 1.0 / (2.0 + ratio), ratio)  # drag_rate's arguments after slip
    for near_re in [0.05, 0.1, 0.101, 0.2, 3.0, 80.0, 989.0, 990.1, 1000.0, 3e4]:
        near_slip = near_re * mu / (rho * diameter)
        near_rate = drag_rate(near_slip, *shot)
        for ratio_sq in [1.0, 1 + 1e-6, 1 - 3e-3, 1 + 9.99e-3, 1 - 9.99e-3, 1.0101, 0.5, 4.0]:
            slip = near_slip * np.sqrt(ratio_sq)
            near = drag_rate_near(slip**2, near_slip**2, near_rate, near_re, *shot)
            assert near == pytest.approx(drag_rate(slip, *shot), rel=3e-15), (near_re, ratio_sq)


def test_relax_factor_series_matches_the_exact_weight():
    # below rate h = 1e-2 a series replaces expm1: both sides of the switch agree with
    # numpy's expm1 (accurate to an ulp) to round-off
    rate = 3.0
    for x in np.geomspace(1e-12, 1.0, 200):
        assert relax_factor(rate, x / rate) == pytest.approx(-np.expm1(-x) / rate, rel=4e-16)


@pytest.mark.parametrize("integrator, order, default_bound", [("kdk", 2, 1e-8),
                                                               ("euler", 1, 1e-5)])
def test_single_shot_in_still_air_matches_solve_ivp(integrator, order, default_bound):
    # thrown sideways and down in still air: drag, gravity and added mass all act
    state = [0.0, 0.12, 2.0, -5.0]
    t_ref, y_ref = reference_impact(state, lambda x, z: (0.0, 0.0))
    steps = np.array([1600.0, 800.0, 400.0, 200.0, 100.0, 50.0])
    errors = []
    for step in steps:
        res = simulate(one_shot(state, physics={"jet": False},
                                solver={"step_us": step, "integrator": integrator}))
        t, got = first_impact(res)
        errors.append(np.abs(got - y_ref[[0, 2, 3]]).max())  # x [m], vx, vz [m/s]
        assert t == pytest.approx(t_ref, rel=2e-3)  # first order at 1.6 ms: 1.3e-3
    # the observed order (least-squares slope over a 32x range of steps; the error's phase
    # within a step makes single ratios scatter) is the scheme's, within 0.3
    observed = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert abs(observed - order) < 0.3, (errors, observed)
    assert errors[-1] < default_bound  # at 50 us


def test_single_shot_through_the_jet_matches_solve_ivp():
    sc = load_scene({})
    k, wc = jet_parameters(sc)
    radius = sc.nozzle_radius

    def air(x, z):
        # solve_ivp's trial stages may step just below the plate: the field there is the wall's
        ur, uz = jet_velocity(np.array([abs(x) / radius]), np.array([max(z, 0) / radius]), k)
        return float(ur[0]) * wc * np.sign(x), float(uz[0]) * wc

    # a slow shot leaving near the edge of the nozzle: the air matters most for it
    state = [0.004, 0.12, 0.5, -8.0]
    _, y_ref = reference_impact(state, air)
    res = simulate(one_shot(state, solver={"step_us": 20.0}))
    _, got = first_impact(res)
    # the flow table's interpolation error (~1e-4 W_c, tests/test_flow.py) over a drag
    # relaxation time of ~1 s moves the impact by far less than these bounds
    assert got[0] == pytest.approx(y_ref[0], abs=2e-6)  # x, m
    assert got[1] == pytest.approx(y_ref[2], abs=2e-4)  # vx, m/s
    assert got[2] == pytest.approx(y_ref[3], abs=2e-4)  # vz, m/s
    # and the jet did act: without it the shot lands elsewhere
    still = simulate(one_shot(state, physics={"jet": False}, solver={"step_us": 20.0}))
    assert abs(first_impact(still)[1][0] - got[0]) > 2e-5


def test_oblique_collision_conserves_momentum_and_energy_and_keeps_tangential_parts():
    vel = np.array([[3.0, -1.0, 2.0], [-1.5, 0.5, -4.0]])
    n = np.array([0.3, -0.2, 0.9])
    n /= np.linalg.norm(n)
    before = vel.copy()
    collide(vel, 0, 1, n[0], n[1], n[2], 2.0, 3.0, 1.0)
    momentum = lambda v: 2.0 * v[0] + 3.0 * v[1]  # noqa: E731
    energy = lambda v: 2.0 * v[0] @ v[0] + 3.0 * v[1] @ v[1]  # noqa: E731
    assert np.allclose(momentum(vel), momentum(before), rtol=0, atol=1e-14)
    assert energy(vel) == pytest.approx(energy(before), rel=1e-14)
    for k in (0, 1):  # tangential components untouched
        tangential = lambda v: v - (v @ n) * n  # noqa: E731
        assert np.allclose(tangential(vel[k]), tangential(before[k]), rtol=0, atol=1e-15)
    # the normal relative velocity is reversed
    assert (vel[1] - vel[0]) @ n == pytest.approx(-((before[1] - before[0]) @ n), rel=1e-14)


def test_head_on_collision_of_two_shots_swaps_their_velocities():
    r = simulate({"injection": {"initial_states": [[-0.01, 0.05, 20.0, 0.0],
                                                   [0.01, 0.05, -20.0, 0.0]]},
                  "physics": {"drag": False, "gravity": False}, **EVENTS})
    c = r.collisions
    assert len(c) == 1
    assert c.x.iloc[0] == pytest.approx(0.0, abs=1e-12)
    assert c.t.iloc[0] == pytest.approx((0.02 - D) / 40.0, rel=1e-12)
    # the kernel's own outgoing velocities: equal masses meeting head on exchange theirs (the
    # impulse 2 m u / (2 / m) / m rounds at ~1e-16 of 40 m/s, so 1e-13 m/s is round-off)
    incoming = c[["vx_i", "vz_i", "vx_j", "vz_j"]].to_numpy()[0]
    outgoing = c[["vx_i_out", "vz_i_out", "vx_j_out", "vz_j_out"]].to_numpy()[0]
    assert np.array_equal(incoming, [20.0, 0.0, -20.0, 0.0])
    assert np.allclose(outgoing, [-20.0, 0.0, 20.0, 0.0], rtol=0, atol=1e-13)
    assert r.metrics["plate_impacts"] == 0


def test_plate_bounce_returns_exactly_minus_restitution_times_vz():
    # (collisions on, though one shot has nothing to meet: the kernel the no-drag tests share)
    res = simulate(one_shot([0.0, 0.05, 0.0, -20.0], physics=NO_DRAG_SHARED_KERNEL,
                            plate={"restitution": 0.3}, outputs={"trajectories": 1}))
    assert len(res.impacts) == 1
    vz = res.impacts.vz.iloc[0]
    assert vz == -20.0
    assert res.impacts.absorbed_energy.iloc[0] == pytest.approx(
        0.5 * load_scene({}).shot_mass * 400 * (1 - 0.09), rel=1e-14)
    path = res.trajectories
    after = path[path.t > res.impacts.t.iloc[0] + 1e-4]
    rebound = np.diff(after.z) / np.diff(after.t)
    assert np.allclose(rebound, 0.3 * 20.0, rtol=1e-9)


@pytest.mark.parametrize("restitution", [0.3, 0.7])
def test_plate_impact_energies_conserve_the_shots_energy(restitution):
    # straight lines (no drag, no gravity): what the shot brings, 1/2 m |v|^2, is what the plate
    # absorbs plus what the shot takes away, read off its recorded path after the bounce; the
    # same for the normal part alone (the tangential part is not the plate's to take)
    res = simulate(one_shot([0.0, 0.05, 7.0, -20.0], physics=NO_DRAG_SHARED_KERNEL,
                            plate={"restitution": restitution}, outputs={"trajectories": 1}))
    mass = res.scene.shot_mass
    (impact,) = res.impacts.itertuples()
    path = res.trajectories[res.trajectories.t > impact.t + 1e-4]
    vx_out, vz_out = (np.diff(path[c]) / np.diff(path.t) for c in ("x", "z"))
    assert not impact.resting and np.allclose(vz_out, vz_out[0], rtol=1e-9)
    # (velocities from positions 50 us apart: round-off ~1e-16 m / 5e-5 s, 1e-9 relative)
    normal_in, normal_out = 0.5 * mass * impact.vz**2, 0.5 * mass * vz_out[0] ** 2
    assert normal_in == pytest.approx(impact.absorbed_energy + normal_out, rel=1e-9)
    assert impact.incident_energy == pytest.approx(
        impact.absorbed_energy + 0.5 * mass * (vx_out[0] ** 2 + vz_out[0] ** 2), rel=1e-9)
    assert impact.incident_energy == pytest.approx(0.5 * mass * (7.0**2 + 20.0**2), rel=1e-14)


def test_restitution_sweep_moves_the_absorbed_energy_and_hardly_the_incident():
    # the paper: restitution makes "no relevant changes" to the kinetic energy transferred;
    # that holds for the incident energy, not for what the plate absorbs
    runs = {c: simulate({"shots": 100, "plate": {"restitution": c}, **EVENTS})
            for c in (0.1, 0.9)}
    normal = {}
    for c, res in runs.items():  # the per-impact relations, on every impact of the table
        im, mass = res.impacts, res.scene.shot_mass
        speed2 = im.vx**2 + im.vz**2
        np.testing.assert_allclose(im.incident_energy, 0.5 * mass * speed2, rtol=1e-14)
        normal[c] = 0.5 * mass * im.vz**2
        absorbed = np.where(im.resting, normal[c], normal[c] * (1 - c**2))
        np.testing.assert_allclose(im.absorbed_energy, absorbed, rtol=1e-14)
        for energy in ("incident_energy", "absorbed_energy"):  # round-off of the sums
            assert res.metrics[f"{energy}_J"] == pytest.approx(im[energy].sum(), rel=1e-12)
    ratio = {e: runs[0.9].metrics[f"{e}_J"] / runs[0.1].metrics[f"{e}_J"]
             for e in ("incident_energy", "absorbed_energy")}
    # C_r enters each impact's absorbed energy as (1 - C_r^2): the absorbed energy moves by
    # that factor times the change of the normal energy the impacts bring (up to the resting
    # contacts, 2 of ~150 impacts, which absorb all of theirs: 1e-3 measured, 1e-2 allowed)
    expected = (1 - 0.9**2) / (1 - 0.1**2) * normal[0.9].sum() / normal[0.1].sum()
    assert ratio["absorbed_energy"] == pytest.approx(expected, rel=1e-2)
    # the incident energy has no such factor: it moves only by what C_r changes in flight
    # (rebounding shots deflect incoming ones, 87 of 100 shots reach the plate at C_r 0.1, 71
    # at 0.9, and knock some down again), measured -12 % against the absorbed energy's -82 %
    assert abs(ratio["incident_energy"] - 1) < 0.25 * abs(ratio["absorbed_energy"] - 1)


@pytest.mark.parametrize("dimension", [2, 3])
def test_a_shot_past_the_plate_edge_is_not_booked_and_never_reached_it(dimension):
    # in one 500 us step it crosses the edge (100 mm from the axis; in 3D on the diagonal) at
    # 40 us and reaches z = d/2 at 200 us, 0.8 mm beyond it: no plate there, it falls on and
    # leaves; its mirror image, moving inwards from the same spot, hits 1.2 mm inside the edge
    along = [1.0] if dimension == 2 else [math.sqrt(0.5)] * 2  # the lateral direction

    def shot(speed):
        state = [0.0998 * a for a in along] + [0.0016] + [speed * a for a in along] + [-5.0]
        return simulate(one_shot(state, dimension=dimension, physics=NO_DRAG_SHARED_KERNEL,
                                 outputs={"trajectories": 1}, solver={"step_us": 500.0}))

    past, inside = shot(5.0), shot(-5.0)
    assert inside.metrics["plate_impacts"] == 1 and inside.metrics["never_reached"] == 0
    assert inside.impacts.x.iloc[0] == pytest.approx(along[0] * (0.0998 - (0.0016 - 0.5 * D)))
    m = past.metrics
    assert past.status == "success" and len(past.impacts) == 0
    assert m["plate_impacts"] == m["first_impacts"] == 0 and m["never_reached"] == 1
    assert m["incident_energy_J"] == m["absorbed_energy_J"] == 0.0
    last = past.trajectories.iloc[-1]  # where the step's end removed it: below the plate
    lateral = math.hypot(last.x, last.get("y", 0.0))
    assert lateral > past.scene.half_width and last.z < 0.5 * D
    assert not past.warnings


def test_no_impact_beyond_the_plate_edge_in_a_table2_corner():
    # Table 2's widest corner (3.35 mm shots from a 15.9 mm nozzle at 47.78 m/s, 60 mm away,
    # C_r 0.9): before the plate had an edge this run booked 4 of its 237 impacts beyond it
    # (2 of them first impacts) and 8 histogram entries out of range
    res = simulate({"shots": 250, "seed": 5, "shot": {"diameter_mm": 3.35},
                    "nozzle": {"diameter_mm": 15.9, "standoff_mm": 60.0,
                               "exit_velocity_m_s": 47.78, "rate_shots_s": 1951.5},
                    "plate": {"restitution": 0.9}, **EVENTS})
    m = res.metrics
    assert (res.impacts.x.abs() > res.scene.half_width).sum() == 0
    assert (res.collisions.x.abs() > res.scene.half_width).sum() == 0
    assert m["first_impacts"] + m["never_reached"] == m["shots"]
    assert not [w for w in res.warnings if "outside the bin ranges" in w]


def test_no_tunnelling_with_fast_small_shots_and_a_huge_step():
    # 0.5 mm shots at ~100 m/s move 100 diameters per 500 us step
    res = simulate({"shots": 300, "shot": {"diameter_mm": 0.5},
                    "nozzle": {"exit_velocity_m_s": 100.0, "rate_shots_s": 20000},
                    "solver": {"step_us": 500.0},
                    "outputs": {"trajectories": 300, "events": True}})
    path = res.trajectories
    over_plate = path[path.x.abs() <= res.scene.half_width]  # past the edge a shot falls on
    assert over_plate.z.min() >= 0.25e-3 * (1 - 1e-12)
    m = res.metrics
    assert m["first_impacts"] + m["never_reached"] == 300 and m["first_impacts"] > 200
    for _, frame in path.groupby("t"):  # no two shots overlap at any recorded time
        xz = frame[["x", "z"]].to_numpy()
        if len(xz) > 1:
            gaps = np.linalg.norm(xz[:, None] - xz[None], axis=-1) + np.eye(len(xz))
            assert gaps.min() >= 0.5e-3 * (1 - 1e-9)
    # and a head-on pair far closer than one step's travel still meets
    pair = simulate({"injection": {"initial_states": [[-0.002, 0.05, 100.0, 0.0],
                                                      [0.002, 0.05, -100.0, 0.0]]},
                     "solver": {"step_us": 1000.0}, "physics": {"gravity": False}})
    assert pair.metrics["shot_collisions"] == 1


@pytest.mark.parametrize("all_pairs_max", [64, 0], ids=["every pair", "cells"])
def test_a_shot_waits_at_the_exit_for_a_neighbour_a_collision_sends_back(monkeypatch,
                                                                        all_pairs_max):
    # A covers C's exit spot (0.5 d above it) and falls at v, away from it: C is due when A is
    # d away, at 0.5 d / v. But B, rising at v 0.5 d below A, meets it head on at 0.25 d / v
    # and the elastic pair swaps velocities: A comes back up through C's spot, which clears
    # only when A is d above C, at 0.25 d / v + (1.5 d + 0.25 d) / v = 2 d / v. Straight paths
    # (no drag, no gravity), so these are exact up to the roots' round-off.
    monkeypatch.setitem(simulation.ALL_PAIRS_MAX, 2, all_pairs_max)
    monkeypatch.setattr(simulation, "CELL_COST", 0.0)  # (a cost of 0: the cells, always)
    v, z0 = 10.0, 0.05
    res = simulate({"injection": {"initial_states": [[0.0, z0, 0.0, -v],
                                                     [0.0, z0 - 1.5 * D, 0.0, v],
                                                     [0.0, z0 + 0.5 * D, 0.0, -v]]},
                    "physics": {"drag": False, "gravity": False},
                    "solver": {"step_us": 500.0, "max_time_s": 1e-3},
                    "outputs": {"trajectories": 3, **EVENTS["outputs"]}})  # (shared kernel)
    c = res.collisions
    assert len(c) == 1 and sorted(c[["shot_i", "shot_j"]].iloc[0]) == [0, 1]
    assert c.t.iloc[0] == pytest.approx(0.25 * D / v, rel=1e-12)
    leaving = res.trajectories[res.trajectories.shot == 2].iloc[0]
    assert leaving.t == pytest.approx(2 * D / v, rel=1e-12) and leaving.z == z0 + 0.5 * D
    assert res.metrics["shot_collisions"] == 1  # (before the fix: C left on A and hit it)


def test_no_two_shots_overlap_as_a_dense_3d_jet_leaves_the_nozzle():
    # the stability matrix's 3D scene at ten times the mass flow, in its first two steps:
    # shots queue at the exit, and one leaving onto a neighbour that a collision at the
    # neighbour's own release had slowed overlapped it by 0.13 d (recorded 0.982 d at the step's
    # end). Every centre distance at every recorded time must be at least d, to round-off.
    res = simulate({"dimension": 3, "nozzle": {"mass_flow_kg_min": 50.0},
                    "solver": {"max_time_s": 1.2e-3},
                    "outputs": {"trajectories": 250, **EVENTS["outputs"]}})
    assert res.metrics["shot_collisions"] > 20  # a dense exit: measured 81
    d = res.scene.shot_diameter
    for _, frame in res.trajectories.groupby("t"):
        xyz = frame[["x", "y", "z"]].to_numpy()
        gaps = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1) + np.eye(len(xyz))
        assert gaps.min() >= d * (1 - 1e-9)


def test_low_restitution_ends_with_resting_shots():
    # the inelastic collapse: in still air a bouncing shot's rebounds shrink geometrically
    # (2, 0.2, 0.02 m/s) towards infinitely many impacts; below the rebound threshold it rests,
    # slides on the frictionless plate and leaves at the edge
    res = simulate(one_shot([0.0, 0.01, 0.5, -2.0],
                            physics={**NO_DRAG_SHARED_KERNEL, "gravity": True},
                            plate={"restitution": 0.1}, outputs={"trajectories": 1},
                            solver={"step_us": 200.0}))
    m = res.metrics
    assert res.status == "success"
    assert m["resting_contacts"] == 1 and m["plate_impacts"] <= 4
    path = res.trajectories
    rested = res.impacts[res.impacts.resting].t.iloc[0]
    assert np.all(path[path.t > rested].z == 0.5 * D)
    assert res.impacts.absorbed_energy.sum() == pytest.approx(
        0.5 * load_scene({}).shot_mass * res.impacts.vz.iloc[0] ** 2, rel=1e-6)
    # (no drag: gravity alone returns each rebound at its own speed, so the energies telescope
    # to the first impact's normal energy; the straight drift is off the parabola by g h^2 / 8,
    # which at 200 us moves the rebound speeds by ~1e-7 relative)
    # and the full jet at C_r = 0.1 ends too, with a bounded number of impacts
    jet = simulate({"shots": 60, "plate": {"restitution": 0.1}})
    assert jet.status == "success"
    assert jet.metrics["plate_impacts"] < 5 * jet.metrics["shots"]


def test_same_scene_and_seed_give_identical_results_and_a_new_seed_does_not():
    a, b = simulate({"seed": 3, **EVENTS}), simulate({"seed": 3, **EVENTS})
    assert a.metrics == b.metrics
    assert a.impacts.equals(b.impacts) and a.collisions.equals(b.collisions)
    c = simulate({"seed": 4})
    assert c.metrics != a.metrics


def test_results_do_not_depend_on_chunk_size(monkeypatch):
    whole = simulate({"shots": 120, "seed": 9, **EVENTS})
    monkeypatch.setattr(simulation, "CHUNK_SHOTS", 7)
    chunked = simulate({"shots": 120, "seed": 9, **EVENTS})
    assert chunked.metrics == whole.metrics
    assert chunked.impacts.equals(whole.impacts)


@pytest.mark.parametrize("dimension", [2, 3])
def test_testing_every_pair_and_the_cell_grid_find_the_same_collisions(monkeypatch, dimension):
    # the two contact searches are independent (every pair in one loop; cells sized by the
    # bulk's velocity bounds, fast shots searching further): in a dense jet, with hundreds of
    # collisions and shots scattered by them, they must find the same contacts at the same times
    scene = {"dimension": dimension, "shots": 200, "nozzle": {"mass_flow_kg_min": 50.0},
             "plate": {"restitution": 0.1}, **EVENTS}
    monkeypatch.setitem(simulation.ALL_PAIRS_MAX, dimension, 10**9)
    every_pair = simulate(scene)
    monkeypatch.setitem(simulation.ALL_PAIRS_MAX, dimension, 0)
    monkeypatch.setattr(simulation, "CELL_COST", 0.0)  # the cells however full they are
    cells = simulate(scene)
    assert every_pair.metrics["shot_collisions"] > 150  # measured 2D 1105, 3D 178
    # a pair found from the other side is collided as (j, i): the same impulse up to round-off,
    # which later steps carry on but do not grow to anything near 1e-9 in a 200-shot run
    assert cells.metrics == pytest.approx(every_pair.metrics, rel=1e-9)
    assert cells.metrics["shot_collisions"] == every_pair.metrics["shot_collisions"]
    assert cells.impacts[["shot", "first", "resting"]].equals(
        every_pair.impacts[["shot", "first", "resting"]])
    assert np.allclose(cells.impacts.to_numpy(float), every_pair.impacts.to_numpy(float),
                       rtol=1e-9, atol=1e-12)
    for got in (every_pair, cells):  # a pair may be booked as (i, j) or (j, i)
        got.collisions[["shot_i", "shot_j"]] = np.sort(
            got.collisions[["shot_i", "shot_j"]].to_numpy(), axis=1)
    assert np.array_equal(cells.collisions[["shot_i", "shot_j"]].to_numpy(),
                          every_pair.collisions[["shot_i", "shot_j"]].to_numpy())
    assert np.allclose(cells.collisions.t, every_pair.collisions.t, rtol=1e-9, atol=0)


@pytest.mark.parametrize("dimension", [2, 3])
def test_both_dimensions_run_and_every_shot_is_accounted_for(dimension):
    res = simulate({"dimension": dimension, "shots": 100, **EVENTS})
    m = res.metrics
    assert res.status == "success"
    assert m["shots"] == 100
    assert m["first_impacts"] + m["never_reached"] == 100
    assert ("y" in res.impacts.columns) == (dimension == 3)
    assert res.histograms["impact_x"].counts.sum() == m["plate_impacts"]
    for energy in ("incident_energy", "absorbed_energy"):
        booked = res.histograms[f"{energy}_x"].counts.sum()
        assert booked == pytest.approx(m[f"{energy}_J"], rel=1e-12)
        assert booked == pytest.approx(res.impacts[energy].sum(), rel=1e-12)


def test_switched_off_outputs_are_absent():
    res = simulate({"shots": 20, "outputs": {"events": False, "histograms": False}})
    assert res.impacts is None and res.collisions is None and res.histograms == {}
    assert res.metrics["plate_impacts"] > 0
    # the per-event tables grow with the shots: a scene has them only when it asks
    default = simulate({"shots": 20})
    assert default.impacts is None and default.trajectories is None and default.histograms
    assert default.metrics == simulate({"shots": 20, **EVENTS}).metrics


@pytest.mark.parametrize("scene, key", [
    ({"shot": {"diameter_mm": 0}}, "shot.diameter_mm"),
    ({"shot": {"diameter_mm": -1.0}}, "shot.diameter_mm"),
    ({"nozzle": {"standoff_mm": -5}}, "nozzle.standoff_mm"),
    ({"plate": {"restitution": 0.0}}, "plate.restitution"),
    ({"plate": {"restitution": 1.5}}, "plate.restitution"),
    ({"nozzle": {"diameter_mm": 250.0}}, "nozzle.diameter_mm"),
    ({"nozzle": {"diameterr_mm": 9.5}}, "nozzle.diameterr_mm"),
    ({"shot": {"diameter_m": 0.00118}}, "shot.diameter_m"),
    ({"shots": 2.5}, "shots"),
    ({"dimension": 4}, "dimension"),
    ({"physics": {"drag": "yes"}}, "physics.drag"),
    ({"injection": {"initial_states": [[0.0, 0.1, 0.0]]}}, "injection.initial_states"),
    ({"injection": {"initial_states": [[0.0, -0.1, 0.0, 1.0]]}}, "injection.initial_states"),
    ({"injection": {"initial_states": "0 0.1 0 -28"}}, "injection.initial_states"),
    ({"solver": {"tolerance": 0.0}}, "solver.tolerance"),
    ({"solver": {"tolerance": 0.5}}, "solver.tolerance"),
    ({"solver": {"tolerance": 1e-6}}, "solver.tolerance"),
    ({"solver": {"step_us": 0.0}}, "solver.step_us"),
    ({"air": {"wall_jet": "viscous"}}, "air.wall_jet"),
])
def test_bad_scenes_fail_before_any_work_naming_the_key(scene, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")) as err:
        simulate(scene)
    if "diameterr" not in key and "_m'" not in str(err.value) and "injection" not in key:
        assert any(w in str(err.value) for w in ("in [", "in (", "one of", "exceed",
                                                      "true or false"))


def test_unit_slip_suggests_the_key_with_its_unit():
    with pytest.raises(SceneError, match=r"did you mean 'shot\.diameter_mm'.*unit"):
        simulate({"shot": {"diameter_m": 0.00118}})


def test_a_cluster_resting_on_the_plate_ends_without_a_contact_storm():
    # a Table 2 corner (d 0.5 mm, D 6.4 mm, H 60 mm, C_R 0.1, 7.78 m/s) whose seed once counted
    # 750,000 "collisions" and then hit the events-per-step limit: shots squeezed between each
    # other and the plate touching again and again
    res = simulate({"seed": 458761563, "shot": {"diameter_mm": 0.5},
                    "nozzle": {"diameter_mm": 6.4, "standoff_mm": 60, "exit_velocity_m_s": 7.78,
                               "rate_shots_s": 1951.5}, "plate": {"restitution": 0.1},
                    "outputs": {"events": False}})
    assert res.status == "success"
    assert res.metrics["shot_collisions"] < 2000  # its 15 sibling replicates: 350-420
    assert not any("events-per-step" in w for w in res.warnings)


def test_shots_pressed_together_slower_than_the_rebound_threshold_stay_in_contact():
    # touching at t = 0, closing at 1e-4 m/s (< plate.rest_speed_m_s): a sustained contact, not
    # a collision; it removes the closing speed and conserves momentum
    res = simulate({"injection": {"initial_states": [[0.0, 0.05, 1.0001, 0.0],
                                                     [D, 0.05, 1.0, 0.0]]},
                    "physics": {"drag": False, "gravity": False},
                    "outputs": {"trajectories": 2, **EVENTS["outputs"]}})  # (shared kernel)
    assert res.status == "success"
    assert res.metrics["shot_collisions"] == 0
    assert any("not counted as collisions" in w for w in res.warnings)
    path = res.trajectories
    both = path.groupby("t").filter(lambda f: len(f) == 2)
    late = both[both.t == both.t.max()]
    assert np.ptp(late.x) == pytest.approx(D, rel=1e-9)  # still touching, 0.1 s later
    speeds = path.groupby("shot").apply(lambda f: np.diff(f.x.to_numpy())[-1] / np.diff(
        f.t.to_numpy())[-1])
    assert np.allclose(speeds, 1.00005, rtol=1e-9)


def test_the_step_follows_the_tolerance_unless_one_is_given():
    reference = load_scene({})
    assert load_scene({"solver": {"step_us": 200.0}}).step == pytest.approx(200e-6)
    assert reference.step == MAX_STEP  # its drag time, 0.83 s, asks for more than the cap
    # small fast shots relax to the air sooner (drag time 0.20 s): finer steps
    fast_small = {"shot": {"diameter_mm": 0.5}, "nozzle": {"exit_velocity_m_s": 47.78}}
    assert load_scene(fast_small).step < 0.6 * reference.step
    # the error grows about as h^1.5: a tolerance of 1e-4, not 3e-4, costs (1/3)^0.67 of the step
    looser = load_scene({**fast_small, "solver": {"tolerance": 1e-4}})
    assert looser.step / load_scene(fast_small).step == pytest.approx(
        (1 / 3) ** TOLERANCE_EXPONENT)
    # euler, first order, keeps the rule from before kdk's path substeps
    euler = load_scene({**fast_small, "solver": {"integrator": "euler"}})
    assert euler.step / load_scene(fast_small).step == pytest.approx(
        EULER_STEP_PER_DRAG_TIME / STEP_PER_DRAG_TIME)
    # without drag the step only sets the straight drifts' offset from the parabola: the cap
    assert load_scene({"physics": {"drag": False}}).step == MAX_STEP


def test_a_slow_bouncy_scene_ends_within_the_default_time_limit():
    # a shot dropped from 150 mm at C_R 0.9, drifting sideways at 2 cm/s in still air: its
    # bounce series lasts 2 v0 / (g (1 - C_R)) = 3.5 s (v0 = 1.7 m/s), about ln(0.05 / v0) /
    # ln(0.9) = 33 impacts down to the rest speed, before it slides off the plate; the old
    # limit (emission + 2 s) cut such runs (a Table 2 corner did: d 0.85, C_R 0.9, 7.78 m/s)
    scene = {"shot": {"diameter_mm": 0.85}, "nozzle": {"standoff_mm": 150},
             "plate": {"restitution": 0.9},
             "physics": {"jet": False},  # (collisions and events on: a shared kernel)
             "injection": {"initial_states": [[0.02, 0.15, 0.02, 0.0]]}, **EVENTS}
    res = simulate(scene)
    assert res.status == "success", res.message
    assert res.metrics["simulated_time_s"] > 3.5
    assert res.metrics["plate_impacts"] == pytest.approx(33, abs=1)
    assert res.metrics["resting_contacts"] == 1


def test_cached_machine_code_is_dropped_when_any_solver_source_changes(tmp_path):
    from solver import drop_stale_machine_code

    (tmp_path / "kernel.py").write_text("x = 1\n")
    (tmp_path / "drag.py").write_text("cd = 0.445\n")
    cache = tmp_path / "__pycache__"
    drop_stale_machine_code(tmp_path)  # stamps the sources
    compiled = [cache / "kernel.run-1.py311.nbi", cache / "kernel.run-1.py311.1.nbc"]
    for f in compiled:
        f.write_bytes(b"machine code")
    drop_stale_machine_code(tmp_path)  # nothing changed: kept
    assert all(f.exists() for f in compiled)
    (tmp_path / "drag.py").write_text("cd = 0.9\n")  # a module the kernel inlines
    drop_stale_machine_code(tmp_path)
    assert not any(f.exists() for f in compiled)


def test_stable_argsort_is_numpys_stable_argsort():
    """The kernel's own merge sort (numba's sorts cost seconds of compile) against numpy's
    mergesort: the same permutation, ties in their given order, at sizes around powers of 2."""
    import numpy as np

    from solver.kernel import stable_argsort

    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 3, 7, 8, 9, 64, 65, 1000):
        key = rng.integers(0, max(1, n // 3), n).astype(np.int64)  # many ties
        assert np.array_equal(stable_argsort(key), np.argsort(key, kind="mergesort")), n


def test_the_bucket_sort_of_the_boxes_gives_the_stable_sort():
    # drift orders the boxes by x_lo with sort_by_buckets_into: the same permutation as a stable
    # sort, on spread keys, ties, empty boxes' +inf and keys bunched into one bucket
    import numpy as np

    from solver.kernel import sort_by_buckets_into

    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 3, 26, 106, 1000):
        for key in (rng.normal(size=n), np.round(rng.normal(size=n), 1),
                    np.where(rng.random(n) < 0.2, np.inf, rng.normal(size=n)),
                    np.concatenate([rng.normal(size=n - n // 2), [1e9] * (n // 2)]),
                    np.full(n, 3.0)):
            order, spare, counts = (np.empty(n, np.int64) for _ in range(3))
            sort_by_buckets_into(key, order, spare, counts)
            assert np.array_equal(order, np.argsort(key, kind="stable")), n


def test_the_warm_up_types_each_callee_as_the_kernel_calls_it():
    # compiling the default kernel (tests/conftest.py) saved each callee to numba's cache under
    # the types drift and run pass it: solver.warmup's stand-ins find every one of them there
    # (a stand-in of another type would compile a callee of its own, which the kernel never uses)
    import numba

    from solver import kernel as K
    from solver import warmup

    scene = {"nozzle": {"rate_shots_s": 1951.5}}  # the main job's kernel
    simulate({**scene, "shots": 5})
    names = [name for share in warmup.SHARES for name in share]
    arguments = warmup.callee_arguments(scene)
    assert set(names) <= set(arguments) and len(set(names)) == len(names)
    for name in names:  # (compile_share swallows a stand-in that no longer fits: it raises here)
        dispatcher = getattr(K, name)
        misses = sum(dispatcher.stats.cache_misses.values())
        dispatcher.compile(tuple(numba.typeof(a) for a in arguments[name]))
        assert sum(dispatcher.stats.cache_misses.values()) == misses, name
    assert [warmup.compile_share(scene, k) for k in range(len(warmup.SHARES))] == [0, 0]


def test_the_swept_box_filter_never_rejects_a_pair_that_meets():
    """The contact search skips a pair whose swept boxes (kernel.sweep_box) are apart, before
    its exact time of impact (kernel.pair_hit): on random pairs of mixed radii, at random times
    within the drift, many of which meet within it, every pair that meets has boxes that touch,
    and the filter rejects most of those that do not (it is what the search saves)."""
    from solver import kernel as K

    rng = np.random.default_rng(11)
    h = 2e-3
    kin = np.zeros((2, K.KIN_COLUMNS))
    boxes = np.empty_like(K.new_scratch(2, 0).boxes)  # (the kernel's type: single precision)
    met = rejected = 0
    for _ in range(4000):
        radii = rng.uniform(0.2e-3, 1.0e-3, 2)
        kin[:, K.LOCAL_TIME] = rng.uniform(0.0, h, 2)
        kin[:, K.VX:K.VZ + 1] = rng.normal(0.0, 30.0, (2, 3))
        # j placed to pass i at a random time, up to 1.7 contact distances off its centre
        when = rng.uniform(kin[:, K.LOCAL_TIME].max(), 1.2 * h)
        off = rng.normal(0.0, 1.0, 3)
        off *= radii.sum() * rng.uniform(0.3, 1.7) / np.linalg.norm(off)
        kin[0, K.X:K.Z + 1] = 0.0
        kin[1, K.X:K.Z + 1] = (kin[0, K.VX:K.VZ + 1] * (when - kin[0, K.LOCAL_TIME]) + off
                               - kin[1, K.VX:K.VZ + 1] * (when - kin[1, K.LOCAL_TIME]))
        for k in (0, 1):
            K.sweep_box(kin, boxes, k, h, radii[k])
        hit = K.pair_hit(*kin[0, K.X:K.Z + 1], *kin[0, K.VX:K.VZ + 1], kin[0, K.LOCAL_TIME],
                         *kin[1, K.X:K.Z + 1], *kin[1, K.VX:K.VZ + 1], kin[1, K.LOCAL_TIME],
                         radii.sum(), h)
        apart = K.boxes_apart(boxes, tuple(boxes[:, 0]), 1)
        if hit < h:
            met += 1
            assert not apart, (kin, radii)
        rejected += apart
    assert met > 1000 and rejected > 0.5 * (4000 - met)  # measured: 1573 met, 1636 of 2427


def test_a_swept_box_in_single_precision_holds_the_exact_one():
    """sweep_box keeps boxes as float32, widened before the rounding: every side lies outside
    the box computed in double precision (so no pair that meets is rejected), by at most 4.5
    float32 ulps (2^-22 of the side, and the rounding's half ulp); at positions of 0.1 m plain
    rounding would move half the sides inwards. A tenth of the shots have a side within 1e-12 m
    of 0, where the spacing of float32 is finest."""
    from solver import kernel as K

    rng = np.random.default_rng(5)
    n, h, radius = 3000, 2.5e-3, 0.59e-3
    reach = radius * (1.0 + K.BOX_MARGIN)
    kin = np.zeros((n, K.KIN_COLUMNS))
    kin[:, K.X:K.Z + 1] = rng.normal(0.0, 0.1, (n, 3))
    kin[:n // 10, K.X:K.Z + 1] = reach + rng.normal(0.0, 1e-12, (n // 10, 3))
    kin[:, K.VX:K.VZ + 1] = rng.normal(0.0, 30.0, (n, 3))
    kin[:n // 10, K.VX:K.VZ + 1] = 0.0
    kin[:, K.LOCAL_TIME] = rng.uniform(0.0, h, n)
    boxes = K.new_scratch(n, 0).boxes
    for k in range(n):
        K.sweep_box(kin, boxes, k, h, radius)
    span = h - kin[:, K.LOCAL_TIME]
    for c in range(3):
        start = kin[:, K.X + c]
        end = start + kin[:, K.VX + c] * span
        exact = (np.minimum(start, end) - reach, np.maximum(start, end) + reach)
        for side, sign in ((0, -1.0), (1, 1.0)):
            kept = boxes[2 * c + side].astype(float)
            outside = sign * (kept - exact[side])
            assert np.all(outside >= 0.0)
            ulp = np.spacing(np.abs(boxes[2 * c + side])).astype(float)
            assert np.all(outside <= 4.5 * ulp + K.F32_FLOOR)
        assert np.abs(exact[0][:n // 10]).max() < 1e-11  # (the sides near 0 are there)


def test_a_scene_is_the_object_its_dataclass_would_build_and_stays_frozen():
    sc = load_scene({"dimension": 3, "shots": 10, "shot": {"diameter_mm": {"sieve": [[1.0, 0.5],
                                                                               [1.4, 0.5]]}}})
    fields = {f.name: getattr(sc, f.name) for f in dataclasses.fields(Scene)}
    rebuilt = Scene(**fields)  # the generated __init__
    assert vars(sc).keys() == vars(rebuilt).keys()
    assert all(getattr(rebuilt, name) is value for name, value in fields.items())
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.shots = 1
    with pytest.raises(TypeError, match="missing fields"):
        frozen_instance(Scene, **{k: v for k, v in fields.items() if k != "size_fractions"})


def test_a_scene_restating_every_default_loads_as_the_sparse_scene_and_is_still_checked():
    from solver.scene import default_scene

    sparse = {"dimension": 3, "shots": 40, "seed": 5, "plate": {"restitution": 0.6}}
    full = default_scene()  # every key, as a study's normalised runs give them
    full.update(dimension=3, shots=40, seed=5)
    full["plate"]["restitution"] = 0.6
    a, b = load_scene(sparse), load_scene(full)
    assert a == b  # every field (the dataclass's eq), the source among them
    # a default restated in another type is checked as given: 1 is not true
    full["physics"]["gravity"] = 1
    with pytest.raises(SceneError, match="physics.gravity"):
        load_scene(full)
