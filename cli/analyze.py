"""`pm3rrr analyze`: the linearized closed loops of a study (poles, modes, responses, loci)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from .common import console, fail, study_or_exit


def analyze(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    out: Path = typer.Option(
        None, "--out", help="Folder for analysis.md, analysis.json and figures/ (default results/<study>/)."
    ),
    variant: list[str] = typer.Option(None, "--variant", help="Analyse only this controller variant (repeatable)."),
    points: int = typer.Option(25, "--points", help="Values of each locus (stiffness scale, epsilon_1), 5 to 200."),
    at: list[float] = typer.Option(
        None, "--at", help="Also linearize along the move at this time [s] (repeatable, at most 100)."
    ),
    margins: Path = typer.Option(
        None,
        "--margins",
        help="A margin sweep's folder (results/margin_epsilon): its time-domain margins beside the linear ones.",
    ),
) -> None:
    """Linearize each variant's closed loop at the home pose and write analysis.md, analysis.json, figures.

    From CasADi's exact Jacobians, as python-control state spaces: the closed-loop poles, the
    frequency and damping ratio of each elastic mode under each controller, the frequency responses
    from a joint-torque disturbance to the elastic displacement and to the tracking error, the
    largest real part of the poles against the stiffness scale (epsilon) and epsilon_1 with the value
    where a pole first crosses into the right half-plane, and the paper's composite Lyapunov test
    (eq. 67-69) on the same linearizations (docs/analysis.md). About 15 CPU-s for the paper study
    (the analysis itself 8).

    A study with an implementation: section is analysed without its board as above, and on it: the
    sampled-data loop linearized exactly over one period (z-plane poles, their equivalent s-plane
    poles, the spectral radius at the home and final pose) and, per observer discretization, the
    lowest sample rate at which it is stable, found on the eigenvalues (quantization and noise left
    out)."""
    from pm3rrr.study.report.analysis import locus_summary, read_margins, write_analysis
    from pm3rrr.study.run.analysis import MAX_POINTS, MIN_POINTS, analyze_study

    study = study_or_exit(study_file)
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(escape(f"{study_file}: --variant {name!r} is not a controller of this study. Fix: use one of {known}"))
    if not MIN_POINTS <= points <= MAX_POINTS:
        fail(
            f"--points {points}: a locus has {MIN_POINTS} to {MAX_POINTS} values. Fix: give --points within that range"
        )
    from pm3rrr.study.output.outdir import ResultsError
    from pm3rrr.study.run.linear import LinearAnalysisError

    try:
        margin_table = read_margins(margins) if margins is not None else None
    except ResultsError as exc:
        fail(escape(str(exc)))
    out_dir = out or Path("results") / study.name
    try:
        data = analyze_study(
            study, list(dict.fromkeys(variant)) if variant else None, points, lambda n: console.print(f"  {n} ..."), at
        )
    except LinearAnalysisError as exc:
        fail(escape(f"{study_file}: {exc}. Fix: give values within the range"))
    written = write_analysis(data, out_dir, margin_table)
    for name, v in data["variants"].items():
        modes = ", ".join(f"{m['frequency_hz']:.1f} Hz ζ={m['damping_ratio']:.3f}" for m in v["elastic_modes"])
        console.print(
            f"{name}: max Re(λ) = {v['max_real_pole_home_1_s']:.4g} 1/s; elastic modes {modes}; "
            f"{locus_summary(v['stiffness_locus'])}",
            highlight=False,
        )
    for name, v in (data.get("sampled") or {}).get("variants", {}).items():
        own = v["lowest_stable_rate"][v["discretization"]]["lowest_stable_hz"]
        lowest = f"stable above {own:.4g} Hz" if own else "unstable at every rate scanned"
        console.print(
            f"{name} on the board ({v['discretization']}): max |z| = {v['home']['spectral_radius']:.6f} at home, "
            f"{v['final']['spectral_radius']:.6f} at the final pose; {lowest}",
            highlight=False,
        )
    console.print(f"wrote {len(written)} files to {out_dir} ({data['cpu_s']:.1f} CPU-s)", highlight=False)
