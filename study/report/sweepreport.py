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
from pathlib import Path

from pm3rrr.study.output.files import atomic_write_bytes

from .render import CSS as REPORT_CSS
from .render import table_html, table_markdown
from .sweepfigures import sweep_figures
from .sweeptables import (
    FIGURES_DIR,
    HEADLINE,
    REPORT_HTML,
    REPORT_MD,
    SweepResults,
    Table,
    metric_label,
    present_pairs,
    sweep_tables,
)

COMPARISON_MD = "comparison.md"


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
    if name == "ecdfs":
        return (
            "The empirical distribution functions of t_M and v_m (eq. 72, translation) per variant: the "
            "fraction of the plants at or below each value (further left and higher: better over more plants)."
        )
    return name


#: tables shown in the summary, before the figures (the rest follows them)
SUMMARY_TABLES = ("claims", "worst_plants", "margins", "reduction-percentiles")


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
            for claim, _, holds, share, low, high, where, _ in table.rows:
                key = where if where in groups else "partly"
                text = f"{claim} ({holds} = {share} %, ours {low} to {high} %; {where})"
                groups[key].append(claim if key != "partly" else text)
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
