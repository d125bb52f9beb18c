"""Display tables of a results folder (mm and rad, as the paper shows them) and their markdown.

Used by `pm3rrr compare` (a wrapping table on the terminal, markdown, CSV or JSON on request;
``comparison.md`` on disk).  Every header carries its unit: the metrics' unit column says mm or
rad per row, reductions are in %.
"""
from __future__ import annotations

import math

import pandas as pd

from pm3rrr.study.output.metrics import metric_lookup, metric_value

DISPLAY_SCALE = {"m": (1e3, "mm"), "rad": (1.0, "rad")}
METRIC_ORDER = ["max_abs", "mean", "end_value", "residual_max", "max_abs_run"]
DIRECTION_ORDER = ["x", "y", "phi", "translation", "rotation"]


def _display(value: float, unit: str) -> tuple[float, str]:
    scale, shown = DISPLAY_SCALE.get(unit, (1.0, unit))
    return value * scale, shown


def _sorted(frame: pd.DataFrame) -> pd.DataFrame:
    key = {"metric": METRIC_ORDER.index, "direction": DIRECTION_ORDER.index}
    return frame.sort_values(["signal", "metric", "direction"],
                             key=lambda s: s.map(key[s.name]) if s.name in key else s)


def metrics_table(metrics: pd.DataFrame, variant_order: list[str]) -> pd.DataFrame:
    """Rows (signal, metric, direction, unit), one column per variant, in display units."""
    rows = []
    values = metric_lookup(metrics)  # a dict: a boolean mask per cell costs a tenth of a second
    base = _sorted(metrics.drop_duplicates(["signal", "metric", "direction"]))
    for r in base.itertuples(index=False):
        row = {"signal": r.signal, "metric": r.metric, "direction": r.direction,
               "unit": _display(1.0, r.unit)[1], "window": r.window}
        for v in variant_order:
            row[v] = _display(metric_value(values, v, r.signal, r.metric, r.direction), r.unit)[0]
        rows.append(row)
    return pd.DataFrame(rows)


def reductions_table(comparisons: pd.DataFrame) -> pd.DataFrame:
    """Rows (signal, metric, direction), one column per comparison 'A vs B' [% reduction]."""
    if comparisons.empty:
        return pd.DataFrame(columns=["signal", "metric", "direction"])
    comparisons = comparisons.assign(pair=comparisons.better + " vs " + comparisons.baseline)
    wide = comparisons.pivot_table(index=["signal", "metric", "direction"], columns="pair",
                                   values="reduction_pct", sort=False).reset_index()
    wide.columns.name = None
    return _sorted(wide).reset_index(drop=True)


def to_markdown(frame: pd.DataFrame, digits: int = 4) -> str:
    """A GitHub-flavoured markdown table (numbers to ``digits`` significant figures)."""
    def cell(v):
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return "" if math.isnan(v) else f"{v:.{digits}g}"
        return str(v).replace("|", "\\|")

    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *body])


PAPER_DISPLAY_COLUMNS = ["quantity", "paper", "ours", "agrees", "note"]


def compare_tables(results) -> dict[str, pd.DataFrame]:
    """The tables `pm3rrr compare` shows, by name, in display units with the unit in each header."""
    order = list(results.manifest["variants"])
    reductions = reductions_table(results.comparisons)
    reductions = reductions.rename(columns={c: f"{c} [%]" for c in reductions.columns
                                            if c not in ("signal", "metric", "direction")})
    paper = results.paper_comparison
    return {"metrics": metrics_table(results.metrics, order), "reductions": reductions,
            "paper_versus_ours": paper[[c for c in PAPER_DISPLAY_COLUMNS if c in paper.columns]]}


def comparison_markdown(results: dict) -> str:
    """The whole `pm3rrr compare` output as markdown."""
    manifest = results.manifest
    order = list(manifest["variants"])
    parts = [f"# {manifest['study']}: metrics and comparisons", "",
             f"Study hash `{manifest['study_hash']}`; t_d = {manifest['t_d_s']} s, t_stop = {manifest['t_stop_s']} s. "
             "Translations in mm, rotations in rad; reductions in % ((baseline - better) / baseline).", ""]
    added = [v for v, info in manifest["variants"].items() if not info.get("reproduction", True)]
    if added:
        parts += [f"Variants that are our additions, not part of the paper's reproduction: {', '.join(added)}.", ""]
    failed = {v: info["error"] for v, info in manifest["variants"].items() if info["status"] != "ok"}
    for v, err in failed.items():
        parts += [f"**{v} failed**: {err}", ""]
    tables = compare_tables(results)
    parts += ["## Metrics (unit per row)", "", to_markdown(tables["metrics"]), "",
              "## Reductions [%]", "", to_markdown(tables["reductions"], 3), "",
              "## Paper versus ours", "", to_markdown(tables["paper_versus_ours"]), ""]
    return "\n".join(parts)
