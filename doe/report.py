"""The study report: one self-contained HTML page (figures embedded), its figures as PNG, and
its two answers as tables (``main_effects.csv``, ``sobol_indices.csv``).

``write_report(study_dir)`` reads ``study_dir/study.nc``, the sensitivity part's
``study_dir/sobol/study.nc`` when the study has one, the base scene's pictures under
``study_dir/base/`` and, for a study over a path, the footprints its chosen runs' records keep
(doe/panels.py); it never re-runs a scene. The page leads with one sentence per headline
metric (the factors that matter, ranked, with direction and size in physical terms), then the
evidence: design and runs, base scene, panel coverage, main effects, Sobol indices, variance
shares, interactions, Morris screening, response distributions (the paper's Figs. 6-10),
provenance.
A section whose analysis does not apply to the study is left out, not printed empty.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402
import xarray as xr  # noqa: E402

from doe import analysis, labels, panels, surrogate  # noqa: E402
from doe.designs import RESPONSE_SURFACE, SAMPLING  # noqa: E402
from doe.study import SENSITIVITY_NAME  # noqa: E402

FIGURE_DIR = "figures"
REPORT_NAME = "report.html"
MAIN_EFFECTS_CSV, SOBOL_CSV = "main_effects.csv", "sobol_indices.csv"
DPI = 100
VERDICT_COLOURS = {analysis.MATTERS: "#1f5fa8", analysis.SMALL: "#a0a0a0",
                   analysis.BELOW_NOISE: "#a0a0a0", analysis.ALIASED: "#d9822b"}
NEGLIGIBLE_INDEX = 0.01  # total Sobol indices below this are called negligible in the headline
P_FLOOR = 1e-16  # below this a double's p-value is rounding: written "< 1e-16"
# A run this many times slower than the median run carried the JIT's compile (or its cache load)
COMPILE_FACTOR = 20
# Histograms of the response distributions, in this order (the paper's Figs. 6-10)
DISTRIBUTIONS = ("impact_x", "impact_velocity", "collision_z")
# Plain numbers on log axes (0.1, 1, 300), not powers of ten: a reader compares them to a table
PLAIN = matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}")


@dataclass
class Analysis:
    """Everything the sections read, computed once."""

    ds: xr.Dataset
    metrics: list[str]
    sobol_ds: xr.Dataset | None  # the Saltelli sample: the sensitivity part, or the study itself
    scales: dict[str, str]
    effects: pd.DataFrame | None  # effects_on_scale's two tables (None: design without levels)
    ranges: pd.DataFrame | None
    sobol: pd.DataFrame  # sobol_table (empty without a Saltelli sample)
    shares: dict[str, pd.DataFrame] | None  # anova_on_scales (None: the design has no ANOVA)
    # response-surface designs: metric -> its surrogates, best Q^2 first (doe/surrogate.py)
    surrogates: dict[str, list[surrogate.Surrogate]] | None = None
    surrogate_sobol: pd.DataFrame | None = None  # Sobol indices of each best surrogate


def write_report(study_dir: str | Path, ds: xr.Dataset | None = None,
                 sobol_ds: xr.Dataset | None = None) -> Path:
    """Write ``study_dir/report.html``, ``figures/*.png`` and the two CSV tables; the HTML."""
    study_dir = Path(study_dir)
    ds = load_study(study_dir) if ds is None else ds
    if study_dir.is_file():  # given the study.nc itself: the report goes beside it
        study_dir = study_dir.parent
    if sobol_ds is None and (study_dir / SENSITIVITY_NAME / "study.nc").is_file():
        sobol_ds = load_study(study_dir / SENSITIVITY_NAME)
    figures = study_dir / FIGURE_DIR
    figures.mkdir(parents=True, exist_ok=True)
    sns.set_theme(style="whitegrid", context="notebook")
    page = Page(figures)
    result = analyse(ds, sobol_ds)
    write_tables(study_dir, result)
    sections: list[tuple[str, Callable[[], str]]] = [
        ("At a glance", lambda: _glance(result)),
        ("Design and runs", lambda: _design_and_runs(result)),
        ("Base scene", lambda: _base_scene(study_dir)),
        ("Panel coverage", lambda: _panel_coverage(result, study_dir, page)),
        ("Main effects", lambda: _main_effects(result, page)),
        ("Response surface", lambda: _response_surface(result, page)),
        ("Sobol indices", lambda: _sobol(result, page)),
        ("Variance shares", lambda: _variance_shares(result, page)),
        ("Interactions", lambda: _interactions(result, page)),
        ("Morris screening", lambda: _morris(result, page)),
        ("Response distributions", lambda: _distributions(result, page)),
        ("Provenance", lambda: _provenance(ds)),
    ]
    built = [(title, body) for title, body in _build(sections, BESIDE) if body]
    body = "".join(f'<section id="{_slug(title)}"><h2>{title}</h2>{text}</section>'
                   for title, text in built)
    out = study_dir / REPORT_NAME
    out.write_text(_html_page(ds.attrs.get("name", study_dir.name), [t for t, _ in built], body),
                   encoding="utf-8")
    plt.close("all")
    return out


def load_study(study_dir: Path) -> xr.Dataset:
    import doe

    return doe.load(study_dir)


def analyse(ds: xr.Dataset, sobol_ds: xr.Dataset | None = None) -> Analysis:
    metrics = analysis.metric_names(ds)
    kind = analysis.design_type(ds)
    if sobol_ds is None and kind == "sobol":
        sobol_ds = ds
    scales = analysis.metric_scales(ds, metrics)
    effects = ranges = surrogates = on_surrogates = None
    if kind not in SAMPLING:  # the level means of other designs are no main effects
        effects, ranges = analysis.effects_on_scale(ds, scales)
    if kind in RESPONSE_SURFACE:
        surrogates = {m: fits for m, scale in scales.items()
                      if (fits := surrogate.fit_kinds(ds, m, scale))}
        trusted = [fits[0] for fits in surrogates.values()
                   if fits[0].q2 >= surrogate.TRUSTED_Q2]
        if trusted:
            on_surrogates = pd.concat([surrogate.sobol_indices(s) for s in trusted],
                                      ignore_index=True)
    sobol = (surrogate.headline_sobol(sobol_ds, scales) if sobol_ds is not None
             else pd.DataFrame(columns=surrogate.SOBOL_COLUMNS))
    try:
        shares = analysis.anova_on_scales(ds, scales)
    except analysis.NotApplicable:
        shares = None
    return Analysis(ds, metrics, sobol_ds, scales, effects, ranges, sobol, shares, surrogates,
                    on_surrogates)


def _shares(result: Analysis) -> dict[str, pd.DataFrame]:
    """The ANOVA tables, for a section that needs them (NotApplicable leaves it out)."""
    if result.shares is None:
        raise analysis.NotApplicable(f"no variance shares for a {analysis.design_type(result.ds)}"
                                     " design")
    return result.shares


def write_tables(study_dir: Path, result: Analysis) -> None:
    """The two answers as tables a user loads with pandas (columns documented in the README)."""
    if result.effects is not None:
        columns = ["metric", "factor", "level", "mean", "ci_low", "ci_high", "scale", "units"]
        result.effects[columns].to_csv(study_dir / MAIN_EFFECTS_CSV, index=False)
    if len(result.sobol):
        result.sobol.to_csv(study_dir / SOBOL_CSV, index=False)


# ---------------------------------------------------------------------------------------------
# Page plumbing


class Page:
    """Saves figures as PNG beside the report and returns them as embedded <img> tags."""

    def __init__(self, figures: Path):
        self.figures = figures

    def figure(self, fig: plt.Figure, name: str, caption: str) -> str:
        path = self.figures / f"{name}.png"
        # each figure lays itself out; bbox_inches="tight" would draw it twice (half the time)
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        return _img(path.read_bytes(), caption)


def _img(png: bytes, caption: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _slug(title: str) -> str:
    return title.lower().replace(" ", "-")


def _note(text: str) -> str:
    return f'<p class="note">{html.escape(text)}</p>'


def _table(frame: pd.DataFrame) -> str:
    return frame.to_html(index=False, classes="data", border=0, na_rep="",
                         float_format=lambda v: f"{v + 0.0:.4g}")  # (+ 0.0: -0 reads 0)


def _html_page(name: str, titles: list[str], body: str, kind: str = "Study") -> str:
    toc = "".join(f'<a href="#{_slug(t)}">{t}</a>' for t in titles)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>peen-doe report: {html.escape(name)}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1400px; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.45; }}
nav a {{ margin-right: 1em; font-size: 0.9em; }}
h2 {{ border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }}
img {{ max-width: 100%; }}
figure {{ margin: 1em 0; }} figcaption {{ color: #555; font-size: 0.9em; }}
table.data {{ border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }}
table.data th, table.data td {{ padding: 0.2em 0.6em; border-bottom: 1px solid #eee;
                               text-align: right; }}
ul.glance li {{ margin: 0.4em 0; font-size: 1.05em; }}
p.note {{ color: #666; font-style: italic; }}
pre {{ background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.8em; }}
</style></head><body>
<h1>{kind} {html.escape(name)}</h1><nav>{toc}</nav>{body}
</body></html>
"""


# Sections drawn in a forked process while this one draws the others: the report is the main
# job's last serial step, with one core idle, and these take about half of its drawing
BESIDE = ("Main effects",)


def _build(sections: list[tuple[str, Callable[[], str]]],
           beside: tuple[str, ...] = ()) -> list[tuple[str, str]]:
    """Each section's (title, HTML), in order; those titled in ``beside`` drawn in a forked
    child at the same time, on Linux with no other thread running (a fork copies none of
    them, nor the locks they hold; macOS: fork is unsafe with its system libraries).
    Elsewhere, or if the child fails, all of them here."""
    import multiprocessing
    import sys
    import threading

    away = [(t, b) for t, b in sections if t in beside]
    if not away or sys.platform != "linux" or threading.active_count() != 1:
        return [(title, _try(build)) for title, build in sections]
    context = multiprocessing.get_context("fork")
    receive, send = context.Pipe(duplex=False)
    child = context.Process(target=_build_into, args=(away, send), daemon=True)
    child.start()
    send.close()
    here = {title: _try(build) for title, build in sections if title not in beside}
    try:
        there = dict(receive.recv())
    except EOFError:  # the child died: draw its sections here
        there = {title: _try(build) for title, build in away}
    child.join()
    return [(title, here[title] if title in here else there[title]) for title, _ in sections]


def _build_into(sections: list[tuple[str, Callable[[], str]]], send) -> None:
    """The forked child's part: its sections' HTML through the pipe, then exit (a section
    that raises sends nothing, and the parent draws them all itself)."""
    try:
        send.send([(title, _try(build)) for title, build in sections])
    finally:
        send.close()


def _try(build: Callable[[], str]) -> str:
    """A section whose analysis does not apply to this study is left out ("")."""
    try:
        return build()
    except analysis.NotApplicable:
        return ""


# ---------------------------------------------------------------------------------------------
# Words: labels, numbers, sizes


def _label(result: Analysis, metric: str) -> str:
    return labels.metric_label(result.ds, metric)


def _factor(ds: xr.Dataset, factor: str) -> str:
    spec = analysis.factor_specs(ds)[factor]
    return labels.factor_label(spec.get("path", factor), factor, spec.get("units", ""))


def _number(value: float) -> str:
    return f"{value:.3g}"


def _level(value: float) -> str:
    return f"{value:g}"


def _fold(ratio: float) -> str:
    """Two significant figures, written out: 250, 44, 5.6."""
    return f"{float(f'{ratio:.2g}'):g}"


def _p_value(p: float) -> str:
    return "" if not np.isfinite(p) else f"< {P_FLOOR:g}" if p < P_FLOOR else f"{p:.2g}"


def _size(row: pd.Series, unit: str) -> str:
    """How the metric moves across the factor, in physical terms: "rises about 250-fold from
    d = 0.5 to 3.35 mm", "falls by 12 % from C_R = 0.1 to 0.9"."""
    low, high = row["level_of_min"], row["level_of_max"]
    factor_unit = "" if row["factor_units"] in ("", "1") else f" {row['factor_units']}"
    rises = high > low
    start, end = (low, high) if rises else (high, low)
    span = f"from {row['factor']} = {_level(start)} to {_level(end)}{factor_unit}"
    verb = "rises" if rises else "falls"
    if row["direction"] == "non-monotonic":
        verb, span = "varies", (f"across {row['factor']} (highest at {_level(high)}"
                                f"{factor_unit})")
    if row["scale"] == analysis.LOG:
        ratio = 10.0 ** row["range"]
        amount = f"about {_fold(ratio)}-fold" if ratio >= 2 else f"by {ratio - 1:.0%}"
    else:
        amount = f"by {_number(row['range'])} {unit} ({row['relative']:.0%} of the mean)"
    return f"{verb} {amount} {span}"


# ---------------------------------------------------------------------------------------------
# At a glance: what matters, in words


def headline_sentences(result: Analysis) -> list[str]:
    """One sentence per headline metric: the factors that matter, ranked by their share of the
    variance (ANOVA on the metric's scale, else the size of the effect), each with its direction
    and size and its total Sobol index when there is one; then the rest, by verdict."""
    if result.surrogates:
        return _surrogate_sentences(result)
    if result.ranges is None:
        return _sobol_sentences(result) if len(result.sobol) else _morris_sentences(result)
    shares = _main_shares(result)
    sobol = result.sobol.set_index(["metric", "factor"]) if len(result.sobol) else None
    sentences = []
    for metric in result.metrics:
        rows = result.ranges[result.ranges["metric"] == metric].copy()
        rows["rank"] = [shares.get((metric, f), r) for f, r in zip(rows["factor"],
                                                                    rows["relative"],
                                                                    strict=True)]
        rows = rows.sort_values("rank", ascending=False)
        unit = labels.metric_units(result.ds, metric)
        loud = rows[rows["verdict"] == analysis.MATTERS]
        parts = []
        for _, row in loud.iterrows():
            index = ""
            if sobol is not None and (metric, row["factor"]) in sobol.index:
                st = sobol.loc[(metric, row["factor"])]
                index = f" (ST {st['ST']:.2f})"
            parts.append(_size(row, unit) + index)
        lead = "; ".join(parts) if parts else "no factor matters"
        if sobol is not None:
            rows["verdict"] = [_sobol_verdict(sobol, metric, f, v)
                               for f, v in zip(rows["factor"], rows["verdict"], strict=True)]
        rest = [f"{', '.join(_with_index(sobol, metric, group['factor']))}: {verdict}"
                for verdict, group in
                rows[rows["verdict"] != analysis.MATTERS].groupby("verdict", sort=False)]
        scale = " (log scale)" if result.scales[metric] == analysis.LOG else ""
        tail = f"; {'; '.join(rest)}" if rest else ""
        noise = result.sobol.loc[result.sobol["metric"] == metric, "noise_floor"]
        if len(noise) and noise.iloc[0] >= NEGLIGIBLE_INDEX:
            tail += (f"; replicate noise is {noise.iloc[0]:.2f} of the Sobol sample's variance "
                     "(an ST below it is noise)")
        sentences.append(f"{_label(result, metric)}{scale}: {lead}{tail}.")
    return sentences


AT_NOISE = ("indistinguishable from replicate noise (or zero), interactions included (ST "
            "within the noise share)")


def st_within_noise(st, conf, noise_share):
    """Whether a total index is indistinguishable from the replicate noise's share, which every
    ST carries (from zero where the study has no replicates to measure it: NaN)."""
    return st - conf <= np.maximum(np.nan_to_num(noise_share, nan=0.0), 0.0)


def _sobol_verdict(sobol: pd.DataFrame, metric: str, factor: str, verdict: str) -> str:
    """The orthogonal array's "not separable from interactions", settled by the Saltelli part
    where it can be: every total index carries the replicate noise's share, so an ST within it
    is noise, and an ST (with its interval) under 5 % of the variance is small, interactions
    and all; otherwise the verdict stands."""
    if verdict != analysis.ALIASED or (metric, factor) not in sobol.index:
        return verdict
    row = sobol.loc[(metric, factor)]
    # a surrogate's ST is the mean response's: no noise in it to be within
    if row["estimate"] == "direct" and st_within_noise(row["ST"], row["ST_conf"],
                                                       row["noise_floor"]):
        return AT_NOISE
    if row["ST"] + row["ST_conf"] < analysis.PRACTICAL:
        return analysis.SMALL  # (the ST beside it says: interactions included)
    return verdict


def _with_index(sobol: pd.DataFrame | None, metric: str, factors: pd.Series) -> list[str]:
    """Factors with their total Sobol index, which the Saltelli sample separates from the
    interactions an orthogonal array aliases with them."""
    if sobol is None:
        return list(factors)
    return [f"{f} (ST {sobol.loc[(metric, f), 'ST']:.2f})" if (metric, f) in sobol.index else f
            for f in factors]


def _main_shares(result: Analysis) -> dict[tuple[str, str], float]:
    """(metric, factor) -> ANOVA share on the metric's scale; empty where ANOVA does not apply."""
    out = {}
    for metric, table in (result.shares or {}).items():
        out.update({(metric, s): v for s, v in zip(table["source"], table["share"],
                                                   strict=True)})
    return out


def _sobol_sentences(result: Analysis) -> list[str]:
    out = []
    for metric, group in result.sobol.groupby("metric", sort=False):
        group = group.sort_values("ST", ascending=False)
        zero = st_within_noise(group["ST"], group["ST_conf"], group["noise_floor"])
        small = ~zero & (group["ST"] < NEGLIGIBLE_INDEX)
        loud = [f"{f} {v:.2f} ± {c:.2f}" for f, v, c in
                group.loc[~zero & ~small, ["factor", "ST", "ST_conf"]].values]
        lead = f"total Sobol index {loud[0]}" if loud else "no factor's index is above zero"
        rest = f", then {', '.join(loud[1:])}" if len(loud) > 1 else ""
        tail = (f"; {', '.join(group.loc[small, 'factor'])} below {NEGLIGIBLE_INDEX}"
                if small.any() else "")
        tail += (f"; {', '.join(group.loc[zero, 'factor'])} indistinguishable from zero "
                 "(or from replicate noise)" if zero.any() else "")
        out.append(f"{_label(result, metric)}: {lead}{rest}{tail}.")
    return out


def _morris_sentences(result: Analysis) -> list[str]:
    mi = analysis.morris_indices(result.ds, result.metrics)
    out = []
    for metric, group in mi.groupby("metric", sort=False):
        group = group.sort_values("mu_star", ascending=False)
        within = group["mu_star"] <= group["mu_star_conf"]
        unit = labels.metric_units(result.ds, metric)
        loud = [f"{f} mu* {m:.3g} {unit}" for f, m in
                group.loc[~within, ["factor", "mu_star"]].values]
        lead = loud[0] if loud else "no factor's mu* stands above its interval"
        rest = f", then {', '.join(loud[1:])}" if len(loud) > 1 else ""
        tail = (f"; {', '.join(group.loc[within, 'factor'])} within their bootstrap interval "
                "of zero" if within.any() else "")
        out.append(f"{_label(result, metric)}: {lead}{rest}{tail}.")
    return out


def _glance(result: Analysis) -> str:
    items = "".join(f"<li>{html.escape(s)}</li>" for s in headline_sentences(result))
    notes = []
    resolved, reason = analysis.interactions_resolved(result.ds)
    if result.ranges is not None and not resolved:
        notes.append(f"What this design cannot resolve: {reason}; an effect marked "
                     f"\"{analysis.ALIASED}\" may be such an interaction, not the factor"
                     + (" (the Sobol indices' ST - S1 measures the interactions)."
                        if len(result.sobol) else "."))
    if result.ranges is not None:
        notes.append(f"An effect \"{analysis.MATTERS}\" when its level means differ by at least "
                     f"{analysis.PRACTICAL:.0%} of the metric's mean (on a log scale, by a factor "
                     f"of {1 + analysis.PRACTICAL:g}) and stand out from replicate noise at 95 % "
                     "(studentized range); "
                     f"\"{analysis.SMALL}\": under "
                     f"{analysis.PRACTICAL:.0%}, whatever its cause.")
    if len(result.sobol):
        notes.append("ST: the factor's total Sobol index, the share of the variance over the "
                     "bounds it accounts for alone and in interactions (Sobol indices).")
    defined = [f"{labels.metric_name(result.ds, m)}: {labels.metric_definition(result.ds, m)}"
               for m in result.metrics
               if labels.metric_definition(result.ds, m) != labels.metric_name(result.ds, m)]
    if defined:
        notes.append("The metrics, per run: " + "; ".join(defined) + ".")
    return f'<ul class="glance">{items}</ul>' + "".join(f"<p>{html.escape(n)}</p>" for n in notes)


# ---------------------------------------------------------------------------------------------
# Design, runs, base scene, provenance


def run_summary(ds: xr.Dataset) -> dict[str, object]:
    """Counts by status and the runs' own times: a run COMPILE_FACTOR times slower than the
    median carried the JIT's compile (or the load of its cache), which is no run's cost."""
    status = pd.Series(ds["status"].values)
    wall = pd.Series(ds["wall_time_s"].values if "wall_time_s" in ds else [np.nan]).dropna()
    median = float(wall.median()) if len(wall) else np.nan
    compiling = wall > COMPILE_FACTOR * median
    return {
        "runs": int(ds.sizes["run"]),
        "design points": int(pd.Series(ds["point"].values).nunique()),
        "replicates": ds.attrs.get("replicates", ""),
        **{f"status {k}": int(v) for k, v in status.value_counts().items()},
        "time per run, median (ms)": round(1e3 * median, 2),
        "runs' own time, total (s)": round(float(wall[~compiling].sum()), 2),
        "runs that also compiled or loaded the kernel": int(compiling.sum()),
        "their time, mostly the JIT's (s)": round(float(wall[compiling].sum()), 2),
    }


def _design_and_runs(result: Analysis) -> str:
    parts = [_design_part(result.ds, "Main design")]
    if result.sobol_ds is not None and result.sobol_ds is not result.ds:
        parts.append(_design_part(result.sobol_ds, "Sensitivity part (Saltelli sample for the "
                                  f"Sobol indices, in {SENSITIVITY_NAME}/)"))
    outliers = analysis.outlying_runs(result.ds)
    if len(outliers):
        parts += [f"<p><b>Outlying replicates</b>: {len(outliers)} runs lie more than 20 robust "
                  "standard deviations from their own point's replicates. They are kept in the "
                  "analysis, where they inflate the replicate noise of their metric; check them "
                  "(a solver problem is likelier than noise):</p>",
                  _table(outliers.assign(metric=[_label(result, m) for m in outliers["metric"]]))]
    return "".join(parts)


def _design_part(ds: xr.Dataset, title: str) -> str:
    spec = analysis.design_spec(ds)
    study = json.loads(ds.attrs.get("study", "{}"))
    sampled = spec.get("type") in SAMPLING  # these draw from the bounds, not the levels
    factors = pd.DataFrame([
        {"factor": _factor(ds, name), "scene key": f.get("path", ""),
         "bounds" if sampled else "levels": ", ".join(
             f"{v:g}" for v in ((f.get("bounds") if sampled else f.get("levels")) or []))}
        for name, f in analysis.factor_specs(ds).items()
    ])
    summary = pd.DataFrame(list(run_summary(ds).items()), columns=["", "value"])
    design = html.escape(", ".join(f"{k}: {v}" for k, v in spec.items()))
    base = html.escape(json.dumps(study.get("base", {})))
    parts = [f"<h3>{html.escape(title)}</h3><p><b>Design</b>: {design}; <b>base scene</b>: "
             f"{base}</p>", _table(factors), _table(summary)]
    status = pd.Series(ds["status"].values)
    bad = status != "success"
    if bad.any():
        messages = pd.DataFrame({"status": status[bad].values,
                                 "message": np.asarray(ds["message"].values)[bad.values]})
        counted = messages.value_counts().rename("runs").reset_index()
        parts += ["<p><b>Runs that did not succeed</b> (failed runs are left out of the "
                  "analysis; max_time runs are kept):</p>", _table(counted)]
    else:
        parts.append("<p>Every run succeeded.</p>")
    return "".join(parts)


def _base_scene(study_dir: Path) -> str:
    pictures = sorted((study_dir / "base").glob("*.png"))
    return "".join(_img(p.read_bytes(), f"base scene: {p.stem.replace('_', ' ')}")
                   for p in pictures)


def _panel_coverage(result: Analysis, study_dir: Path, page: Page) -> str:
    """The panel maps at the corners of a study over a path (doe/panels.py)."""
    ds = result.ds
    factors = panels.path_factors(ds)
    if not factors or panels.PANEL_METRIC not in ds:
        raise analysis.NotApplicable("no path factor")
    shown = factors[: panels.CORNER_FACTORS]
    runs = panels.corner_runs(ds, shown)
    drawn = [panels.stored_panel(study_dir, ds, run) for run in runs]
    names = " and ".join(f"{f} [{ds[f].attrs.get('units', '')}]" for f in shown)
    caption = (f"Coverage of the panel at the corners of the design in {names}: each run's "
               f"stationary footprint swept along its raster (solver/raster.py), from its "
               f"record; dotted: the raster's lines, white: the 100 % and 200 % contours")
    table = pd.DataFrame({
        "point": ds["point"].values[runs], "replicate": ds["replicate"].values[runs],
        **{_factor(ds, f): ds[f].values[runs] for f in factors},
        "least coverage [%]": 100 * ds[panels.PANEL_METRIC].values[runs],
        "passes to 98 %": ds["panel_passes_98"].values[runs],
        "raster time [s]": ds["panel_time_s"].values[runs]})
    return (f"<p>{html.escape(panels.quickest_full_coverage(ds, factors))}</p>"
            + page.figure(panels.panels_figure(ds, runs, drawn, shown), "panel_coverage",
                          caption) + _table(table))


def _provenance(ds: xr.Dataset) -> str:
    rows = []
    for key, value in ds.attrs.items():
        if key in ("study", "factors", "design"):
            continue
        try:
            parsed = json.loads(value) if isinstance(value, str) else value
        except json.JSONDecodeError:
            parsed = value
        if isinstance(parsed, dict):
            rows += [(f"{key}.{k}", v) for k, v in parsed.items()]
        else:
            rows.append((key, parsed))
    table = pd.DataFrame(rows, columns=["attribute", "value"]).astype(str)
    study = ds.attrs.get("study", "{}")
    try:
        study = json.dumps(json.loads(study), indent=2)
    except json.JSONDecodeError:
        pass
    return (_table(table) + "<details><summary>Normalised study specification</summary>"
            f"<pre>{html.escape(study)}</pre></details>")


# ---------------------------------------------------------------------------------------------
# Main effects


def main_effects_figure(result: Analysis) -> plt.Figure:
    """Metrics as rows (each on its scale, log axes labelled in the metric's unit), factors as
    columns; each panel coloured by its verdict, which it also names."""
    effects, ranges = result.effects, result.ranges.set_index(["metric", "factor"])
    factors = analysis.factor_names(result.ds)
    fig, axes = plt.subplots(len(result.metrics), len(factors), squeeze=False, sharey="row",
                             figsize=(3.0 * len(factors) + 1, 2.5 * len(result.metrics)))
    for i, metric in enumerate(result.metrics):
        for j, factor in enumerate(factors):
            ax = axes[i, j]
            data = effects[(effects["metric"] == metric) & (effects["factor"] == factor)]
            verdict = ranges.loc[(metric, factor), "verdict"]
            colour = VERDICT_COLOURS[verdict]
            ax.fill_between(data["level"], data["ci_low"], data["ci_high"], color=colour,
                            alpha=0.25, lw=0)
            ax.errorbar(data["level"], data["mean"], marker="o", ms=4, color=colour, capsize=4,
                        elinewidth=1.5, ls="--" if verdict == analysis.ALIASED else "-",
                        yerr=[data["mean"] - data["ci_low"], data["ci_high"] - data["mean"]])
            ax.set_title(verdict, fontsize=9, color=colour, loc="right")
            if i == len(result.metrics) - 1:
                ax.set_xlabel(_factor(result.ds, factor))
        log = result.scales[metric] == analysis.LOG
        if log:
            _plain_log_axis(axes[i, 0])
        axes[i, 0].text(0, 1.2, _label(result, metric) + (", log scale" if log else ""),
                        fontsize=11, fontweight="bold", transform=axes[i, 0].transAxes)
        axes[i, 0].set_ylabel(labels.metric_units(result.ds, metric))
    fig.subplots_adjust(hspace=0.6, wspace=0.08, left=0.06, right=0.99, top=0.95, bottom=0.06)
    return fig


def _plain_log_axis(ax: plt.Axes) -> None:
    """A log y axis with plain numbers; one spanning less than a decade gets evenly spaced
    round ticks instead of the decades' (of which it would show one or none)."""
    ax.set_yscale("log")
    low, high = ax.get_ylim()
    if np.log10(high / low) < 1:
        ax.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(nbins=4))
    ax.yaxis.set_major_formatter(PLAIN)
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def _main_effects(result: Analysis, page: Page) -> str:
    if result.effects is None:
        return ""
    effects, ranges = result.effects, result.ranges
    half = (effects["ci_high"] - effects["ci_low"]) / 2 / effects["mean"].abs()
    logs = [labels.metric_name(result.ds, m) for m, s in result.scales.items()
            if s == analysis.LOG]
    caption = (f"Mean of each metric at each level of each factor, 95 % intervals (bars and band) "
               f"from the {effects['noise_source'].iloc[0]}: median half-width "
               f"{np.nanmedian(half):.1%} of the level mean, so most are within the markers. "
               + (f"Log scale (geometric means) for {', '.join(logs)}: the additive model fits "
                  "better there (see Variance shares). " if logs else "")
               + "Colour: the effect's verdict (blue matters, grey "
               "below replicate noise or too small to matter, orange dashed not separable from "
               "interactions).")
    shown = ranges.assign(
        metric=[_label(result, m) for m in ranges["metric"]],
        change=[_size(row, labels.metric_units(result.ds, row["metric"]))
                for _, row in ranges.iterrows()],
        size=[f"x{1 + v:.3g}" if scale == analysis.LOG else f"{v:.1%}"
              for v, scale in zip(ranges["relative"], ranges["scale"], strict=True)])
    table = shown[["metric", "factor", "scale", "change", "size", "verdict"]]
    return (page.figure(main_effects_figure(result), "main_effects", caption)
            + (_note("Continuous factors are grouped in quantile bins.")
               if effects["binned"].any() else "")
            + f"<p>Each effect's size and verdict (size: the level means' spread as a share of "
            f"the mean, or on a log scale their ratio; it matters from "
            f"{analysis.PRACTICAL:.0%}, a ratio of {1 + analysis.PRACTICAL:g}); the level "
            f"means are {MAIN_EFFECTS_CSV}.</p>"
            + _table(table))


# ---------------------------------------------------------------------------------------------
# Response surface: the surrogates of a central composite, Box-Behnken or Latin hypercube design


def _surrogate_sentences(result: Analysis) -> list[str]:
    """Per metric: its best surrogate's total Sobol indices, ranked; or that none predicts it."""
    out = []
    indices = result.surrogate_sobol if result.surrogate_sobol is not None else pd.DataFrame(
        columns=["metric"])
    for metric, fits in result.surrogates.items():
        group = indices[indices["metric"] == metric].sort_values("ST", ascending=False)
        if group.empty:
            out.append(f"{_label(result, metric)}: no surrogate predicts it (best Q^2 "
                       f"{fits[0].q2:.2f}, cross-validated, under {surrogate.TRUSTED_Q2}): "
                       "over this design it is noise, or beyond both surfaces.")
            continue
        loud = group["ST"] - group["ST_conf"] > NEGLIGIBLE_INDEX
        ranked = ", then ".join(f"{f} {v:.2f} ± {c:.2f}" for f, v, c in
                                group.loc[loud, ["factor", "ST", "ST_conf"]].values)
        quiet = ", ".join(group.loc[~loud, "factor"])
        best = result.surrogates[metric][0]
        scale = " (log scale)" if best.scale == analysis.LOG else ""
        out.append(f"{_label(result, metric)}{scale}: on its {best.kind} surrogate (Q^2 "
                   f"{best.q2:.2f}), total Sobol index {ranked or 'of no factor above zero'}"
                   + (f"; {quiet} below {NEGLIGIBLE_INDEX} (within the interval)"
                      if quiet and ranked else "") + ".")
    return out


def _response_surface(result: Analysis, page: Page) -> str:
    if not result.surrogates:
        return ""
    rows = []
    for metric, fits in result.surrogates.items():
        q2 = {s.kind: s.q2 for s in fits}
        rows.append({"metric": _label(result, metric), "scale": fits[0].scale,
                     **{f"Q^2 {kind}": q2.get(kind, np.nan) for kind in surrogate.KINDS},
                     "Q^2 ceiling (replicate noise)": fits[0].q2_ceiling,
                     "shown": fits[0].kind})
    best = [fits[0] for fits in result.surrogates.values()]
    caption = (f"Each metric's best surrogate: its {best[0].folds}-fold cross-validated "
               "prediction of each design point's mean (fitted without that point's fold) "
               "against the simulated mean, with the surrogate's 95 % interval of the mean; "
               "dashed: predicted = simulated.")
    figure = surrogate.predicted_figure(best, [_label(result, s.metric) for s in best])
    parts = [
        "<p>The design is not an orthogonal array: its level means would mix the factors, so "
        "in place of main effects each metric gets a quadratic response surface and a "
        "Gaussian process (doe/surrogate.py), judged by Q^2 (1 - PRESS / SS over the design "
        "points, by k-fold cross-validation; the ceiling is what the replicate noise of the "
        "point means leaves possible). Q^2 tests a surrogate at the design's own levels: with "
        "3 levels a factor (a faced central composite, Box-Behnken) it cannot show how the "
        "surface bends between them.</p>", _table(pd.DataFrame(rows)),
        page.figure(figure, "surrogate_predicted", caption),
    ]
    if result.surrogate_sobol is not None:
        parts += [
            f"<h3>Sobol indices on the surrogates</h3><p>SALib's Saltelli sample of "
            f"{surrogate.SOBOL_N} base samples evaluated on each best surrogate with Q^2 of "
            f"{surrogate.TRUSTED_Q2} or more; the intervals: for a quadratic, what its fit "
            "leaves uncertain and the sample's own error; for a Gaussian process, the sample's "
            "Monte Carlo error only (Q^2 says how far to trust the surrogate itself).</p>",
            _table(result.surrogate_sobol.drop(columns=["n_base"]).round(3))]
        constraints = analysis.design_spec(result.ds).get("constraints")
        if constraints:
            parts.append(_note(f"They are over the whole bounds, also where the design's "
                               f"constraints ({'; '.join(constraints)}) left no point: there "
                               "the surrogates extrapolate."))
    if len(result.sobol) and result.surrogate_sobol is not None:
        table = surrogate.sobol_agreement(result.surrogate_sobol, result.sobol)
        parts.append("<p>Against the direct Sobol study: " + html.escape("; ".join(
            surrogate.agreement_sentences(table))) + f" (agree: within the larger of "
            f"{surrogate.AGREEMENT} and the combined interval, plus the replicate noise share)."
            "</p>")
    quadratics = [s for fits in result.surrogates.values() for s in fits
                  if s.kind == surrogate.QUADRATIC]
    if quadratics:
        terms = pd.concat([s.coefficients().assign(metric=_label(result, s.metric))
                           for s in quadratics], ignore_index=True)
        parts.append("<details><summary>Quadratic coefficients (coded units: each factor from "
                     "-1 to 1 over its bounds), 95 % intervals</summary>"
                     + _table(terms[["metric", "term", "estimate", "ci_low", "ci_high",
                                     "p_value", "scale"]]) + "</details>")
    return "".join(parts)


# ---------------------------------------------------------------------------------------------
# Sobol indices


def sobol_figure(result: Analysis) -> plt.Figure:
    """S1 and ST per factor with their 95 % intervals (bars: the headline estimate, a
    quadratic surrogate's where it holds), the direct estimates' ST beside them (open
    markers), and the replicate noise's share of the variance, which every direct ST carries
    (dashed)."""
    si = result.sobol
    metrics = list(dict.fromkeys(si["metric"]))
    columns = min(len(metrics), 3)
    rows = -(-len(metrics) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(5.2 * columns, 3.9 * rows), squeeze=False,
                             sharey=True)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    for ax, metric in zip(axes.flat, metrics, strict=False):
        data = si[si["metric"] == metric]
        x = np.arange(len(data))
        ax.bar(x - 0.2, data["S1"], 0.4, yerr=data["S1_conf"], capsize=3, color="#7fa7d4",
               label="first order S1")
        ax.bar(x + 0.2, data["ST"], 0.4, yerr=data["ST_conf"], capsize=3, color="#1f5fa8",
               label="total ST")
        surrogate_rows = data["estimate"].iloc[0] == "surrogate"
        if surrogate_rows:
            ax.errorbar(x + 0.2, data["ST_direct"], yerr=data["ST_direct_conf"], fmt="o",
                        mfc="white", color="k", ms=4, capsize=2, lw=0.8,
                        label="total ST, direct (SALib on the runs)")
        noise = data["noise_share"].iloc[0]
        scale = ", log scale" if data["scale"].iloc[0] == analysis.LOG else ""
        how = (f"quadratic surrogate, Q\u00b2 {data['q2'].iloc[0]:.2f}" if surrogate_rows
               else "direct")
        title = f"{_label(result, metric)}{scale}\n{how}"
        if np.isfinite(noise):
            ax.axhline(noise, color="#d9822b", ls="--", lw=1.2,
                       label="replicate noise share (in every direct ST)")
            title += f"; noise {noise:.2g}"
        ax.set_xticks(x, data["factor"])
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylim(-0.05, 1.2)
        ax.set_title(title, fontsize=10.5)
    for ax in axes[:, 0]:
        ax.set_ylabel("Sobol index")
    handles: dict = {}
    for ax in axes.flat:  # every entry once, whichever panel drew it
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(name, handle)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=4,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def _sobol(result: Analysis, page: Page) -> str:
    si = result.sobol
    if not len(si):
        return ""
    sobol_ds = result.sobol_ds
    n = int(si["n_base"].min())
    replicates = int(sobol_ds.attrs.get("replicates", 1))
    widths = si.assign(width=2 * si[["S1_conf", "ST_conf"]].max(axis=1)).groupby(
        "metric", sort=False)["width"].max()
    base = json.loads(sobol_ds.attrs.get("study", "{}")).get("base", {})
    on_surrogate = si.loc[si["estimate"] == "surrogate", "metric"].unique()
    caption = (f"First-order (S1) and total (ST) Sobol indices over the bounds from SALib's "
               f"Saltelli sample, {n} base samples, {replicates} replicate(s) per point, 95 % "
               "intervals. Bars: for "
               + (", ".join(labels.metric_name(result.ds, m) for m in on_surrogate)
                  or "no metric")
               + ", a quadratic response surface fitted to the sample's runs (its Q^2 in the "
               "title), whose indices are those of the mean response, intervals from the "
               "fit" + ("; for the others the direct estimate (SALib on the runs, bootstrap "
                        "intervals)" if len(on_surrogate) < si["metric"].nunique() else "")
               + ". Open markers: the direct ST, which carries the replicate noise "
               "(dashed, its share of the variance): a direct ST below that line is noise, "
               "not sensitivity.")
    parts = [page.figure(sobol_figure(result), "sobol_indices", caption)]
    if replicates == 1:
        parts.insert(0, _note(
            "One replicate per point: the run-to-run noise (the nozzle sampling) is not measured "
            "and enters every total index, so a factor that does nothing still gets an ST of "
            "about the noise's share of the variance; replicate the points (a study's "
            "replicates) to tell the two apart."))
    if sobol_ds is not result.ds:
        parts.append(_note(f"The Sobol runs' scene: {json.dumps(base)} (the main design's: "
                           f"{json.dumps(json.loads(result.ds.attrs['study']).get('base', {}))})"
                           "."))
    direct = si.assign(width=2 * si[["S1_direct_conf", "ST_direct_conf"]].max(axis=1)).groupby(
        "metric", sort=False)["width"].max()
    parts.append("<p>Widest 95 % interval per metric, of the indices shown (direct in "
                 "brackets): " + ", ".join(f"{labels.metric_name(result.ds, m)} {w:.3f} "
                                           f"({direct[m]:.3f})" for m, w in widths.items())
                 + f". A surrogate's indices are used where its cross-validated Q^2 is at "
                 f"least {surrogate.TRUSTED_Q2} and every one agrees with the direct estimate "
                 f"(within the larger of {surrogate.AGREEMENT} and the combined interval, plus "
                 f"the noise share). The table is {SOBOL_CSV}: S1, ST are these, the _direct "
                 "columns SALib's.</p>")
    shown = si.assign(metric=[_label(result, m) for m in si["metric"]])
    parts.append(_table(shown.drop(columns=["n_base"]).round(3)))
    if result.ranges is not None:
        parts.append(_beside(result))
    return "".join(parts)


def _beside(result: Analysis) -> str:
    """The orthogonal array's main-effect shares beside S1, where they estimate the same."""
    try:
        table = analysis.shares_beside_indices(result.ds, result.sobol,
                                               tables=_shares(result))
    except analysis.NotApplicable:
        return ""
    comparable = table[table["comparable"]]
    if not len(comparable):
        return _note("No metric is additive enough on its scale for the array's shares and the "
                     "first-order indices to estimate the same thing.")
    verdicts = []
    for metric, group in comparable.groupby("metric", sort=False):
        agree = "agree" if group["agree"].all() else (
            "differ for " + ", ".join(group.loc[~group["agree"].astype(bool), "factor"]))
        verdicts.append(f"{labels.metric_name(result.ds, metric)}: {agree}")
    left = sorted(set(table["metric"]) - set(comparable["metric"]))
    shown = comparable.assign(metric=[_label(result, m) for m in comparable["metric"]],
                              agree=comparable["agree"].map({True: "yes", False: "no"}))
    shown = shown.drop(columns=["comparable"]).round(3)
    return ("<h3>Orthogonal array against Sobol</h3><p>Where the additive model holds on the "
            "metric's scale (the array's residual at most 10 %, the S1 summing to 0.9 or more), "
            "the array's main-effect shares (replicate noise taken out) and the first-order "
            "indices estimate the same thing; they agree when within the larger of S1's "
            "interval and 0.05: " + html.escape("; ".join(verdicts)) + ". "
            + (html.escape("Not comparable (interactions): " + ", ".join(
                labels.metric_name(result.ds, m) for m in left) + ". ") if left else "")
            + "The array's levels are not a uniform sample of the bounds, so close rather than "
            "equal is expected.</p>" + _table(shown))


# ---------------------------------------------------------------------------------------------
# Variance shares, interactions


def shares_figure(table: pd.DataFrame, rows: list[str]) -> plt.Figure:
    """Heat map of variance shares, metric x source, in %."""
    shares = table.pivot(index="metric", columns="source", values="share") * 100
    shares = shares[list(dict.fromkeys(table["source"]))].loc[rows]
    fig, ax = plt.subplots(figsize=(1.1 * shares.shape[1] + 4, 0.6 * len(rows) + 1.5))
    sns.heatmap(shares, annot=True, fmt=".0f", cmap="Blues", vmin=0, vmax=100, ax=ax,
                cbar_kws={"label": "% of variance"})
    ax.set(xlabel="", ylabel="")
    fig.tight_layout()
    return fig


def _variance_shares(result: Analysis, page: Page) -> str:
    frames = []
    for metric, scale in result.scales.items():
        table = _shares(result)[metric].copy()
        table["metric"] = _label(result, metric) + (" (log)" if scale == analysis.LOG else "")
        frames.append(table)
    table = pd.concat(frames, ignore_index=True)
    caption = ("Share of each metric's variance over the design explained by each factor, each "
               "metric on its scale (sums of squares of the level means); residual: "
               "interactions the design does not resolve; replicate noise: scatter between "
               "replicates.")
    shown = table.assign(F=table["F"].map(lambda f: "" if np.isnan(f) else f"{f:.3g}"),
                         p_value=table["p_value"].map(_p_value),
                         share=table["share"].map(lambda v: f"{v:.2%}"))
    columns = ["metric", "source", "sum_sq", "df", "F", "p_value", "share"]
    return (page.figure(shares_figure(table, list(dict.fromkeys(table["metric"]))),
                        "variance_shares", caption)
            + "<details><summary>ANOVA table</summary>" + _table(shown[columns])
            + "</details>")


def _interactions(result: Analysis, page: Page) -> str:
    ds, metrics = result.ds, result.metrics
    resolved, _ = analysis.interactions_resolved(ds)
    if not resolved:
        return ""
    cells = analysis.interactions(ds, metrics)
    shares = analysis.anova(ds, metrics, interactions=True)
    pairs = shares[shares["source"].str.contains(":")]
    top = (pairs.sort_values("share", ascending=False).groupby("metric", sort=False).head(3))
    fig, axes = plt.subplots(len(metrics), 3, figsize=(13, 3.2 * len(metrics)), squeeze=False)
    for row, metric in enumerate(metrics):
        chosen = top[top["metric"] == metric]
        for col, ax in enumerate(axes[row]):
            if col >= len(chosen):
                ax.set_visible(False)
                continue
            a, b = chosen["source"].iloc[col].split(":")
            data = cells[(cells["metric"] == metric) & (cells["factor_a"] == a)
                         & (cells["factor_b"] == b)]
            colours = dict(zip(sorted(data["level_b"].unique()), sns.color_palette(
                "viridis", data["level_b"].nunique()), strict=True))
            for level, group in data.groupby("level_b"):
                spread = [group["mean"] - group["ci_low"], group["ci_high"] - group["mean"]]
                ax.errorbar(group["level_a"], group["mean"], yerr=spread, marker="o", capsize=2,
                            color=colours[level], label=f"{level:g}")
            p = chosen["p_value"].iloc[col]
            ax.set(xlabel=_factor(ds, a), ylabel=_label(result, metric) if col == 0 else "",
                   title=f"{a} x {b}: {chosen['share'].iloc[col]:.1%} of variance"
                   + (f", p {_p_value(p)}" if np.isfinite(p) else ""))
            ax.legend(title=b, fontsize="x-small", title_fontsize="x-small")
    fig.tight_layout()
    caption = ("Interaction plots of the three strongest pairs per metric, 95 % intervals from "
               "replicate noise: parallel lines mean no interaction; p tests the interaction "
               "against replicate noise.")
    return page.figure(fig, "interactions", caption)


# ---------------------------------------------------------------------------------------------
# Morris


def _morris(result: Analysis, page: Page) -> str:
    ds, metrics = result.ds, result.metrics
    if analysis.design_type(ds) != "morris":
        return ""
    mi = analysis.morris_indices(ds, metrics)
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.8), squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=True):
        data = mi[mi["metric"] == metric]
        ax.errorbar(data["mu_star"], data["sigma"], xerr=data["mu_star_conf"], fmt="o",
                    color=VERDICT_COLOURS[analysis.MATTERS], ecolor="#a0a0a0")
        for _, row in data.iterrows():
            ax.annotate(row["factor"], (row["mu_star"], row["sigma"]), fontsize=9,
                        xytext=(3, 3), textcoords="offset points")
        ax.set(title=labels.metric_name(ds, metric),
               xlabel=f"mu* [{labels.metric_units(ds, metric)}]", ylabel="sigma")
    fig.tight_layout()
    caption = ("Morris screening: mu* (effect across the factor's range) against sigma "
               "(nonlinearity and interactions), with mu*'s bootstrap interval.")
    return page.figure(fig, "morris", caption) + _table(mi)


# ---------------------------------------------------------------------------------------------
# Response distributions (the paper's Figs. 6-10)


def _distribution_factors(result: Analysis) -> list[str]:
    """The factors that matter for some headline metric (all of them without a verdict)."""
    factors = analysis.factor_names(result.ds)
    if result.ranges is None:
        return factors
    loud = set(result.ranges.loc[result.ranges["verdict"] == analysis.MATTERS, "factor"])
    return [f for f in factors if f in loud] or factors


def distributions_figure(ds: xr.Dataset, histograms: list[str], factors: list[str]
                         ) -> plt.Figure:
    """Rows: histograms; columns: factors; one step line per level (mean histogram per run)."""
    fig, axes = plt.subplots(len(histograms), len(factors), squeeze=False,
                             figsize=(4.6 * len(factors), 3.4 * len(histograms)))
    for row, name in enumerate(histograms):
        table = analysis.response_distributions(ds, name)
        hist = ds[name]
        quantity = hist.attrs.get("quantity", name)
        for col, factor in enumerate(factors):
            ax = axes[row, col]
            data = table[table["factor"] == factor]
            levels = sorted(data["level"].unique())
            colours = sns.color_palette("viridis", len(levels))
            units = analysis.units(ds, factor)
            units = "" if units in ("", "1") else f" {units}"
            for level, colour in zip(levels, colours, strict=True):
                one = data[data["level"] == level]
                ax.step(one["bin"], one["value"], where="mid", color=colour, lw=1.4,
                        label=f"{level:g}{units}")
            ax.set(xlabel=f"{quantity} [{hist.attrs.get('units', '')}]",
                   ylabel=f"{hist.attrs.get('weight', '')} per run" if col == 0 else "",
                   title=f"{quantity} by {labels.factor_name(_path(ds, factor), factor)}")
            ax.title.set_size(10)
            if row == 0:  # the levels' colours are the same down a column
                ax.legend(title=factor, fontsize=8, title_fontsize=8)
    fig.subplots_adjust(hspace=0.4, wspace=0.15, left=0.06, right=0.99, top=0.96, bottom=0.07)
    return fig


def _path(ds: xr.Dataset, factor: str) -> str:
    return analysis.factor_specs(ds)[factor].get("path", factor)


def _distributions(result: Analysis, page: Page) -> str:
    present = analysis.histogram_names(result.ds)
    histograms = [h for h in DISTRIBUTIONS if h in present] or present[:3]
    if not histograms:
        return ""
    factors = _distribution_factors(result)
    left = [f for f in analysis.factor_names(result.ds) if f not in factors]
    caption = ("Each run's histogram averaged over the runs at each level of a factor (as in "
               "the paper's Figs. 6-10), for the factors that matter"
               + (f" ({', '.join(left)} matter for no headline metric: left out)" if left else "")
               + ". A level's curve mixes the other factors' levels that the design pairs with "
               "it, so a curve with several peaks may show another factor's levels (the "
               "impact velocity's peaks by shot diameter are the exit velocity's five levels).")
    return page.figure(distributions_figure(result.ds, histograms, factors),
                       "response_distributions", caption)
