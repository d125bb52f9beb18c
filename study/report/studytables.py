"""The study report's tables, computed once from a results folder: the paper against ours, the
metrics, the reductions, the variants, the plant's parameters and frequencies, the solver statistics,
the versions.  Every cell is a string already (:class:`~.tables.Table`), the same for report.md,
report.html and stdout.  Translations in mm, rotations in rad.
"""

from __future__ import annotations

import math

from pm3rrr.study.output.metrics import METRIC_TEXT, SIGNAL_TITLES
from pm3rrr.study.output.paper import disagreement_reason
from pm3rrr.study.output.read import Results

from . import tables as display_tables
from .figurestyle import display_unit
from .tables import MISSING, Table, fmt

OURS_MARK = "†"


SOLVER_FIELDS = ("method", "steps", "nfev", "njev", "nlu", "wall_time_s", "success", "message")


def variant_heading(results: Results, variant: str) -> str:
    return variant if results.is_reproduction(variant) else f"{variant} {OURS_MARK}"


# ---------------------------------------------------------------------------------------------
# tables


def variants_table(results: Results) -> Table:
    rows = []
    for v in results.all_variants():
        info = results.variant_info(v)
        failed_at = info.get("failed_at_s")
        error = str(info.get("error") or "") + (f" (at t = {failed_at:g} s)" if failed_at is not None else "")
        rows.append(
            [
                v,
                results.label(v),
                "yes" if results.is_reproduction(v) else "no: our addition",
                str(info.get("status", MISSING)),
                error,
            ]
        )
    return Table(
        "variants", "Controller variants", ["variant", "label", "reproduction of the paper?", "status", "error"], rows
    )


def parameters_table(results: Results) -> Table:
    """The study's plant parameters with their values and sources (assumed = not published in the paper)."""
    plant = (results.manifest.get("study_definition") or {}).get("plant") or {}
    sources = (results.manifest.get("model_info") or {}).get("sources") or {}
    rows = [
        [
            name,
            ", ".join(fmt(x) for x in value) if isinstance(value, list) else fmt(value),
            str(sources.get(name, MISSING)),
        ]
        for name, value in plant.items()
        if not isinstance(value, dict)
    ]  # the plant's own table of sources is the source column
    return Table(
        "parameters",
        "Plant parameters (SI; each name ends in its unit)",
        ["parameter", "value", "source"],
        rows or [[MISSING, "not recorded in manifest.json", MISSING]],
        "source: paper = published in the paper; assumed = not published, chosen and calibrated by us.",
    )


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
    tables = [
        parameters_table(results),
        Table(
            "derived",
            "Derived plant parameters (SI; names end in their unit)",
            ["quantity", "value"],
            derived or [[MISSING, "not recorded in manifest.json"]],
        ),
    ]
    modes = []
    for key, name in (("frequencies_motors_locked_hz", "motors locked"), ("frequencies_motors_free_hz", "motors free")):
        if key in info:
            modes.append([name] + [fmt(f) for f in info[key]])
    n = max((len(r) - 1 for r in modes), default=3)
    tables.append(
        Table(
            "frequencies",
            "Natural frequencies of the elastic modes at the home pose",
            ["motors"] + [f"mode {k + 1} [Hz]" for k in range(n)],
            modes or [["not recorded"] + [MISSING] * n],
        )
    )
    return tables


def metrics_table(results: Results, signal: str) -> Table:
    """Rows (metric, direction), one column per variant, in mm / rad (the same frame `pm3rrr compare` shows)."""
    variants = results.all_variants() + [
        v for v in dict.fromkeys(results.metrics["variant"]) if v not in results.all_variants()
    ]
    wide = display_tables.metrics_frame(results.metrics, variants)
    wide = wide[wide["signal"] == signal]
    rows = [
        [METRIC_TEXT[r["metric"]].name, r["direction"], r["unit"], str(r["window"])] + [fmt(r[v]) for v in variants]
        for _, r in wide.iterrows()
    ]
    note = ""
    if signal == "elastic":
        note = (
            f"The paper's maxima are over the move [0, t_d]; the whole-run maxima over [0, t_stop] = "
            f"[0, {results.t_stop:g}] s include the settling. Residual maxima are over [t_d, t_stop] = "
            f"[{results.t_d:g}, {results.t_stop:g}] s; without structural damping they do not decay, so they "
            "depend on t_stop. End values are |value| at t = t_d."
        )
    return Table(
        f"metrics_{signal}",
        f"Metrics: {SIGNAL_TITLES.get(signal, signal)}",
        ["metric", "direction", "unit", "window"] + [variant_heading(results, v) for v in variants],
        rows,
        note,
    )


def reductions_table(results: Results) -> Table:
    """Rows (signal, metric, direction), one column per comparison A vs B: reduction % (as `pm3rrr compare`)."""
    wide = display_tables.reductions_frame(results.comparisons)
    pairs = list(dict.fromkeys(zip(results.comparisons["better"], results.comparisons["baseline"])))
    rows = [
        [r["signal"], METRIC_TEXT[r["metric"]].name, r["direction"]] + [fmt(r.get(f"{a} vs {b}")) for a, b in pairs]
        for _, r in wide.iterrows()
    ]
    return Table(
        "reductions",
        "Reductions in %: A vs baseline B, (M_B − M_A)/M_B·100 (positive: A is better)",
        ["signal", "metric", "direction"]
        + [f"{variant_heading(results, a)} vs {variant_heading(results, b)} [%]" for a, b in pairs],
        rows,
    )


def absent(value) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _agrees(value) -> str:
    return MISSING if absent(value) else fmt(bool(value))


def reason_of(row) -> str:
    """The reason key of a paper-comparison row (from its ``reason`` column, or worked out for older results)."""
    reason = getattr(row, "reason", None)
    if absent(reason) or reason is None:
        reason = disagreement_reason(str(row.quantity), bool(row.agrees)) if not absent(row.agrees) else ""
    return str(reason)


def paper_table(results: Results) -> Table:
    rows = [
        [
            str(r.quantity),
            fmt(r.paper),
            fmt(r.ours),
            _agrees(r.agrees),
            reason_of(r),
            "" if absent(r.note) else str(r.note),
        ]
        for r in results.paper_comparison.itertuples(index=False)
    ]
    agree = sum(row[3] == "yes" for row in rows)
    return Table(
        "paper",
        "The paper against ours",
        ["quantity", "paper", "ours", "agrees?", "reason", "note"],
        rows,
        f"{agree} of {len(rows)} rows agree (same ordering or direction; absolute values depend on the "
        "assumed parameters). The reasons are explained below the table.",
    )


def solver_table(results: Results) -> Table:
    rows = []
    for v in results.all_variants():
        info = results.variant_info(v)
        solver = info.get("solver") or {}
        rows.append(
            [variant_heading(results, v), str(info.get("status", MISSING))]
            + [fmt(solver.get(k)) for k in SOLVER_FIELDS]
            + [fmt(info.get("build_time_s"))]
        )
    total = sum(
        float((results.variant_info(v).get("solver") or {}).get("wall_time_s") or 0.0) for v in results.all_variants()
    )
    return Table(
        "solver",
        "Solver statistics and wall times",
        [
            "variant",
            "status",
            "method",
            "steps",
            "nfev",
            "njev",
            "nlu",
            "wall time [s]",
            "success",
            "message",
            "model build [s]",
        ],
        rows,
        f"Total solver wall time {total:.3g} s (model build, CasADi, not included).",
    )


def reproducibility_table(results: Results) -> Table:
    m = results.manifest
    rows = [
        ["study", results.study],
        ["study file", str(m.get("study_file", MISSING))],
        ["study hash (sha256)", str(m.get("study_hash", MISSING))],
        ["created (UTC)", str(m.get("created_utc", MISSING))],
        ["t_d [s]", fmt(results.t_d)],
        ["t_stop [s]", fmt(results.t_stop)],
    ]
    rows += [[f"package {k}", str(v)] for k, v in (m.get("package_versions") or {}).items()]
    return Table("reproducibility", "Versions and study hash", ["item", "value"], rows)


def report_tables(results: Results) -> list[Table]:
    """Every table of the report, in the report's order."""
    return (
        [
            paper_table(results),
            metrics_table(results, "elastic"),
            metrics_table(results, "tracking"),
            reductions_table(results),
            variants_table(results),
        ]
        + plant_tables(results)
        + [solver_table(results), reproducibility_table(results)]
    )
