"""The report builds from a tiny study and holds every section with embedded figures."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import yaml
from test_analysis import full_factorial, make_dataset, sobol_dataset

from doe import cli, report
from solver.result import Histogram

EDGES = np.linspace(-50.0, 50.0, 11)
CENTRES = 0.5 * (EDGES[1:] + EDGES[:-1])
# A replicated full factorial without a Saltelli sample: no Sobol or Morris sections.
SECTIONS = ["At a glance", "Design and runs", "Base scene", "Main effects", "Variance shares",
            "Interactions", "Response distributions", "Provenance"]
ABSENT = ["Sobol indices", "Morris screening"]
# A 1x1 transparent PNG, standing in for the runner's base scene pictures.
PNG = bytes.fromhex("89504e470d0a1a0a0000000d49484452000000010000000108060000001f15c489"
                    "0000000d49444154789c6360000002000154a24f5d0000000049454e44ae426082")


def jet(row: dict[str, float]) -> dict:
    """A stand-in for the solver: energy grows with d^3 v^2, collisions with d; H does nothing."""
    d, v, h = row["d"], row["v_n"], row["H"]
    spread = 10.0 + 0.05 * h * 0  # H has no effect, as the paper finds for stand-off
    return {
        "absorbed_energy_J": 1e-2 * d**3 * v**2,
        "shot_collisions": 40.0 * d,
        "plate_impacts": 300.0 + 0.0 * v,
        "impact_x": 100 * d * np.exp(-0.5 * (CENTRES / spread) ** 2),
        "collision_vz": v * np.exp(-0.5 * ((CENTRES - v) / 8.0) ** 2),
    }


def tiny_study(tmp_path: Path, failed: tuple[int, ...] = (3,)) -> Path:
    levels = {"d": [0.5, 1.18, 2.0], "v_n": [17.78, 27.78], "H": [90.0, 150.0]}
    ds = make_dataset(full_factorial(levels), jet, replicates=2, noise=0.05, failed_runs=failed,
                      histograms={"impact_x": EDGES, "collision_vz": EDGES})
    study = tmp_path / "tiny"
    (study / "base").mkdir(parents=True)
    (study / "base" / "fig3_trajectories.png").write_bytes(PNG)
    ds.to_netcdf(study / "study.nc")
    return study


def test_report_holds_every_section_and_embedded_figures(tmp_path):
    study = tiny_study(tmp_path)
    out = report.write_report(study)
    assert out == study / "report.html"
    page = out.read_text()
    for title in SECTIONS:
        assert f"<h2>{title}</h2>" in page, title
    for title in ABSENT:  # what does not apply is left out, not printed empty
        assert title not in page, title
    images = re.findall(r'<img src="data:image/png;base64,', page)
    assert len(images) >= 5  # base picture, main effects, shares, interactions, distributions
    assert "boom: synthetic failure" in page  # the failed run's message is shown
    pngs = {p.name for p in (study / "figures").glob("*.png")}
    assert {"main_effects.png", "variance_shares.png", "interactions.png",
            "response_distributions.png"} <= pngs
    # ranked, computed lead sentence: d leads energy, H is below noise
    glance = page.split("<h2>At a glance</h2>")[1].split("</section>")[0]
    # energy ~ d^3 v^2 is additive on a log scale: the sentence says it chose that scale
    assert re.search(r"absorbed energy \[J\] \(log scale\): rises about [\d.]+-fold from "
                     r"d = 0.5 to 2 mm", glance)
    assert "H: below replicate noise" in glance


def test_headline_sentences_rank_factors(tmp_path):
    ds = make_dataset(full_factorial({"d": [0.5, 1.18, 2.0], "v_n": [17.78, 27.78],
                                      "H": [90.0, 150.0]}), jet, replicates=2, noise=0.05)
    energy = report.headline_sentences(report.analyse(ds))[0]
    assert energy.startswith("absorbed energy [J] (log scale): rises about")
    assert energy.index("from d =") < energy.index("from v_n =")  # d^3 before v^2
    assert "H: below replicate noise" in energy
    constant = make_dataset(full_factorial({"d": [0.5, 2.0], "H": [90.0, 150.0]}),
                            lambda r: {"plate_impacts": 300.0}, replicates=2)
    assert report.headline_sentences(report.analyse(constant)) == [
        "plate impacts [J]: no factor matters; d, H: below replicate noise."]  # synthetic unit


def test_p_values_below_the_float_floor_are_written_as_such():
    assert report._p_value(0.0) == "< 1e-16"
    assert report._p_value(0.0123) == "0.012"


def test_tables_write_a_value_rounded_to_minus_zero_as_0():
    html = report._table(pd.DataFrame({"S1": [-0.0, np.round(-3e-4, 3), 0.25]}))
    cells = re.findall(r"<td>(.*?)</td>", html)
    assert cells == ["0", "0", "0.25"]


def test_sobol_report_shows_indices_and_convergence(tmp_path):
    ds = sobol_dataset(64, False)
    study = tmp_path / "sobol"
    study.mkdir()
    page = report.write_report(study, ds=ds).read_text()
    assert (study / "figures" / "sobol_indices.png").exists()
    for title in ("Base scene", "Interactions", "Morris screening", "Main effects"):
        assert f"<h2>{title}</h2>" not in page, title
    glance = page.split("<h2>At a glance</h2>")[1]
    assert "y [J]: total Sobol index x1" in glance
    table = pd.read_csv(study / "sobol_indices.csv")
    assert list(table.columns[:6]) == ["metric", "factor", "S1", "S1_conf", "ST", "ST_conf"]


@pytest.mark.parametrize("columns", [["d"]])
def test_report_of_a_one_factor_study(tmp_path, columns):
    ds = make_dataset(pd.DataFrame({"d": [0.5, 1.0, 2.0]}), lambda r: {"shot_collisions": r["d"]},
                      replicates=2, noise=0.1)
    page = report.write_report(tmp_path / "one", ds=ds).read_text()
    assert "shot-shot collisions [J]: rises" in page  # the synthetic dataset's unit


# ---------------------------------------------------------------------------------------------
# Through the pipeline and the command line, a function with histograms in place of the solver


def jet_model(scene: dict) -> SimpleNamespace:
    """scene -> a result like solver.simulate's (status, metrics, histograms, timings)."""
    row = {"d": scene["shot"]["diameter_mm"], "v_n": scene["nozzle"]["exit_velocity_m_s"],
           "H": scene["nozzle"]["standoff_mm"]}
    out = jet(row)
    noise = np.random.default_rng(scene["seed"]).normal(0.0, 0.01)
    histograms = {name: Histogram(name, EDGES, out.pop(name), name, "mm", "impacts")
                  for name in ("impact_x", "collision_vz")}
    return SimpleNamespace(status="success", message="", metrics={k: v * (1 + noise)
                                                                  for k, v in out.items()},
                           histograms=histograms, timings={"total": 0.01}, warnings=[])


def test_run_command_writes_the_report_and_report_rewrites_it(tmp_path, capsys):
    study = {"name": "cli_tiny", "base": {"dimension": 2, "shots": 5},
             "factors": {"d": {"path": "shot.diameter_mm", "levels": [0.5, 1.18, 2.0]},
                         "H": {"path": "nozzle.standoff_mm", "levels": [90, 150]}},
             "design": {"type": "full_factorial"}, "replicates": 2, "seed": 3}
    path = tmp_path / "cli_tiny.yaml"
    path.write_text(yaml.safe_dump({"study": study}))
    out = tmp_path / "results"
    assert cli.main(["run", str(path), "--workers", "1", "--out", str(out), "--progress", "off",
                     "--model", "test_report:jet_model"]) == 0
    html_path = out / "cli_tiny" / "report.html"
    first = html_path.read_text()
    assert "absorbed energy [J] (log scale): rises" in first
    assert "H: below replicate noise" in first
    html_path.unlink()
    assert cli.main(["report", str(out / "cli_tiny")]) == 0
    assert "report:" in capsys.readouterr().out
    page = html_path.read_text()
    for title in SECTIONS:  # a function model draws no base scene: that section is left out
        assert (f"<h2>{title}</h2>" in page) == (title != "Base scene"), title
    assert (out / "cli_tiny" / "figures" / "response_distributions.png").exists()


def test_report_command_names_a_missing_study(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "no study dataset" in capsys.readouterr().err


def test_per_run_times_leave_the_jit_compile_out():
    ds = make_dataset(full_factorial({"d": [0.5, 1.0, 2.0]}), lambda r: {"y": r["d"]},
                      replicates=4)
    wall = np.full(ds.sizes["run"], 0.003)
    wall[0] = 94.7  # the first run of a cold process compiles the kernel
    ds["wall_time_s"] = ("run", wall)
    summary = report.run_summary(ds)
    assert summary["time per run, median (ms)"] == 3.0
    assert summary["runs that also compiled or loaded the kernel"] == 1
    assert summary["runs' own time, total (s)"] == pytest.approx(0.003 * 11, abs=0.01)


@pytest.mark.parametrize(("st", "conf", "noise", "verdict", "expected"), [
    (0.022, 0.005, 0.022, "not separable from interactions", report.AT_NOISE),  # the main job's D
    (0.03, 0.01, 0.0, "not separable from interactions", "too small to matter"),
    (0.20, 0.03, 0.02, "not separable from interactions", "not separable from interactions"),
    (0.002, 0.003, float("nan"), "not separable from interactions", report.AT_NOISE),  # no
    # replicates to measure the noise: an ST within its interval of zero (as _sobol_sentences)
    (0.001, 0.0, 0.02, "matters", "matters"),  # only the aliased verdict is the Sobol part's
])
def test_the_sobol_part_settles_what_the_orthogonal_array_aliases(st, conf, noise, verdict,
                                                                  expected):
    # every direct total index carries the replicate noise's share: an ST within it is noise;
    # one under 5 % of the variance with its interval is small, interactions and all
    sobol = pd.DataFrame({"metric": ["m"], "factor": ["D"], "ST": [st], "ST_conf": [conf],
                          "estimate": ["direct"], "noise_share": [noise],
                          "noise_floor": [noise]}).set_index(["metric", "factor"])
    assert report._sobol_verdict(sobol, "m", "D", verdict) == expected
    # a surrogate's ST is the mean response's, without noise: small, or it stands
    on_surrogate = sobol.assign(estimate="surrogate", noise_floor=0.0)
    small = st + conf < 0.05
    assert report._sobol_verdict(on_surrogate, "m", "D", verdict) == (
        verdict if verdict != "not separable from interactions" or not small
        else "too small to matter")


def test_sections_drawn_beside_come_back_in_order_and_a_failure_is_drawn_here():
    import os
    import sys
    import threading

    sections = [("a", lambda: "A"), ("Main effects", lambda: f"pid {os.getpid()}"),
                ("c", lambda: "C")]
    built = report._build(sections, ("Main effects",))
    assert [title for title, _ in built] == ["a", "Main effects", "c"]
    assert built[0][1] == "A" and built[2][1] == "C"
    forked = sys.platform == "linux" and threading.active_count() == 1
    assert (built[1][1] != f"pid {os.getpid()}") == forked  # a forked child drew it

    def broken():
        raise ValueError("no figure")

    with pytest.raises(ValueError, match="no figure"):  # as without the child: raised here
        report._build([("a", lambda: "A"), ("Main effects", broken)], ("Main effects",))
