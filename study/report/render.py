"""The report's blocks written out: as markdown (report.md) and as a self-contained HTML page
(report.html: the figures embedded as PNG data URIs, its style inline, nothing referenced outside it).
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from pm3rrr.study.output.read import Results

from . import tables as display_tables
from .figures import FIGURES_DIR
from .tables import Table
from .words import figure_caption


def _figure_label(figure_names: list[str], name: str) -> str:
    return f"Figure {figure_names.index(name) + 1}"


def table_markdown(table: Table, titled: bool = True) -> str:
    """A report table as markdown: its title, the table (:func:`~.tables.markdown_table`), its note."""
    lines = ([f"### {table.title}", ""] if titled else []) + [display_tables.markdown_table(table.columns, table.rows)]
    if table.note:
        lines += ["", table.note]
    return "\n".join(lines) + "\n"


def table_html(table: Table, titled: bool = True) -> str:
    e = html.escape
    title = f"<h3>{e(table.title)}</h3>" if titled else ""
    head = "".join(f"<th>{e(c)}</th>" for c in table.columns)
    body = "\n".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in table.rows)
    note = f'<p class="note">{e(table.note)}</p>' if table.note else ""
    return (
        f'<section id="{e(table.key)}">{title}\n<div class="wide">'
        f"<table><thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody></table></div>{note}</section>\n"
    )


def _list_items(content) -> list[tuple[str, list[str]]]:
    """A list block's items as (text, sub-items): an item is a string or a (lead, [lines]) pair."""
    return [item if isinstance(item, tuple) else (item, []) for item in content]


def render_markdown(results: Results, blocks, figure_files: dict[str, Path]) -> str:
    names = list(figure_files)
    parts = []
    for kind, content in blocks:
        if kind in ("h1", "h2", "h3"):
            parts.append("#" * int(kind[1]) + f" {content}\n")
        elif kind == "p":
            parts.append(f"{content}\n")
        elif kind == "ul":
            parts.append(
                "\n".join(f"- {text}" + "".join(f"\n  - {line}" for line in sub) for text, sub in _list_items(content))
                + "\n"
            )
        elif kind in ("table", "bare_table"):
            parts.append(table_markdown(content, titled=kind == "table"))
        elif kind == "figure":
            label = _figure_label(names, content)
            parts.append(
                f"![{label}]({FIGURES_DIR}/{figure_files[content].name})\n\n"
                f"{label}. {figure_caption(results, content)}\n"
            )
        elif kind == "pre":
            parts.append(f"```yaml\n{content.rstrip()}\n```\n")
    return "\n".join(parts)


CSS = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem; color: #222;
       line-height: 1.45; }
h1 { font-size: 1.7rem; margin-bottom: 0.3rem; } h2 { border-bottom: 1px solid #ccc; margin-top: 2rem; }
h3 { font-size: 1.05rem; margin: 1rem 0 0.3rem; }
.wide { overflow-x: auto; }
table { border-collapse: collapse; margin: 0.5rem 0; font-size: 0.85rem; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.45rem; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td { font-variant-numeric: tabular-nums; }
pre { background: #f7f7f7; padding: 0.5rem; font-size: 0.8rem; white-space: pre-wrap; overflow-wrap: anywhere; }
.note { color: #555; font-size: 0.85rem; }
.lead { font-size: 1.05rem; }
#summary-block { background: #f6f9fc; border: 1px solid #d6e2ee; padding: 0.2rem 1rem 0.6rem; }
figure { margin: 1rem 0; } figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.9rem; color: #333; max-width: 60rem; }
@media print {
  body { max-width: none; margin: 0; font-size: 10pt; }
  h2 { break-after: avoid; } h3 { break-after: avoid; }
  figure, table, pre { break-inside: avoid; }
  .wide { overflow: visible; }
  table { font-size: 7.5pt; }
  figure img { max-height: 24cm; }
  #summary-block { border: none; background: none; padding: 0; }
}
"""


def render_html(results: Results, blocks, figure_files: dict[str, Path]) -> str:
    e = html.escape
    names = list(figure_files)
    body, in_summary = [], False
    for kind, content in blocks:
        if kind == "h2" and in_summary:
            body.append("</div>")
            in_summary = False
        if kind in ("h1", "h3"):
            body.append(f"<{kind}>{e(content)}</{kind}>")
        elif kind == "h2":
            anchor = "-".join(str(content).lower().replace(":", "").split())
            body.append(f'<h2 id="{e(anchor)}">{e(content)}</h2>')
            if content == "Summary":
                body.append('<div id="summary-block">')
                in_summary = True
        elif kind == "p":
            body.append(f"<p>{e(content)}</p>")
        elif kind == "ul":
            nested = {
                text: "<ul>" + "".join(f"<li>{e(line)}</li>" for line in sub) + "</ul>" if sub else ""
                for text, sub in _list_items(content)
            }
            body.append("<ul>" + "".join(f"<li>{e(text)}{more}</li>" for text, more in nested.items()) + "</ul>")
        elif kind in ("table", "bare_table"):
            body.append(table_html(content, titled=kind == "table"))
        elif kind == "figure":
            data = base64.b64encode(figure_files[content].read_bytes()).decode("ascii")
            label = _figure_label(names, content)
            caption = figure_caption(results, content)
            body.append(
                f'<figure id="figure-{e(content)}"><img src="data:image/png;base64,{data}" '
                f'alt="{e(label)}"><figcaption><b>{e(label)}.</b> {e(caption)}</figcaption></figure>'
            )
        elif kind == "pre":
            body.append(f"<pre>{e(content)}</pre>")
    if in_summary:
        body.append("</div>")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>Reproduction report: {e(results.study)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )
