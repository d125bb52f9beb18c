"""Figures of a results directory: the paper's Figures 4-7 from our own runs, and what it lacks.

Input is a ``results/<study>/`` directory written by ``pm3rrr run`` (schema:
:mod:`~pm3rrr.study.run.columns`); output is PNG (and SVG on request) under ``results/<study>/figures/``.

* key findings: the paper's reported reductions of IM against SP and BS beside ours and im_nc's
* Fig. 4: elastic displacement of the platform (x, y in mm; rotation in rad) for every variant
* Fig. 5: vibration summary bars (maximum and mean over the move, residual after it; one axes per unit)
* Fig. 6: tracking error (x, y, rotation)
* Fig. 7: tracking summary bars (maximum, mean, end point, residual; one axes per unit)
* torques tau0, tau2, tauf and their sum per motor; curvatures against their manifold values;
  the observer's estimates against the true fast variables; the steps of eps^2 tau2 and tau_f at t_d;
  the platform path in the plane

Every figure function takes a :class:`Results` and returns a matplotlib ``Figure`` (no pyplot,
no global state; the canvas is Agg), so tests can inspect axes, lines and labels.  matplotlib is
imported where a figure is drawn, not with this module: the report (and `pm3rrr run`) import this
module without it, and the processes that draw (:mod:`.drawing`) import it themselves.  Each variant
has one colour in every figure (:func:`variant_color`); variants that are our additions
(``reproduction: false``) are drawn dashed and beneath the reproduction (:func:`line_style`), so
they never hide it.  The summary bars read ``metrics.parquet``, they do not recompute it.

matplotlib's cost is per artist, not per data point (a tick is six artists, a text costs about a
millisecond to shape and draw), so the figures are drawn with few: few round ticks on every value axis
and only those in view (:func:`few_ticks`), one time axis shared by a figure's panels with its labels on
the bottom row, one axes per unit rather than per metric for the summaries, one legend per figure, fixed
margins instead of a layout engine.  The ten figures have 36 axes, 314 ticks and 435 texts (they had 46,
661 and 700).
"""

from __future__ import annotations

import gc
import io
from typing import TYPE_CHECKING

import numpy as np

from pm3rrr.study.output.metrics import METRIC_TEXT, metric_lookup, metric_value, reduction_pct
from pm3rrr.study.output.outdir import ResultsError
from pm3rrr.study.output.paper import PAPER_REDUCTIONS
from pm3rrr.study.output.read import FIX, TABLE_FILES, Results
from pm3rrr.study.run.columns import AXES, AXIS_UNITS, LEGS

from .figurestyle import (
    DIRECTION_NAMES,
    REFERENCE_COLOR,
    axes_heading,
    display_unit,
    figure_legend,
    finish_time_axes,
    legend_label,
    line_style,
    new_figure,
    solid_dashed_legend,
    variant_color,
    variants_legend,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _finite(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).any())


# ---------------------------------------------------------------------------------------------
# the paper's Figures 4-7


def _pose_time_figure(results: Results, prefix: str, quantity: str, title: str) -> Figure:
    # the quantity once for the figure, each panel's label only its direction and unit: a full label
    # per panel ("elastic displacement x [mm]") is longer than a panel is high and ran into the next
    fig, axes = new_figure(title, 3, 1, (7.5, 7.4), sharex=True, hspace=0.12, left_in=1.05)
    fig.supylabel(quantity, x=0.12 / 7.5, fontsize="medium")
    variants = results.ok_variants()
    for ax, axis in zip(axes[:, 0], AXES):
        column = f"{prefix}_{axis}_{AXIS_UNITS[axis]}"
        factor, unit = display_unit(AXIS_UNITS[axis])
        for v in variants:
            frame = results.frame(v)
            ax.plot(frame["t_s"], frame[column] * factor, **line_style(results, v), label=v)
        finish_time_axes(ax, results, f"{DIRECTION_NAMES[axis]} [{unit}]")
    variants_legend(fig, results, variants)
    return fig


def fig_elastic_displacement(results: Results) -> Figure:
    """Paper Fig. 4: elastic displacement p - eta of the platform in x, y and rotation."""
    return _pose_time_figure(
        results, "elastic", "elastic displacement", "Elastic displacement of the platform (paper Fig. 4)"
    )


def fig_tracking_error(results: Results) -> Figure:
    """Paper Fig. 6: tracking error p - X_d in x, y and rotation."""
    return _pose_time_figure(results, "error", "tracking error", "Tracking error of the platform (paper Fig. 6)")


SUMMARY_METRICS = {
    "elastic": ("max_abs", "mean", "residual_max"),
    "tracking": ("max_abs", "mean", "end_value", "residual_max"),
}


def summary_directions(metric: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(translation directions, rotation directions) of a metric."""
    return (("translation",), ("rotation",)) if metric == "mean" else (("x", "y"), ("phi",))


def summary_bars(results: Results, signal: str) -> list[tuple[str, list[tuple[str, str]]]]:
    """What the summary figure of ``signal`` shows: per SI unit of its two axes ("m", "rad"), the
    (metric, direction) of each group of bars, in order (metrics in :data:`SUMMARY_METRICS` order)."""
    metrics = results.metrics
    present = set(metrics.loc[metrics["signal"] == signal, "metric"])
    rows = [m for m in SUMMARY_METRICS[signal] if m in present]
    if not rows:
        raise ResultsError(f"{results.directory / TABLE_FILES['metrics'][0]}: no {signal} metrics; {FIX}")
    return [
        (si_unit, [(metric, d) for metric in rows for d in summary_directions(metric)[k]])
        for k, si_unit in enumerate(("m", "rad"))
    ]


def _metric_heading(results: Results, metric: str) -> str:
    """A metric's panel title in lines short enough for the width of its groups of bars."""
    text = METRIC_TEXT[metric].title.replace(" over ", "\nover ").replace(" at the ", "\nat the ")
    return text + (f"\n= [{results.t_d:g}, {results.t_stop:g}] s" if metric == "residual_max" else "")


def _summary_figure(results: Results, signal: str, quantity: str, title: str) -> Figure:
    """One axes per unit (translations in mm above, rotations in rad below) instead of one per metric and
    unit: a group of bars per (metric, direction), the direction under each group and the metric under its
    groups, a thin line between metrics, every bar with its value."""
    lookup = metric_lookup(results.metrics)
    panels = summary_bars(results, signal)
    fig, axes = new_figure(title, 2, 1, (9.0, 7.0), bottom_in=1.0, hspace=0.6)
    variants = [v for v in results.ok_variants() if v in set(results.metrics["variant"])]
    width = 0.8 / max(len(variants), 1)
    for ax, (si_unit, groups) in zip(axes[:, 0], panels):
        factor, unit = display_unit(si_unit)
        x = np.arange(len(groups))
        for k, v in enumerate(variants):
            heights = [abs(metric_value(lookup, v, signal, metric, d)) * factor for metric, d in groups]
            bars = ax.bar(x + (k - (len(variants) - 1) / 2) * width, heights, width, color=variant_color(v), label=v)
            ax.bar_label(bars, fmt="%.3g", fontsize=6.5, padding=2, rotation=90)
        ax.set_xticks(x, [DIRECTION_NAMES[d] for _, d in groups])
        metrics = list(dict.fromkeys(metric for metric, _ in groups))
        spans = [[k for k, (m, _) in enumerate(groups) if m == metric] for metric in metrics]
        ax.xaxis.remove_overlapping_locs = False  # a metric of one direction: its name sits under that group
        ax.set_xticks(
            [0.5 * (span[0] + span[-1]) for span in spans], [_metric_heading(results, m) for m in metrics], minor=True
        )
        ax.tick_params(axis="x", which="minor", length=0, pad=16, labelsize="small")
        ax.tick_params(axis="x", which="major", length=0)
        for span in spans[1:]:
            ax.axvline(span[0] - 0.5, color="0.6", lw=0.8)
        ax.set_xlim(-0.5, len(groups) - 0.5)
        ax.set_ylabel(f"{quantity} [{unit}]")
        ax.grid(True, axis="y", alpha=0.3)
        ax.margins(y=0.3)  # room for the value labels
    variants_legend(fig, results, variants)
    return fig


def fig_vibration_summary(results: Results) -> Figure:
    """Paper Fig. 5: maximum, mean and residual elastic displacement per direction (bars)."""
    return _summary_figure(results, "elastic", "elastic displacement", "Vibration of the platform (paper Fig. 5)")


def fig_tracking_summary(results: Results) -> Figure:
    """Paper Fig. 7: maximum, mean, end-point and residual tracking error per direction (bars)."""
    return _summary_figure(results, "tracking", "tracking error", "Tracking error summary (paper Fig. 7)")


# ---------------------------------------------------------------------------------------------
# beyond the paper

#: (column prefix, y label, column title); the tau2 columns hold the applied part eps^2 tau2 (tau = tau0 + tau2 + tauf)
TORQUE_PARTS = (
    ("tau", "τ", "τ (applied)"),
    ("tau0_", "τ0", "τ0 (slow, backstepping)"),
    ("eps2_tau2_", "ε²τ2", "ε²τ2 (manifold correction)"),
    ("tauf_", "τf", "τf (fast, sliding mode)"),
)


def fig_torques(results: Results) -> Figure:
    """Applied torque and its parts tau0, tau2, tauf per motor [N m]; parts a variant lacks are not drawn."""
    fig, axes = new_figure(
        "Motor torques and their parts",
        len(LEGS),
        len(TORQUE_PARTS),
        (13.0, 8.0),
        sharex="all",
        left_in=0.75,
        hspace=0.12,
        wspace=0.38,
    )
    variants = results.ok_variants()
    for r, leg in enumerate(LEGS):
        for c, (prefix, symbol, name) in enumerate(TORQUE_PARTS):
            ax = axes[r, c]
            column = f"{prefix}{leg}_nm"
            for v in variants:
                frame = results.frame(v)
                if _finite(frame[column].to_numpy()):
                    ax.plot(frame["t_s"], frame[column], **line_style(results, v), label=v)
            finish_time_axes(ax, results, f"{symbol} motor {leg} [N·m]")
            if r == 0:
                axes_heading(ax, name)
    variants_legend(fig, results, variants)
    return fig


def fig_curvatures(results: Results) -> Figure:
    """Root curvature m_i of each active link (solid) against its manifold value eps^2(h10 + eps^2 h12) (dashed)."""
    fig, axes = new_figure(
        "Link curvatures against their manifold values", len(LEGS), 1, (7.5, 7.8), sharex=True, hspace=0.12
    )
    variants = results.ok_variants()
    for ax, leg in zip(axes[:, 0], LEGS):
        for v in variants:
            frame = results.frame(v)
            style = {**line_style(results, v), "ls": "-"}  # here dashed means the manifold value
            ax.plot(frame["t_s"], frame[f"curvature{leg}_per_m"], **style, label=v)
            manifold = frame[f"manifold_curvature{leg}_per_m"]
            if _finite(manifold.to_numpy()):
                ax.plot(frame["t_s"], manifold, **{**style, "ls": "--", "lw": 1.0}, label=f"{v} manifold")
        finish_time_axes(ax, results, f"curvature m{leg} [1/m]")
    solid_dashed_legend(fig, results, variants, "plant curvature m_i", "manifold ε²(h10 + ε²h12)")
    return fig


def fig_observer(results: Results) -> Figure:
    """High-gain observer: estimates of X_f1, X_f2 (dashed) against the true fast variables (solid)."""
    observed, unobserved = observed_variants(results)
    missing = f" ({', '.join(unobserved)}: no observer, not drawn)" if unobserved else ""
    fig, axes = new_figure(
        "Observer estimates against the true fast variables" + missing,
        len(LEGS),
        2,
        (11.0, 7.8),
        sharex="all",
        hspace=0.12,
        wspace=0.25,
    )
    variants = observed
    for r, leg in enumerate(LEGS):
        # X_f1 from the gauges (measured), X_f2 from the plant's true curvature rate
        for c, (var, truth) in enumerate((("xf1", "xf1_measured"), ("xf2", "xf2_true"))):
            ax = axes[r, c]
            for v in variants:
                frame = results.frame(v)
                style = {**line_style(results, v), "ls": "-"}  # here dashed means the estimate
                ax.plot(frame["t_s"], frame[f"{truth}{leg}"], **style, label=f"{v} true")
                ax.plot(
                    frame["t_s"], frame[f"{var}_hat{leg}"], **{**style, "ls": "--", "lw": 1.0}, label=f"{v} estimate"
                )
            finish_time_axes(ax, results, f"X_f{c + 1},{leg} [–]")
    solid_dashed_legend(fig, results, variants, "true (plant)", "observer estimate")
    return fig


def observed_variants(results: Results) -> tuple[list[str], list[str]]:
    """(variants with observer estimates, variants without: bs has no observer) among those that ran."""
    has = {v: _finite(results.frame(v)[[f"xf1_hat{i}" for i in LEGS]].to_numpy()) for v in results.ok_variants()}
    return [v for v, ok in has.items() if ok], [v for v, ok in has.items() if not ok]


#: half-width of the window around t_d in the figure of the steps [s]
STEP_WINDOW_S = 0.004


def steps_at_t_d(results: Results) -> list[dict]:
    """Per variant with a fast control: what eps^2 tau2 and tau_f do at t = t_d.

    A step of tau_f is its change over the sample after t_d less its change over the sample before
    (the second difference, so a steep but smooth signal shows none) [N m], on the motor where it is
    largest, beside the largest second difference elsewhere within :data:`STEP_WINDOW_S` of t_d;
    for eps^2 tau2 its value 0.5 ms before t_d and at t_d [N m] and its slope before and after [N m/s]."""
    out = []
    for v in results.ok_variants():
        frame = results.frame(v)
        t = frame["t_s"].to_numpy()
        k = int(np.argmin(np.abs(t - results.t_d)))
        back = max(1, int(round(5e-4 / (t[1] - t[0])))) if len(t) > 1 else 1
        if k < back or k + 2 >= len(t):
            continue
        tauf = {leg: frame[f"tauf_{leg}_nm"].to_numpy() for leg in LEGS}
        if not any(np.any(c != 0) for c in tauf.values()):
            continue  # bs: no fast control
        jumps = {leg: np.diff(c, 2) for leg, c in tauf.items()}  # jumps[leg][j] = c[j+2] - 2 c[j+1] + c[j]
        leg = max(LEGS, key=lambda i: abs(jumps[i][k - 1]))
        window = np.abs(t[1:-1] - results.t_d) <= STEP_WINDOW_S
        window[k - 1 : k + 1] = False  # a step between samples k and k + 1 shows in the two differences around it
        others = np.abs(jumps[leg])[window]
        tau2 = frame[f"eps2_tau2_{leg}_nm"].to_numpy()
        dt = t[k] - t[k - 1]
        out.append(
            {
                "variant": v,
                "motor": leg,
                "tauf_step_nm": float(jumps[leg][k - 1]),
                "tauf_other_max_step_nm": float(others.max()) if others.size else float("nan"),
                "tau2_before_nm": float(tau2[k - back]),
                "tau2_at_t_d_nm": float(tau2[k]),
                "before_s": float(t[k] - t[k - back]),
                "tau2_slope_before_nm_s": float((tau2[k] - tau2[k - 1]) / dt),
                "tau2_slope_after_nm_s": float((tau2[k + 1] - tau2[k]) / dt),
            }
        )
    return out


def fig_steps_at_t_d(results: Results) -> Figure:
    """eps^2 tau2 and tau_f - tau_f(t_d) around t = t_d (markers at the samples) on the motor with the largest
    step of tau_f, for the variants with a manifold correction (all fast-controlled ones if none has)."""
    steps = steps_at_t_d(results)
    corrected = [r for r in steps if r["tau2_slope_before_nm_s"] != 0] or steps
    leg = max(corrected, key=lambda r: abs(r["tauf_step_nm"]))["motor"] if corrected else LEGS[0]
    fig, axes = new_figure(f"ε²τ2 and τf around the end of the move t_d (motor {leg})", 1, 2, (11.0, 4.6), wspace=0.25)
    variants = [r["variant"] for r in corrected]
    for ax, (prefix, symbol) in zip(axes[0], (("eps2_tau2_", "ε²τ2"), ("tauf_", "τf − τf(t_d)"))):
        for v in variants:
            frame = results.frame(v)
            near = (frame["t_s"] - results.t_d).abs() <= STEP_WINDOW_S
            values = frame.loc[near, f"{prefix}{leg}_nm"].to_numpy()
            if prefix == "tauf_":
                k = int(np.argmin(np.abs(frame.loc[near, "t_s"].to_numpy() - results.t_d)))
                values = values - values[k]
            ax.plot(frame.loc[near, "t_s"], values, **line_style(results, v), marker=".", ms=3, label=v)
        finish_time_axes(ax, results, f"{symbol} motor {leg} [N·m]")
        axes_heading(ax, f"{symbol}: {'a kink at t_d' if prefix == 'eps2_tau2_' else 'a step one sample after t_d'}")
    variants_legend(fig, results, variants)
    return fig


#: the paper's claims drawn in the key figure: (signal, metric, direction) words


def key_claims(results: Results) -> list[dict]:
    """The reductions the paper reports for IM (against SP and BS), ours and im_nc's beside them [%]."""
    metrics = metric_lookup(results.metrics)
    rows = []
    for (signal, metric, direction, better, baseline), paper_pct in PAPER_REDUCTIONS.items():
        row = {
            "claim": f"{signal} {METRIC_TEXT[metric].word} {DIRECTION_NAMES[direction]}, vs {baseline.upper()}",
            "paper": paper_pct,
        }
        for v in (better, f"{better}_nc"):
            row[v] = reduction_pct(
                metric_value(metrics, v, signal, metric, direction),
                metric_value(metrics, baseline, signal, metric, direction),
            )
        rows.append(row)
    return rows


#: the key figure's axis range [%]; bars beyond it are cut and labelled with their value
KEY_RANGE_PCT = (-200.0, 100.0)


def fig_key_findings(results: Results) -> Figure:
    """Reduction of IM against SP and BS [%] for every reduction the paper reports: the paper's, ours, im_nc's."""
    from matplotlib.patches import Patch
    from matplotlib.ticker import MultipleLocator

    rows = key_claims(results)[::-1]  # first claim on top
    fig, axes = new_figure(
        "Reduction of IM against SP and BS: the paper against ours (> 0: IM better)",
        1,
        1,
        (9.0, 0.3 * len(rows) + 2.2),
        left_in=2.55,
    )
    ax = axes[0, 0]
    series: list[tuple[str, str, str, dict]] = [("paper", "the paper", "0.55", {})] + [
        (v, legend_label(results, v), variant_color(v), {"hatch": "///"} if not results.is_reproduction(v) else {})
        for v in ("im", "im_nc")
        if v in results.ok_variants()
    ]
    height = 0.8 / len(series)
    y = np.arange(len(rows))
    low, high = KEY_RANGE_PCT
    for k, (key, _label, color, extra) in enumerate(series):
        values = np.array([r[key] for r in rows], float)
        shown = np.clip(np.nan_to_num(values), low, high)
        bars = ax.barh(
            y + (k - (len(series) - 1) / 2) * height,
            shown,
            height,
            color=color,
            label=key,
            edgecolor="white",
            linewidth=0.3,
            **extra,
        )
        ax.bar_label(bars, labels=[f"{v:+.0f} %" if np.isfinite(v) else "–" for v in values], fontsize=6, padding=2)
    ax.set_yticks(y, [r["claim"] for r in rows], fontsize="small")
    ax.set_xlim(low * 1.12, high * 1.25)
    ax.xaxis.set_major_locator(MultipleLocator(100.0))  # -200, -100, 0, 100 %
    ax.axvline(0.0, color="0.2", lw=0.8)
    ax.set_xlabel(f"reduction [%] = (M_baseline − M_IM) / M_baseline · 100 (axis cut at {low:+.0f} %)")
    ax.grid(True, axis="x", alpha=0.3)
    figure_legend(fig, [Patch(facecolor=color, label=label, **extra) for _, label, color, extra in series], ncols=1)
    return fig


def fig_platform_path(results: Results) -> Figure:
    """Path of the platform's pose point in the plane [mm]: the reference against each variant, the whole
    move (left) and the settling after t_d around the end point, equal scales (right)."""
    fig, axes = new_figure("Platform path in the plane", 1, 2, (11.0, 5.2), wspace=0.25)
    variants = results.ok_variants()
    factor, unit = display_unit("m")
    first = results.frame(variants[0])
    for ax, panel in zip(axes[0], ("whole move", "after t_d, around the end point")):
        settle = first["t_s"] >= results.t_d if panel != "whole move" else first["t_s"] >= 0
        ax.plot(
            first.loc[settle, "ref_x_m"] * factor,
            first.loc[settle, "ref_y_m"] * factor,
            color=REFERENCE_COLOR,
            ls="--",
            lw=1.5,
            marker="x" if panel != "whole move" else None,
            label="reference",
        )
        for v in variants:
            frame = results.frame(v)
            keep = frame["t_s"] >= (results.t_d if panel != "whole move" else 0.0)
            ax.plot(
                frame.loc[keep, "pose_x_m"] * factor,
                frame.loc[keep, "pose_y_m"] * factor,
                **line_style(results, v),
                label=v,
            )
        ax.set_xlabel(f"x [{unit}]")
        ax.set_ylabel(f"y [{unit}]")
        axes_heading(ax, panel)
        ax.grid(True, alpha=0.3)
    axes[0, 1].set_aspect("equal", adjustable="datalim")
    variants_legend(
        fig, results, variants, ({"color": REFERENCE_COLOR, "ls": "--", "lw": 1.5, "label": "reference X_d"},)
    )
    return fig


#: the board's signals of one leg: (true column, board column, what, unit)
BOARD_SIGNALS = (
    ("theta_dot1_rad_s", "theta_dot_measured1_rad_s", "joint rate θ̇1", "rad/s"),
    ("curvature1_per_m", "curvature_measured1_per_m", "gauge curvature m1", "1/m"),
    ("tau_law1_nm", "tau1_nm", "torque τ1", "N·m"),
)


def is_board(results: Results) -> bool:
    """Whether the results are of controllers on a board (their time series has the samples)."""
    return results.timeseries is not None and "theta_measured1_rad" in results.timeseries.columns


def fig_board(results: Results) -> Figure:
    """Per variant, leg 1 on the board: the true joint rate and curvature (solid) against what the
    board read (dashed), and the law's torque (solid) against the torque applied (dashed)."""
    variants = results.ok_variants()
    fig, axes = new_figure(
        "On the controller board: what it reads and what it applies (leg 1)",
        len(variants),
        len(BOARD_SIGNALS),
        (13.0, 1.9 * len(variants) + 1.2),
        sharex="all",
        hspace=0.15,
        wspace=0.3,
    )
    for r, v in enumerate(variants):
        frame = results.frame(v)
        style = line_style(results, v)
        for c, (truth, board, what, unit) in enumerate(BOARD_SIGNALS):
            ax = axes[r, c]
            ax.plot(frame["t_s"], frame[truth], **{**style, "ls": "-"}, label=v)
            ax.plot(frame["t_s"], frame[board], **{**style, "ls": "--", "lw": 0.8, "color": "black", "alpha": 0.7})
            finish_time_axes(ax, results, f"{v}: {unit}")
            if r == 0:
                axes_heading(ax, what)
    solid_dashed_legend(
        fig, results, variants, "true signal; the law's torque", "the board's reading; the applied torque"
    )
    return fig


#: file stem -> figure function, in the report's order
FIGURES = {
    "key_findings": fig_key_findings,
    "fig4_elastic_displacement": fig_elastic_displacement,
    "fig5_vibration_summary": fig_vibration_summary,
    "fig6_tracking_error": fig_tracking_error,
    "fig7_tracking_summary": fig_tracking_summary,
    "torques": fig_torques,
    "curvatures": fig_curvatures,
    "observer": fig_observer,
    "steps_at_t_d": fig_steps_at_t_d,
    "platform_path": fig_platform_path,
}
#: the figures of controllers on a board (:func:`figure_names`)
BOARD_FIGURES = {"board": fig_board}
ALL_FIGURES = {**FIGURES, **BOARD_FIGURES}
#: formats that can be written; PNG always (the report embeds it), SVG on request
FIGURE_FORMATS = ("png", "svg")
FIGURES_DIR = "figures"
#: the figures' glyphs are drawn unhinted: they cost a sixth less to render (text is about a quarter
#: of a figure's cost) and look the same at 100 dpi
TEXT_HINTING = "no_hinting"
#: PNG resolution [dots per inch]: sharp in a browser at 100 % and in print, small enough to embed
PNG_DPI = 100
#: zlib level of the PNGs: 1 costs a fifth of the default's time for files about 6 % larger
PNG_COMPRESS_LEVEL = 1


def figure_names(results: Results) -> list[str]:
    """The figures of these results, in the report's order (a board's results add its own)."""
    return list(FIGURES) + (list(BOARD_FIGURES) if is_board(results) else [])


def make_figures(results: Results) -> dict[str, Figure]:
    return {name: ALL_FIGURES[name](results) for name in figure_names(results)}


def render_figure(results: Results, name: str, formats=("png",)) -> dict[str, bytes]:
    """Draw one figure of :data:`FIGURES` and encode it: format -> file bytes."""
    from matplotlib import rc_context

    out = {}
    # fixed SVG ids and no dates: the same results give the same files
    with rc_context({"svg.hashsalt": "pm3rrr", "svg.fonttype": "path", "text.hinting": TEXT_HINTING}):
        # no garbage collection while a figure is drawn: its artists are thousands of young objects whose
        # collections would each walk every object of the process; one collection of the young ones after
        enabled = gc.isenabled()
        gc.disable()
        try:
            fig = ALL_FIGURES[name](results)
            for fmt in formats:
                buffer = io.BytesIO()
                metadata = {"Date": None} if fmt == "svg" else {"Software": None}
                extra: dict = {"pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}} if fmt == "png" else {}
                fig.savefig(buffer, format=fmt, dpi=PNG_DPI, metadata=metadata, **extra)
                out[fmt] = buffer.getvalue()
            del fig
        finally:
            if enabled:
                gc.enable()
                gc.collect(0)
    return out
