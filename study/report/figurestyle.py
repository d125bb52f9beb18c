"""The figures' one style: each variant's colour and line style, the display units, fixed margins, few
ticks, the legends and the axes' finishing touches, and :func:`new_figure` (a figure on the Agg canvas,
no pyplot).  The study's figures (:mod:`.figures`), the analysis and tuning figures draw with it.

matplotlib is imported where a figure is made, not with this module.
"""

from __future__ import annotations

import zlib
from typing import TYPE_CHECKING, Literal

from pm3rrr.study.output.read import Results

from .tables import DISPLAY_SCALE

if TYPE_CHECKING:
    from matplotlib.figure import Figure


#: one colour per variant in every figure (Okabe-Ito, colour-blind safe); the reference is black
PALETTE = {"bs": "#0072B2", "sp": "#E69F00", "im": "#009E73", "im_nc": "#CC79A7"}
_EXTRA_COLORS = ("#D55E00", "#56B4E9", "#882255", "#999933", "#44AA99", "#AA4499")
REFERENCE_COLOR = "#000000"
DIRECTION_NAMES = {"x": "x", "y": "y", "phi": "rotation φ", "translation": "translation", "rotation": "rotation"}
#: SI unit -> (factor, unit shown): translations in mm, rotations in rad (docs/README.md)
DISPLAY_UNITS = {**DISPLAY_SCALE, "N m": (1.0, "N·m"), "1/m": (1.0, "1/m"), "s": (1.0, "s"), "1": (1.0, "–")}


def variant_color(variant: str) -> str:
    """The colour of ``variant`` everywhere (a fixed palette; other names hash into a spare list)."""
    return PALETTE.get(variant) or _EXTRA_COLORS[zlib.crc32(variant.encode()) % len(_EXTRA_COLORS)]


def display_unit(si_unit: str) -> tuple[float, str]:
    """(factor, shown unit) that turns an SI value into what figures and tables show."""
    return DISPLAY_UNITS.get(si_unit, (1.0, si_unit))


def line_style(results: Results, variant: str) -> dict:
    """Colour, line style, width and z-order of a variant's lines.

    The reproduction's variants are solid and on top, later ones above earlier ones; our additions
    are dashed, thinner, a little transparent and beneath, so they never hide the reproduction."""
    order = results.all_variants().index(variant) if variant in results.all_variants() else 0
    if results.is_reproduction(variant):
        return {"color": variant_color(variant), "ls": "-", "lw": 1.3, "zorder": 3 + 0.01 * order}
    return {"color": variant_color(variant), "ls": (0, (4, 2)), "lw": 1.0, "alpha": 0.85, "zorder": 2 + 0.01 * order}


def legend_label(results: Results, variant: str) -> str:
    text = f"{variant}: {results.label(variant)}"
    return text if results.is_reproduction(variant) else f"{text} [our addition, not a reproduction]"


#: fixed margins of every figure [inches]: no layout engine (a constrained layout costs more than the drawing)
MARGINS_IN = {"left": 0.85, "right": 0.25, "top": 0.55, "bottom": 0.55}
#: height of one legend row [inches]
LEGEND_ROW_IN = 0.2
#: at most this many intervals between the major ticks of a value axis (x, y).  matplotlib's cost is per artist
#: and a tick is six of them (two marks, a grid line, two labels, its marker): with its default locator the
#: figures had 661 ticks, about half of the CPU time they took.  Three intervals on every axis: time
#: 0, 0.05, 0.1 s.
TICK_BINS = {"x": 3, "y": 3}


def few_ticks(ax, x: bool = True, y: bool = True) -> None:
    """Give ``ax``'s value axes the figures' few round ticks (:data:`TICK_BINS`), only those in view (a
    locator's ticks beyond the view are made as artists and never drawn); axes that share x share one
    locator, so this is set once per shared group."""
    for name, wanted in (("x", x), ("y", y)):
        if wanted:
            getattr(ax, f"{name}axis").set_major_locator(_in_view_locator(TICK_BINS[name]))


def _in_view_locator(bins: int):
    """A MaxNLocator (multiples of 1, 2, 2.5, 5) that gives only the ticks inside the axis' view."""
    from matplotlib.ticker import MaxNLocator

    class InView(MaxNLocator):
        def __call__(self):
            low, high = sorted(self.axis.get_view_interval())
            slack = 1e-9 * (high - low)
            return [t for t in super().__call__() if low - slack <= t <= high + slack]

    return InView(bins, steps=[1, 2, 2.5, 5, 10])


def new_figure(
    title: str,
    nrows: int,
    ncols: int,
    size: tuple[float, float],
    sharex: bool | Literal["all"] = False,
    left_in: float = MARGINS_IN["left"],
    bottom_in: float = MARGINS_IN["bottom"],
    hspace: float = 0.25,
    wspace: float = 0.3,
):
    """A figure on the Agg canvas with a grid of axes in fixed margins and few ticks (:func:`few_ticks`);
    ``sharex`` (True: per column, or "all") keeps the time labels on the bottom row only; ``hspace``/``wspace``
    are the gaps between axes as fractions of an axes' size."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    shared: Literal["all", "col"] | bool = "all" if sharex == "all" else "col" if sharex else False
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=shared, gridspec_kw={"hspace": hspace, "wspace": wspace})
    for k, ax in enumerate(axes.flat):
        few_ticks(ax, x=k == 0 or shared != "all")
    width, height = size
    fig.subplots_adjust(
        left=left_in / width,
        right=1 - MARGINS_IN["right"] / width,
        top=1 - MARGINS_IN["top"] / height,
        bottom=bottom_in / height,
    )
    fig.suptitle(title, y=1 - 0.12 / height, va="top")
    return fig, axes


def variants_legend(fig: Figure, results: Results, variants, extra: tuple[dict, ...] = ()) -> None:
    """The variants' lines, then one line per dict of ``extra`` (Line2D's keywords, a label among them)."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], **{**line_style(results, v), "lw": 2}, label=legend_label(results, v)) for v in variants]
    figure_legend(fig, handles + [Line2D([], [], **keywords) for keywords in extra])


def figure_legend(fig: Figure, handles, ncols: int | None = None) -> None:
    """The legend below the axes: the bottom margin grows by the legend's height."""
    width, height = fig.get_size_inches()
    ncols = ncols or (2 if width >= 11 else 1)  # the labels are long
    rows = -(-len(handles) // ncols)
    fig.subplots_adjust(bottom=fig.subplotpars.bottom + (rows * LEGEND_ROW_IN + 0.15) / height)
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.04 / height), ncols=ncols, fontsize="small")


def axes_heading(ax, text: str) -> None:
    """An axes title at a fixed height (matplotlib's automatic title placement costs a layout pass per draw)."""
    ax.set_title(text, fontsize="medium", y=1.0, pad=4)


def finish_time_axes(ax, results: Results, ylabel: str) -> None:
    """Mark the end of the move t_d, label the axes (time in s; with shared x only the bottom row shows
    its tick labels), add a light grid."""
    ax.axvline(results.t_d, color="0.6", ls=":", lw=0.8, label="_t_d")
    ax.set_ylabel(ylabel)
    ax.set_xlabel("t [s]")
    ax.xaxis.label.set_visible(ax.get_subplotspec().is_last_row())
    ax.grid(True, alpha=0.3)


def solid_dashed_legend(fig: Figure, results: Results, variants, solid: str, dashed: str) -> None:
    """The variants' colours, plus what a solid and a dashed line mean."""
    variants_legend(
        fig,
        results,
        variants,
        ({"color": "0.3", "lw": 1.2, "label": solid}, {"color": "0.3", "lw": 1.0, "ls": "--", "label": dashed}),
    )
