"""Bad input, on every command: one line naming the file or field and the fix, exit status 2,
no traceback; the Python entry points raise the project's own exceptions with the same lines."""

from __future__ import annotations

from pathlib import Path

import pytest
import xarray as xr
import yaml
from test_analysis import full_factorial, make_dataset

import doe
import solver
from doe import analysis
from doe.cli import main
from doe.dataset import DatasetError
from doe.study import StudyError
from solver.scene import SceneError

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = str(ROOT / "studies" / "reference.yaml")
TABLE2 = str(ROOT / "studies" / "table2.yaml")
TINY = {"name": "tiny", "base": {"shots": 5},
        "factors": {"d": {"path": "shot.diameter_mm", "levels": [0.5, 1.18]}},
        "design": {"type": "full_factorial"}}


def study_with(**changes: object) -> str:
    """The tiny study with top-level keys replaced (or added), as a study file's text."""
    return yaml.safe_dump({"study": {**TINY, **changes}})


def factor_with(**entry: object) -> str:
    return study_with(factors={"d": {"path": "shot.diameter_mm", **entry}})


# Files a case may name, written into the test's folder.
FILES: dict[str, str | bytes] = {
    "broken.yaml": "scene:\n  shots: [5\n  seed: 1\n",
    "empty.yaml": "# nothing here yet\n",
    "list.yaml": "- 1\n- 2\n",
    "garbage.yaml": bytes(range(256)),
    "null_scene.yaml": "scene:\n",
    "top_typo.yaml": "scene:\n  nozle: {diameter_mm: 9.5}\n",
    "nested_typo.yaml": "scene:\n  nozzle: {diamter_mm: 9.5}\n",
    "misplaced.yaml": "scene:\n  diameter_mm: 1.0\n",
    "wrong_type.yaml": "scene:\n  shots: five\n",
    "nan_int.yaml": "scene:\n  shots: .nan\n",
    "bool_number.yaml": "scene:\n  shot: {diameter_mm: true}\n",
    "section_value.yaml": "scene:\n  nozzle: 9.5\n",
    "beside_scene.yaml": "scene: {shots: 5}\nshots: 5\n",
    "study_top_typo.yaml": study_with(factor=TINY["factors"]),
    "study_base_typo.yaml": study_with(base={"nozle": {"diameter_mm": 9.5}}),
    "study_factor_typo.yaml": factor_with(level=[0.5, 1.18]),
    "study_factor_path.yaml": study_with(factors={"d": {"path": "shot.diameter",
                                                        "levels": [0.5]}}),
    "study_design_type.yaml": study_with(design={"type": "full_factorail"}),
    "study_design_list.yaml": study_with(design={"type": ["sobol"]}),
    "study_design_option.yaml": study_with(design={"type": "sobol", "n": 8}),
    "study_bad_level.yaml": factor_with(levels=[-1, 0.5]),
    "old.nc": b"",  # written as an older layout below
    "not_netcdf.nc": b"CDF\x01 but nothing after",
    "a_file": "",
    "few.csv": "time_min,arc_height_in\n1,0.004\n2,0.006\n4,0.007\n4,0.0071\n",
    "zero.csv": "time_min,arc_height_in\n0,0\n1,0.004\n2,0.006\n4,0.007\n8,0.0072\n",
    "nan.csv": "# a comment line\ntime_min,arc_height_in\n1,0.004\n2,nan\n4,0.007\n8,0.007\n",
    "order.csv": "time_min,arc_height_in\n1,0.004\n4,0.006\n2,0.007\n8,0.0072\n",
    "no_unit.csv": "passes,arc_height\n1,0.004\n2,0.006\n4,0.007\n8,0.0072\n",
    "no_height.csv": "time_min,depth_in\n1,0.004\n",
    "three_columns.csv": "strip,time_min,arc_height_in\n1,2,0.003\n",
    "word.csv": "time_min,arc_height_mm\n1,0.1\n2,x\n",
    "short_row.csv": "time_min,arc_height_in\n1,0.004\n2\n",
    "header_only.csv": "# source: nowhere\n",
}

# id: (arguments, with {d} the test's folder; what the line must say)
CASES = {
    "simulate broken yaml": (["simulate", "{d}/broken.yaml"],
                             "broken.yaml: not valid YAML at line 3, column"),
    "run broken yaml": (["run", "{d}/broken.yaml"], "broken.yaml: not valid YAML at line 3"),
    "simulate empty file": (["simulate", "{d}/empty.yaml"],
                            "empty.yaml: empty file; a scene needs a 'scene:' section, see "
                            "studies/reference.yaml"),
    "run empty file": (["run", "{d}/empty.yaml"],
                       "empty.yaml: empty file; a study needs a 'study:' section, see "
                       "studies/table2.yaml"),
    "simulate missing": (["simulate", "{d}/nope.yaml"], "nope.yaml: scene file does not exist"),
    "run missing": (["run", "{d}/nope.yaml"], "nope.yaml: study file does not exist"),
    "simulate a folder": (["simulate", "{d}"], "is a folder, not a scene file"),
    "run a folder": (["run", "{d}"], "is a folder, not a study file"),
    "simulate a list": (["simulate", "{d}/list.yaml"], "list.yaml: must hold a mapping"),
    "run a list": (["run", "{d}/list.yaml"], "list.yaml: must hold a mapping"),
    "simulate binary": (["simulate", "{d}/garbage.yaml"], "garbage.yaml: not a text (UTF-8)"),
    "run binary": (["run", "{d}/garbage.yaml"], "garbage.yaml: not a text (UTF-8)"),
    "simulate null scene": (["simulate", "{d}/null_scene.yaml"],
                            "the 'scene:' section is empty"),
    "simulate a study file": (["simulate", TABLE2],
                              f"{TABLE2}: is a study file, not a scene: use `peen-doe run"),
    "run a scene file": (["run", REFERENCE],
                         f"{REFERENCE}: is a scene file, not a study: use `peen-doe simulate"),
    "top-level typo": (["simulate", "{d}/top_typo.yaml"],
                       "top_typo.yaml: unknown scene key 'nozle'; did you mean 'nozzle'?"),
    "nested typo": (["simulate", "{d}/nested_typo.yaml"],
                    "unknown scene key 'nozzle.diamter_mm'; did you mean 'nozzle.diameter_mm'?"),
    "key in the wrong section": (["simulate", "{d}/misplaced.yaml"],
                                 "did you mean 'shot.diameter_mm' or 'nozzle.diameter_mm'?"),
    "wrong type": (["simulate", "{d}/wrong_type.yaml"],
                   "wrong_type.yaml: scene key 'shots' must be an integer"),
    "nan for an integer": (["simulate", "{d}/nan_int.yaml"],
                           "nan_int.yaml: scene key 'shots' must be finite, got nan"),
    "bool for a number": (["simulate", "{d}/bool_number.yaml"],
                          "scene key 'shot.diameter_mm' must be a number"),
    "value for a section": (["simulate", "{d}/section_value.yaml"],
                            "scene key 'nozzle' is a section and must be a mapping"),
    "key beside scene:": (["simulate", "{d}/beside_scene.yaml"],
                          "unknown key 'shots' beside 'scene:'"),
    "study top-level typo": (["run", "{d}/study_top_typo.yaml"],
                             "study.factor: unknown key; did you mean 'factors'?"),
    "study base typo": (["run", "{d}/study_base_typo.yaml"],
                        "study.base: unknown scene key 'nozle'; did you mean 'nozzle'?"),
    "factor entry typo": (["run", "{d}/study_factor_typo.yaml"],
                          "study.factors.d.level: unknown key; did you mean 'levels'?"),
    "factor path typo": (["run", "{d}/study_factor_path.yaml"],
                         "study.factors.d.path: unknown scene key 'shot.diameter'; did you "
                         "mean 'shot.diameter_mm'?"),
    "design type not a name": (["run", "{d}/study_design_list.yaml"],
                               "study.design.type: must be a design's name"),
    "design type typo": (["run", "{d}/study_design_type.yaml"],
                         "study.design.type: unknown design 'full_factorail'; did you mean "
                         "'full_factorial'?"),
    "design option typo": (["run", "{d}/study_design_option.yaml"],
                           "unknown option of design 'sobol'; did you mean 'N'?"),
    "bad level": (["run", "{d}/study_bad_level.yaml"], "study.factors.d.levels[0]: scene key"),
    "--workers 0": (["run", TABLE2, "--workers", "0"],
                    "argument --workers: must be an integer >= 1, got '0'"),
    "--out a file": (["run", TABLE2, "--out", "{d}/a_file"],
                     "argument --out: '{d}/a_file' is a file, not a folder"),
    "simulate --out in a file": (["simulate", REFERENCE, "--out", "{d}/a_file/x"],
                                 "argument --out: '{d}/a_file' is a file"),
    "report a study file": (["report", TABLE2],
                            f"{TABLE2}: is a study file, not its results: run it with "
                            f"`peen-doe run {TABLE2}`"),
    "report a folder without study.nc": (["report", "{d}"],
                                         "{d}/study.nc: no study dataset here; run `peen-doe "
                                         "run` first"),
    "report a missing folder": (["report", "{d}/nope"], "{d}/nope: no study dataset here"),
    "report not netCDF": (["report", "{d}/not_netcdf.nc"], "not_netcdf.nc: not a study dataset"),
    "report an older layout": (["report", "{d}/old.nc"],
                               "old.nc: an older (or foreign) layout, without point"),
    "bench --repeats 0": (["bench", "--repeats", "0"], "argument --repeats: must be an integer"),
    "verify --workers 0": (["verify", "stability", "--workers", "0"], "argument --workers"),
    "verify unknown what": (["verify", "speed"], "argument what: invalid choice: 'speed'"),
    "almen too few exposures": (["almen", "{d}/few.csv"],
                                "few.csv: 3 distinct exposures; a saturation curve needs at "
                                "least 4 (SAE J443)"),
    "almen zero exposure": (["almen", "{d}/zero.csv"],
                            "zero.csv line 2: exposure is 0; it must be > 0"),
    "almen nan height": (["almen", "{d}/nan.csv"],
                         "nan.csv line 4: arc height is nan; it must be a finite number"),
    "almen out of order": (["almen", "{d}/order.csv"],
                           "order.csv line 4: exposure 2 is below the one before (4)"),
    "almen no unit": (["almen", "{d}/no_unit.csv"],
                      "column 'arc_height' does not name its unit; call it arc_height_in"),
    "almen no height column": (["almen", "{d}/no_height.csv"],
                               "no arc-height column in ['time_min', 'depth_in']"),
    "almen three columns": (["almen", "{d}/three_columns.csv"],
                            "three_columns.csv line 1: 3 columns"),
    "almen not a number": (["almen", "{d}/word.csv"],
                           "word.csv line 3: ['2', 'x'] is not two numbers"),
    "almen short row": (["almen", "{d}/short_row.csv"],
                        "short_row.csv line 3: 1 of the 2 values"),
    "almen header only": (["almen", "{d}/header_only.csv"], "header_only.csv: no header row"),
    "almen missing": (["almen", "{d}/nope.csv"], "nope.csv: no such strip file"),
    "almen a folder": (["almen", "{d}"], "is a folder, not a strip file"),
    "almen unknown model": (["almen", "{d}/few.csv", "--model", "exp4"],
                            "argument --model: invalid choice: 'exp4'"),
    "almen --level 2": (["almen", "{d}/few.csv", "--level", "2"],
                        "argument --level: must be a number between 0 and 1, got '2'"),
    "no command": ([], "the following arguments are required: command"),
}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    for name, content in FILES.items():
        path = tmp_path / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    xr.Dataset({"y": ("run", [1.0, 2.0])}).to_netcdf(tmp_path / "old.nc", engine="scipy")
    return tmp_path


def exit_status(argv: list[str]) -> int:
    """main's status, also when argparse itself stops at a bad command line."""
    try:
        return main(argv)
    except SystemExit as stop:
        return int(stop.code)


@pytest.mark.parametrize("args, expected", CASES.values(), ids=CASES.keys())
def test_bad_input_is_one_line_and_exit_2(folder, capsys, monkeypatch, args, expected):
    monkeypatch.chdir(folder)  # nothing may be written outside the test's folder
    code = exit_status([a.format(d=folder) for a in args])
    out, err = capsys.readouterr()
    assert code == 2
    assert "Traceback" not in out + err
    assert err.startswith("error: ") and err.count("\n") == 1 and err.endswith("\n"), err
    assert expected.format(d=folder) in err, err


def test_report_on_the_study_nc_itself_writes_beside_it(tmp_path):
    ds = make_dataset(full_factorial({"a": [0.0, 1.0]}), lambda row: {"y": row["a"]},
                      replicates=2)
    (tmp_path / "one").mkdir()
    ds.to_netcdf(tmp_path / "one" / "study.nc")
    assert main(["report", str(tmp_path / "one" / "study.nc")]) == 0
    assert (tmp_path / "one" / "report.html").is_file()


@pytest.mark.parametrize("call, argument, error, expected", [
    (solver.simulate, "empty.yaml", SceneError, "empty.yaml: empty file"),
    (solver.load_scene, "top_typo.yaml", SceneError, "did you mean 'nozzle'?"),
    (solver.simulate, {"nozle": {}}, SceneError, "did you mean 'nozzle'?"),
    (solver.simulate, {"study": TINY}, SceneError, "this is a study"),
    (doe.load_study, REFERENCE, StudyError, "is a scene file, not a study"),
    (doe.load_study, {"scene": {"shots": 5}}, StudyError, "use solver.simulate"),
    (doe.run_study, "broken.yaml", StudyError, "broken.yaml: not valid YAML"),
    (doe.load, TABLE2, DatasetError, "is a study file, not its results"),
    (doe.load, "nope", FileNotFoundError, "run `peen-doe run` first"),
])
def test_python_entry_points_raise_the_projects_errors(folder, monkeypatch, call, argument,
                                                       error, expected):
    monkeypatch.chdir(folder)
    with pytest.raises(error) as raised:
        call(argument)
    assert expected in str(raised.value) and "\n" not in str(raised.value)


def test_morris_indices_of_a_study_that_is_not_morris():
    ds = make_dataset(full_factorial({"a": [0.0, 1.0], "b": [0.0, 1.0]}),
                      lambda row: {"y": row["a"] + row["b"]})
    with pytest.raises(analysis.NotApplicable, match="Morris indices need a 'morris' design; "
                       "this study's design is 'full_factorial'"):
        analysis.morris_indices(ds)
    with pytest.raises(analysis.NotApplicable, match="Sobol indices need a 'sobol' design"):
        analysis.sobol_indices(ds)


def test_the_console_script_exits_with_main_s_status_and_flushed_output(tmp_path):
    # doe.cli.entry skips the interpreter's teardown (os._exit): the status and the one line
    # must still come out, and the exit handlers still run
    import subprocess
    import sys

    script = ("import atexit, sys; atexit.register(lambda: print('handlers ran')); "
              "from doe.cli import entry; sys.argv = ['peen-doe', 'simulate', 'missing.yaml']; "
              "entry()")
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "missing.yaml" in done.stderr
    assert done.stdout == "handlers ran\n"
