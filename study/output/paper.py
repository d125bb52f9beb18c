"""The paper's reported results (docs/metrics.md) set beside ours, row by row, with an "agrees?" verdict.

The paper's plant is only partly published, so absolute numbers differ; a row
agrees when the ordering or the direction (lower / higher) is the same.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .metrics import METRIC_TEXT, metric_lookup, metric_value

PAPER_COLUMNS = ["quantity", "paper", "ours", "agrees", "note", "paper_value", "ours_value", "reason"]

#: the known reasons why a row disagrees: key -> (short name, explanation); the ``reason`` column holds the key
DISAGREEMENT_REASONS = {
    "A": (
        "the ε-expansion at ε ≈ 0.48",
        "At the paper's ε ≈ 0.48, with the move's content near the 38 Hz mode, the expansion in ε converges "
        "poorly: mid-move ε²h12 is several times h10. SP's fast loop pulls the curvatures towards ε²h10 alone, so "
        "its τf (with the stiffness-cancelling term) works against part of the true slow motion and excites the "
        "rotation mode. SP therefore vibrates more in rotation than BS, and its residual vibration stays well above "
        "a quarter of BS's instead of near zero. SP without that term (sp_nc in configs/ablations.yaml) has a mean "
        "elastic rotation below BS's.",
    ),
    "B": (
        "IM's stiffness-cancelling term",
        "The term (J22)0·k̃·X̂f1 of τf cancels the 41–54 Hz elastic stiffness and leaves a much softer fast loop "
        "(a double pole at −K_f/ε ≈ −124 1/s). It turns every error of the manifold model into torque; the "
        "largest of these errors are in rotation, where a slow φ error builds up (6.9 mrad at 0.07 s in the "
        "paper's study). IM is then worse than BS and SP in rotation tracking. Our variant im_nc, IM without "
        "that term, agrees with the paper on every one of these rows.",
    ),
}


def disagreement_reason(quantity: str, agrees: bool) -> str:
    """The key of :data:`DISAGREEMENT_REASONS` that explains a disagreeing row ("" if it agrees or is unexplained)."""
    if agrees:
        return ""
    rotation = "rotation" in quantity or " phi" in quantity
    if "tracking" in quantity and "IM vs" in quantity and rotation:
        return "B"
    if quantity.startswith("mean elastic displacement, rotation") or (
        "residual" in quantity and "SP vs BS" in quantity
    ):
        return "A"
    return ""


def paper_comparison_with(metrics: pd.DataFrame, variant: str = "im_nc") -> pd.DataFrame | None:
    """The paper comparison with ``variant`` in im's place (None if the metrics have no such variant)."""
    if variant not in set(metrics["variant"]):
        return None
    return paper_comparison(metrics[metrics["variant"] != "im"].replace({"variant": {variant: "im"}}))


def agreement(metrics: pd.DataFrame) -> dict:
    """How many of the paper's claims agree: as reproduced (bs, sp, im) and with our im_nc in im's place."""
    ours = paper_comparison(metrics)
    out = {"rows": len(ours), "agree": int(ours["agrees"].sum())}
    with_nc = paper_comparison_with(metrics)
    if with_nc is not None:
        out.update(rows_with_im_nc=len(with_nc), agree_with_im_nc=int(with_nc["agrees"].sum()))
    return out


#: reductions the paper reports [%]: (signal, metric, direction, better, baseline) -> value
PAPER_REDUCTIONS = {
    ("elastic", "max_abs", "x", "im", "sp"): 4.75,
    ("elastic", "max_abs", "y", "im", "sp"): 33.42,
    ("elastic", "max_abs", "phi", "im", "sp"): 33.52,
    ("tracking", "max_abs", "x", "im", "sp"): 85.56,
    ("tracking", "max_abs", "y", "im", "sp"): 57.55,
    ("tracking", "max_abs", "phi", "im", "sp"): 53.34,
    ("tracking", "max_abs", "x", "im", "bs"): 91.41,
    ("tracking", "max_abs", "y", "im", "bs"): 90.57,
    ("tracking", "max_abs", "phi", "im", "bs"): 61.5,
    ("tracking", "mean", "translation", "im", "sp"): 88.2,
    ("tracking", "mean", "rotation", "im", "sp"): 37.26,
    ("tracking", "mean", "translation", "im", "bs"): 92.62,
    ("tracking", "mean", "rotation", "im", "bs"): 49.57,
    ("tracking", "end_value", "x", "im", "sp"): 92.8,
    ("tracking", "end_value", "y", "im", "sp"): 89.73,
    ("tracking", "end_value", "phi", "im", "sp"): 85.96,
    ("tracking", "end_value", "x", "im", "bs"): 72.34,
    ("tracking", "end_value", "y", "im", "bs"): 83.62,
    ("tracking", "end_value", "phi", "im", "bs"): 70.85,
}
#: mean elastic displacement the paper reports (SI: m, rad)
PAPER_MEAN_ELASTIC = {
    "translation": {"bs": 1.579e-3, "sp": 1.112e-3, "im": 0.970e-3},
    "rotation": {"bs": 1.4e-3, "sp": 9.863e-4, "im": 6.872e-4},
}
NEAR_ZERO_FRACTION = 0.25


def _reduction(values: dict, signal, metric, direction, better, baseline) -> float:
    a, b = (metric_value(values, v, signal, metric, direction) for v in (better, baseline))
    return (b - a) / b * 100.0 if b else float("nan")


def _pct(r: float) -> str:
    return f"{abs(r):.1f} % {'lower' if r >= 0 else 'higher'}"


def _im_nc_residual(res: dict, v: str, scale: float, unit: str) -> str:
    if v != "im" or "im_nc" not in res:
        return ""
    return f"; our im_nc: {res['im_nc'] * scale:.3g} {unit}"


def _fmt_mean(value: float, kind: str) -> str:
    return f"{value * 1e3:.3f} mm" if kind == "translation" else f"{value:.3e} rad"


def paper_comparison(metrics: pd.DataFrame) -> pd.DataFrame:
    """The paper-versus-ours table (docs/metrics.md): one row per reported quantity, ours beside it,
    and whether they agree."""
    rows = []
    have = set(metrics["variant"])
    values = metric_lookup(metrics)  # a dict: a hundred look-ups in a frame cost a tenth of a second

    def add(quantity, paper, ours, agrees, note="", paper_value=np.nan, ours_value=np.nan):
        rows.append(
            {
                "quantity": quantity,
                "paper": paper,
                "ours": ours,
                "agrees": bool(agrees),
                "note": note,
                "paper_value": paper_value,
                "ours_value": ours_value,
                "reason": disagreement_reason(quantity, bool(agrees)),
            }
        )

    if {"bs", "sp", "im"} <= have:
        for kind, paper_vals in PAPER_MEAN_ELASTIC.items():
            ours = {v: metric_value(values, v, "elastic", "mean", kind) for v in ("bs", "sp", "im")}
            paper_order = sorted(paper_vals, key=lambda v: paper_vals[v])
            our_order = sorted(ours, key=lambda v: ours[v])
            nc = ""
            if "im_nc" in have:
                nc = f"; our im_nc: {_fmt_mean(metric_value(values, 'im_nc', 'elastic', 'mean', kind), kind)}"
            add(
                f"mean elastic displacement, {kind}",
                ", ".join(f"{v.upper()} {_fmt_mean(paper_vals[v], kind)}" for v in ("bs", "sp", "im")),
                ", ".join(f"{v.upper()} {_fmt_mean(ours[v], kind)}" for v in ("bs", "sp", "im")),
                paper_order == our_order,
                f"ordering, lowest first: paper {' < '.join(paper_order)}, ours {' < '.join(our_order)}" + nc,
            )
        for axis in ("x", "y", "phi"):
            r = _reduction(values, "elastic", "max_abs", axis, "im", "bs")
            add(
                f"max elastic displacement {axis}, IM vs BS",
                "> 28 % lower",
                _pct(r),
                r > 0,
                "direction agrees" + ("" if r > 28 else "; smaller than the paper's 28 %")
                if r > 0
                else "IM is worse than BS here",
                28.0,
                r,
            )
        for kind, axes in (("translation", ("x", "y")), ("rotation", ("phi",))):
            res = {v: max(metric_value(values, v, "elastic", "residual_max", a) for a in axes) for v in have}
            scale, unit = (1e3, "mm") if kind == "translation" else (1.0, "rad")
            for v in ("im", "sp"):
                near_zero = res[v] < NEAR_ZERO_FRACTION * res["bs"]
                add(
                    f"residual vibration {kind}, {v.upper()} vs BS (max over the settling window)",
                    f"{v.upper()} near zero, BS not",
                    f"{v.upper()} {res[v] * scale:.3g} {unit}, BS {res['bs'] * scale:.3g} {unit}",
                    near_zero,
                    f"near zero = below {NEAR_ZERO_FRACTION:.0%} of BS's residual"
                    + _im_nc_residual(res, v, scale, unit),
                    np.nan,
                    res[v] / res["bs"] * 100.0,
                )
    for (signal, metric, direction, better, baseline), paper_pct in PAPER_REDUCTIONS.items():
        if not {better, baseline} <= have:
            continue
        r = _reduction(values, signal, metric, direction, better, baseline)
        note = "direction agrees" if r > 0 else f"{better.upper()} is worse than {baseline.upper()} here"
        if better == "im" and "im_nc" in have:
            r_nc = _reduction(values, signal, metric, direction, "im_nc", baseline)
            note += f"; our im_nc: {_pct(r_nc)}"
        add(
            f"{METRIC_TEXT[metric].word} {signal} error {direction}, {better.upper()} vs {baseline.upper()}"
            if signal == "tracking"
            else f"{METRIC_TEXT[metric].word} elastic displacement {direction}, {better.upper()} vs {baseline.upper()}",
            f"{paper_pct:.2f} % lower",
            _pct(r),
            r > 0,
            note,
            paper_pct,
            r,
        )
    if {"sp", "bs"} <= have:
        for axis in ("x", "y", "phi"):
            r = _reduction(values, "tracking", "end_value", axis, "sp", "bs")
            add(
                f"end-point tracking error {axis}, SP vs BS",
                "SP worse than BS",
                f"SP {abs(r):.1f} % {'higher' if r < 0 else 'lower'}",
                r < 0,
                "",
                np.nan,
                r,
            )
    return pd.DataFrame(rows, columns=PAPER_COLUMNS)
