"""The study report: ``report.md`` and a self-contained ``report.html`` from a results directory.

It reads top-down as a reproduction report: a summary first (how many of the paper's claims
agree, with and without our variant im_nc, the main findings with numbers, the key figure); then
the paper against ours with the reason for each disagreeing row; the figures with captions that
say what to look at; the metrics; the methods (model, parameters with their sources, solver);
the study file as YAML in an appendix; versions and the study hash last.  ``reproduction: false``
variants such as ``im_nc`` are marked † (defined once, in the introduction).  Translations are
shown in mm, rotations in rad (values in the files stay SI).

Both renderings come from one list of blocks (:func:`report_blocks`), so the markdown and the
HTML say the same thing once each.

The HTML embeds the figures as PNG data URIs and its style inline: it references nothing
outside itself (no CDN, no remote image, no link to the figure files).  Both files are
written atomically.  :func:`print_report_tables` prints the same tables as markdown (for CI logs).
"""

from __future__ import annotations

import base64
import html
import math
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import yaml

from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.metrics import METRIC_TEXT, SIGNAL_TITLES
from pm3rrr.study.output.paper import DISAGREEMENT_REASONS, agreement, disagreement_reason, paper_comparison_with
from pm3rrr.study.output.read import Results, load_results

from . import tables as display_tables
from .boardreport import board_blocks
from .drawing import write_figures
from .figures import FIGURES_DIR, STEP_WINDOW_S, display_unit, figure_names, observed_variants, steps_at_t_d
from .tables import MISSING, Table, fmt

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
OURS_MARK = "†"

SOLVER_FIELDS = ("method", "steps", "nfev", "njev", "nlu", "wall_time_s", "success", "message")


def variant_heading(results: Results, variant: str) -> str:
    return variant if results.is_reproduction(variant) else f"{variant} {OURS_MARK}"


def _ours_note(results: Results) -> str:
    ours = [v for v in results.all_variants() if not results.is_reproduction(v)]
    if not ours:
        return ""
    return (
        f"{OURS_MARK} {', '.join(ours)}: our addition, not part of the paper's reproduction "
        "(the reproduction is " + ", ".join(v for v in results.all_variants() if results.is_reproduction(v)) + ")."
    )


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


def _absent(value) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _agrees(value) -> str:
    return MISSING if _absent(value) else fmt(bool(value))


def _reason(row) -> str:
    """The reason key of a paper-comparison row (from its ``reason`` column, or worked out for older results)."""
    reason = getattr(row, "reason", None)
    if _absent(reason) or reason is None:
        reason = disagreement_reason(str(row.quantity), bool(row.agrees)) if not _absent(row.agrees) else ""
    return str(reason)


def paper_table(results: Results) -> Table:
    rows = [
        [
            str(r.quantity),
            fmt(r.paper),
            fmt(r.ours),
            _agrees(r.agrees),
            _reason(r),
            "" if _absent(r.note) else str(r.note),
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


# ---------------------------------------------------------------------------------------------
# the words: introduction, summary, captions, methods


def _ours(results: Results) -> list[str]:
    return [v for v in results.all_variants() if not results.is_reproduction(v)]


def _reproduced(results: Results) -> list[str]:
    return [v for v in results.all_variants() if results.is_reproduction(v)]


def intro(results: Results) -> str:
    """The introduction: the study's description, what is ours, units, and the one definition of †."""
    definition = results.manifest.get("study_definition") or {}
    description = " ".join(str(definition.get("description", "")).split())
    ours = _ours(results)
    dagger = (
        (
            f" {OURS_MARK} marks our additions ({', '.join(f'{v}: {results.label(v)}' for v in ours)}); they are "
            "not part of the reproduction."
        )
        if ours
        else ""
    )
    return (
        f"{description} The reproduction is {', '.join(_reproduced(results))}; every number comes from our own "
        f"simulation of the flexible plant. Translations in mm, rotations in rad.{dagger}"
    ).strip()


def _pct(value: float) -> str:
    return f"{value:+.1f} %"


def summary_paragraphs(results: Results) -> list[str]:
    """How well the paper is reproduced: the count of agreeing claims, with and without im_nc."""
    count = agreement(results.metrics)  # for im_nc in im's place; as reproduced, the table's own verdicts:
    verdicts = results.paper_comparison["agrees"]
    count.update(rows=len(verdicts), agree=int(verdicts.fillna(False).astype(bool).sum()))
    text = (
        f"{count['agree']} of {count['rows']} of the paper's claims agree with our reproduction "
        f"({', '.join(v for v in ('bs', 'sp', 'im') if v in results.all_variants())})"
    )
    if "agree_with_im_nc" in count:
        text += (
            f"; with our variant im_nc {OURS_MARK} in place of im, {count['agree_with_im_nc']} of "
            f"{count['rows_with_im_nc']} agree"
        )
    text += (
        ". A claim agrees when the ordering or the direction (lower or higher) is the paper's; the absolute "
        "values differ because the paper does not publish all plant parameters."
    )
    out = [text]
    failed = [v for v in results.all_variants() if results.variant_info(v).get("status") != "ok"]
    if failed:
        out.append(f"Failed runs (no metrics): {', '.join(failed)}; see the controller variants under Methods.")
    return out


_AXIS_TOKENS = (" x,", " y,", " phi,")


def _family(quantity: str) -> tuple[str, str]:
    """(claim without its direction, the direction) for rows that differ only in x / y / phi."""
    for token in _AXIS_TOKENS:
        if token in quantity:
            return quantity.replace(token, ","), token.strip(" ,")
    return quantity, ""


def findings(results: Results) -> tuple[list, list]:
    """(what agrees, what does not) as list items: a line per quantity with our numbers and the paper's;
    the disagreeing rows grouped by their reason, each group a lead line with the rows beneath it."""
    rows = [r for r in results.paper_comparison.itertuples(index=False) if not _absent(r.agrees)]
    groups: dict[str, dict[str, list]] = {}
    for r in rows:
        if bool(r.agrees):
            family, _ = _family(str(r.quantity))
            head, _, pair = family.partition(", ")
            if " vs " not in pair:  # e.g. "mean elastic displacement, translation": one quantity
                head, pair = family, ""
            groups.setdefault(head, {}).setdefault(pair, []).append(r)
    positive = []
    for head, pairs in groups.items():
        entries = []
        for pair, members in pairs.items():
            ours = ", ".join(f"{_family(str(r.quantity))[1]} {r.ours}".strip() for r in members)
            papers = " / ".join(dict.fromkeys(str(r.paper) for r in members))
            entries.append(f"{pair + ': ' if pair else ''}{ours} (paper: {papers})")
        positive.append(f"{head}: " + "; ".join(entries) + ".")
    with_nc = paper_comparison_with(results.metrics)
    nc_agrees = {} if with_nc is None else dict(zip(with_nc["quantity"], with_nc["agrees"]))
    negative = []
    by_reason: dict[str, list] = {}
    for r in rows:
        if not bool(r.agrees):
            by_reason.setdefault(_reason(r), []).append(r)
    for key, members in sorted(by_reason.items(), key=lambda item: -len(item[1])):  # the largest group first
        valued = [r for r in members if not _absent(getattr(r, "ours_value", None))]
        worst = max(valued, key=lambda r: abs(r.ours_value)) if valued else members[0]
        if key == "B":
            lead = f"IM is worse than BS and SP in rotation tracking, up to {worst.ours} ({worst.quantity})"
        elif key == "A":
            lead = "SP vibrates more in rotation, and longer after the move, than the paper reports"
        else:
            lead = "Not explained yet"
        if nc_agrees and any("IM vs" in str(r.quantity) for r in members):
            fixed = sum(bool(nc_agrees.get(r.quantity)) for r in members)
            lead += f"; with im_nc {OURS_MARK} in im's place {fixed} of {len(members)} of these rows agree"
        reason = f" (reason {key}: {DISAGREEMENT_REASONS[key][0]})" if key in DISAGREEMENT_REASONS else ""
        negative.append((f"{lead}{reason}:", [f"{r.quantity}: {r.ours} (paper: {r.paper})" for r in members]))
    return positive, negative


def _step_sentence(results: Results) -> str:
    """The steps at t_d in numbers (see :func:`~pm3rrr.study.report.figures.steps_at_t_d`)."""
    steps = steps_at_t_d(results)
    parts = []
    for r in steps:
        text = f"{r['variant']}, motor {r['motor']}: "
        if r["tau2_slope_before_nm_s"] != 0:
            text += (
                f"ε²τ2 falls from {r['tau2_before_nm']:.3g} N·m {r['before_s'] * 1e3:.2g} ms before t_d to "
                f"{r['tau2_at_t_d_nm']:.3g} N·m at t_d and then stays (slope {r['tau2_slope_before_nm_s']:.3g} "
                f"N·m/s before, {r['tau2_slope_after_nm_s']:.3g} N·m/s after); "
            )
        text += (
            f"τf steps by {r['tauf_step_nm']:+.3g} N·m in the sample after t_d (second difference; at most "
            f"{r['tauf_other_max_step_nm']:.3g} N·m elsewhere within {STEP_WINDOW_S * 1e3:g} ms)"
        )
        parts.append(text)
    return ("; ".join(parts) + ". ") if parts else ""


STEPS_EXPLAINED = (
    "Why: the poly9 trajectory is C⁴ only at its ends, its 5th derivative jumps at t_d. ε²τ2 "
    "contains ḧ10 and so X_d⁽⁴⁾, whose slope X_d⁽⁵⁾ jumps: a kink. X_f1 contains ε²h12, which "
    "contains ḧ10 and so X_d⁽⁴⁾, and the high-gain observer differentiates X_f1 once more, so X̂f2 "
    "and τf see the jump of X_d⁽⁵⁾ itself: a step. This is a property of the paper's design (it asks "
    "for a C⁴ trajectory), kept as is."
)


def figure_caption(results: Results, name: str) -> str:
    """What the figure shows and what to look at."""
    ours = ", ".join(f"{v} {OURS_MARK}" for v in _ours(results))
    dashed = f" {ours} is dashed and drawn beneath the reproduction." if ours else ""
    _, unobserved = observed_variants(results)
    captions = {
        "key_findings": "The reductions the paper reports for IM against SP and BS (grey) beside ours (green) and "
        f"{ours or 'im_nc'} (pink, hatched); positive means IM is better. Look at the rotation rows: "
        "where our IM is negative, it is worse than the baseline. Bars beyond the cut of the axis are "
        "labelled with their value.",
        "fig4_elastic_displacement": "Elastic displacement of the platform p − η in x, y and rotation (paper Fig. 4). "
        "Look at the amplitude during the move (left of the dotted line at t_d) and the "
        "oscillation that remains after it." + dashed,
        "fig5_vibration_summary": "Vibration summary (paper Fig. 5): maximum and mean elastic displacement over the "
        "move, and the residual maximum over [t_d, t_stop], with their values; translations in mm above, "
        "rotations in rad below, each metric's bars under its name. The residual "
        "depends on t_stop because the links are undamped.",
        "fig6_tracking_error": "Tracking error p − X_d in x, y and rotation (paper Fig. 6). Compare the rotation "
        "panel with the translation panels: the rotation findings of the summary come from "
        "it." + dashed,
        "fig7_tracking_summary": "Tracking error summary (paper Fig. 7): maximum, mean, end point and residual, with "
        "their values; translations in mm above, rotations in rad below.",
        "torques": "Applied motor torques τ = τ0 + ε²τ2 + τf and their parts. Look at ε²τ2 and τf at t_d: ε²τ2 "
        "(im) falls steeply at the end of the move and stops at t_d, and τf steps just after it; "
        "the figure of the steps zooms in." + dashed,
        "steps_at_t_d": "ε²τ2 and τf (less its value at t_d) around t = t_d, with a marker at each output sample. "
        + _step_sentence(results)
        + STEPS_EXPLAINED,
        "curvatures": "Root curvature of each active link (solid) against its manifold value ε²(h10 + ε²h12) (dashed; "
        "bs has none). Look at how far the plant's curvature strays from the manifold mid-move.",
        "observer": "High-gain observer estimates (dashed) against the true fast variables (solid). "
        + (f"{', '.join(unobserved)} has no observer and is not drawn. " if unobserved else "")
        + "The estimates settle within a millisecond; X̂f2 steps at t_d (see the figure of the steps).",
        "platform_path": "Path of the platform in the plane: the reference X_d against each variant over the whole "
        "move (left) and after t_d around the end point, at equal scales (right).",
    }
    return captions.get(name, name)


def _richer_plant_sentence(plant: dict) -> str:
    """What this study's plant adds to the paper's (docs/fidelity.md), or nothing for the paper's plant."""
    n, fs = int(plant.get("modes_per_link", 1)), bool(plant.get("foreshortening", False))
    if n == 1 and not fs:
        return ""
    parts = (
        [f"{n} assumed modes per link (a polynomial Rayleigh–Ritz basis whose first mode is the paper's ψ)"]
        if n > 1
        else []
    )
    parts += (
        ["the links' foreshortening (the elbow moves inward by ½∫w′² ds) and its geometric stiffening, to second order"]
        if fs
        else []
    )
    return (
        " This study's plant is richer than the paper's and than the controllers' model: it has "
        + " and ".join(parts)
        + "; the controllers keep their one-mode model and read the strain gauges at the "
        "links' roots (docs/fidelity.md)."
    )


def methods_paragraphs(results: Results) -> list[str]:
    definition = results.manifest.get("study_definition") or {}
    sim = definition.get("simulation") or {}
    traj = definition.get("trajectory") or {}
    solver = (
        f"Solver: scipy solve_ivp, method {sim.get('method', MISSING)}, rtol {fmt(sim.get('rtol'))}, absolute "
        f"tolerance per state = atol_scale {fmt(sim.get('atol_scale'))} × the state's typical size, with the "
        "exact closed-loop Jacobian from CasADi; the solution is sampled every "
        f"{fmt(sim.get('output_step_s'))} s up to t_stop = {fmt(sim.get('t_stop_s'))} s."
    )
    return [
        "Model: a planar 3RRR whose three active links are flexible (one assumed mode each, ψ(s) = s²(3l1 − s)/"
        "(6 l1), so the root curvature m_i is the elastic coordinate) and whose passive links and platform are rigid. "
        "The plant's coordinates are q = (p, m), p = (x, y, φ) the platform pose; the motor angles follow from q by "
        "the flexible inverse kinematics. The equations of motion come from one Lagrangian (hubs, bending links, "
        "passive bars, platform; strain energy ½ k_s Σ m_i²) by automatic differentiation. The controllers measure "
        "θ, θ̇ and m, never p." + _richer_plant_sentence(definition.get("plant") or {}),
        f"Trajectory: {traj.get('kind', MISSING)} rest-to-rest move by {traj.get('displacement', MISSING)} (m, m, "
        f"rad) in t_d = {fmt(traj.get('duration_s'))} s, then a hold. Controllers: bs = backstepping on the rigid "
        "model (τ0, eq. 20); sp = τ0 + τf (sliding mode, eq. 49, on high-gain observer estimates, eq. 39); im = "
        "τ0 + ε²τ2 + τf with the integral manifold h10 + ε²h12 (eqs. 9, 29).",
        solver,
        "The project's docs/ folder describes the model, the controllers with the paper's equation numbers, the "
        "metrics and every departure from the printed paper.",
    ]


def study_yaml(results: Results) -> str:
    """The study as run (the typed definition from manifest.json) as YAML."""
    definition = results.manifest.get("study_definition")
    if not definition:
        return "not recorded in manifest.json"
    if isinstance(definition.get("description"), str):  # a folded YAML block ends in a newline: one line here
        definition = {**definition, "description": " ".join(definition["description"].split())}
    return yaml.safe_dump(definition, sort_keys=False, allow_unicode=True, width=100)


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


_CSS = """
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
        f"<title>Reproduction report: {e(results.study)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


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
