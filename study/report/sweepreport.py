"""Reading a sweep folder: tables, figures and report.md / report.html (`pm3rrr report`, `compare`).

From the folder's current runs (:func:`~.sweepstore.current_table`):

* a one-field grid: the headline metrics per variant against the field, with the reductions of IM
  against BS and SP at every point (table and figure);
* a two-field grid: heat maps of IM's reductions over the two fields;
* a random sweep: distributions per variant (box plots) and a percentile table;
* a margin sweep: the margins table;
* every sweep: where each of the paper's claims (a reduction it reports for IM) holds, and where in
  the swept space it stops holding; the failed runs with their reasons.

Metric values stay SI in the files; tables and figures show mm and rad (:data:`.tables.DISPLAY_SCALE`).
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pm3rrr.study.output.files import atomic_write_bytes  # noqa: E402
from pm3rrr.study.output.metrics import reduction_pct  # noqa: E402
from pm3rrr.study.output.paper import PAPER_REDUCTIONS  # noqa: E402
from pm3rrr.study.sweep.store import MARGINS_FILE, current_table, read_manifest  # noqa: E402
from pm3rrr.study.sweep.task import metric_column, metric_columns  # noqa: E402

from .report import _CSS as REPORT_CSS  # noqa: E402
from .report import Table, fmt, table_html, table_markdown
from .tables import DISPLAY_SCALE  # noqa: E402

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
COMPARISON_MD = "comparison.md"
FIGURES_DIR = "figures"
#: the metrics the sweep tables lead with: (signal, metric, direction)
HEADLINE = (
    ("elastic", "max_abs", "x"),
    ("elastic", "mean", "translation"),
    ("tracking", "max_abs", "x"),
    ("tracking", "mean", "translation"),
    ("tracking", "mean", "rotation"),
)
PAIRS = (("im", "bs"), ("im", "sp"))
PERCENTILES = (5, 25, 50, 75, 95)
MAX_FAILURE_ROWS = 50


def _unit(signal: str, metric: str, direction: str) -> str:
    return next(u for _, (s, m, d, u) in metric_columns() if (s, m, d) == (signal, metric, direction))


def column_of(signal: str, metric: str, direction: str) -> str:
    return metric_column(signal, metric, direction, _unit(signal, metric, direction))


def display(signal: str, metric: str, direction: str) -> tuple[float, str]:
    """(scale, unit) to show a metric in (mm for lengths, rad for angles)."""
    return DISPLAY_SCALE.get(_unit(signal, metric, direction), (1.0, _unit(signal, metric, direction)))


def metric_label(signal: str, metric: str, direction: str) -> str:
    return f"{signal} {metric} {direction} [{display(signal, metric, direction)[1]}]"


class SweepResults:
    """A sweep folder read: manifest, current runs (one row per point x variant), margins."""

    def __init__(self, directory: Path | str):
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        self.table = current_table(self.directory, self.manifest)
        path = self.directory / MARGINS_FILE
        self.margins = pd.read_parquet(path) if path.is_file() else None

    @property
    def kind(self) -> str:
        return self.manifest.get("sweep_kind", "grid")

    @property
    def fields(self) -> list[str]:
        return list(self.manifest["fields"])

    @property
    def variants(self) -> list[str]:
        present = set(self.table["variant"]) if not self.table.empty else set()
        return [v for v in self.manifest["variants"] if v in present]

    def ok(self) -> pd.DataFrame:
        return self.table[self.table["status"] == "ok"]

    def wide(self, signal: str, metric: str, direction: str) -> pd.DataFrame:
        """Point x variant values of one metric (SI), with the fields as columns; NaN where a run failed."""
        col = column_of(signal, metric, direction)
        frame = self.table.pivot_table(index="point", columns="variant", values=col, aggfunc="first", dropna=False)
        fields = self.table.drop_duplicates("point").set_index("point")[self.fields]
        return fields.join(frame).sort_index()


def present_pairs(res: SweepResults) -> list[tuple[str, str]]:
    """IM against BS and SP where the sweep ran them; else its last variant against its first."""
    pairs = [p for p in PAIRS if p[0] in res.variants and p[1] in res.variants]
    return pairs or ([(res.variants[-1], res.variants[0])] if len(res.variants) > 1 else [])


def reductions(wide: pd.DataFrame, better: str, baseline: str) -> pd.Series:
    """Reduction of ``better`` against ``baseline`` [%] at each point (NaN where either is missing)."""
    if better not in wide or baseline not in wide:
        return pd.Series(math.nan, index=wide.index)
    return pd.Series(
        [
            reduction_pct(a, b) if not (math.isnan(a) or math.isnan(b)) else math.nan
            for a, b in zip(wide[better], wide[baseline])
        ],
        index=wide.index,
    )


# --- tables ------------------------------------------------------------------------------------


def overview_table(res: SweepResults) -> Table:
    m = res.manifest
    counts = res.table["status"].value_counts().to_dict() if not res.table.empty else {}
    cluster = m.get("cluster") or {}
    rows = [
        ["study", m["study"]],
        ["kind", res.kind],
        ["fields", ", ".join(res.fields)],
        ["variants", ", ".join(m["variants"])],
        ["points", fmt(m.get("points"))],
        ["runs planned", str(len(m["planned"]))],
        ["runs stored", ", ".join(f"{k} {v}" for k, v in counts.items()) or "none"],
        ["interrupted", "yes" if m.get("interrupted") else "no"],
        [
            "earlier plans in this folder",
            str(len(m.get("previous_plans") or [])) + " (their runs stay in runs.parquet)",
        ],
        [
            "cluster (last run)",
            f"{cluster.get('kind', '–')} {cluster.get('workers', '')} workers"
            if cluster
            else "none (every run reused)",
        ],
        [
            "versions",
            ", ".join(
                f"{k} {v}"
                for k, v in m.get("package_versions", {}).items()
                if k in ("pm3rrr", "casadi", "scipy", "dask", "distributed")
            ),
        ],
    ]
    return Table("overview", "Sweep", ["", ""], rows)


def grid_table(res: SweepResults, signal: str, metric: str, direction: str) -> Table:
    """One metric against the point's field values: a column per variant, then IM's reductions."""
    wide = res.wide(signal, metric, direction)
    scale, unit = display(signal, metric, direction)
    variants = [v for v in res.variants if v in wide]
    pairs = present_pairs(res)
    rows = []
    for point, row in wide.iterrows():
        rows.append(
            [fmt(row[f]) for f in res.fields]
            + [fmt(row[v] * scale) for v in variants]
            + [fmt(reductions(wide.loc[[point]], *p).iloc[0]) for p in pairs]
        )
    columns = [*res.fields, *(f"{v} [{unit}]" for v in variants), *(f"{a} vs {b} [%]" for a, b in pairs)]
    return Table(
        f"grid-{signal}-{metric}-{direction}",
        f"{signal} {metric} {direction} [{unit}] per point",
        columns,
        rows,
        "reduction [%] = (baseline − better) / baseline × 100; – where a run failed",
    )


def percentile_table(res: SweepResults) -> Table:
    rows = []
    for signal, metric, direction in HEADLINE:
        col = column_of(signal, metric, direction)
        scale, unit = display(signal, metric, direction)
        for v in res.variants:
            values = res.ok()[res.ok()["variant"] == v][col].dropna().to_numpy() * scale
            if len(values):
                rows.append(
                    [
                        f"{signal} {metric} {direction} [{unit}]",
                        v,
                        str(len(values)),
                        *(fmt(np.percentile(values, q)) for q in PERCENTILES),
                    ]
                )
    return Table(
        "percentiles",
        "Distribution over the samples (ok runs)",
        ["metric", "variant", "n", *(f"p{q}" for q in PERCENTILES)],
        rows,
    )


def reduction_percentile_table(res: SweepResults) -> Table:
    rows = []
    for signal, metric, direction in HEADLINE:
        wide = res.wide(signal, metric, direction)
        for better, baseline in PAIRS:
            red = reductions(wide, better, baseline).dropna()
            if len(red):
                rows.append(
                    [
                        f"{signal} {metric} {direction}",
                        f"{better} vs {baseline}",
                        str(len(red)),
                        *(fmt(np.percentile(red, q)) for q in PERCENTILES),
                        f"{(red > 0).mean() * 100:.0f}",
                    ]
                )
    return Table(
        "reduction-percentiles",
        "IM's reductions over the samples [%]",
        ["metric", "pair", "n", *(f"p{q}" for q in PERCENTILES), "samples with a reduction [%]"],
        rows,
    )


def _where(res: SweepResults, wide: pd.DataFrame, points) -> str:
    """The field values of ``points`` in a few words (one field: its values; a random sweep: the field
    whose values differ most between those points and the others; a grid: each point's)."""
    rows = wide.loc[list(points), res.fields]
    if res.kind == "random":
        others = wide.drop(index=list(points))[res.fields]
        spread = wide[res.fields].std().replace(0.0, math.nan)
        shift = ((rows.median() - others.median()) / spread).abs().dropna()
        if len(others) and len(shift):
            f = shift.idxmax()
            return (
                f"{len(rows)} samples; {f} differs most there: median {fmt(rows[f].median())} "
                f"against {fmt(others[f].median())} where it holds"
            )
    if len(res.fields) == 1:
        values = [fmt(v) for v in rows[res.fields[0]]]
        return (
            f"{res.fields[0]} = "
            + ", ".join(values[:12])
            + (f" and {len(values) - 12} more" if len(values) > 12 else "")
        )
    shown = "; ".join(", ".join(f"{f} = {fmt(r[f])}" for f in res.fields) for _, r in rows.head(6).iterrows())
    return shown + (f"; and {len(rows) - 6} more" if len(rows) > 6 else "")


def claims_table(res: SweepResults) -> Table:
    """Each reduction the paper reports for IM: at how many points ours is a reduction too, and where
    not; the same for im_nc (ours) in im's place."""
    rows = []
    for (signal, metric, direction, better, baseline), paper_pct in PAPER_REDUCTIONS.items():
        wide = res.wide(signal, metric, direction)
        valid = reductions(wide, better, baseline).dropna()
        holds = valid > 0
        if not len(valid):
            where = "no point ran"
        elif holds.all():
            where = "holds everywhere"
        elif not holds.any():
            where = "fails everywhere"
        else:
            where = "fails at " + _where(res, wide, valid.index[~holds.to_numpy()])
        nc = reductions(wide, f"{better}_nc", baseline).dropna()
        rows.append(
            [
                f"{signal} {metric} {direction}, {better} vs {baseline}",
                fmt(paper_pct),
                f"{int(holds.sum())} / {len(valid)}",
                fmt(valid.min()) if len(valid) else "–",
                fmt(valid.max()) if len(valid) else "–",
                where,
                f"{int((nc > 0).sum())} / {len(nc)}" if len(nc) else "–",
            ]
        )
    kind = "samples" if res.kind == "random" else "points"
    return Table(
        "claims",
        "The paper's claims across the sweep",
        [
            "claim (reduction by IM)",
            "paper [%]",
            f"holds at ({kind})",
            "ours min [%]",
            "ours max [%]",
            "where it stops holding",
            "with im_nc: holds at",
        ],
        rows,
        f"A claim holds at a point when IM's reduction there is positive (the paper's direction); "
        f"{kind} where a run failed are left out.",
    )


def margins_table(res: SweepResults) -> Table:
    if res.margins is None:
        raise ValueError("margins_table: the sweep has no margins")
    rows = [
        [r.variant, r.status, fmt(r.margin), fmt(r.fails_at), fmt(r.bracket_rel), str(r.probes), fmt(r.epsilon_max)]
        for r in res.margins.itertuples()
    ]
    spec = res.manifest["sweep"]["margin"]
    return Table(
        "margins",
        f"Margin of {spec['field']} ({spec['criterion']['kind']})",
        ["variant", "status", "holds at", "fails at", "bracket (rel.)", "probes", "ε_max"],
        rows,
        f"Searched from {spec['passes_at']} (expected to hold) towards {spec['fails_at']}. "
        "ε_max is ε at the softest links where the criterion holds (stiffness scale only).",
    )


def failures_table(res: SweepResults) -> Table | None:
    failed = res.table[res.table["status"] != "ok"]
    if failed.empty:
        return None
    rows = [
        [
            str(r["point"]),
            r["variant"],
            ", ".join(f"{f} = {fmt(r[f])}" for f in res.fields),
            r["status"],
            str(r["reason"])[:300],
        ]
        for _, r in failed.head(MAX_FAILURE_ROWS).iterrows()
    ]
    note = f"{len(failed)} failed runs; the first {MAX_FAILURE_ROWS} shown." if len(failed) > MAX_FAILURE_ROWS else ""
    return Table("failures", "Runs that failed", ["point", "variant", "values", "status", "reason"], rows, note)


def sweep_tables(res: SweepResults) -> list[Table]:
    tables = [overview_table(res)]
    if res.kind == "margin" and res.margins is not None:
        tables.append(margins_table(res))
    elif res.kind == "random":
        tables += [percentile_table(res), reduction_percentile_table(res), claims_table(res)]
    elif not res.table.empty:
        tables += [grid_table(res, *h) for h in HEADLINE] + [claims_table(res)]
    failures = failures_table(res)
    return tables + ([failures] if failures else [])


# --- figures -----------------------------------------------------------------------------------


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def fig_metric_vs_field(res: SweepResults) -> bytes:
    """Headline metrics against the (first) field, one line per variant; IM's reductions below."""
    field = res.fields[0]
    fig, axes = plt.subplots(2, len(HEADLINE), figsize=(3.2 * len(HEADLINE), 5.6), squeeze=False)
    for k, h in enumerate(HEADLINE):
        wide = res.wide(*h).sort_values(field)
        scale, _ = display(*h)
        for v in res.variants:
            if v in wide:
                axes[0, k].plot(wide[field], wide[v] * scale, marker="o", ms=3, label=v)
        axes[0, k].set_title(metric_label(*h), fontsize=9)
        for better, baseline in present_pairs(res):
            axes[1, k].plot(
                wide[field], reductions(wide, better, baseline), marker="o", ms=3, label=f"{better} vs {baseline}"
            )
        axes[1, k].axhline(0.0, color="k", lw=0.6)
        axes[1, k].set_xlabel(field, fontsize=9)
        axes[1, k].set_title(f"{h[0]} {h[1]} {h[2]}: reduction [%]", fontsize=9)
    for ax in axes.ravel():
        ax.tick_params(labelsize=8)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"{res.manifest['study']}: metrics against {field}")
    fig.tight_layout()
    return _png(fig)


def fig_heatmaps(res: SweepResults) -> bytes:
    fx, fy = res.fields[:2]
    pairs = present_pairs(res)
    fig, axes = plt.subplots(len(pairs), len(HEADLINE), figsize=(3.2 * len(HEADLINE), 3.0 * len(pairs)), squeeze=False)
    for k, h in enumerate(HEADLINE):
        wide = res.wide(*h)
        for j, (better, baseline) in enumerate(pairs):
            grid = wide.assign(r=reductions(wide, better, baseline)).pivot_table(index=fy, columns=fx, values="r")
            ax = axes[j, k]
            image = ax.imshow(grid.to_numpy(), origin="lower", aspect="auto", cmap="RdBu", vmin=-100, vmax=100)
            ax.set_xticks(range(len(grid.columns)), [fmt(c) for c in grid.columns], fontsize=8, rotation=45)
            ax.set_yticks(range(len(grid.index)), [fmt(c) for c in grid.index], fontsize=8)
            ax.set_title(f"{h[0]} {h[1]} {h[2]}: {better} vs {baseline} [%]", fontsize=9)
            ax.set_xlabel(fx, fontsize=8)
            ax.set_ylabel(fy, fontsize=8)
            fig.colorbar(image, ax=ax)
    fig.tight_layout()
    return _png(fig)


def fig_distributions(res: SweepResults) -> bytes:
    fig, axes = plt.subplots(1, len(HEADLINE), figsize=(3.2 * len(HEADLINE), 3.4), squeeze=False)
    ok = res.ok()
    for k, h in enumerate(HEADLINE):
        scale, _ = display(*h)
        data = [ok[ok["variant"] == v][column_of(*h)].dropna().to_numpy() * scale for v in res.variants]
        axes[0, k].boxplot(data, showfliers=True)
        axes[0, k].set_xticks(range(1, len(res.variants) + 1), res.variants, fontsize=8)
        axes[0, k].tick_params(labelsize=8)
        axes[0, k].set_title(metric_label(*h), fontsize=9)
    fig.suptitle(f"{res.manifest['study']}: distributions over {ok['point'].nunique()} samples")
    fig.tight_layout()
    return _png(fig)


def sweep_figures(res: SweepResults) -> dict[str, bytes]:
    if res.ok().empty:
        return {}
    if res.kind == "random":
        return {"distributions": fig_distributions(res)}
    if res.kind == "grid" and len(res.fields) == 1:
        return {"metrics_vs_field": fig_metric_vs_field(res)}
    if res.kind == "grid" and len(res.fields) >= 2 and present_pairs(res):
        return {"metrics_vs_field": fig_metric_vs_field(res), "heatmaps": fig_heatmaps(res)}
    return {}


# --- report ------------------------------------------------------------------------------------


def _intro(res: SweepResults) -> str:
    m = res.manifest
    return (
        f"Sweep `{m['study']}` ({res.kind}) over {', '.join(res.fields)}, variants {', '.join(m['variants'])}. "
        f"t_d = {m['t_d_s']} s, t_stop = {m['t_stop_s']} s in the base study. Lengths in mm, angles in rad, "
        "reductions in %."
    )


def figure_caption(res: SweepResults, name: str) -> str:
    """What a sweep figure shows, in a sentence (its caption and its alt text)."""
    pairs = ", ".join(f"{a} vs {b}" for a, b in present_pairs(res)) or "none"
    metrics = "; ".join(metric_label(*h) for h in HEADLINE)
    if name == "metrics_vs_field":
        return (
            f"The headline metrics ({metrics}) against {res.fields[0]}, one line per variant (top row), and "
            f"the reductions of {pairs} [%] at each point (bottom row; above 0: the first variant is better)."
        )
    if name == "heatmaps":
        return (
            f"Reductions [%] of {pairs} for each headline metric over {res.fields[0]} (horizontal) and "
            f"{res.fields[1]} (vertical); blue: a reduction, red: an increase."
        )
    if name == "distributions":
        return f"Box plots of the headline metrics per variant over the samples ({metrics})."
    return name


#: tables shown in the summary, before the figures (the rest follows them)
SUMMARY_TABLES = ("claims", "margins", "reduction-percentiles")


def summary_points(res: SweepResults, tables: list[Table]) -> list[str]:
    """The report's first lines: what ran, and each of the paper's claims in one line."""
    counts = res.table["status"].value_counts().to_dict() if not res.table.empty else {}
    kind = "samples" if res.kind == "random" else "points"
    points = [
        f"{len(res.table)} runs of {len(res.manifest['planned'])} planned over "
        f"{res.table['point'].nunique() if not res.table.empty else 0} {kind} "
        f"({', '.join(f'{v} {k}' for k, v in counts.items()) or 'none stored'}); variants "
        f"{', '.join(res.variants) or 'none'}."
    ]
    for table in tables:
        if table.key == "claims":
            groups: dict[str, list[str]] = {
                "holds everywhere": [],
                "fails everywhere": [],
                "partly": [],
                "no point ran": [],
            }
            for claim, _, holds, low, high, where, _ in table.rows:
                key = where if where in groups else "partly"
                groups[key].append(claim if key != "partly" else f"{claim} ({holds}, ours {low} to {high} %; {where})")
            n = len(table.rows)
            labels = {
                "holds everywhere": f"IM's reduction holds at every {kind[:-1]}",
                "fails everywhere": f"IM's reduction holds at no {kind[:-1]}",
                "partly": f"IM's reduction holds at some {kind}",
                "no point ran": "not run",
            }
            for key, claims in groups.items():
                if claims:
                    points.append(f"{labels[key]} for {len(claims)} of the paper's {n} claims: {'; '.join(claims)}.")
        elif table.key == "margins":
            for row in table.rows:
                points.append(f"{row[0]}: {row[1]}, holds at {row[2]}, fails at {row[3]} (ε_max {row[6]}).")
    return points


def _ordered(tables: list[Table]) -> tuple[list[Table], list[Table]]:
    return ([t for t in tables if t.key in SUMMARY_TABLES], [t for t in tables if t.key not in SUMMARY_TABLES])


def sweep_markdown(res: SweepResults, tables: list[Table], figures: dict[str, str]) -> str:
    first, rest = _ordered(tables)
    parts = [f"# Sweep report: {res.manifest['study']}", "", _intro(res), "", "## Summary", ""]
    parts += [f"* {line}" for line in summary_points(res, tables)] + [""]
    for table in first:
        parts += [table_markdown(table), ""]
    for name, rel in figures.items():
        caption = figure_caption(res, name)
        parts += [f"![{caption}]({rel})", "", f"*{caption}*", ""]
    parts += ["## Details", ""]
    for table in rest:
        parts += [table_markdown(table), ""]
    return "\n".join(parts)


def sweep_html(res: SweepResults, tables: list[Table], figures: dict[str, bytes]) -> str:
    e = html.escape
    first, rest = _ordered(tables)
    body = [
        f"<h1>Sweep report: {e(res.manifest['study'])}</h1>",
        f'<p class="lead">{e(_intro(res))}</p>',
        '<section id="summary-block"><h2>Summary</h2><ul>'
        + "".join(f"<li>{e(line)}</li>" for line in summary_points(res, tables))
        + "</ul></section>",
    ]
    body += [table_html(t) for t in first]
    for name, png in figures.items():
        data = base64.b64encode(png).decode("ascii")
        caption = e(figure_caption(res, name))
        body.append(
            f'<figure><img src="data:image/png;base64,{data}" alt="{caption}">'
            f"<figcaption>{caption}</figcaption></figure>"
        )
    body.append("<h2>Details</h2>")
    body += [table_html(t) for t in rest]
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>Sweep report: {e(res.manifest['study'])}</title>\n<style>{REPORT_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def write_sweep_report(directory: Path | str) -> list[Path]:
    """Write figures/*.png, report.md and a self-contained report.html into a sweep folder."""
    res = SweepResults(directory)
    tables = sweep_tables(res)
    figures = sweep_figures(res)
    written = []
    for name, png in figures.items():
        written.append(atomic_write_bytes(res.directory / FIGURES_DIR / f"sweep_{name}.png", png))
    rel = {name: f"{FIGURES_DIR}/sweep_{name}.png" for name in figures}
    written.append(atomic_write_bytes(res.directory / REPORT_MD, sweep_markdown(res, tables, rel).encode("utf-8")))
    written.append(atomic_write_bytes(res.directory / REPORT_HTML, sweep_html(res, tables, figures).encode("utf-8")))
    return written


def sweep_comparison_markdown(directory: Path | str) -> str:
    """The sweep's tables as markdown (`pm3rrr compare` on a sweep folder)."""
    res = SweepResults(directory)
    parts = [f"# {res.manifest['study']}: sweep tables", "", _intro(res), ""]
    for table in sweep_tables(res):
        parts += [table_markdown(table), ""]
    return "\n".join(parts)
