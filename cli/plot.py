"""`pm3rrr plot RESULTS_DIR`: the paper's Figures 4-7 and more, as PNG and SVG."""
from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.figures import FIGURES_DIR, ResultsError, write_figures

from .common import fail


def plot(
    results_dir: Path = typer.Argument(..., help="a results directory written by `pm3rrr run`, e.g. results/paper"),
) -> None:
    """Draw the figures of a results directory into RESULTS_DIR/figures/ (PNG and SVG).

    Elastic displacement and tracking error with their summaries (paper Figs. 4-7), torques,
    curvatures against their manifold values, observer estimates, the platform path."""
    try:
        paths = write_figures(results_dir)
    except ResultsError as exc:
        fail(escape(str(exc)))
    typer.echo(f"wrote {len(paths)} figure files to {results_dir / FIGURES_DIR}")
