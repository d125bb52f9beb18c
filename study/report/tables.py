"""Display tables of a results folder (mm and rad, as the paper shows them) and their markdown.

Used by `pm3rrr compare` (a wrapping table on the terminal, markdown, CSV or JSON on request;
``comparison.md`` on disk).  Every header carries its unit: the metrics' unit column says mm or
rad per row, reductions are in %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pm3rrr.study.output.metrics import METRIC_TEXT, metric_lookup, metric_value
from pm3rrr.study.output.read import Results

DISPLAY_SCALE = {"m": (1e3, "mm"), "rad": (1.0, "rad"), "N.m": (1.0, "N m")}
METRIC_ORDER = list(METRIC_TEXT)
DIRECTION_ORDER = ["x", "y", "phi", "translation", "rotation", "motors", "motor1", "motor2", "motor3", "xf1", "xf2"]


MISSING = "–"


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


def _display(value: float, unit: str) -> tuple[float, str]:
    scale, shown = DISPLAY_SCALE.get(unit, (1.0, unit))
    return value * scale, shown


def _sorted(frame: pd.DataFrame) -> pd.DataFrame:
    key = {"metric": METRIC_ORDER.index, "direction": DIRECTION_ORDER.index}
    return frame.sort_values(
        ["signal", "metric", "direction"], key=lambda s: s.map(key[s.name]) if s.name in key else s
    )


def metrics_frame(metrics: pd.DataFrame, variant_order: list[str]) -> pd.DataFrame:
    """Rows (signal, metric, direction, unit), one column per variant, in display units."""
    rows = []
    values = metric_lookup(metrics)  # a dict: a boolean mask per cell costs a tenth of a second
    base = _sorted(metrics.drop_duplicates(["signal", "metric", "direction"]))
    for r in base.itertuples(index=False):
        row = {
            "signal": r.signal,
            "metric": r.metric,
            "direction": r.direction,
            "unit": _display(1.0, r.unit)[1],
            "window": r.window,
        }
        for v in variant_order:
            row[v] = _display(metric_value(values, v, r.signal, r.metric, r.direction), r.unit)[0]
        rows.append(row)
    return pd.DataFrame(rows)


def reductions_frame(comparisons: pd.DataFrame) -> pd.DataFrame:
    """Rows (signal, metric, direction), one column per comparison 'A vs B' [% reduction]."""
    if comparisons.empty:
        return pd.DataFrame(columns=["signal", "metric", "direction"])
    comparisons = comparisons.assign(pair=comparisons.better + " vs " + comparisons.baseline)
    wide = comparisons.pivot_table(
        index=["signal", "metric", "direction"], columns="pair", values="reduction_pct", sort=False
    ).reset_index()
    wide.columns.name = None
    return _sorted(wide).reset_index(drop=True)


def markdown_cell(text: str) -> str:
    """A markdown table cell: ``|`` escaped, on one line."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(columns: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured markdown table of string cells: the one writer of every markdown table."""
    lines = ["| " + " | ".join(markdown_cell(c) for c in columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    lines += ["| " + " | ".join(markdown_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def frame_cell(value, digits: int = 4) -> str:
    """A frame's value as a cell: numbers to ``digits`` significant figures, NaN empty, booleans yes/no."""
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.{digits}g}"
    return str(value)


def to_markdown(frame: pd.DataFrame, digits: int = 4) -> str:
    """A frame as a markdown table (numbers to ``digits`` significant figures)."""
    return markdown_table(
        [str(c) for c in frame.columns], [[frame_cell(v, digits) for v in row] for row in frame.itertuples(index=False)]
    )


PAPER_DISPLAY_COLUMNS = ["quantity", "paper", "ours", "agrees", "note"]


def compare_tables(results: Results) -> dict[str, pd.DataFrame]:
    """The tables `pm3rrr compare` shows, by name, in display units with the unit in each header."""
    order = list(results.manifest["variants"])
    reductions = reductions_frame(results.comparisons)
    reductions = reductions.rename(
        columns={c: f"{c} [%]" for c in reductions.columns if c not in ("signal", "metric", "direction")}
    )
    paper = results.paper_comparison
    return {
        "metrics": metrics_frame(results.metrics, order),
        "reductions": reductions,
        "paper_versus_ours": paper[[c for c in PAPER_DISPLAY_COLUMNS if c in paper.columns]],
    }


def comparison_markdown(results: Results) -> str:
    """The whole `pm3rrr compare` output as markdown."""
    manifest = results.manifest
    parts = [
        f"# {manifest['study']}: metrics and comparisons",
        "",
        f"Study hash `{manifest['study_hash']}`; t_d = {manifest['t_d_s']} s, t_stop = {manifest['t_stop_s']} s. "
        "Translations in mm, rotations in rad; reductions in % ((baseline - better) / baseline).",
        "",
    ]
    added = [v for v, info in manifest["variants"].items() if not info.get("reproduction", True)]
    if added:
        parts += [f"Variants that are our additions, not part of the paper's reproduction: {', '.join(added)}.", ""]
    failed = {v: info["error"] for v, info in manifest["variants"].items() if info["status"] != "ok"}
    for v, err in failed.items():
        parts += [f"**{v} failed**: {err}", ""]
    tables = compare_tables(results)
    parts += [
        "## Metrics (unit per row)",
        "",
        to_markdown(tables["metrics"]),
        "",
        "## Reductions [%]",
        "",
        to_markdown(tables["reductions"], 3),
        "",
        "## Paper versus ours",
        "",
        to_markdown(tables["paper_versus_ours"]),
        "",
    ]
    return "\n".join(parts)
