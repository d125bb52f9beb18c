"""The study report: ``report.md`` and a self-contained ``report.html`` from a results directory.

It reads top-down as a reproduction report: a summary first (how many of the paper's claims
agree, with and without our variant im_nc, the main findings with numbers, the key figure); then
the paper against ours with the reason for each disagreeing row; the figures with captions that
say what to look at; the metrics; the methods (model, parameters with their sources, solver);
the study file as YAML in an appendix; versions and the study hash last.  ``reproduction: false``
variants such as ``im_nc`` are marked † (defined once, in the introduction).  Translations are
shown in mm, rotations in rad (values in the files stay SI).

The report is built in one pass: the tables computed once (:mod:`.studytables`), the words
(:mod:`.words`), one list of blocks (:func:`report_blocks`), then written as markdown and as HTML
(:mod:`.render`), so the two say the same thing once each.

The HTML embeds the figures as PNG data URIs and its style inline: it references nothing
outside itself (no CDN, no remote image, no link to the figure files).  Both files are
written atomically.  :func:`print_report_tables` prints the same tables as markdown (for CI logs).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.paper import DISAGREEMENT_REASONS
from pm3rrr.study.output.read import Results, load_results

from .boardreport import board_blocks
from .drawing import write_figures
from .figures import figure_names
from .render import render_html, render_markdown, table_markdown
from .studytables import report_tables
from .tables import Table
from .words import findings, intro, methods_paragraphs, study_yaml, summary_paragraphs

REPORT_MD = "report.md"
REPORT_HTML = "report.html"


# ---------------------------------------------------------------------------------------------
# blocks and their rendering


def report_blocks(results: Results, tables: list[Table], figure_names: list[str]) -> list[tuple[str, object]]:
    """The report as ordered blocks: ("h1" | "h2" | "h3" | "p" | "ul" | "table" | "figure" | "pre", content)."""
    by_key = {t.key: t for t in tables}
    numbers = {name: k for k, name in enumerate(figure_names, start=1)}
    positive, negative = findings(results)
    blocks: list[tuple[str, object]] = [
        ("h1", f"Reproduction report: {results.study}"),
        ("p", intro(results)),
        ("h2", "Summary"),
    ]
    blocks += [("p", text) for text in summary_paragraphs(results)]
    if positive:
        blocks += [("h3", "What agrees with the paper"), ("ul", positive)]
    if negative:
        blocks += [("h3", "What does not"), ("ul", negative)]
    if "key_findings" in numbers:
        blocks.append(("figure", "key_findings"))
    blocks += [
        ("h2", "The paper against ours"),
        ("bare_table", by_key["paper"]),
        ("h3", "Reasons for the disagreeing rows"),
        ("ul", [f"{key}: {name}. {text}" for key, (name, text) in DISAGREEMENT_REASONS.items()]),
    ]
    blocks.append(("h2", "Figures"))
    blocks += [("figure", name) for name in figure_names if name not in ("key_findings", "board")]
    blocks += [
        ("h2", "Metrics"),
        ("table", by_key["metrics_elastic"]),
        ("table", by_key["metrics_tracking"]),
        ("table", by_key["reductions"]),
    ]
    blocks += board_blocks(results, figure_names)
    blocks += [("h2", "Methods")] + [("p", text) for text in methods_paragraphs(results)]
    blocks += [("table", by_key[k]) for k in ("variants", "parameters", "derived", "frequencies", "solver")]
    blocks += [
        ("h2", "Appendix: the study file"),
        ("pre", study_yaml(results)),
        ("h2", "Versions and study hash"),
        ("bare_table", by_key["reproducibility"]),
    ]
    return blocks


def write_report(
    results_dir: Path | str,
    svg: bool = False,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
    pool: ProcessPoolExecutor | None = None,
) -> list[Path]:
    """Draw the figures (PNG; SVG too if ``svg``; in ``pool`` or in ``workers`` processes, see
    :func:`~pm3rrr.study.report.drawing.write_figures`), then write report.md and report.html into ``results_dir``.

    ``progress(step)`` is called as each figure is done and before the report is written; returns both paths."""
    results = load_results(results_dir)
    written = write_figures(results, svg=svg, progress=progress, workers=workers, pool=pool)
    pngs = {p.stem: p for p in written if p.suffix == ".png"}
    figure_files = {name: pngs[name] for name in figure_names(results) if name in pngs}
    if progress:
        progress("report")
    tables = report_tables(results)
    blocks = report_blocks(results, tables, list(figure_files))
    md = atomic_write_bytes(
        results.directory / REPORT_MD, render_markdown(results, blocks, figure_files).encode("utf-8")
    )
    page = atomic_write_bytes(
        results.directory / REPORT_HTML, render_html(results, blocks, figure_files).encode("utf-8")
    )
    return [md, page]


def print_report_tables(results_dir: Path | str, stream=None) -> None:
    """Print the report's tables as markdown (no figures, no time series needed): for CI logs."""
    results = load_results(results_dir, tables=("metrics", "comparisons", "paper_comparison"))
    out = stream or sys.stdout
    out.write(f"# Study report tables: {results.study} ({results.directory})\n\n")
    for table in report_tables(results):
        out.write(table_markdown(table) + "\n")
    out.flush()
