"""The study report's words: the introduction, the summary and findings, the figures' captions, the
methods and the study file; each from the results folder and the report's tables.
"""

from __future__ import annotations

import yaml

from pm3rrr.study.output.paper import DISAGREEMENT_REASONS, agreement, paper_comparison_with
from pm3rrr.study.output.read import Results

from .figures import STEP_WINDOW_S, observed_variants, steps_at_t_d
from .studytables import OURS_MARK, absent, reason_of
from .tables import MISSING, fmt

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
    rows = [r for r in results.paper_comparison.itertuples(index=False) if not absent(r.agrees)]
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
            by_reason.setdefault(reason_of(r), []).append(r)
    for key, members in sorted(by_reason.items(), key=lambda item: -len(item[1])):  # the largest group first
        valued = [r for r in members if not absent(getattr(r, "ours_value", None))]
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
