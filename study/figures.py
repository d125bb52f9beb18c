"""Figures of a results directory: the paper's Figures 4-7 from our own runs, and what it lacks.

Input is a ``results/<study>/`` directory written by ``pm3rrr run`` (schema:
:mod:`study.columns`); output is PNG and SVG under ``results/<study>/figures/``.

* Fig. 4: elastic displacement of the platform (x, y in mm; rotation in rad) for every variant
* Fig. 5: vibration summary bars (maximum and mean over the move, residual after it)
* Fig. 6: tracking error (x, y, rotation)
* Fig. 7: tracking summary bars (maximum, mean, end point, residual)
* torques tau0, tau2, tauf and their sum per motor; curvatures against their manifold values;
  the observer's estimates against the true fast variables; the platform path in the plane

Every figure function takes a :class:`Results` and returns a matplotlib ``Figure`` (no pyplot,
no global state; the canvas is Agg), so tests can inspect axes, lines and labels.  Each variant
has one colour in every figure (:func:`variant_color`); the summary bars read
``metrics.parquet``, they do not recompute it.
"""
from __future__ import annotations

import io
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib import rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .results import FIX, TABLE_FILES, Results, ResultsError, atomic_write_bytes, load_results  # noqa: F401
from .tables import DISPLAY_SCALE
from .columns import AXES, AXIS_UNITS, COMPARISON_COLUMNS, LEGS, METRIC_COLUMNS, timeseries_columns

# ---------------------------------------------------------------------------------------------
# colours, units, labels

#: one colour per variant in every figure (Okabe-Ito, colour-blind safe); the reference is black
PALETTE = {"bs": "#0072B2", "sp": "#E69F00", "im": "#009E73", "im_nc": "#CC79A7"}
_EXTRA_COLORS = ("#D55E00", "#56B4E9", "#882255", "#999933", "#44AA99", "#AA4499")
REFERENCE_COLOR = "#000000"
DIRECTION_NAMES = {"x": "x", "y": "y", "phi": "rotation φ", "translation": "translation", "rotation": "rotation"}
#: SI unit -> (factor, unit shown): translations in mm, rotations in rad (SPEC, "Units")
DISPLAY_UNITS = {**DISPLAY_SCALE, "N m": (1.0, "N·m"), "1/m": (1.0, "1/m"), "s": (1.0, "s"), "1": (1.0, "–")}


def variant_color(variant: str) -> str:
    """The colour of ``variant`` everywhere (a fixed palette; other names hash into a spare list)."""
    return PALETTE.get(variant) or _EXTRA_COLORS[zlib.crc32(variant.encode()) % len(_EXTRA_COLORS)]


def display_unit(si_unit: str) -> tuple[float, str]:
    """(factor, shown unit) that turns an SI value into what figures and tables show."""
    return DISPLAY_UNITS.get(si_unit, (1.0, si_unit))


def legend_label(results: Results, variant: str) -> str:
    text = f"{variant}: {results.label(variant)}"
    return text if results.is_reproduction(variant) else f"{text} [our addition, not a reproduction]"


def _new_figure(title: str, nrows: int, ncols: int, size: tuple[float, float]):
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    fig.suptitle(title)
    return fig, axes


def _legend(fig: Figure, results: Results, variants, extra=()) -> None:
    handles = [Line2D([], [], color=variant_color(v), lw=2, label=legend_label(results, v)) for v in variants]
    ncols = 2 if fig.get_figwidth() >= 11 else 1  # the labels are long
    fig.legend(handles=handles + list(extra), loc="outside lower center", ncols=ncols, fontsize="small")


def _finish_time_axes(ax, results: Results, ylabel: str) -> None:
    """Mark the end of the move t_d, label the axes (time in s), add a light grid."""
    ax.axvline(results.t_d, color="0.6", ls=":", lw=0.8, label="_t_d")
    ax.set_ylabel(ylabel)
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)


def _solid_dashed_legend(fig: Figure, results: Results, variants, solid: str, dashed: str) -> None:
    """The variants' colours, plus what a solid and a dashed line mean."""
    _legend(fig, results, variants, [Line2D([], [], color="0.3", lw=1.2, label=solid),
                                     Line2D([], [], color="0.3", lw=1.0, ls="--", label=dashed)])


def _finite(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).any())


def _title(results: Results, text: str) -> str:
    return f"{results.study}: {text}"


# ---------------------------------------------------------------------------------------------
# the paper's Figures 4-7


def _pose_time_figure(results: Results, prefix: str, quantity: str, title: str) -> Figure:
    fig, axes = _new_figure(_title(results, title), 3, 1, (7.5, 8.0))
    variants = results.ok_variants()
    for ax, axis in zip(axes[:, 0], AXES):
        column = f"{prefix}_{axis}_{AXIS_UNITS[axis]}"
        factor, unit = display_unit(AXIS_UNITS[axis])
        for v in variants:
            frame = results.frame(v)
            ax.plot(frame["t_s"], frame[column] * factor, color=variant_color(v), lw=1.2, label=v)
        _finish_time_axes(ax, results, f"{quantity} {DIRECTION_NAMES[axis]} [{unit}]")
    _legend(fig, results, variants)
    return fig


def fig_elastic_displacement(results: Results) -> Figure:
    """Paper Fig. 4: elastic displacement p - eta of the platform in x, y and rotation."""
    return _pose_time_figure(results, "elastic", "elastic displacement",
                             "elastic displacement of the platform (paper Fig. 4)")


def fig_tracking_error(results: Results) -> Figure:
    """Paper Fig. 6: tracking error p - X_d in x, y and rotation."""
    return _pose_time_figure(results, "error", "tracking error", "tracking error of the platform (paper Fig. 6)")


METRIC_TITLES = {
    "max_abs": "max |·| over [0, t_d]",
    "mean": "mean (eq. 72) over [0, t_d]",
    "end_value": "|value| at the end point t = t_d",
    "residual_max": "residual: max |·| over [t_d, t_stop]",
}
SUMMARY_METRICS = {"elastic": ("max_abs", "mean", "residual_max"),
                   "tracking": ("max_abs", "mean", "end_value", "residual_max")}


def summary_directions(metric: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(translation directions, rotation directions) of a metric."""
    return (("translation",), ("rotation",)) if metric == "mean" else (("x", "y"), ("phi",))


def metric_value(metrics: pd.DataFrame, variant: str, signal: str, metric: str, direction: str) -> float:
    """One value of metrics.parquet (SI), NaN where the table has none."""
    sel = metrics[(metrics["variant"] == variant) & (metrics["signal"] == signal)
                  & (metrics["metric"] == metric) & (metrics["direction"] == direction)]
    return float(sel["value"].iloc[0]) if len(sel) else float("nan")


def _summary_figure(results: Results, signal: str, quantity: str, title: str) -> Figure:
    metrics = results.metrics
    present = set(metrics.loc[metrics["signal"] == signal, "metric"])
    rows = [m for m in SUMMARY_METRICS[signal] if m in present]
    if not rows:
        raise ResultsError(f"{results.directory / TABLE_FILES['metrics'][0]}: no {signal} metrics; {FIX}")
    fig, axes = _new_figure(_title(results, title), len(rows), 2, (9.0, 2.6 * len(rows) + 1.2))
    variants = [v for v in results.ok_variants() if v in set(metrics["variant"])]
    width = 0.8 / max(len(variants), 1)
    for row, metric in zip(axes, rows):
        for ax, directions, si_unit in zip(row, summary_directions(metric), ("m", "rad")):
            factor, unit = display_unit(si_unit)
            x = np.arange(len(directions))
            for k, v in enumerate(variants):
                heights = [abs(metric_value(metrics, v, signal, metric, d)) * factor for d in directions]
                ax.bar(x + (k - (len(variants) - 1) / 2) * width, heights, width, color=variant_color(v), label=v)
            ax.set_xticks(x, [DIRECTION_NAMES[d] for d in directions])
            ax.set_ylabel(f"{quantity} [{unit}]")
            window = f" = [{results.t_d:g}, {results.t_stop:g}] s" if metric == "residual_max" else ""
            ax.set_title(METRIC_TITLES[metric] + window, fontsize="medium")
            ax.grid(True, axis="y", alpha=0.3)
    _legend(fig, results, variants)
    return fig


def fig_vibration_summary(results: Results) -> Figure:
    """Paper Fig. 5: maximum, mean and residual elastic displacement per direction (bars)."""
    return _summary_figure(results, "elastic", "elastic displacement", "vibration of the platform (paper Fig. 5)")


def fig_tracking_summary(results: Results) -> Figure:
    """Paper Fig. 7: maximum, mean, end-point and residual tracking error per direction (bars)."""
    return _summary_figure(results, "tracking", "tracking error", "tracking error summary (paper Fig. 7)")


# ---------------------------------------------------------------------------------------------
# beyond the paper

#: (column prefix, y label, column title); the tau2 columns hold the applied part eps^2 tau2 (tau = tau0 + tau2 + tauf)
TORQUE_PARTS = (("tau", "τ", "τ (applied)"), ("tau0_", "τ0", "τ0 (slow, backstepping)"),
                ("tau2_", "ε²τ2", "ε²τ2 (manifold correction)"), ("tauf_", "τf", "τf (fast, sliding mode)"))


def fig_torques(results: Results) -> Figure:
    """Applied torque and its parts tau0, tau2, tauf per motor [N m]; parts a variant lacks are not drawn."""
    fig, axes = _new_figure(_title(results, "motor torques and their parts"), len(LEGS), len(TORQUE_PARTS),
                            (13.0, 8.0))
    variants = results.ok_variants()
    for r, leg in enumerate(LEGS):
        for c, (prefix, symbol, name) in enumerate(TORQUE_PARTS):
            ax = axes[r, c]
            column = f"{prefix}{leg}_nm"
            for v in variants:
                frame = results.frame(v)
                if _finite(frame[column].to_numpy()):
                    ax.plot(frame["t_s"], frame[column], color=variant_color(v), lw=1.0, label=v)
            _finish_time_axes(ax, results, f"{symbol} motor {leg} [N·m]")
            if r == 0:
                ax.set_title(name, fontsize="medium")
    _legend(fig, results, variants)
    return fig


def fig_curvatures(results: Results) -> Figure:
    """Root curvature m_i of each active link (solid) against its manifold value eps^2(h10 + eps^2 h12) (dashed)."""
    fig, axes = _new_figure(_title(results, "link curvatures against their manifold values"), len(LEGS), 1,
                            (7.5, 8.0))
    variants = results.ok_variants()
    for ax, leg in zip(axes[:, 0], LEGS):
        for v in variants:
            frame = results.frame(v)
            ax.plot(frame["t_s"], frame[f"curvature{leg}_per_m"], color=variant_color(v), lw=1.2, label=v)
            manifold = frame[f"manifold_curvature{leg}_per_m"]
            if _finite(manifold.to_numpy()):
                ax.plot(frame["t_s"], manifold, color=variant_color(v), lw=1.0, ls="--", label=f"{v} manifold")
        _finish_time_axes(ax, results, f"curvature m{leg} [1/m]")
    _solid_dashed_legend(fig, results, variants, "plant curvature m_i", "manifold ε²(h10 + ε²h12)")
    return fig


def fig_observer(results: Results) -> Figure:
    """High-gain observer: estimates of X_f1, X_f2 (dashed) against the true fast variables (solid)."""
    fig, axes = _new_figure(_title(results, "observer estimates against the true fast variables"), len(LEGS), 2,
                            (11.0, 8.0))
    variants = [v for v in results.ok_variants()
                if _finite(results.frame(v)[[f"xf1_hat{i}" for i in LEGS]].to_numpy())]
    for r, leg in enumerate(LEGS):
        for c, var in enumerate(("xf1", "xf2")):
            ax = axes[r, c]
            for v in variants:
                frame = results.frame(v)
                ax.plot(frame["t_s"], frame[f"{var}_true{leg}"], color=variant_color(v), lw=1.2, label=f"{v} true")
                ax.plot(frame["t_s"], frame[f"{var}_hat{leg}"], color=variant_color(v), lw=1.0, ls="--",
                        label=f"{v} estimate")
            _finish_time_axes(ax, results, f"X_f{c + 1},{leg} [–]")
    _solid_dashed_legend(fig, results, variants, "true (plant)", "observer estimate")
    return fig


def fig_platform_path(results: Results) -> Figure:
    """Path of the platform's pose point in the plane [mm]: the reference against each variant, the whole
    move (left) and the settling after t_d around the end point, equal scales (right)."""
    fig, axes = _new_figure(_title(results, "platform path in the plane"), 1, 2, (11.0, 5.0))
    variants = results.ok_variants()
    factor, unit = display_unit("m")
    first = results.frame(variants[0])
    for ax, panel in zip(axes[0], ("whole move", "after t_d, around the end point")):
        settle = first["t_s"] >= results.t_d if panel != "whole move" else first["t_s"] >= 0
        ax.plot(first.loc[settle, "ref_x_m"] * factor, first.loc[settle, "ref_y_m"] * factor,
                color=REFERENCE_COLOR, ls="--", lw=1.5, marker="x" if panel != "whole move" else None,
                label="reference")
        for v in variants:
            frame = results.frame(v)
            keep = frame["t_s"] >= (results.t_d if panel != "whole move" else 0.0)
            ax.plot(frame.loc[keep, "pose_x_m"] * factor, frame.loc[keep, "pose_y_m"] * factor,
                    color=variant_color(v), lw=1.2, label=v)
        ax.set_xlabel(f"x [{unit}]")
        ax.set_ylabel(f"y [{unit}]")
        ax.set_title(panel, fontsize="medium")
        ax.grid(True, alpha=0.3)
    axes[0, 1].set_aspect("equal", adjustable="datalim")
    _legend(fig, results, variants, [Line2D([], [], color=REFERENCE_COLOR, ls="--", lw=1.5, label="reference X_d")])
    return fig


#: file stem -> figure function, in the report's order
FIGURES = {
    "fig4_elastic_displacement": fig_elastic_displacement,
    "fig5_vibration_summary": fig_vibration_summary,
    "fig6_tracking_error": fig_tracking_error,
    "fig7_tracking_summary": fig_tracking_summary,
    "torques": fig_torques,
    "curvatures": fig_curvatures,
    "observer": fig_observer,
    "platform_path": fig_platform_path,
}
FIGURE_FORMATS = ("png", "svg")
FIGURES_DIR = "figures"


def make_figures(results: Results) -> dict[str, Figure]:
    return {name: build(results) for name, build in FIGURES.items()}


def write_figures(results_dir: Path | str) -> list[Path]:
    """Draw every figure of ``results_dir`` and save it (PNG and SVG) under ``results_dir/figures/``."""
    results = load_results(results_dir, tables=("timeseries", "metrics"))
    out = results.directory / FIGURES_DIR
    paths = []
    # fixed SVG ids and no dates: the same results give the same files
    with rc_context({"svg.hashsalt": "pm3rrr", "svg.fonttype": "path"}):
        for name, fig in make_figures(results).items():
            for fmt in FIGURE_FORMATS:
                buffer = io.BytesIO()
                metadata = {"Date": None} if fmt == "svg" else {"Software": None}
                fig.savefig(buffer, format=fmt, dpi=110, metadata=metadata)
                paths.append(atomic_write_bytes(out / f"{name}.{fmt}", buffer.getvalue()))
    return paths
