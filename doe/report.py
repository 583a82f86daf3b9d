"""The study report: one self-contained HTML page (figures embedded) and the figures as PNG.

``write_report(study_dir)`` reads ``study_dir/study.nc`` (and the base scene's pictures under
``study_dir/base/``) and never re-runs a scene. The page leads with one computed sentence per
headline metric saying which factor matters, then shows the evidence: design and runs, base scene,
main effects, variance shares, interactions, Sobol or Morris indices, response distributions in
the manner of the paper's Figs. 6-10, and provenance.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402
import xarray as xr  # noqa: E402

from doe import analysis  # noqa: E402

FIGURE_DIR = "figures"
REPORT_NAME = "report.html"
DPI = 100
SIGNIFICANT, BELOW_NOISE = "#1f5fa8", "#a0a0a0"
NEGLIGIBLE_INDEX = 0.01  # total Sobol indices below this are called negligible in the headline


def write_report(study_dir: str | Path, ds: xr.Dataset | None = None) -> Path:
    """Write ``study_dir/report.html`` and ``study_dir/figures/*.png``; return the HTML's path."""
    study_dir = Path(study_dir)
    ds = load_study(study_dir) if ds is None else ds
    if study_dir.is_file():  # given the study.nc itself: the report goes beside it
        study_dir = study_dir.parent
    figures = study_dir / FIGURE_DIR
    figures.mkdir(parents=True, exist_ok=True)
    sns.set_theme(style="whitegrid", context="paper")
    page = Page(figures)
    metrics = analysis.metric_names(ds)
    sections: list[tuple[str, Callable[[], str]]] = [
        ("At a glance", lambda: _glance(ds, metrics)),
        ("Design and runs", lambda: _design_and_runs(ds)),
        ("Base scene", lambda: _base_scene(study_dir, page)),
        ("Main effects", lambda: _main_effects(ds, metrics, page)),
        ("Variance shares", lambda: _variance_shares(ds, metrics, page)),
        ("Interactions", lambda: _interactions(ds, metrics, page)),
        ("Sobol indices", lambda: _sobol(ds, metrics, page)),
        ("Morris screening", lambda: _morris(ds, metrics, page)),
        ("Response distributions", lambda: _distributions(ds, page)),
        ("Provenance", lambda: _provenance(ds)),
    ]
    body = "".join(f'<section id="{_slug(title)}"><h2>{title}</h2>{build()}</section>'
                   for title, build in sections)
    out = study_dir / REPORT_NAME
    out.write_text(_html_page(ds.attrs.get("name", study_dir.name), body), encoding="utf-8")
    plt.close("all")
    return out


def load_study(study_dir: Path) -> xr.Dataset:
    """The study Dataset, through doe.load when the study layer provides it."""
    import doe

    if hasattr(doe, "load"):
        return doe.load(study_dir)
    path = study_dir if study_dir.suffix == ".nc" else study_dir / "study.nc"
    return xr.load_dataset(path)


# ---------------------------------------------------------------------------------------------
# Page plumbing


class Page:
    """Saves figures as PNG beside the report and returns them as embedded <img> tags."""

    def __init__(self, figures: Path):
        self.figures = figures

    def figure(self, fig: plt.Figure, name: str, caption: str) -> str:
        path = self.figures / f"{name}.png"
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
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
                         float_format=lambda v: f"{v:.4g}")


def _html_page(name: str, body: str) -> str:
    toc = "".join(f'<a href="#{_slug(t)}">{t}</a>' for t in (
        "At a glance", "Design and runs", "Base scene", "Main effects", "Variance shares",
        "Interactions", "Sobol indices", "Morris screening", "Response distributions",
        "Provenance"))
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
ul.glance li {{ margin: 0.3em 0; font-size: 1.05em; }}
p.note {{ color: #666; font-style: italic; }}
pre {{ background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.8em; }}
</style></head><body>
<h1>Study {html.escape(name)}</h1><nav>{toc}</nav>{body}
</body></html>
"""


def _try(build: Callable[[], str]) -> str:
    """A section whose analysis does not apply to this design says why instead of failing."""
    try:
        return build()
    except analysis.NotApplicable as error:
        return _note(str(error))


# ---------------------------------------------------------------------------------------------
# At a glance: which factor matters, computed


def headline_sentences(ds: xr.Dataset, metrics: list[str] | None = None) -> list[str]:
    """One ranked sentence per metric, from the best measure the design supports.

    Sobol studies rank by total index, Morris by mu*, orthogonal designs by variance share (on the
    log scale when the metric is positive and the additive model fits it better there: less
    variance left to unresolved interactions), other designs by the range of the level means.
    """
    metrics = analysis.metric_names(ds, metrics)
    kind = analysis.design_type(ds)
    if kind == "sobol":
        return _sobol_sentences(analysis.sobol_indices(ds, metrics))
    if kind == "morris":
        return _morris_sentences(analysis.morris_indices(ds, metrics))
    logged = analysis.log_metrics(ds, metrics)
    both = metrics + [m for m in analysis.log_metric_names(logged) if m[6:] in metrics]
    ranges = analysis.effect_ranges(logged, both)
    try:
        shares = analysis.anova(logged, both)
    except analysis.NotApplicable:
        return [_effect_sentence(m, ranges[ranges["metric"] == m], None) for m in metrics]
    sentences = []
    for metric in metrics:
        log = f"log10_{metric}"
        if log in both and _unexplained(shares, log) < _unexplained(shares, metric):
            text = _effect_sentence(log, ranges[ranges["metric"] == log], shares)
            sentences.append(f"{metric} (log scale){text[len(log):]}")
        else:
            sentences.append(_effect_sentence(metric, ranges[ranges["metric"] == metric], shares))
    return sentences


def _unexplained(shares: pd.DataFrame, metric: str) -> float:
    """Share of variance the main effects leave to interactions and residual."""
    rows = shares[shares["metric"] == metric]
    left = rows["source"].str.contains(":") | (rows["source"] == analysis.RESIDUAL)
    return float(rows.loc[left, "share"].sum())


def _effect_sentence(metric: str, ranges: pd.DataFrame, shares: pd.DataFrame | None) -> str:
    below = ranges["significant"].map(_below_noise).astype(bool)
    aliased = ~below & ranges["above_residual"].map(_below_noise).astype(bool)
    quiet, maybe = ranges.loc[below, "factor"].tolist(), ranges.loc[aliased, "factor"].tolist()
    loud = ranges[~below & ~aliased]
    if shares is not None:
        table = shares[shares["metric"] == metric].set_index("source")
        pairs = table[table.index.str.contains(":") & (table["p_value"] < 0.05)]
        ranked = pd.concat([table.loc[loud["factor"], "share"], pairs["share"]]).sort_values(
            ascending=False)
        parts = [f"{source} {_percent(value)}" for source, value in ranked.items()]
        lead = (f"{ranked.index[0]} explains {_percent(ranked.iloc[0])} of the variance"
                if len(ranked) else "no factor stands out")
        left = table["share"].get(analysis.RESIDUAL, 0.0)
        if left >= 0.05:
            parts.append(f"residual (unresolved interactions) {_percent(left)}")
    else:
        loud = loud.sort_values("range", ascending=False)
        parts = [f"{f} ({_direction_word(d)}, {r:.3g}{_unit(u)})" for f, d, r, u in
                 zip(loud["factor"], loud["direction"], loud["range"], loud["units"], strict=True)]
        lead = (f"{parts[0]} moves it most across its levels" if parts
                else "no factor stands out")
    rest = f", then {', '.join(parts[1:])}" if len(parts) > 1 else ""
    source = ranges["noise_source"].iloc[0] if len(ranges) else ""
    noise = "replicate noise" if source == analysis.REPLICATE_NOISE else f"the noise ({source})"
    tail = f"; {', '.join(quiet)} below {noise}" if quiet else ""
    if maybe:
        tail += (f"; {', '.join(maybe)} above noise but within the unresolved interactions "
                 "(possibly aliases)")
    return f"{metric}: {lead}{rest}{tail}."


def _unit(units: str) -> str:
    return "" if units in ("", "1") else f" {units}"


def _percent(share: float) -> str:
    return "<1%" if share < 0.005 else f"{share:.0%}"


def _direction_word(direction: str) -> str:
    return {"increasing": "rises", "decreasing": "falls"}.get(direction, direction)


def _sobol_sentences(si: pd.DataFrame) -> list[str]:
    out = []
    for metric, group in si[si["index"] == "ST"].groupby("metric", sort=False):
        group = group.sort_values("value", ascending=False)
        zero = group["ci_low"] <= 0.0
        small = ~zero & (group["value"] < NEGLIGIBLE_INDEX)
        loud = [f"{f} {v:.2f} ± {c:.2f}" for f, v, c in
                group.loc[~zero & ~small, ["factor", "value", "conf"]].values]
        lead = (f"total Sobol index {loud[0]}" if loud else "no factor's index is above zero")
        rest = f", then {', '.join(loud[1:])}" if len(loud) > 1 else ""
        tail = (f"; {', '.join(group.loc[small, 'factor'])} below {NEGLIGIBLE_INDEX}"
                if small.any() else "")
        tail += (f"; {', '.join(group.loc[zero, 'factor'])} indistinguishable from zero"
                 if zero.any() else "")
        out.append(f"{metric}: {lead}{rest}{tail}.")
    return out


def _morris_sentences(mi: pd.DataFrame) -> list[str]:
    out = []
    for metric, group in mi.groupby("metric", sort=False):
        group = group.sort_values("mu_star", ascending=False)
        within = group["mu_star"] <= group["mu_star_conf"]
        loud = [f"{f} mu* {m:.3g} {u}" for f, m, u in
                group.loc[~within, ["factor", "mu_star", "units"]].values]
        lead = loud[0] if loud else "no factor's mu* stands above its interval"
        rest = f", then {', '.join(loud[1:])}" if len(loud) > 1 else ""
        tail = (f"; {', '.join(group.loc[within, 'factor'])} within their bootstrap interval "
                "of zero" if within.any() else "")
        out.append(f"{metric}: {lead}{rest}{tail}.")
    return out


def _glance(ds: xr.Dataset, metrics: list[str]) -> str:
    try:
        sentences = headline_sentences(ds, metrics)
    except analysis.NotApplicable as error:
        return _note(f"no ranking: {error}")
    items = "".join(f"<li>{html.escape(s)}</li>" for s in sentences)
    return (f'<ul class="glance">{items}</ul>'
            + _note("Shares are of the variance over the design; effects are called below noise "
                    "when their range of level means is within what replicate noise alone "
                    "produces at 95 % (studentized range)."))


# ---------------------------------------------------------------------------------------------
# Design, runs, base scene, provenance


def run_summary(ds: xr.Dataset) -> dict[str, object]:
    status = pd.Series(ds["status"].values)
    wall = ds["wall_time_s"].values if "wall_time_s" in ds else np.array([np.nan])
    return {
        "runs": int(ds.sizes["run"]),
        "design points": int(pd.Series(ds["point"].values).nunique()),
        "replicates": ds.attrs.get("replicates", ""),
        **{f"status {k}": int(v) for k, v in status.value_counts().items()},
        "total wall time (s)": float(np.nansum(wall)),
        "mean wall time per run (s)": float(np.nanmean(wall)) if np.isfinite(wall).any() else "",
    }


def _design_and_runs(ds: xr.Dataset) -> str:
    spec = analysis.design_spec(ds)
    factors = pd.DataFrame([
        {"factor": name, "path": f.get("path", ""), "units": f.get("units", ""),
         "levels or bounds": ", ".join(f"{v:g}" for v in (f.get("levels") or f.get("bounds")
                                                         or []))}
        for name, f in analysis.factor_specs(ds).items()
    ])
    summary = pd.DataFrame(list(run_summary(ds).items()), columns=["", "value"])
    design = html.escape(", ".join(f"{k}: {v}" for k, v in spec.items()))
    parts = [f"<p><b>Design</b>: {design}</p>", _table(factors), _table(summary)]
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
    outliers = analysis.outlying_runs(ds)
    if len(outliers):
        parts += [f"<p><b>Outlying replicates</b>: {len(outliers)} runs lie more than 20 robust "
                  "standard deviations from their own point's replicates. They are kept in the "
                  "analysis, where they inflate the replicate noise of their metric; check them "
                  "(a solver problem is likelier than noise):</p>", _table(outliers)]
    return "".join(parts)


def _base_scene(study_dir: Path, page: Page) -> str:
    pictures = sorted((study_dir / "base").glob("*.png"))
    if not pictures:
        return _note("No base scene pictures: the runner writes them under base/ (the paper's "
                     "Figs. 2-5) when the study runs its base scene with trajectories and events.")
    return "".join(_img(p.read_bytes(), f"base scene: {p.stem.replace('_', ' ')}")
                   for p in pictures)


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
# Main effects, variance shares, interactions


def main_effects_figure(effects: pd.DataFrame, ranges: pd.DataFrame) -> plt.Figure:
    """Metrics as rows, factors as columns, one y-scale per row: the eye compares factors."""
    significant = ranges.set_index(["metric", "factor"])["significant"]
    grid = sns.FacetGrid(effects, row="metric", col="factor", sharex=False, sharey="row",
                         height=2.1, aspect=1.25, margin_titles=True)

    def draw(data: pd.DataFrame, **_: object) -> None:
        key = (data["metric"].iloc[0], data["factor"].iloc[0])
        colour = BELOW_NOISE if _below_noise(significant.get(key)) else SIGNIFICANT
        plt.errorbar(data["level"], data["mean"], marker="o", color=colour, capsize=3,
                     yerr=[data["mean"] - data["ci_low"], data["ci_high"] - data["mean"]])

    grid.map_dataframe(draw)
    grid.set_titles(row_template="{row_name}", col_template="{col_name}")
    for factor, ax in zip(grid.col_names, grid.axes[-1], strict=True):
        ax.set_xlabel(f"{factor} [{_units(effects, factor)}]")
    for metric, ax in zip(grid.row_names, grid.axes[:, 0], strict=True):
        units = effects.loc[effects["metric"] == metric, "units"].iloc[0]
        ax.set_ylabel(f"mean [{units}]")
    return grid.figure


def _below_noise(flag: object) -> bool:
    """True only when the effect was tested and found below noise (not when noise is unknown)."""
    return flag is not pd.NA and flag is not None and not bool(flag)


def _units(effects: pd.DataFrame, factor: str) -> str:
    return effects.loc[effects["factor"] == factor, "factor_units"].iloc[0]


def _main_effects(ds: xr.Dataset, metrics: list[str], page: Page) -> str:
    effects = analysis.main_effects(ds, metrics)
    ranges = analysis.effect_ranges(ds, metrics, effects=effects)
    fig = main_effects_figure(effects, ranges)
    caption = ("Mean of each metric at each level of each factor, 95 % intervals from the "
               f"{effects['noise_source'].iloc[0]}; grey: the factor's effect is below noise.")
    binned = effects["binned"].any()
    table = ranges[["metric", "factor", "range", "units", "direction", "noise", "verdict"]]
    return (page.figure(fig, "main_effects", caption)
            + (_note("Continuous factors are grouped in quantile bins.") if binned else "")
            + "<p>Range of the level means against the range noise alone would give:</p>"
            + _table(table))


def shares_figure(table: pd.DataFrame, metrics: list[str]) -> plt.Figure:
    """Heat map of variance shares, metric x source, in %."""
    shares = table.pivot(index="metric", columns="source", values="share") * 100
    shares = shares[list(dict.fromkeys(table["source"]))].loc[metrics]
    fig, ax = plt.subplots(figsize=(1.1 * shares.shape[1] + 3, 0.55 * len(metrics) + 1.5))
    sns.heatmap(shares, annot=True, fmt=".0f", cmap="Blues", vmin=0, vmax=100, ax=ax,
                cbar_kws={"label": "% of variance"})
    ax.set(xlabel="", ylabel="")
    return fig


def _variance_shares(ds: xr.Dataset, metrics: list[str], page: Page) -> str:
    def build() -> str:
        table = analysis.anova(ds, metrics)
        caption = ("Share of each metric's variance over the design explained by each factor "
                   "(sums of squares of the level means); residual: interactions the design does "
                   "not resolve; replicate noise: scatter between replicates.")
        columns = ["metric", "source", "sum_sq", "df", "F", "p_value", "share"]
        parts = [page.figure(shares_figure(table, metrics), "variance_shares", caption)]
        logged = analysis.log_metrics(ds, metrics)
        logs = analysis.log_metric_names(logged)
        if logs:
            log_table = analysis.anova(logged, logs)
            parts.append(page.figure(
                shares_figure(log_table, logs), "variance_shares_log",
                "The same on a log10 scale, where multiplicative effects (energy ~ d^3 v^2) add "
                "up: a residual that shrinks here was multiplicative structure, not noise."))
            table = pd.concat([table, log_table], ignore_index=True)
        return "".join(parts) + ("<details><summary>ANOVA table</summary>"
                                 + _table(table[columns]) + "</details>")

    return _try(build)


def _interactions(ds: xr.Dataset, metrics: list[str], page: Page) -> str:
    resolved, reason = analysis.interactions_resolved(ds)
    if not resolved:
        return _note(f"Two-factor interactions are not shown: {reason}.")
    cells = analysis.interactions(ds, metrics)
    shares = analysis.anova(ds, metrics, interactions=True)
    pairs = shares[shares["source"].str.contains(":")]
    top = (pairs.sort_values("share", ascending=False).groupby("metric", sort=False).head(3))
    fig, axes = plt.subplots(len(metrics), 3, figsize=(11, 2.6 * len(metrics)), squeeze=False)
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
            sns.lineplot(data=data, x="level_a", y="mean", hue="level_b", marker="o",
                         palette=colours, errorbar=None, ax=ax, legend="full")
            for level, group in data.groupby("level_b"):
                spread = [group["mean"] - group["ci_low"], group["ci_high"] - group["mean"]]
                ax.errorbar(group["level_a"], group["mean"], yerr=spread, fmt="none", capsize=2,
                            color=colours[level])
            p = chosen["p_value"].iloc[col]
            ax.set(xlabel=a, ylabel=metric if col == 0 else "",
                   title=f"{a} x {b}: {chosen['share'].iloc[col]:.1%} of variance"
                   + (f", p = {p:.2g}" if np.isfinite(p) else ""))
            ax.legend(title=b, fontsize="x-small", title_fontsize="x-small")
    fig.tight_layout()
    caption = ("Interaction plots of the three strongest pairs per metric, 95 % intervals from "
               "replicate noise: parallel lines mean no interaction; p tests the interaction "
               "against replicate noise.")
    return page.figure(fig, "interactions", caption)


# ---------------------------------------------------------------------------------------------
# Sobol and Morris


def sobol_figure(si: pd.DataFrame) -> plt.Figure:
    """S1 and ST per factor with their bootstrap intervals, one panel per metric."""
    main = si[si["index"].isin(["S1", "ST"])]
    metrics = list(dict.fromkeys(main["metric"]))
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.4 * len(metrics), 3.2), squeeze=False,
                             sharey=True)
    for ax, metric in zip(axes[0], metrics, strict=True):
        data = main[main["metric"] == metric]
        sns.barplot(data=data, x="factor", y="value", hue="index", ax=ax, errorbar=None,
                    palette=["#7fa7d4", SIGNIFICANT], legend=ax is axes[0, 0])
        bars = list(ax.containers)  # snapshot: errorbar() adds containers of its own
        for container, (_, group) in zip(bars, data.groupby("index", sort=False),
                                         strict=True):
            centres = [bar.get_x() + bar.get_width() / 2 for bar in container]
            ax.errorbar(centres, group["value"], yerr=group["conf"], fmt="none", color="k",
                        capsize=3)
        ax.set(title=metric, xlabel="", ylabel="Sobol index")
        ax.axhline(0, color="k", lw=0.6)
    return fig


def sobol_convergence_figure(conv: pd.DataFrame) -> plt.Figure:
    data = conv[conv["index"] == "ST"]
    metrics = list(dict.fromkeys(data["metric"]))
    factors = list(dict.fromkeys(data["factor"]))
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.4 * len(metrics), 3.0), squeeze=False,
                             sharey=True)
    for ax, metric in zip(axes[0], metrics, strict=True):
        sub = data[data["metric"] == metric]
        colours = dict(zip(factors, sns.color_palette(n_colors=len(factors)), strict=True))
        sns.lineplot(data=sub, x="n_base", y="value", hue="factor", marker="o", ax=ax,
                     palette=colours, legend=ax is axes[0, -1])
        for factor, group in sub.groupby("factor"):
            ax.fill_between(group["n_base"], group["ci_low"], group["ci_high"], alpha=0.15,
                            color=colours[factor])
        ax.set_xscale("log", base=2)
        ax.set_ylim(-0.2, 1.3)  # indices live in [0, 1]; early bands would swamp the scale
        ax.set(title=metric, xlabel="base samples", ylabel="ST")
    if axes[0, -1].get_legend():
        sns.move_legend(axes[0, -1], "upper left", bbox_to_anchor=(1, 1))
    return fig


def _sobol(ds: xr.Dataset, metrics: list[str], page: Page) -> str:
    if analysis.design_type(ds) != "sobol":
        return _note("Not a sobol study: run a `sobol` design for Sobol indices.")

    def build() -> str:
        si = analysis.sobol_indices(ds, metrics)
        conv = analysis.sobol_convergence(ds, metrics)
        notes = si[si["note"] != ""][["metric", "index", "factor", "factor_b", "note"]]
        n = int(si["n_base"].min())
        single = int(ds.attrs.get("replicates", 1)) == 1
        caveat = _note(
            "One replicate per point: run-to-run noise (the nozzle sampling) enters every total "
            "index, so a factor that does nothing still gets ST of about the noise's share of "
            "the variance; a replicated study tells the two apart.") if single else ""
        return (caveat + page.figure(sobol_figure(si), "sobol_indices",
                            f"First-order (S1) and total (ST) Sobol indices, {n} base samples, "
                            "95 % bootstrap intervals; replicates averaged per point.")
                + page.figure(sobol_convergence_figure(conv), "sobol_convergence",
                              "Total indices against the number of base samples: converged "
                              "when the bands stop shrinking around a level.")
                + (_table(notes) if len(notes) else "")
                + "<details><summary>All indices</summary>"
                + _table(si.drop(columns=["note"])) + "</details>")

    return _try(build)


def _morris(ds: xr.Dataset, metrics: list[str], page: Page) -> str:
    if analysis.design_type(ds) != "morris":
        return _note("Not a morris study: run a `morris` design for elementary-effect screening.")

    def build() -> str:
        mi = analysis.morris_indices(ds, metrics)
        fig, axes = plt.subplots(1, len(metrics), figsize=(3.4 * len(metrics), 3.2),
                                 squeeze=False)
        for ax, metric in zip(axes[0], metrics, strict=True):
            data = mi[mi["metric"] == metric]
            sns.scatterplot(data=data, x="mu_star", y="sigma", ax=ax, color=SIGNIFICANT)
            ax.errorbar(data["mu_star"], data["sigma"], xerr=data["mu_star_conf"], fmt="none",
                        color=BELOW_NOISE)
            for _, row in data.iterrows():
                ax.annotate(row["factor"], (row["mu_star"], row["sigma"]), fontsize=8,
                            xytext=(3, 3), textcoords="offset points")
            ax.set(title=metric, xlabel=f"mu* [{data['units'].iloc[0]}]", ylabel="sigma")
        caption = ("Morris screening: mu* (effect across the factor's range) against sigma "
                   "(nonlinearity and interactions), with mu*'s bootstrap interval.")
        return page.figure(fig, "morris", caption) + _table(mi)

    return _try(build)


# ---------------------------------------------------------------------------------------------
# Response distributions (the paper's Figs. 6-10)


def distributions_figure(ds: xr.Dataset, histograms: list[str]) -> plt.Figure:
    """Rows: factors; columns: histograms; one line per level (mean histogram per run)."""
    factors = analysis.factor_names(ds)
    fig, axes = plt.subplots(len(factors), len(histograms), squeeze=False,
                             figsize=(3.1 * len(histograms), 2.3 * len(factors)))
    for col, name in enumerate(histograms):
        table = analysis.response_distributions(ds, name)
        hist = ds[name]
        for row, factor in enumerate(factors):
            ax = axes[row, col]
            sns.lineplot(data=table[table["factor"] == factor], x="bin", y="value", hue="level",
                         palette="viridis", ax=ax, legend=col == len(histograms) - 1)
            ax.set(xlabel=f"{hist.attrs.get('quantity', name)} [{hist.attrs.get('units', '')}]",
                   ylabel=f"{hist.attrs.get('weight', '')} per run",
                   title=f"{name} by {factor}")
            if ax.get_legend():
                ax.legend(title=factor, fontsize="x-small", title_fontsize="x-small",
                          loc="upper left", bbox_to_anchor=(1, 1))
            ax.xaxis.label.set_size("x-small")
            ax.yaxis.label.set_size("x-small")
    fig.tight_layout()
    return fig


def _distributions(ds: xr.Dataset, page: Page) -> str:
    histograms = analysis.histogram_names(ds)
    if not histograms:
        return _note("The study holds no histograms.")
    caption = ("Each run's histogram averaged over the runs at each level of each factor (as in "
               "the paper's Figs. 6-10): energy to the plate and plate impacts by position, "
               "shot-shot collisions by position, height and axial velocity.")
    return page.figure(distributions_figure(ds, histograms), "response_distributions", caption)
