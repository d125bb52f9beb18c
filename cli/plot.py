"""`pm3rrr plot RESULTS_DIR`: the paper's Figures 4-7 and more, as PNG (and SVG on request)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.output.outdir import ResultsError

from .common import RESULTS_DIR, SVG, console, fail, figure_progress


def plot(results_dir: Path = RESULTS_DIR, svg: bool = SVG) -> None:
    """Draw the figures of a results folder into RESULTS_DIR/figures/ as PNG (and SVG with --svg).

    The figures are the key findings against the paper, the elastic displacement and the tracking
    error with their summaries (paper Figs. 4-7), the torques, the curvatures against their manifold
    values, the observer estimates, the steps at t_d and the platform path."""
    from pm3rrr.study.report.drawing import write_figures
    from pm3rrr.study.report.figures import FIGURES, FIGURES_DIR

    try:
        with console.status("figures") as status:
            paths = write_figures(results_dir, svg=svg, progress=figure_progress(status, len(FIGURES)))
    except ResultsError as exc:
        fail(escape(str(exc)))
    typer.echo(f"wrote {len(paths)} figure files to {results_dir / FIGURES_DIR}")
