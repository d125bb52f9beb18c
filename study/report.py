"""The study report: ``report.md`` and a self-contained ``report.html`` from a results directory.

Sections: the variants (the paper's three are the reproduction; ``reproduction: false`` ones,
such as ``im_nc``, are marked as our additions), the study definition, the derived plant
parameters and natural frequencies, the metrics and reduction tables, the paper-versus-ours
table, the figures, the solver statistics, and the package versions and study hash.
Translations are shown in mm, rotations in rad (values in the files stay SI).

The HTML embeds the figures as PNG data URIs and its style inline: it references nothing
outside itself (no CDN, no remote image, no link to the figure files).  Both files are
written atomically.  :func:`print_report_tables` prints the same tables as markdown (for CI logs).
"""
from __future__ import annotations

import base64
import html
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from . import tables as display_tables
from .figures import (FIGURES, FIGURES_DIR, Results, atomic_write_bytes, display_unit,
                      load_results, write_figures)

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
MISSING = "–"
OURS_MARK = "†"

FIGURE_CAPTIONS = {
    "fig4_elastic_displacement": "Elastic displacement of the platform p − η in x, y and rotation (paper Fig. 4).",
    "fig5_vibration_summary": "Vibration summary: maximum and mean elastic displacement over the move, residual "
                              "after it (paper Fig. 5).",
    "fig6_tracking_error": "Tracking error p − X_d in x, y and rotation (paper Fig. 6).",
    "fig7_tracking_summary": "Tracking error summary: maximum, mean, end point and residual (paper Fig. 7).",
    "torques": "Applied motor torques and their parts τ0 (slow), τ2 (manifold correction), τf (fast).",
    "curvatures": "Root curvature of each active link against its manifold value ε²(h10 + ε²h12).",
    "observer": "High-gain observer estimates of the fast variables against their true values.",
    "platform_path": "Path of the platform in the plane: reference against each variant.",
}
#: names of the metrics in tables (the window column says over which interval)
METRIC_NAMES = {"max_abs": "max |·|", "mean": "mean (eq. 72)", "end_value": "value at t_d", "residual_max":
                "residual max |·|"}
SIGNAL_TITLES = {"elastic": "elastic displacement v = p − η", "tracking": "tracking error e = p − X_d"}
SOLVER_FIELDS = ("method", "steps", "nfev", "njev", "nlu", "wall_time_s", "success", "message")


@dataclass
class Table:
    """One report table, every cell already a string (the same cells go to markdown, HTML and stdout)."""

    key: str
    title: str
    columns: list[str]
    rows: list[list[str]]
    note: str = ""


def fmt(value) -> str:
    """A cell: numbers to 4 significant digits, NaN/None as a dash, booleans as yes/no."""
    if value is None:
        return MISSING
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return "yes" if value else "no"
    if isinstance(value, (int, float)) or hasattr(value, "dtype"):
        number = float(value)
        if math.isnan(number):
            return MISSING
        if float(number).is_integer() and abs(number) < 1e6 and not isinstance(value, float):
            return str(int(number))
        return f"{number:.4g}"
    return str(value)


def variant_heading(results: Results, variant: str) -> str:
    return variant if results.is_reproduction(variant) else f"{variant} {OURS_MARK}"


def _ours_note(results: Results) -> str:
    ours = [v for v in results.all_variants() if not results.is_reproduction(v)]
    if not ours:
        return ""
    return (f"{OURS_MARK} {', '.join(ours)}: our addition, not part of the paper's reproduction "
            "(the reproduction is " + ", ".join(v for v in results.all_variants() if results.is_reproduction(v))
            + ").")


# ---------------------------------------------------------------------------------------------
# tables


def variants_table(results: Results) -> Table:
    rows = []
    for v in results.all_variants():
        info = results.variant_info(v)
        failed_at = info.get("failed_at_s")
        error = str(info.get("error") or "") + (f" (at t = {failed_at:g} s)" if failed_at is not None else "")
        rows.append([v, results.label(v), "yes" if results.is_reproduction(v) else "no: our addition",
                     str(info.get("status", MISSING)), error])
    return Table("variants", "Variants", ["variant", "label", "reproduction of the paper?", "status", "error"], rows,
                 _ours_note(results))


def plant_tables(results: Results) -> list[Table]:
    info = results.manifest.get("model_info") or {}
    derived = [[k, fmt(v)] for k, v in (info.get("derived") or {}).items()]
    home = info.get("home_pose") or {}
    factor, unit = display_unit("m")
    for key, name in (("x_m", "home pose x"), ("y_m", "home pose y")):
        if key in home:
            derived.append([f"{name} [{unit}]", fmt(home[key] * factor)])
    if "phi_rad" in home:
        derived.append(["home pose φ [rad]", fmt(home["phi_rad"])])
    tables = [Table("derived", "Derived plant parameters (SI; names end in their unit)", ["quantity", "value"],
                    derived or [[MISSING, "not recorded in manifest.json"]])]
    sources = info.get("sources") or {}
    if sources:
        tables.append(Table("sources", "Parameter sources (assumed = not published in the paper)",
                            ["parameter", "source"], [[k, str(v)] for k, v in sources.items()]))
    modes = []
    for key, name in (("frequencies_motors_locked_hz", "motors locked"), ("frequencies_motors_free_hz",
                                                                           "motors free")):
        if key in info:
            modes.append([name] + [fmt(f) for f in info[key]])
    n = max((len(r) - 1 for r in modes), default=3)
    tables.append(Table("frequencies", "Natural frequencies of the elastic modes at the home pose [Hz]",
                        ["motors"] + [f"mode {k + 1}" for k in range(n)],
                        modes or [["not recorded"] + [MISSING] * n]))
    return tables


def metrics_table(results: Results, signal: str) -> Table:
    """Rows (metric, direction), one column per variant, in mm / rad (the same frame `pm3rrr compare` shows)."""
    variants = results.all_variants() + [v for v in dict.fromkeys(results.metrics["variant"])
                                         if v not in results.all_variants()]
    wide = display_tables.metrics_table(results.metrics, variants)
    wide = wide[wide["signal"] == signal]
    rows = [[METRIC_NAMES.get(r["metric"], r["metric"]), r["direction"], r["unit"], str(r["window"])]
            + [fmt(r[v]) for v in variants] for _, r in wide.iterrows()]
    note = (f"Residual maxima are over [t_d, t_stop] = [{results.t_d:g}, {results.t_stop:g}] s; without structural "
            "damping they do not decay, so they depend on t_stop. End values are signed. " + _ours_note(results))
    return Table(f"metrics_{signal}", f"Metrics: {SIGNAL_TITLES.get(signal, signal)}",
                 ["metric", "direction", "unit", "window"] + [variant_heading(results, v) for v in variants],
                 rows, note.strip())


def reductions_table(results: Results) -> Table:
    """Rows (signal, metric, direction), one column per comparison A vs B: reduction % (as `pm3rrr compare`)."""
    wide = display_tables.reductions_table(results.comparisons)
    pairs = list(dict.fromkeys(zip(results.comparisons["better"], results.comparisons["baseline"])))
    rows = [[r["signal"], METRIC_NAMES.get(r["metric"], r["metric"]), r["direction"]]
            + [fmt(r.get(f"{a} vs {b}")) for a, b in pairs] for _, r in wide.iterrows()]
    return Table("reductions", "Reductions in %: A vs baseline B, (M_B − M_A)/M_B·100 (positive: A is better)",
                 ["signal", "metric", "direction"]
                 + [f"{variant_heading(results, a)} vs {variant_heading(results, b)}" for a, b in pairs],
                 rows, _ours_note(results))


def _absent(value) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _agrees(value) -> str:
    return MISSING if _absent(value) else fmt(bool(value))


def paper_table(results: Results) -> Table:
    rows = [[str(r.quantity), fmt(r.paper), fmt(r.ours), _agrees(r.agrees), "" if _absent(r.note) else str(r.note)]
            for r in results.paper_comparison.itertuples(index=False)]
    agree = sum(row[3] == "yes" for row in rows)
    return Table("paper", "The paper against ours (ordering and direction; absolute values depend on assumed "
                 "parameters)", ["quantity", "paper", "ours", "agrees?", "note"], rows,
                 f"{agree} of {len(rows)} rows agree.")


def solver_table(results: Results) -> Table:
    rows = []
    for v in results.all_variants():
        info = results.variant_info(v)
        solver = info.get("solver") or {}
        rows.append([variant_heading(results, v), str(info.get("status", MISSING))]
                    + [fmt(solver.get(k)) for k in SOLVER_FIELDS] + [fmt(info.get("build_time_s"))])
    total = sum(float((results.variant_info(v).get("solver") or {}).get("wall_time_s") or 0.0)
                for v in results.all_variants())
    return Table("solver", "Solver statistics and wall times",
                 ["variant", "status", "method", "steps", "nfev", "njev", "nlu", "wall time [s]", "success",
                  "message", "model build [s]"], rows,
                 f"Total solver wall time {total:.3g} s (model build, CasADi, not included).")


def reproducibility_table(results: Results) -> Table:
    m = results.manifest
    rows = [["study", results.study], ["study file", str(m.get("study_file", MISSING))],
            ["study hash (sha256)", str(m.get("study_hash", MISSING))],
            ["created (UTC)", str(m.get("created_utc", MISSING))],
            ["t_d [s]", fmt(results.t_d)], ["t_stop [s]", fmt(results.t_stop)]]
    rows += [[f"package {k}", str(v)] for k, v in (m.get("package_versions") or {}).items()]
    return Table("reproducibility", "Reproducibility: study hash and package versions", ["item", "value"], rows)


def report_tables(results: Results) -> list[Table]:
    """Every table of the report, in order."""
    return ([variants_table(results)] + plant_tables(results)
            + [metrics_table(results, "elastic"), metrics_table(results, "tracking"), reductions_table(results),
               paper_table(results), solver_table(results), reproducibility_table(results)])


# ---------------------------------------------------------------------------------------------
# rendering


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table_markdown(table: Table) -> str:
    lines = [f"### {table.title}", "", "| " + " | ".join(_md_cell(c) for c in table.columns) + " |",
             "|" + "|".join("---" for _ in table.columns) + "|"]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in table.rows]
    if table.note:
        lines += ["", table.note]
    return "\n".join(lines) + "\n"


def table_html(table: Table) -> str:
    e = html.escape
    head = "".join(f"<th>{e(c)}</th>" for c in table.columns)
    body = "\n".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in table.rows)
    note = f'<p class="note">{e(table.note)}</p>' if table.note else ""
    return (f'<section id="{e(table.key)}"><h3>{e(table.title)}</h3>\n'
            f"<table><thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody></table>{note}</section>\n")


def _intro(results: Results) -> str:
    definition = results.manifest.get("study_definition") or {}
    description = str(definition.get("description", "")).strip()
    return (f"{description}\n\nReproduction of section 8 of *Trajectory tracking control of parallel manipulator "
            "with integral manifold and observer* (variants bs, sp, im), from our own runs. "
            "Translations in mm, rotations in rad. " + _ours_note(results)).strip()


def _definition_json(results: Results) -> str:
    return json.dumps(results.manifest.get("study_definition", "not recorded"), indent=2, ensure_ascii=False)


def render_markdown(results: Results, tables: list[Table], figure_files: dict[str, Path]) -> str:
    by_key = {t.key: t for t in tables}
    parts = [f"# Study report: {results.study}\n", _intro(results) + "\n", "## Variants\n",
             table_markdown(by_key["variants"]), "## Study definition\n", "```json\n" + _definition_json(results)
             + "\n```\n", "## Plant\n"]
    parts += [table_markdown(t) for t in tables if t.key in ("derived", "sources", "frequencies")]
    parts += ["## Metrics\n", table_markdown(by_key["metrics_elastic"]), table_markdown(by_key["metrics_tracking"]),
              table_markdown(by_key["reductions"]), "## The paper against ours\n", table_markdown(by_key["paper"]),
              "## Figures\n"]
    for name, path in figure_files.items():
        parts.append(f"![{FIGURE_CAPTIONS.get(name, name)}]({FIGURES_DIR}/{path.name})\n\n"
                     f"*{FIGURE_CAPTIONS.get(name, name)}*\n")
    parts += ["## Solver\n", table_markdown(by_key["solver"]), "## Reproducibility\n",
              table_markdown(by_key["reproducibility"])]
    return "\n".join(parts)


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem; color: #222; }
table { border-collapse: collapse; margin: 0.5rem 0; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.5rem; text-align: left; }
th { background: #f0f0f0; }
td { font-variant-numeric: tabular-nums; }
pre { background: #f7f7f7; padding: 0.5rem; overflow-x: auto; font-size: 0.85rem; }
.note { color: #555; font-size: 0.85rem; }
.ours { border-left: 4px solid #CC79A7; padding-left: 0.5rem; }
figure { margin: 1rem 0; } figure img { max-width: 100%; height: auto; }
"""


def render_html(results: Results, tables: list[Table], figure_files: dict[str, Path]) -> str:
    e = html.escape
    by_key = {t.key: t for t in tables}
    intro = "".join(f"<p>{e(p)}</p>" for p in _intro(results).split("\n\n") if p.strip())
    ours = _ours_note(results)
    figures = []
    for name, path in figure_files.items():
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        caption = FIGURE_CAPTIONS.get(name, name)
        figures.append(f'<figure id="figure-{e(name)}"><img src="data:image/png;base64,{data}" alt="{e(caption)}">'
                       f"<figcaption>{e(caption)}</figcaption></figure>")
    body = [f"<h1>Study report: {e(results.study)}</h1>", intro,
            f'<p class="ours">{e(ours)}</p>' if ours else "",
            "<h2>Variants</h2>", table_html(by_key["variants"]),
            "<h2>Study definition</h2>", f"<pre>{e(_definition_json(results))}</pre>", "<h2>Plant</h2>"]
    body += [table_html(t) for t in tables if t.key in ("derived", "sources", "frequencies")]
    body += ["<h2>Metrics</h2>", table_html(by_key["metrics_elastic"]), table_html(by_key["metrics_tracking"]),
             table_html(by_key["reductions"]), "<h2>The paper against ours</h2>", table_html(by_key["paper"]),
             "<h2>Figures</h2>", "\n".join(figures), "<h2>Solver</h2>", table_html(by_key["solver"]),
             "<h2>Reproducibility</h2>", table_html(by_key["reproducibility"])]
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>Study report: {e(results.study)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            + "\n".join(b for b in body if b) + "\n</body>\n</html>\n")


def write_report(results_dir: Path | str) -> list[Path]:
    """Draw the figures, then write report.md and report.html into ``results_dir``; returns both paths."""
    results = load_results(results_dir)
    written = write_figures(results.directory)
    pngs = {p.stem: p for p in written if p.suffix == ".png"}
    figure_files = {name: pngs[name] for name in FIGURES if name in pngs}
    tables = report_tables(results)
    md = atomic_write_bytes(results.directory / REPORT_MD,
                            render_markdown(results, tables, figure_files).encode("utf-8"))
    page = atomic_write_bytes(results.directory / REPORT_HTML,
                              render_html(results, tables, figure_files).encode("utf-8"))
    return [md, page]


def print_report_tables(results_dir: Path | str, stream=None) -> None:
    """Print the report's tables as markdown (no figures, no time series needed): for CI logs."""
    results = load_results(results_dir, tables=("metrics", "comparisons", "paper_comparison"))
    out = stream or sys.stdout
    out.write(f"# Study report tables: {results.study} ({results.directory})\n\n")
    for table in report_tables(results):
        out.write(table_markdown(table) + "\n")
    out.flush()
