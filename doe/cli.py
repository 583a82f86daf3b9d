"""The ``peen-doe`` command. Each subcommand is one ``_add_<name>(subparsers)`` function that
registers its parser and a thin handler (parse, call, print); list it in ``SUBCOMMANDS``.

Bad input of any kind (a command line, a file, a field) is one line on stderr, ``error: ...``,
and exit status 2: the loaders raise :class:`solver.inputs.InputError` and ``main`` prints it.
The project's warnings (likely unit slips) are one line each, ``warning: ...``, as they come.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import dataclasses
import importlib
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NoReturn

from solver.inputs import InputError, InputWarning


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is one line like every other error (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def _number(convert: Callable[[str], float], allowed: Callable[[float], bool],
            what: str) -> Callable[[str], float]:
    """An argparse type: ``convert(text)`` if it parses and is ``allowed``, else 'must be what'."""

    def parse(text: str) -> float:
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not allowed(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    return parse


_positive_int = _number(int, lambda v: v >= 1, "an integer >= 1")
_level = _number(float, lambda v: 0 < v < 1, "a number between 0 and 1")


def _folder(text: str) -> Path:
    """An output folder: it may not exist yet, but it must not be (or sit in) a file."""
    path = Path(text)
    for ancestor in (path, *path.parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                raise argparse.ArgumentTypeError(f"{str(ancestor)!r} is a file, not a folder")
            break
    return path


def _load_model(spec: str) -> Callable:
    """``module:name`` -> the model callable it names."""
    module, _, name = spec.partition(":")
    if not module or not name:
        raise argparse.ArgumentTypeError(f"--model must be module:name, got {spec!r}")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as error:
        raise argparse.ArgumentTypeError(f"--model {spec!r}: {error}") from None


def _add_model_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=_load_model, metavar="MODULE:NAME",
                        help="a model callable instead of solver.simulate (e.g. for tests)")


def _add_run(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="run a study (design of experiments) into results/<name>/study.nc",
        description="Run every run of a study file not stored yet; a killed or edited study "
                    "resumes where it stopped when the same command runs again.")
    parser.add_argument("study", type=Path, help="the study YAML file")
    parser.add_argument("--workers", type=_positive_int, default=2,
                        help="worker processes (1: in this process); default 2")
    parser.add_argument("--executor", choices=("process", "dask", "dask-local"),
                        default="process", help="process pool (default), a Dask cluster at "
                        "--scheduler, or a local Dask cluster of --workers workers")
    parser.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786")
    parser.add_argument("--out", type=_folder, default=Path("results"),
                        help="results folder (default: results); the study goes in <out>/<name>")
    parser.add_argument("--no-report", action="store_true", help="skip the report at the end")
    parser.add_argument("--retry-failed", action="store_true",
                        help="rerun the runs stored as failed")
    parser.add_argument("--progress", choices=("bar", "lines", "off"),
                        help="default: a bar on a terminal, plain lines otherwise")
    _add_model_option(parser)
    parser.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from doe.runner import part_folder, run_study_parts, summary
    from doe.study import load_study

    start = time.perf_counter()
    study = load_study(args.study)
    folder = args.out / study.name
    try:
        datasets = run_study_parts(study, workers=args.workers, executor=args.executor,
                                   scheduler=args.scheduler, out_dir=args.out, model=args.model,
                                   progress=args.progress, retry_failed=args.retry_failed)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished runs are saved under {folder / 'runs'}; "
              "run the same command again to resume", file=sys.stderr)
        return 130
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if not args.no_report:
        try:
            from doe.report import write_report
        except ImportError:
            pass
        else:
            from doe.runner import Step

            with Step("drawing report", args.progress):  # seconds of figures: say so
                path = write_report(folder, *datasets)  # the main part, then the Sobol one
            print(f"report: {path}")
    for part, ds in zip(study.parts, datasets, strict=True):
        print(summary(ds, None, part_folder(study, part, args.out)))
    print(f"wall time {time.perf_counter() - start:.1f} s")
    return 0


def _add_report(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "report", help="write results/<name>/report.html (figures embedded, PNGs beside it)",
        description="Analyse a study's dataset (main effects, variance shares, interactions, "
                    "Sobol or Morris indices) into a self-contained HTML report.")
    parser.add_argument("study_dir", type=Path, help="the study's results folder, e.g. "
                        "results/table2 (holding study.nc)")
    parser.set_defaults(handler=_report)


def _report(args: argparse.Namespace) -> int:
    from doe.report import write_report

    path = write_report(args.study_dir)
    print(f"report: {path} (figures in {path.parent / 'figures'})")
    return 0


def _add_simulate(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate", help="run one scene; write its figures (paper Figs. 2-5) and metrics.json",
        description="Simulate one scene file and write air_velocity.png, trajectories.png, "
                    "collisions.png, plate_impacts.png and metrics.json to <out>/<scene stem>/.")
    parser.add_argument("scene", type=Path, help="the scene YAML file (a 'scene:' section)")
    parser.add_argument("--out", type=_folder, default=Path("results"),
                        help="results folder (default: results); files go in <out>/<stem>")
    parser.set_defaults(handler=_simulate)


def _simulate(args: argparse.Namespace) -> int:
    import json

    from solver import load_scene, simulate
    from solver.figures import write_scene_figures

    scene = load_scene(args.scene)  # its warnings print now, before the run
    result = simulate(scene)
    shown = set(scene.warnings)
    print(dataclasses.replace(result, warnings=[w for w in result.warnings if w not in shown])
          .summary())
    folder = args.out / args.scene.stem
    figures = write_scene_figures(result, folder)
    metrics = {"status": result.status, "message": result.message, "metrics": result.metrics,
               "warnings": result.warnings, "scene": result.scene.source}
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float) + "\n")
    print(f"wrote {folder}/: " + ", ".join(p.name for p in figures.values()) + ", metrics.json")
    return 0


def _add_bench(subparsers: argparse._SubParsersAction) -> None:
    from doe.bench import DEFAULT_PARTS, OPT_IN, PARTS

    parser = subparsers.add_parser(
        "bench", help="measure speed (medians of repeated runs): scenes, scaling, switches, "
                      "studies, JIT warm-up, the solve_ivp baseline; results/bench/",
        description="Benchmarks of the solver and the study runner, medians of repeated runs "
                    "interleaved in one invocation. Writes <out>/<part>.md (+ csv, plots) and "
                    "<out>/summary.md (the latest of every part) and prints each part. "
                    f"Default parts: {', '.join(DEFAULT_PARTS)}; opt-in: "
                    f"{', '.join(OPT_IN)} (search, large and sobol: minutes each; against: with "
                    "--against; profile: minutes, with Linux perf).")
    parser.add_argument("--only", action="append", choices=PARTS, metavar="PART",
                        help=f"run only this part (repeatable): {', '.join(PARTS)}")
    parser.add_argument("--quick", action="store_true",
                        help="fewer repeats and smaller sizes (a smoke run, not for the README)")
    parser.add_argument("--repeats", type=_positive_int,
                        help="runs per median (default: per part)")
    parser.add_argument("--out", type=_folder, default=Path("results") / "bench",
                        help="output folder (default: results/bench)")
    parser.add_argument("--against", type=Path, metavar="PATH",
                        help="another checkout (an earlier commit, say): part 'against' runs the "
                             "reference scenes by both, one process each at once, one per core")
    parser.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    from doe.bench import run_bench

    if args.against is not None and not (args.against / "solver" / "__init__.py").is_file():
        raise InputError(f"--against {args.against}: not a peen-doe checkout (no "
                         "solver/__init__.py in it)")
    path = run_bench(args.only, args.out, quick=args.quick, repeats=args.repeats,
                     against=args.against)
    print(f"written: {path} (and one .md/.csv per part beside it)")
    return 0


def _add_verify(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "verify", help="error against run time of the solver's defaults, and its stability "
                       "(results/verify/)",
        description="convergence: every numerical knob's error against its run time (time "
                    "step and integrator against solve_ivp and a finer run, flow table and "
                    "series terms, rebound threshold, shots per run), as tables, work-precision "
                    "plots and convergence.md. stability: Table 2's corners and extreme scenes, "
                    "each pass/fail with the invariant that failed, in stability.md. paper: "
                    "the one-at-a-time sweeps, the L25 and the reference scene's replicates, "
                    "and the verdict on each of the paper's section-4 claims, in paper.md.")
    parser.add_argument("what", choices=["convergence", "stability", "paper"])
    parser.add_argument("--out", type=_folder, default=Path("results") / "verify")
    parser.add_argument("--repeats", type=_positive_int, default=5,
                        help="runs per median (default 5)")
    parser.add_argument("--workers", type=_positive_int, default=2,
                        help="processes for the references, the study and the matrix (default 2)")
    parser.add_argument("--quick", action="store_true",
                        help="fewer points (convergence), the CI subset (stability), or 2 "
                             "replicates a point (paper)")
    parser.set_defaults(handler=_verify)


def _verify(args: argparse.Namespace) -> int:
    from doe import verify

    start = time.perf_counter()
    beside = "csv/json" if args.what == "paper" else "csv/png"
    if args.what == "paper":
        from doe.verify_paper import write_paper

        path = write_paper(args.out, args.workers, args.quick)
        print(path.read_text())
    elif args.what == "convergence":
        path = verify.write_convergence(args.out, args.repeats, args.workers, args.quick)
        print(path.read_text())
    else:
        names = verify.CI_SUBSET if args.quick else None
        path = verify.write_stability(args.out, args.workers, names)
        import pandas as pd

        table = pd.read_csv(path.with_suffix(".csv"))
        for row in table.itertuples(index=False):
            print(f"{'pass' if row.passed else 'FAIL'}  {row.scene}"
                  + ("" if row.passed else f"  [{row.failed}] {row.details}"))
        print(f"{int(table.passed.sum())} of {len(table)} scenes pass")
    print(f"written: {path} and the {beside} beside it ({time.perf_counter() - start:.0f} s)")
    return 0


def _add_almen(subparsers: argparse._SubParsersAction) -> None:
    from doe.almen import MODELS

    parser = subparsers.add_parser(
        "almen", help="Almen intensity from strips (a saturation curve CSV): T, h(T), "
                      "intervals, plot; results/almen/<stem>/",
        description="Fit saturation curves to Almen strips (CSV: an exposure column and "
                    "arc_height_in, arc_height_mm or arc_height_thou) and find the saturation "
                    "point T (doubling the exposure raises the arc height by 10 %, SAE J443) "
                    "and the intensity h(T). Writes saturation_curve.png, almen.json and "
                    "almen.txt to <out>/<csv stem>/.")
    parser.add_argument("strips", type=Path, help="the CSV file of strips")
    parser.add_argument("--model", choices=("all", *MODELS), default="all",
                        help="the curve form (default: all; exp2 is the 2-parameter "
                             "exponential a(1-exp(-bt)))")
    parser.add_argument("--level", type=_level, default=0.95,
                        help="confidence level of the intervals (default 0.95)")
    parser.add_argument("--out", type=_folder, default=Path("results") / "almen",
                        help="output folder (default: results/almen); files go in <out>/<stem>")
    parser.set_defaults(handler=_almen)


def _almen(args: argparse.Namespace) -> int:
    from doe import almen

    strips = almen.read_strips(args.strips)
    if args.model == "all":
        fits = almen.fit_all(strips.times, strips.heights, strips.unit, args.level)
    else:
        fits = {args.model: almen.fit(strips.times, strips.heights, args.model, strips.unit,
                                      args.level)}
    print(almen.summary_text(fits, strips.exposure))
    written = almen.write_almen(fits, args.out / args.strips.stem, args.strips.name,
                                strips.exposure)
    _print_written(written)
    return 0


def _print_written(written: dict[str, Path]) -> None:
    """One line: the folder the files went to, and their names."""
    folder = next(iter(written.values())).parent
    print(f"wrote {folder}/: " + ", ".join(p.name for p in written.values()))


def _add_calibrate(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="fit scene parameters (e.g. exit velocity, restitution) to measured "
                          "metrics, with intervals; results/<name>/",
        description="Fit the parameters of a calibration file (scene paths with bounds) to its "
                    "measurements (a metric's measured value, with its std if known, under "
                    "stated conditions) by weighted least squares on the solver, each "
                    "measurement simulated with the same seeds at every trial. Writes "
                    "parameters.csv, measurements.csv, calibration.json and calibration.png "
                    "to <out>/<name>/.")
    parser.add_argument("calibration", type=Path, help="the calibration YAML file")
    parser.add_argument("--out", type=_folder, default=Path("results"),
                        help="results folder (default: results); files go in <out>/<name>")
    _add_model_option(parser)
    parser.set_defaults(handler=_calibrate)


def _calibrate(args: argparse.Namespace) -> int:
    from doe import calibrate

    calibration = calibrate.load_calibration(args.calibration)
    fits = calibrate.calibrate(calibration, args.model, echo=print)
    for fit in fits:
        for note in fit.notes:
            print(f"note: {note}")
    written = calibrate.write_calibration(calibration, fits, args.out / calibration.name)
    _print_written(written)
    return 0


def _add_plan(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plan", help="settings that meet metric targets at the least (or most) of an objective, "
                     "verified by runs; results/<name>/plan.json and report.html",
        description="Run a plan file's design (or reuse an existing study's runs), fit a "
                    "surrogate of each target metric, propose the settings that meet the "
                    "targets at the best objective, run them with replicates, and where the "
                    "runs miss a target add runs where the surrogate is least sure and repeat, "
                    "within the plan's budget of runs. A killed plan resumes (run store). Exit "
                    "status 1 when the budget is spent before the targets are met.")
    parser.add_argument("plan", type=Path, help="the plan YAML file (a 'plan:' section)")
    parser.add_argument("--workers", type=_positive_int, default=2,
                        help="worker processes (1: in this process); default 2")
    parser.add_argument("--executor", choices=("process", "dask", "dask-local"),
                        default="process", help="as for peen-doe run")
    parser.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786")
    parser.add_argument("--out", type=_folder, default=Path("results"),
                        help="results folder (default: results); the plan goes in <out>/<name>")
    parser.add_argument("--progress", choices=("bar", "lines", "off"), default="off",
                        help="the runs' progress (default: off; each iteration prints a line)")
    _add_model_option(parser)
    parser.set_defaults(handler=_plan)


def _plan(args: argparse.Namespace) -> int:
    from doe import planner

    start = time.perf_counter()
    planned = planner.load_plan(args.plan)
    folder = args.out / planned.name
    try:
        result = planner.run_plan(planned, args.out, workers=args.workers,
                                  executor=args.executor, scheduler=args.scheduler,
                                  model=args.model, progress=args.progress)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished runs are saved under {folder}; run the same command "
              "again to resume", file=sys.stderr)
        return 130
    written = planner.write_plan(result, folder)
    print(planner.summary(result))
    print(f"wrote {written['json']} and {written['page']} "
          f"({time.perf_counter() - start:.0f} s)")
    return 0 if result["status"] == "met" else 1


SUBCOMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_simulate, _add_run, _add_report, _add_bench,
    _add_verify, _add_almen, _add_calibrate, _add_plan)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="peen-doe", description="Peen-forming shot jet: scenes, studies and reports.")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(subparsers)
    return parser


@contextlib.contextmanager
def _warnings_as_lines() -> Iterator[None]:
    """The project's warnings as ``warning: <message>`` on stderr, each at once (not Python's
    two-line form naming a source line); others as Python shows them."""
    with warnings.catch_warnings():
        show = warnings.showwarning

        def one_line(message: Warning | str, category: type[Warning], filename: str,
                     lineno: int, file: object = None, line: str | None = None) -> None:
            if issubclass(category, InputWarning):
                print(f"warning: {message}", file=sys.stderr, flush=True)
            else:
                show(message, category, filename, lineno, file, line)

        warnings.showwarning = one_line
        yield


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with _warnings_as_lines():
        try:
            return args.handler(args)
        except InputError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2


def entry() -> None:
    """The console script: main(), then exit without the interpreter's teardown, which spends
    1.3-1.9 s freeing the main job's objects one by one (the OS frees them at once). The exit
    handlers still run, and the output is flushed."""
    code = main() or 0
    atexit._run_exitfuncs()  # (CPython's: what a normal exit runs before the teardown)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
